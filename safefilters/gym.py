"""Any `SafetyFilter` as a Gymnasium action wrapper, with its report and a safety cost in `info`.

    env = SafetyFilterWrapper(gymnasium.make("slide/Tabletop-v0"), ssa)   # an arm filter on the tabletop
    obs, reward, terminated, truncated, info = env.step(agent_action)
    info["intervened"], info["cost"]

Each step reads the filter's state from the environment (`state_fn(env)`, a (1, n) batch; by default
``env.unwrapped.filter_state()``), filters the agent's action as a batch of one, steps the environment
with the safe action (cast to the action space's dtype) and adds to `info` the step's report:
`intervened`, `safety_value`, `solver_status`, `fallback_used` (the `FilterReport` fields of that one
item), `nominal_action` and `action` (what the agent asked for and what was applied), and a
safety-gymnasium style `cost`: 1.0 when the step was unsafe, else 0.0. Unsafe means a failure the
environment reports (`failure_fn(info)`; by default ``info["collision"]``) or a constraint the filter
could not satisfy (its status `relaxed` or `failed`: the QP's constraint was violated, or the
emergency action was used). A chain's per-filter reports are in ``info["stages"]`` (one dict each).

The filter must return an action inside the action space (the filters of this package stay in
their actuator box); one outside it raises rather than being clipped silently. Generic over
environments: this module knows no scene.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from .interface import STATUS_FAILED, STATUS_RELAXED, FilterReport, SafetyFilter

__all__ = ["SafetyFilterWrapper", "UNSAFE_STATUSES", "default_state", "collision_failure", "report_info"]

# filter statuses that mean the safety constraint was not met at this step
UNSAFE_STATUSES = (STATUS_RELAXED, STATUS_FAILED)


def default_state(env: gym.Env) -> np.ndarray:
    """The filter's state as the unwrapped environment gives it: ``env.unwrapped.filter_state()``."""
    if not hasattr(env.unwrapped, "filter_state"):
        raise ValueError(
            f"{type(env.unwrapped).__name__} has no filter_state(): pass state_fn=lambda env: <the (1, n) "
            "state the filter takes>"
        )
    return env.unwrapped.filter_state()


def collision_failure(info: dict[str, Any]) -> bool:
    """The environment's own failure flag, ``info["collision"]`` (False when absent)."""
    return bool(info.get("collision", False))


def report_info(report: FilterReport, item: int = 0) -> dict[str, Any]:
    """The report of batch item `item` as plain Python values for an `info` dict."""
    return {
        "intervened": bool(report.intervened[item]),
        "safety_value": float(report.safety_value[item]),
        "solver_status": str(report.solver_status[item]),
        "fallback_used": bool(report.fallback_used[item]),
    }


class SafetyFilterWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Apply `safety_filter` to every action; its report and a safety cost go into `info`.

    Its constructor arguments are recorded in the environment's spec, so ``env.spec.make()`` (as
    `check_env` does per render mode) rebuilds the wrapped environment around the same filter object."""

    def __init__(
        self,
        env: gym.Env,
        safety_filter: SafetyFilter,
        state_fn: Callable[[gym.Env], np.ndarray] = default_state,
        failure_fn: Callable[[dict[str, Any]], bool] = collision_failure,
    ):
        if not isinstance(env.action_space, gym.spaces.Box) or len(env.action_space.shape) != 1:
            raise ValueError(f"SafetyFilterWrapper needs a 1-D Box action space, got {env.action_space}")
        if not callable(getattr(safety_filter, "filter", None)):
            raise ValueError(f"safety_filter must have filter(state, nominal), got {type(safety_filter).__name__}")
        gym.utils.RecordConstructorArgs.__init__(
            self, safety_filter=safety_filter, state_fn=state_fn, failure_fn=failure_fn
        )
        gym.ActionWrapper.__init__(self, env)
        self.safety_filter, self.state_fn, self.failure_fn = safety_filter, state_fn, failure_fn
        self.last_report: FilterReport | None = None
        self._nominal: np.ndarray | None = None

    def action(self, action) -> np.ndarray:
        """The filtered action for the environment's current state (the report kept in `last_report`)."""
        space = self.env.action_space
        assert isinstance(space, gym.spaces.Box)  # checked at construction
        width = len(space.low)
        nominal = np.asarray(action, dtype=float).reshape(1, -1)
        if nominal.shape[1] != width:
            raise ValueError(f"action must have {width} entries, got shape {np.shape(action)}")
        state = np.asarray(self.state_fn(self.env), dtype=float)
        safe, report = self.safety_filter.filter(state, nominal)
        safe = np.asarray(safe, dtype=float)
        if safe.shape != nominal.shape or not space.contains(safe[0].astype(space.dtype)):
            raise ValueError(f"{type(self.safety_filter).__name__} returned {safe!r}, outside the action space {space}")
        self._nominal, self.last_report = nominal[0], report
        return safe[0].astype(space.dtype)

    def step(self, action):
        applied = self.action(action)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info = dict(info) | report_info(self.last_report)
        violated = info["solver_status"] in UNSAFE_STATUSES
        info["cost"] = 1.0 if (self.failure_fn(info) or violated) else 0.0
        info["nominal_action"], info["action"] = self._nominal.copy(), applied.copy()
        if self.last_report.stages:
            info["stages"] = [report_info(stage) for stage in self.last_report.stages]
        return obs, reward, terminated, truncated, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if hasattr(self.safety_filter, "reset"):
            self.safety_filter.reset(1)
        self.last_report = None
        return self.env.reset(seed=seed, options=options)
