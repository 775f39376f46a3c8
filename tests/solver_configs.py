"""Solver configs shared by the reach-avoid tests (tests/ is on sys.path: pytest's rootdir conftest)."""

from slide.reach_avoid import SolverConfig


def tiny_config(**kw) -> SolverConfig:
    """Every phase of the schedule in 100 gradient steps (two per env step), a log record every 25."""
    base = dict(
        hidden=16,
        depth=1,
        n_envs=8,
        buffer_size=4096,
        learning_starts=64,
        batch_size=32,
        pretrain_robot_steps=20,
        pretrain_adversary_steps=20,
        alternate_steps=60,
        adversary_block=10,
        robot_block=10,
        leaderboard_size=2,
        eval_envs=8,
        eval_steps=10,
        gamma_anneal_steps=50,
        log_every=25,
        updates_per_iter=2,
    )
    base.update(kw)
    return SolverConfig(**base)
