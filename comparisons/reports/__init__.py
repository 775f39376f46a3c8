"""Reports of evaluations: Table I and its files (`tables`), Tables II-III and Fig. 4
(`prediction_tables`), the rollout figures (`figures`), intervals and paired differences
(`intervals`), per-trial rows (`trials_out`), a sweep's report (`sweep_report`), the headline and the
paper's own numbers, and a trial's animation (`animate`)."""

from __future__ import annotations

from safefilters.lazy import lazy_attributes

_LAZY = {
    "evaluate_methods": "tables",
    "write_results": "tables",
    "markdown_table": "tables",
    "write_prediction_tables": "prediction_tables",
    "write_report": "sweep_report",
    "record_trial": "animate",
    "write_animation": "animate",
}
__all__ = [*_LAZY]
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
