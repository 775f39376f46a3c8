"""CasADi Functions evaluated for a whole torch batch in one mapped call, optionally compiled to C.

Training loops step thousands of small batches, where torch spends its time dispatching tiny ops,
not computing. One SX Function of the whole computation (the same equations, from the backend-
generic definitions in `safefilters.arm` and `safefilters.computed_torque`), mapped over the batch,
removes that overhead; compiled to C by CasADi's JIT it is faster again (`slide bench`).
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
import warnings
from typing import Any

import casadi as ca
import numpy as np
import torch

from safefilters.casadi_map import MappedFunction

# CasADi's shell compiler (gcc by default): this machine's instruction set, no fused multiply-adds
# (contraction would change the numbers at rounding; without it they are those of plain -O2,
# measured bitwise on the nominal plan, which runs about 15% faster)
JIT_OPTIONS = {"flags": ["-O2", "-march=native", "-ffp-contract=off"], "verbose": False}


@functools.cache
def _jit_directory() -> str:
    """This process's folder for the generated C and shared objects, removed at exit (CasADi would
    otherwise write them into the working directory)."""
    path = tempfile.mkdtemp(prefix="slide-jit-")
    atexit.register(shutil.rmtree, path, True)
    return path


def build_function(name: str, inputs: list[ca.SX], outputs: list[ca.SX], jit: bool) -> tuple[ca.Function, bool]:
    """The SX Function (common subexpressions merged) and whether it was compiled to C. With `jit`
    and no working C compiler it warns and returns the uncompiled Function (same numbers, slower)."""
    outputs = [ca.cse(o) for o in outputs]
    if jit:
        try:
            # the folder goes at exit, so CasADi need not clean up (it would warn about a removed folder)
            opts: dict[str, Any] = {
                "jit": True,
                "jit_cleanup": False,
                "compiler": "shell",
                "jit_options": {**JIT_OPTIONS, "directory": _jit_directory(), "cleanup": False},
            }
            return ca.Function(name, inputs, outputs, opts), True
        except Exception as e:  # noqa: BLE001 (no C compiler, say: fall back, loudly)
            warnings.warn(
                f"compiling {name} to C failed ({type(e).__name__}: {e}); running it in CasADi's "
                "virtual machine (several times slower, same numbers)",
                RuntimeWarning,
                stacklevel=3,
            )
    return ca.Function(name, inputs, outputs), False


class BatchedFunction:
    """Calls a single-output CasADi Function of column vectors on (B, n_i) tensors (converted to
    float64), mapped over the batch, returning the output's columns as (B, rows, cols) float64
    (`safefilters.casadi_map.MappedFunction`: one map per batch size, no DM built)."""

    def __init__(self, function: ca.Function):
        self._mapped = MappedFunction(function)
        self.function = function
        self.rows, self.cols = self._mapped.rows, self._mapped.cols

    def __call__(self, *args: torch.Tensor) -> torch.Tensor:
        out = self._mapped(*(a.detach().to(torch.float64).numpy() for a in args))
        return torch.from_numpy(np.ascontiguousarray(out))
