"""C/GMRES backend (Ohtsuka 2004): ``cgmres:single`` and ``cgmres:multiple``.

Modules: :mod:`.problem` (dummy inputs, state barrier), :mod:`.residual` (the
optimality residual F over the horizon), :mod:`.gmres` (unrolled matrix-free
GMRES), :mod:`.riccati` (the exact Newton-matrix preconditioner), :mod:`.update`
(the compiled continuation update), :mod:`.solver` (the backend class).
"""

from solvers.cgmres.solver import CgmresOptions, CgmresSolver

__all__ = ["CgmresOptions", "CgmresSolver"]
