"""Clarabel on cvxpy's canonical program, refilled without ``Problem.solve``.

cvxpy canonicalises a DPP problem once into a parametric cone program
(``ParamConeProg``): its data are a linear map of the parameter vector. ``solve``
would, per call, re-apply the reduction chain (parameter validation, the map, a
sparse matrix rebuilt from COO, the solver's data formatting), then invert the
chain and recompute the objective from the expression tree. :class:`DirectClarabel`
keeps the program and does only the arithmetic:

* the map's rows are labelled once, so the solver's ``A`` values (Clarabel's sign
  convention ``A x + s = b``, the pattern cvxpy's ``keep_zeros`` fixes) and ``b``
  are a gather of one sparse matrix–vector product ``T p`` of the reduced map;
  ``q`` (and the objective offset) another;
* ``P`` is built once when it does not depend on the parameters (for the
  convex-QP model it does not: the cost factors enter through auxiliary
  equality rows); otherwise cvxpy's own map is applied every time;
* one Clarabel solver is set up once and updated in place (``DefaultSolver.update``;
  Clarabel is an interior-point method: no warm start), with cvxpy's default
  settings plus the backend's;
* the variables are read from the solution vector at the program's offsets.

The data equal what ``Problem.solve`` passes to Clarabel (``tests/test_convex_qp.py``
checks them against ``ParamConeProg.apply_parameters`` and the closed loop
against ``Problem.solve``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp


class DirectClarabel:
    """Clarabel on the canonical program of one DPP problem (module docstring).

    Parameters
    ----------
    data, chain, inverse_data
        What ``Problem.get_problem_data("CLARABEL")`` returns (the chain renames
        variables with attributes, e.g. ``nonneg``).
    variables
        The variables to read back, by name.
    settings
        Clarabel settings on top of cvxpy's (``verbose`` off).
    """

    def __init__(self, data: dict[str, Any], chain: Any, inverse_data: Any,
                 variables: dict[str, Any], settings: dict[str, Any]):
        import clarabel
        import cvxpy as cp
        from cvxpy.cvxcore.python import canonInterface
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import (
            CLARABEL,
            dims_to_solver_cones,
        )

        self._cl, self._canon = clarabel, canonInterface
        prog = self.prog = data[cp.settings.PARAM_PROB]
        self.cones = dims_to_solver_cones(data["dims"])
        self.status_map = CLARABEL.STATUS_MAP
        self.settings = dict(settings)
        from cvxpy.reductions.cvx_attr2constr import CvxAttr2Constr

        renamed: dict[int, Any] = {}
        for red, inv in zip(chain.reductions, inverse_data, strict=False):
            if isinstance(red, CvxAttr2Constr) and inv:
                renamed.update(inv[0])
        self.offsets = {}
        for name, v in variables.items():
            if v is None:
                continue
            new = renamed.get(v.id, v)
            if new.id in prog.var_id_to_col and new.shape == v.shape:
                self.offsets[name] = (prog.var_id_to_col[new.id], v.shape)
        # ---- labelled map: A's values and b as gathers of T p
        ra = prog.reduced_A
        ra.cache(True)
        self._T = sp.csr_matrix(ra.reduced_mat)
        indices, indptr, shape = ra.problem_data_index
        n_vals = self._T.shape[0]
        M = sp.csc_array((np.arange(1, n_vals + 1, dtype=float), indices, indptr), shape=shape)
        A_lab = M[:, :-1].tocsc()
        self._b_src = np.rint(M[:, [-1]].toarray().ravel()).astype(np.int64)
        nzr = ra.mapping_nonzero
        if nzr is not None and nzr.size:  # cvxpy's keep_zeros: explicit zeros where a
            rows, cols = canonInterface.nonzero_csc_array(A_lab)  # parameter acts
            n_rows = A_lab.shape[0]
            A_lab = sp.csc_array((np.append(A_lab.data, np.zeros(nzr.size)),
                                  (np.append(rows, nzr % n_rows), np.append(cols, nzr // n_rows))),
                                 shape=A_lab.shape)
        A_lab = sp.csc_matrix(A_lab)
        A_lab.sort_indices()
        self._A_src = np.rint(A_lab.data).astype(np.int64)
        self._A = sp.csc_matrix((np.zeros(A_lab.nnz), A_lab.indices, A_lab.indptr),
                                shape=A_lab.shape)
        self._v = np.zeros(n_vals + 1)  # [0, T p]: label 0 is a structural zero
        self._Q = sp.csr_matrix(prog.q)
        # ---- P: fixed unless it depends on the parameters
        self._P: sp.csc_matrix | None = None
        self._P_parametric = False
        if prog.P is not None:
            Pt = sp.csc_matrix(prog.P)
            self._P_parametric = Pt[:, :-1].nnz > 0
        self.solver: Any = None

    def reset(self) -> None:
        """Forget the solver (its next set-up is from scratch)."""
        self.solver = None

    def _param_vector(self, values: dict[int, np.ndarray]) -> np.ndarray:
        prog = self.prog
        return self._canon.get_parameter_vector(prog.total_param_size, prog.param_id_to_col,
                                                prog.param_id_to_size, values.__getitem__)

    def problem_data(self, values: dict[int, np.ndarray]
                     ) -> tuple[sp.csc_matrix, np.ndarray, float, sp.csc_matrix, np.ndarray]:
        """``(P upper, q, offset, A, b)`` of the parameter values (by parameter id)."""
        p = self._param_vector(values)
        v = self._v
        v[1:] = self._T @ p
        A = self._A
        A.data[:] = -v[self._A_src]
        b = v[self._b_src]
        qd = self._Q @ p
        q, d = np.asarray(qd[:-1], dtype=float).ravel(), float(qd[-1])
        if self._P is None or self._P_parametric:
            if self.prog.P is None:
                self._P = sp.csc_matrix((q.size, q.size))
            else:
                P, *_ = self.prog.apply_parameters(values, keep_zeros=True, quad_obj=True)
                self._P = sp.csc_matrix(sp.triu(P))
                self._P.sort_indices()
        return self._P, q, d, A, b

    def solve(self, values: dict[int, np.ndarray]
              ) -> tuple[str, float, dict[str, np.ndarray]]:
        """Solve at the parameter values: cvxpy's status name, objective, variables."""
        import cvxpy as cp

        P, q, d, A, b = self.problem_data(values)
        try:
            if self.solver is None or not self.solver.is_data_update_allowed():
                st = self._cl.DefaultSettings()
                st.verbose = False
                for key, val in self.settings.items():
                    setattr(st, key, val)
                self.solver = self._cl.DefaultSolver(P.copy(), q, A.copy(), b, self.cones, st)
            elif self._P_parametric:
                self.solver.update(P=P.data.copy(), q=q, A=A.data.copy(), b=b)
            else:
                self.solver.update(q=q, A=A.data.copy(), b=b)
            res = self.solver.solve()
        except BaseException as exc:  # pyo3 panics derive from BaseException
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            self.solver = None
            raise cp.error.SolverError(f"Clarabel: {exc}") from None
        x = np.asarray(res.x, dtype=float)
        out = {name: x[col:col + int(np.prod(shape))].reshape(shape, order="F")
               for name, (col, shape) in self.offsets.items()}
        return (self.status_map.get(str(res.status), "solver_error"),
                float(res.obj_val) + d, out)
