"""`slide bench`: its sections (`run`) and one module per benchmark, each reporting costs beside a
reference measured in the same run."""

from __future__ import annotations

from safefilters.lazy import lazy_attributes

_LAZY = {
    "run_benchmarks": "run",
}
__all__ = [*_LAZY]
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
