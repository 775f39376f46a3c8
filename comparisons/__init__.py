"""Every method on the same scene: the closed-loop evaluator (the top-level modules), the reports and
benchmarks, the pipelines (reproduce, retrain, sweep) and the `slide` command line, in layers
(docs/architecture.md). The names below load their module on first use."""

from __future__ import annotations

from safefilters.lazy import lazy_attributes

_LAZY = {
    "METHODS": "methods",
    "build": "methods",
    "parse_methods": "methods",
    "Trials": "evaluate",
    "Outcomes": "evaluate",
    "run_closed_loop": "evaluate",
    "summarise_outcomes": "evaluate",
    "run_jobs": "parallel",
    "evaluate_methods": "reports.tables",
    "reproduce": "orchestration.reproduce",
    "run_sweep": "orchestration.sweep",
    "main": "cli",
}
__all__ = ["__version__", *_LAZY]
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
