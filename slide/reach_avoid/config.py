"""The solver's configuration: every hyper-parameter of a run, its validation and the discount schedule.

`SolverConfig` is the one source of a run's settings (presets, TOML files and `--set key=value`
all produce one); it is saved with every checkpoint and export. `config_from_dict` reads a saved
one back, including those of checkpoints written before some options were removed
(`REMOVED_FIELDS`): a removed option at its off value is dropped, one that was on is refused,
since this code can no longer reproduce what it did. Measurements behind the defaults are in
paper_results/diagnostics/headline_investigation.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, cast

__all__ = [
    "SolverConfig",
    "gamma_at",
    "phase_at",
    "cycle_start",
    "config_from_dict",
    "parse_field",
    "field_names",
    "REMOVED_FIELDS",
]


@dataclass
class SolverConfig:
    """Every hyper-parameter of a run; saved with each checkpoint. Step counts are gradient steps."""

    seed: int = 0  # seeds the networks' initialisation, the action/batch stream and the env resets
    device: str = "cpu"  # torch device of networks, buffer and training tensors
    # networks
    hidden: int = 256  # width of every hidden layer (actors and critics)
    depth: int = 4  # hidden layers per network
    activation: str = "relu"  # relu | tanh | elu | silu
    # data collection
    n_envs: int = 256  # environments stepped together as one batch
    # fresh states for finished environments come from a pool refilled by one batched game.reset of
    # this many states; 0 = one reset call per env step (the stream of runs from before the pool)
    reset_pool: int = 0
    buffer_size: int = 1_000_000  # transitions kept (ring buffer)
    learning_starts: int = 10_000  # transitions with uniform-random actions before the first update
    updates_per_iter: int = 1  # gradient steps per batched environment step (n_envs transitions)
    batch_size: int = 256  # transitions per gradient step
    # optimisation
    lr_critic: float = 3e-4  # Adam step size of the twin critic
    lr_actor: float = 3e-4  # Adam step size of both actors
    lr_alpha: float = 3e-4  # Adam step size of both temperatures
    tau: float = 0.005  # Polyak rate of the target critic, every gradient step
    # twin reduction in the critic target: mean + w |Q1 - Q2| / 2 (1 = the max, conservative for the
    # minimising robot as in ISAACS; 0 = the mean; -1 = the min)
    target_twin_weight: float = 1.0
    actor_every: int = 2  # actor and temperature updates every this many gradient steps
    grad_clip: float = 0.0  # max gradient norm per network; 0 = no clipping
    # entropy (measured in the normalised action space [-1, 1]^d)
    alpha_robot: float = 0.05  # the robot's initial temperature
    alpha_adversary: float = 0.05  # the adversary's initial temperature
    learn_alpha: bool = True  # tune both temperatures toward the target entropy
    target_entropy_per_dim: float = -1.0  # target entropy per action dimension (SAC default -1 nat)
    # discount: 1 - γ shrinks geometrically from 1 - gamma_start to 1 - gamma_end (gamma_at)
    gamma_start: float = 0.9  # discount at the first gradient step
    gamma_end: float = 0.999  # discount reached after gamma_anneal_steps; lower prefers reaching sooner
    gamma_anneal_steps: int = 200_000  # gradient steps of the anneal
    # terminal critic targets are pushed this far from zero (failure up, target down; sign unchanged),
    # so that finishing a reach or a collision counts more than the (1 - γ) terms on the way; 0 = off
    terminal_margin: float = 0.0
    # added on top of terminal_margin to a collision's terminal target (sign unchanged); 0 = off
    failure_penalty: float = 0.0
    # drop the min with l from the continuation, y = (1-γ) max(l, g) + γ max(g, Q'), so a collision's
    # value propagates back where Q' > l instead of being capped at l; False = the paper's Eq. 6
    propagate_failure: bool = False
    # the robot's next action in the critic target is its actor's mean (the deployed policy) instead
    # of a sample (SAC)
    deterministic_robot_target: bool = False
    # share of the training environments (the last rows) in which the robot plays its actor's mean
    # instead of a sample, so the buffer holds the deployed policy's states; 0 = all sampled
    mean_action_share: float = 0.0
    # critic targets of the mean-acting environments' transitions compose the backup along their own
    # next n - 1 stored steps (stopping at the episode's end or the newest data); 1 = one-step
    mean_rows_n_step: int = 1
    # margin shaping scale c (m): the backup sees φ(l), φ(g), φ(m) = sign(m) c log(1 + |m|/c), which
    # keeps the sets {V <= 0} and the optimal policies and compresses far margins; 0 = off
    margin_shaping: float = 0.0
    # export the weight average of the last K robots (the final one and one kept at the start of each
    # alternating cycle); 0 = the final robot
    average_robot: int = 0
    # schedule
    pretrain_robot_steps: int = 100_000  # phase 1: robot vs uniform-random adversary
    pretrain_adversary_steps: int = 50_000  # phase 2: adversary vs frozen robot
    alternate_steps: int = 200_000  # phase 3: alternating blocks
    adversary_block: int = 5_000  # gradient steps of each adversary block in phase 3
    robot_block: int = 5_000  # gradient steps of each robot block in phase 3
    # leaderboard of past adversaries (phase 3)
    leaderboard_size: int = 5  # strongest past adversaries kept
    p_current_adversary: float = 0.5  # chance an env plays the current adversary, else a member
    leaderboard_temperature: float = 5.0  # softmax weight on a member's strength (1 - robot success)
    eval_envs: int = 256  # rollouts per adversary in each leaderboard evaluation
    eval_steps: int = 0  # rollout length; 0 = the game's max_steps
    # logging and checkpoints (at the first batched env step at or after each multiple)
    log_every: int = 5_000  # gradient steps between log records
    checkpoint_every: int = 0  # gradient steps between checkpoints; 0 = only at the end of train()
    checkpoint_buffer: bool = True  # include the replay buffer (needed for an exact resume)

    def __post_init__(self) -> None:
        self.validate()  # a preset, a TOML file, --set or a library caller: each value is checked by name

    @property
    def total_steps(self) -> int:
        return self.pretrain_robot_steps + self.pretrain_adversary_steps + self.alternate_steps

    def validate(self) -> None:
        """Raise ValueError on an inconsistent configuration (a non-finite or out-of-range value included)."""
        from safefilters.interface import check_number

        from ..checks import check_seed

        check_seed("SolverConfig.seed", self.seed)
        for name in ("lr_critic", "lr_actor", "lr_alpha", "alpha_robot", "alpha_adversary"):
            check_number(f"SolverConfig.{name}", getattr(self, name), 0.0, strict_low=True)
        for name in ("grad_clip", "leaderboard_temperature"):
            check_number(f"SolverConfig.{name}", getattr(self, name), 0.0)
        check_number("SolverConfig.target_entropy_per_dim", self.target_entropy_per_dim)
        _check_device(self.device)
        self._check_counts()
        self._check_ranges()

    def _check_counts(self) -> None:
        from ..checks import check_count

        for name in (
            "hidden",
            "depth",
            "n_envs",
            "buffer_size",
            "updates_per_iter",
            "batch_size",
            "actor_every",
            "adversary_block",
            "robot_block",
            "leaderboard_size",
            "eval_envs",
            "log_every",
            "gamma_anneal_steps",
            "mean_rows_n_step",
        ):
            check_count(f"SolverConfig.{name}", getattr(self, name), 1)
        for name in (
            "learning_starts",
            "pretrain_robot_steps",
            "pretrain_adversary_steps",
            "alternate_steps",
            "eval_steps",
            "checkpoint_every",
            "reset_pool",
        ):
            check_count(f"SolverConfig.{name}", getattr(self, name), 0)

    def _check_ranges(self) -> None:
        from ..checks import check_count

        if not 0.0 < self.gamma_start <= self.gamma_end < 1.0:
            raise ValueError(f"need 0 < gamma_start <= gamma_end < 1, got {self.gamma_start}, {self.gamma_end}")
        for name, unit in (
            ("terminal_margin", "number"),
            ("failure_penalty", "number"),
            ("margin_shaping", "length (m)"),
        ):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite {unit} >= 0, got {v}")
        if not 0.0 <= self.mean_action_share <= 1.0:
            raise ValueError(f"mean_action_share must lie in [0, 1], got {self.mean_action_share}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0.0 <= self.p_current_adversary <= 1.0:
            raise ValueError(f"p_current_adversary must be in [0, 1], got {self.p_current_adversary}")
        if not -1.0 <= self.target_twin_weight <= 1.0:
            raise ValueError(f"target_twin_weight must be in [-1, 1], got {self.target_twin_weight}")
        if check_count("SolverConfig.average_robot", self.average_robot, 0) == 1:
            raise ValueError(f"SolverConfig.average_robot averages K >= 2 robots (0 = off), got {self.average_robot}")
        if self.batch_size > self.buffer_size or self.learning_starts > self.buffer_size:
            raise ValueError("batch_size and learning_starts must not exceed buffer_size")


def _check_device(name: str) -> None:
    """A device name torch can parse (whether this machine has it is the command's check)."""
    import torch

    try:
        torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"SolverConfig.device {name!r} is not a torch device; use cpu or cuda (cuda:0, ...)") from None


def phase_at(cfg: SolverConfig, step: int) -> str:
    """'robot' (pretrain), 'adversary' (pretrain), 'alt_adversary' or 'alt_robot' at a gradient step."""
    if step < cfg.pretrain_robot_steps:
        return "robot"
    if step < cfg.pretrain_robot_steps + cfg.pretrain_adversary_steps:
        return "adversary"
    j = (step - cfg.pretrain_robot_steps - cfg.pretrain_adversary_steps) % (cfg.adversary_block + cfg.robot_block)
    return "alt_adversary" if j < cfg.adversary_block else "alt_robot"


def cycle_start(cfg: SolverConfig, step: int, offset: int = 0) -> bool:
    """Whether `step` lies `offset` steps into a cycle (adversary block, then robot block) of the
    alternating phase: 0 is an adversary block's start, adversary_block the leaderboard's update."""
    j = step - cfg.pretrain_robot_steps - cfg.pretrain_adversary_steps
    return j >= 0 and j % (cfg.adversary_block + cfg.robot_block) == offset


def gamma_at(cfg: SolverConfig, step: int) -> float:
    """Discount at a gradient step: log-linear in 1 - γ, from gamma_start to gamma_end."""
    frac = min(max(step, 0) / cfg.gamma_anneal_steps, 1.0)
    return 1.0 - (1.0 - cfg.gamma_start) * ((1.0 - cfg.gamma_end) / (1.0 - cfg.gamma_start)) ** frac


# Options measured and not adopted (see the research log), with their off values. The switches decide; the rest
# only tuned a switch and are dropped whatever their value.
REMOVED_FIELDS: dict[str, Any] = {
    "greedy_actor_weight": 0.0,
    "select_robot": False,
    "ema_robot": 0.0,
    "deploy_ema": False,
    "ema_robot_acts": False,
}
LAST_WITH_REMOVED = "aed821e"  # the last commit whose solver has them
_REMOVED_TUNING = ("greedy_actor_rows", "greedy_actor_grid", "greedy_actor_gap", "select_envs")


def field_names() -> list[str]:
    return [f.name for f in dataclasses.fields(SolverConfig)]


def config_from_dict(saved: dict, source: str = "config") -> SolverConfig:
    """A SolverConfig from a saved dict (a checkpoint's, a meta.json's or a TOML table's), dropping
    removed options at their off values. Raises ValueError naming `source` for an unknown field or
    a removed option that was on."""
    d = dict(saved)
    for name in _REMOVED_TUNING:
        d.pop(name, None)
    for name, off in REMOVED_FIELDS.items():
        if name in d and d.pop(name) != off:
            raise ValueError(
                f"{source}: option {name}={saved[name]!r} was removed (measured, not "
                f"adopted); this code cannot reproduce it: use a checkout at commit {LAST_WITH_REMOVED} or earlier"
            )
    unknown = sorted(set(d) - set(field_names()))
    if unknown:
        raise ValueError(f"{source}: unknown SolverConfig fields {unknown}; valid fields: {', '.join(field_names())}")
    return SolverConfig(**d)


_PARSERS = {"int": int, "float": float, "str": str}
_ARTICLE = {"int": "an", "float": "a", "str": "a", "bool": "a"}


def parse_field(name: str, value: Any, source: str = "--set") -> Any:
    """`value` (text from the command line, or a TOML value) as the type of SolverConfig.`name`."""
    types = {f.name: f.type for f in dataclasses.fields(SolverConfig)}
    if name not in types:
        hint = " (removed: measured, not adopted)" if name in REMOVED_FIELDS or name in _REMOVED_TUNING else ""
        raise ValueError(f"{source}: unknown SolverConfig field {name!r}{hint}; valid fields: {', '.join(types)}")
    kind = cast(str, types[name])  # postponed annotations: each field's type is its source text
    if isinstance(value, str):
        text = value.strip()
        if kind == "bool":
            low = text.lower()
            if low not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(f"{source}: {name} takes true or false, got {value!r}")
            return low in ("true", "1", "yes")
        try:
            return int(text.replace("_", "")) if kind == "int" else _PARSERS[kind](text)
        except ValueError:
            raise ValueError(f"{source}: {name} takes {_ARTICLE[kind]} {kind}, got {value!r}") from None
    ok = {
        "bool": isinstance(value, bool),
        "int": isinstance(value, int) and not isinstance(value, bool),
        "float": isinstance(value, (int, float)) and not isinstance(value, bool),
        "str": False,
    }[kind]
    if not ok:
        raise ValueError(f"{source}: {name} takes {_ARTICLE[kind]} {kind}, got {value!r}")
    return float(value) if kind == "float" else value
