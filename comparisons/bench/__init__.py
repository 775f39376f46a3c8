"""`slide bench`: its sections (`run`) and one module per benchmark, each reporting costs beside a
reference measured in the same run; and the solver's references the benchmarks and tests share (its
plain reference update, a linear game, the double-integrator known-answer game)."""

from __future__ import annotations

from safefilters.lazy import lazy_attributes

_LAZY = {
    "run_benchmarks": "run",
}
__all__ = [*_LAZY]
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
