"""SLIDE on the tabletop scene; importing the package registers its Gymnasium environment,
``gymnasium.make("slide/Tabletop-v0", human="influenceable")`` (`slide.gym_env`)."""


def register_envs() -> None:
    """Register ``slide/Tabletop-v0`` with Gymnasium (once; a second call does nothing)."""
    import gymnasium

    if "slide/Tabletop-v0" not in gymnasium.registry:
        gymnasium.register(id="slide/Tabletop-v0", entry_point="slide.gym_env:TabletopEnv")


register_envs()
