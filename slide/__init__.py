"""SLIDE on the tabletop scene; importing the package registers its Gymnasium environment,
``gymnasium.make("slide/Tabletop-v0", human="influenceable")`` (`slide.gym_env`)."""

ENV_ID = "slide/Tabletop-v0"


def register_envs() -> None:
    """Register ``slide/Tabletop-v0`` with Gymnasium (once; a second call does nothing). Also the
    function a ``gymnasium.envs`` entry point names, for Gymnasium versions that load them (0.29)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="slide.gym_env:TabletopEnv")


register_envs()
