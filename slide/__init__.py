"""SLIDE on the tabletop scene; importing the package registers its Gymnasium environment,
``gymnasium.make("slide/Tabletop-v0", human="influenceable")`` (`slide.gym_env`).

The names below load their module on first use (the scene and the solver need torch and CasADi):
the scene (`Scene`, `SceneConfig`, `scene_config`), its simulated humans, the rollout engine's event
rule, the solver and its config, a training request (`TrainRun`, for `slide.train_policy.train_policy`)
and loading a shipped policy. A name that is also a module's (`slide.rollout`, `slide.train_policy`)
is not exported here, so that `from slide import train_policy` stays the module.
"""

from __future__ import annotations

from safefilters.lazy import lazy_attributes

_LAZY = {
    "Scene": "scene",
    "SceneConfig": "config",
    "scene_config": "config",
    "SimulatedHuman": "humans",
    "episode_events": "rollout",
    "ReachAvoidSolver": "reach_avoid",
    "SolverConfig": "reach_avoid",
    "TrainRun": "train_policy",
    "load_policy": "policy_io",
}
__all__ = ["__version__", "ENV_ID", "register_envs", *_LAZY]
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())

ENV_ID = "slide/Tabletop-v0"


def register_envs() -> None:
    """Register ``slide/Tabletop-v0`` with Gymnasium (once; a second call does nothing). Also the
    function a ``gymnasium.envs`` entry point names, for Gymnasium versions that load them (0.29)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="slide.gym_env:TabletopEnv")


register_envs()
