"""C/GMRES backend (Ohtsuka 2004): ``cgmres:single`` and ``cgmres:multiple``.

Modules: :mod:`.problem` (dummy inputs, state barrier), :mod:`.residual` (the
optimality residual F over the horizon), :mod:`.gmres` (unrolled matrix-free
GMRES), :mod:`.riccati` (the exact Newton-matrix preconditioner), :mod:`.update`
(the compiled continuation update), :mod:`.continuation` (the kernel on the
unknowns), :mod:`.initialise` (initialisation and re-solve), :mod:`.corrector`
(Newton–GMRES at the measured state), :mod:`.options`, :mod:`.solver` (the backend).
"""

from mpcbench.solvers.cgmres.options import CgmresOptions
from mpcbench.solvers.cgmres.solver import CgmresSolver

__all__ = ["CgmresOptions", "CgmresSolver"]
