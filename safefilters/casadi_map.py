"""A CasADi Function of column vectors evaluated for a whole numpy batch in one mapped call.

The mapped Function of a batch of B takes each input as an (n_i, B) matrix and returns its output as
(rows, B·cols), all column-major: a row-major (B, n_i) array already holds an input's memory, and
the output lands in a row-major (B, cols, rows) array. Through CasADi's function buffer no DM is
built either way (the same numbers bitwise; at small batches the conversions were about as
costly as the arithmetic, `slide bench`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from typing_extensions import Buffer

__all__ = ["MappedFunction"]


class MappedFunction:
    """``f(*arrays)``: (B, n_i) float arrays -> (B, rows, cols), one map per batch size (cached)."""

    def __init__(self, function: ca.Function):
        if function.n_out() != 1:
            raise ValueError(f"{function.name()} must have one output, has {function.n_out()}")
        self.function = function
        self.rows, self.cols = function.size1_out(0), function.size2_out(0)
        self._mapped: dict[int, tuple] = {}

    def _for(self, n: int) -> tuple:
        """(mapped Function, its buffer and trigger; None, None where this CasADi has no buffers)."""
        entry = self._mapped.get(n)
        if entry is None:
            f = self.function.map(n, "serial")
            entry = self._mapped[n] = (f, *(f.buffer() if hasattr(f, "buffer") else (None, None)))
        return entry

    def __call__(self, *arrays: np.ndarray) -> np.ndarray:
        n = arrays[0].shape[0]
        if n == 0:  # CasADi cannot map over nothing
            return np.zeros((0, self.rows, self.cols))
        f, buf, trigger = self._for(n)
        inputs = [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]  # kept alive over the call
        if buf is None:
            out = np.asarray(f(*(a.T for a in inputs)))  # (rows, n * cols)
            return out.reshape(self.rows, n, self.cols).transpose(1, 0, 2)
        out = np.empty((n, self.cols, self.rows))
        for i, a in enumerate(inputs):
            buf.set_arg(i, memoryview(cast("Buffer", a)))  # numpy's stubs omit the buffer protocol
        buf.set_res(0, memoryview(cast("Buffer", out)))
        trigger()
        return out.transpose(0, 2, 1)
