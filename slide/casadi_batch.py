"""CasADi Functions evaluated for a whole torch batch in one mapped call, optionally compiled to C.

Training loops step thousands of small batches, where torch spends its time dispatching tiny ops,
not computing. One SX Function of the whole computation (the same equations, from the backend-
generic definitions in `safefilters.arm` and `safefilters.computed_torque`), mapped over the batch,
removes that overhead; compiled to C it is faster again (`slide bench`).

Compiled functions are cached on disk, keyed by a hash of their generated C source, the compiler
and its flags: a function is compiled once per machine (SLIDE's 2 s plan takes about 10 s), and every
later process loads the shared object. The cache is `$SLIDE_JIT_CACHE`, else
`$XDG_CACHE_HOME/slide/casadi` (default `~/.cache/slide/casadi`); `SLIDE_JIT_CACHE=off` compiles in a
temporary folder per process instead. An entry is written atomically (compiled beside, then
renamed), so concurrent processes never load half a file.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import torch

from safefilters.casadi_map import MappedFunction

# The C compiler (CC, else gcc): this machine's instruction set, no fused multiply-adds
# (contraction would change the numbers at rounding; without it they are those of plain -O2,
# measured bitwise on the nominal plan, which runs about 15% faster)
JIT_FLAGS = ("-O2", "-march=native", "-ffp-contract=off")


@functools.cache
def _temporary_directory() -> str:
    """This process's folder for compiled functions where the cache is off, removed at exit."""
    path = tempfile.mkdtemp(prefix="slide-jit-")
    atexit.register(shutil.rmtree, path, True)
    return path


def compile_allowed() -> bool:
    """False where SLIDE_NO_COMPILE=1 asks training's games and SLIDE's plan to stay uncompiled."""
    return os.environ.get("SLIDE_NO_COMPILE") != "1"


def cache_directory() -> Path:
    """Where compiled functions are kept (see the module docstring)."""
    env = os.environ.get("SLIDE_JIT_CACHE", "").strip()
    if env == "off":
        return Path(_temporary_directory())
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "slide" / "casadi"


@functools.cache
def _compiler_version(cc: str) -> str:
    """The first line of `cc --version` (part of the cache key)."""
    out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True, timeout=30).stdout
    return out.splitlines()[0] if out else cc


@functools.cache
def _cpu_id() -> str:
    """The CPU's model and instruction-set flags (-march=native compiles for them), where Linux says."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    return "\n".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags"))}))


def compile_function(function: ca.Function) -> ca.Function:
    """`function` compiled to C (the compiler CC, else gcc, with JIT_FLAGS) and loaded, from the cache
    when it holds it."""
    name = function.name()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    gen.add(function)
    source = gen.dump()
    cc = os.environ.get("CC", "gcc")
    flags = list(JIT_FLAGS)
    parts = [source, _compiler_version(cc), *flags, ca.CasadiMeta.version(), platform.machine(), _cpu_id()]
    key = "\n".join(parts)
    folder = cache_directory()
    so = folder / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.so"
    if not so.is_file():
        _build(so, source, [cc, *flags])
    try:
        compiled = ca.external(name, str(so))
    except RuntimeError:  # an entry that does not load (cut short, say): built again, once
        _build(so, source, [cc, *flags])
        compiled = ca.external(name, str(so))
    compiled.sx_instructions = int(function.n_instructions())  # type: ignore[attr-defined]  # a loaded .so has no count
    return compiled


def _build(so: Path, source: str, compiler: list[str]) -> None:
    """Compile `source` into the shared object `so`, atomically (built beside it, then renamed)."""
    so.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=so.parent, prefix=f".{so.stem}-") as tmp:
        c_file, built = Path(tmp) / "f.c", Path(tmp) / "f.so"
        c_file.write_text(source)
        subprocess.run(
            [*compiler, "-shared", "-fPIC", str(c_file), "-o", str(built)], check=True, capture_output=True, timeout=600
        )
        os.replace(built, so)


def build_function(name: str, inputs: list[ca.SX], outputs: list[ca.SX], jit: bool) -> tuple[ca.Function, bool]:
    """The SX Function (common subexpressions merged) and whether it was compiled to C. With `jit`
    and no working C compiler it warns and returns the uncompiled Function (same numbers, slower)."""
    function = ca.Function(name, inputs, [ca.cse(o) for o in outputs])
    if jit:
        try:
            return compile_function(function), True
        except Exception as e:  # noqa: BLE001 (no C compiler, say: fall back, loudly)
            warnings.warn(
                f"compiling {name} to C failed ({type(e).__name__}: {e}); running it in CasADi's "
                "virtual machine (several times slower, same numbers)",
                RuntimeWarning,
                stacklevel=3,
            )
    return function, False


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
