"""What every backend returns: a shared status enum and the :class:`Solution`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


class Status(str, enum.Enum):
    """Outcome of one solve, shared by all backends.

    ``SUCCESS`` and ``ACCEPTABLE`` count as usable plans; every other value is a
    failure and makes the closed loop apply its fallback (the shifted previous plan).
    """

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    INFEASIBLE = "infeasible"
    NUMERICAL_ERROR = "numerical_error"
    DIVERGED = "diverged"
    INVALID_INPUT = "invalid_input"

    @property
    def ok(self) -> bool:
        return self in (Status.SUCCESS, Status.ACCEPTABLE)


@dataclass
class Solution:
    """A plan over the horizon.

    Attributes
    ----------
    X : ndarray, shape (N + 1, nx)
        State trajectory, ``X[0]`` the initial state.
    U : ndarray, shape (N, nu)
        Input trajectory.
    status : Status
    iterations : int
        Backend iterations (NLP, SQP or continuation steps).
    solve_time : float
        Wall time of :meth:`Solver.solve` in seconds.
    cost : float
        Objective of the common discrete NLP at ``(X, U)``, NaN if unknown.
    multipliers : dict
        Optional warm-start data (e.g. ``lam_g``, ``lam_x``) in the backend's layout.
    extras : dict
        Backend-specific scalars, e.g. C/GMRES ``F_norm``, Ipopt ``t_proc_total``.
    """

    X: np.ndarray
    U: np.ndarray
    status: Status
    iterations: int = 0
    solve_time: float = float("nan")
    cost: float = float("nan")
    multipliers: dict[str, np.ndarray] = field(default_factory=dict)
    extras: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status.ok

    def shifted(self) -> Solution:
        """The plan moved one interval ahead, the last stage repeated.

        This is the warm start for the next control step and the closed loop's
        fallback plan when a solve fails. Multipliers are dropped here; a backend
        that warm-starts them shifts its own (it knows their layout).
        """
        X = np.vstack([self.X[1:], self.X[-1:]])
        U = np.vstack([self.U[1:], self.U[-1:]])
        return Solution(X=X, U=U, status=self.status)


@runtime_checkable
class Solver(Protocol):
    """A solver backend (see ``docs/architecture.md``, contract *Solver*).

    A backend never raises for a numerical failure: it returns a failed status.
    """

    name: str

    def setup(self, transcription: Any, options: dict[str, Any]) -> None: ...

    def solve(self, x0: np.ndarray, p: np.ndarray, guess: Solution | None) -> Solution: ...

    def reset(self) -> None: ...
