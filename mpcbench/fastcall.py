"""Calling compiled CasADi functions from NumPy without per-call conversion.

CasADi's ordinary call converts every argument and result to ``DM``; for the
small, frequent calls of an SQP step or a C/GMRES update that conversion can cost
as much as the evaluation itself (measured in ``docs/benchmarks.md``).
:class:`FastCall` binds NumPy
buffers once through ``Function.buffer()`` (zero-copy). Results are the
*nonzeros* of each output in CasADi's compressed-column order, which is SciPy's
CSC order, so sparse matrices are rebuilt on fixed patterns without index work;
:meth:`FastCall.arrays` gives dense outputs as fresh arrays of their shapes.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class FastCall:
    """A CasADi function bound to fixed NumPy input and output buffers.

    Parameters
    ----------
    fn
        The function; inputs dense (matrices are passed in their natural shape and
        copied column-major), outputs of any sparsity.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._shapes = [fn.size_out(i) for i in range(fn.n_out())]
        self._dense = [fn.sparsity_out(i).is_dense() for i in range(fn.n_out())]
        try:
            self._buf, self._trigger = fn.buffer()
            for i, a in enumerate(self.args):
                self._buf.set_arg(i, memoryview(a))
            for i, o in enumerate(self.out):
                self._buf.set_res(i, memoryview(o))
        except (AttributeError, RuntimeError):  # older CasADi: plain calls
            self._buf = None

    def __call__(self, *inputs: np.ndarray | float) -> list[np.ndarray]:
        """Evaluate; returns the (reused) nonzero buffers — copy what you keep."""
        for buf, val in zip(self.args, inputs, strict=True):
            buf[:] = np.ravel(val, order="F")
        if self._buf is not None:
            self._trigger()
        else:
            res = self.fn(*self.args)
            res = res if isinstance(res, (list, tuple)) else [res]
            for o, r in zip(self.out, res, strict=True):
                o[:] = np.asarray(r.nonzeros() if hasattr(r, "nonzeros") else r).reshape(-1)
        return self.out

    def again(self) -> list[np.ndarray]:
        """Evaluate once more on the inputs of the last call (no copying: the C time alone)."""
        if self._buf is not None:
            self._trigger()
            return self.out
        return self(*self.args)

    def arrays(self, *inputs: np.ndarray | float) -> list[np.ndarray]:
        """Evaluate; every output as a new dense array of its shape (``(n, m)``)."""
        out = self(*inputs)
        return [o.reshape(shape[::-1]).T.copy() if dense
                else np.asarray(ca.DM(self.fn.sparsity_out(i), o))
                for i, (o, shape, dense) in enumerate(zip(out, self._shapes, self._dense,
                                                          strict=True))]
