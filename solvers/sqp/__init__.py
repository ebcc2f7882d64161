"""SQP backends: full SQP (``sqp:<qp>``) and SQP real-time iteration (``sqp-rti:<qp>``).

QP subproblems go to ``osqp``, ``clarabel``, ``piqp``, ``proxqp`` or ``daqp``
through ``qpsolvers`` (OSQP and Clarabel also through a fixed-pattern
fast path). See :mod:`mpcbench.solvers.sqp.solver` for the algorithm.
"""

from mpcbench.solvers.sqp.options import SqpOptions
from mpcbench.solvers.sqp.solver import SqpRtiSolver, SqpSolver

__all__ = ["SqpOptions", "SqpRtiSolver", "SqpSolver"]
