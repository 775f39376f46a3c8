"""Pipelines of library jobs: `slide reproduce` (`reproduce`), and the task graph (`graph`, `jobs`)
that `slide sweep` (`sweep`, `request`) and `slide reproduce --retrain` (`retrain`) run on a local or a
Ray backend."""

from __future__ import annotations

from safefilters.lazy import lazy_attributes

_LAZY = {
    "run_sweep": "sweep",
    "plan": "sweep",
    "Request": "request",
    "run_graph": "graph",
    "LocalBackend": "graph",
    "RayBackend": "graph",
    "JOBS": "jobs",
}
__all__ = [*_LAZY]
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
