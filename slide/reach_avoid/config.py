"""The solver's configuration: every hyper-parameter of a run, in sections, its validation and the schedule.

`SolverConfig` is the one source of a run's settings: a preset (`SolverConfig.paper()`,
`SolverConfig.quick()`), then a TOML file, then `--set section.field=value` (or `--set field=value`:
field names are unique across sections) all produce one. It holds the seed, the device and seven
sections, each a frozen dataclass that checks its own fields:

    networks      width, depth and activation of the actors and critics
    collection    the batch of training environments and the replay buffer
    optimisation  step sizes, Polyak rate, actor cadence, gradient clipping, the entropy temperatures
    backup        the critic target: the discount anneal, terminal margins, the twin reduction, ...
    schedule      the training phases' lengths, and the robot average exported
    leaderboard   the past adversaries kept and how they are evaluated
    logging       log records and checkpoints

Every field also reads flat (`cfg.hidden` is `cfg.networks.hidden`), and the constructor and
`cfg.replace(...)` take flat fields (`SolverConfig(hidden=64, n_envs=32)`; `dataclasses.replace` too).
A config is saved as `to_dict()` (versioned, by section); `config_io.config_from_dict` reads any saved
one back through `config_io.migrate`, which also reads the flat form of older checkpoints and drops
options removed since (refusing one that was on: this code cannot reproduce it), and
`config_io.parse_field` reads a `--set` or TOML value.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

__all__ = [
    "SolverConfig",
    "Networks",
    "Collection",
    "Optimisation",
    "Backup",
    "Schedule",
    "Leaderboard",
    "Logging",
    "SECTIONS",
    "SECTION_OF",
    "TOP_FIELDS",
    "CONFIG_VERSION",
    "gamma_at",
    "phase_at",
    "cycle_start",
    "field_names",
    "field_help",
]


def opt(default: Any, help: str) -> Any:
    """A config field with its one-line help (shown by `slide train-policy --help`)."""
    return field(default=default, metadata={"help": help})


def _counts(obj: Any, low: int, names: tuple[str, ...]) -> None:
    from ..checks import check_count

    for name in names:
        check_count(f"SolverConfig.{name}", getattr(obj, name), low)


def _positive(obj: Any, names: tuple[str, ...], strict: bool = True) -> None:
    from safefilters.interface import check_number

    for name in names:
        check_number(f"SolverConfig.{name}", getattr(obj, name), 0.0, strict_low=strict)


def _within(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    if not ((low < value if low_open else low <= value) and value <= high):
        raise ValueError(f"{name} must be in {'(' if low_open else '['}{low}, {high}], got {value}")


@dataclass(frozen=True)
class Networks:
    hidden: int = opt(256, "width of every hidden layer (actors and critics)")
    depth: int = opt(4, "hidden layers per network")
    activation: str = opt("relu", "relu | tanh | elu | silu")

    def __post_init__(self) -> None:
        _counts(self, 1, ("hidden", "depth"))


@dataclass(frozen=True)
class Collection:
    n_envs: int = opt(256, "environments stepped together as one batch")
    reset_pool: int = opt(
        0,
        "fresh states for finished environments come from a pool refilled by one batched game.reset of "
        "this many states; 0 = one reset call per env step",
    )
    buffer_size: int = opt(1_000_000, "transitions kept (ring buffer)")
    learning_starts: int = opt(10_000, "transitions with uniform-random actions before the first update")
    updates_per_iter: int = opt(1, "gradient steps per batched environment step (n_envs transitions)")
    batch_size: int = opt(256, "transitions per gradient step")
    mean_action_share: float = opt(
        0.0,
        "share of the training environments (the last rows) in which the robot plays its actor's mean "
        "instead of a sample, so the buffer holds the deployed policy's states; 0 = all sampled",
    )

    def __post_init__(self) -> None:
        _counts(self, 1, ("n_envs", "buffer_size", "updates_per_iter", "batch_size"))
        _counts(self, 0, ("learning_starts", "reset_pool"))
        _within("mean_action_share", self.mean_action_share, 0.0, 1.0)
        if self.batch_size > self.buffer_size or self.learning_starts > self.buffer_size:
            raise ValueError("batch_size and learning_starts must not exceed buffer_size")


@dataclass(frozen=True)
class Optimisation:
    lr_critic: float = opt(3e-4, "Adam step size of the twin critic")
    lr_actor: float = opt(3e-4, "Adam step size of both actors")
    lr_alpha: float = opt(3e-4, "Adam step size of both temperatures")
    tau: float = opt(0.005, "Polyak rate of the target critic, every gradient step")
    actor_every: int = opt(2, "actor and temperature updates every this many gradient steps")
    grad_clip: float = opt(0.0, "max gradient norm per network; 0 = no clipping")
    alpha_robot: float = opt(0.05, "the robot's initial temperature (entropy in the normalised action space)")
    alpha_adversary: float = opt(0.05, "the adversary's initial temperature")
    learn_alpha: bool = opt(True, "tune both temperatures toward the target entropy")
    target_entropy_per_dim: float = opt(-1.0, "target entropy per action dimension (SAC default -1 nat)")

    def __post_init__(self) -> None:
        from safefilters.interface import check_number

        _positive(self, ("lr_critic", "lr_actor", "lr_alpha", "alpha_robot", "alpha_adversary"))
        _positive(self, ("grad_clip",), strict=False)
        check_number("SolverConfig.target_entropy_per_dim", self.target_entropy_per_dim)
        _counts(self, 1, ("actor_every",))
        _within("tau", self.tau, 0.0, 1.0, low_open=True)


@dataclass(frozen=True)
class Backup:
    gamma_start: float = opt(0.9, "discount at the first gradient step (1 - γ shrinks geometrically)")
    gamma_end: float = opt(0.999, "discount reached after gamma_anneal_steps; lower prefers reaching sooner")
    gamma_anneal_steps: int = opt(200_000, "gradient steps of the discount anneal")
    target_twin_weight: float = opt(
        1.0,
        "twin reduction in the critic target: mean + w |Q1 - Q2| / 2 (1 = the max, conservative for the "
        "minimising robot as in ISAACS; 0 = the mean; -1 = the min)",
    )
    terminal_margin: float = opt(
        0.0,
        "terminal critic targets are pushed this far from zero (failure up, target down; sign unchanged); 0 = off",
    )
    failure_penalty: float = opt(0.0, "added on top of terminal_margin to a collision's terminal target; 0 = off")
    propagate_failure: bool = opt(
        False,
        "drop the min with l from the continuation, y = (1-γ) max(l, g) + γ max(g, Q'), so a collision's "
        "value propagates back; False = the paper's Eq. 6",
    )
    deterministic_robot_target: bool = opt(
        False, "the robot's next action in the critic target is its actor's mean instead of a sample"
    )
    mean_rows_n_step: int = opt(
        1,
        "critic targets of the mean-acting environments' transitions compose the backup along their own "
        "next n - 1 stored steps; 1 = one-step",
    )
    margin_shaping: float = opt(
        0.0,
        "margin shaping scale c (m): the backup sees φ(m) = sign(m) c log(1 + |m|/c), which keeps the sets "
        "{V <= 0} and the optimal policies; 0 = off",
    )

    def __post_init__(self) -> None:
        if not 0.0 < self.gamma_start <= self.gamma_end < 1.0:
            raise ValueError(f"need 0 < gamma_start <= gamma_end < 1, got {self.gamma_start}, {self.gamma_end}")
        _counts(self, 1, ("gamma_anneal_steps", "mean_rows_n_step"))
        for name, unit in (
            ("terminal_margin", "number"),
            ("failure_penalty", "number"),
            ("margin_shaping", "length (m)"),
        ):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite {unit} >= 0, got {v}")
        _within("target_twin_weight", self.target_twin_weight, -1.0, 1.0)


@dataclass(frozen=True)
class Schedule:
    pretrain_robot_steps: int = opt(100_000, "phase 1: robot vs uniform-random adversary (gradient steps)")
    pretrain_adversary_steps: int = opt(50_000, "phase 2: adversary vs frozen robot")
    alternate_steps: int = opt(200_000, "phase 3: alternating blocks")
    adversary_block: int = opt(5_000, "gradient steps of each adversary block in phase 3")
    robot_block: int = opt(5_000, "gradient steps of each robot block in phase 3")
    average_robot: int = opt(
        0,
        "export the weight average of the last K robots (the final one and one kept at the start of each "
        "alternating cycle); 0 = the final robot",
    )

    def __post_init__(self) -> None:
        _counts(self, 1, ("adversary_block", "robot_block"))
        _counts(self, 0, ("pretrain_robot_steps", "pretrain_adversary_steps", "alternate_steps", "average_robot"))
        if self.average_robot == 1:
            raise ValueError(f"SolverConfig.average_robot averages K >= 2 robots (0 = off), got {self.average_robot}")


@dataclass(frozen=True)
class Leaderboard:
    leaderboard_size: int = opt(5, "strongest past adversaries kept")
    p_current_adversary: float = opt(0.5, "chance an env plays the current adversary, else a member")
    leaderboard_temperature: float = opt(5.0, "softmax weight on a member's strength (1 - robot success)")
    eval_envs: int = opt(256, "rollouts per adversary in each leaderboard evaluation")
    eval_steps: int = opt(0, "rollout length; 0 = the game's max_steps")

    def __post_init__(self) -> None:
        _counts(self, 1, ("leaderboard_size", "eval_envs"))
        _counts(self, 0, ("eval_steps",))
        _positive(self, ("leaderboard_temperature",), strict=False)
        _within("p_current_adversary", self.p_current_adversary, 0.0, 1.0)


@dataclass(frozen=True)
class Logging:
    log_every: int = opt(5_000, "gradient steps between log records")
    checkpoint_every: int = opt(0, "gradient steps between checkpoints; 0 = only at the end of train()")
    checkpoint_buffer: bool = opt(True, "include the replay buffer in checkpoints (needed for an exact resume)")

    def __post_init__(self) -> None:
        _counts(self, 1, ("log_every",))
        _counts(self, 0, ("checkpoint_every",))


SECTIONS: dict[str, type] = {
    "networks": Networks,
    "collection": Collection,
    "optimisation": Optimisation,
    "backup": Backup,
    "schedule": Schedule,
    "leaderboard": Leaderboard,
    "logging": Logging,
}
CONFIG_VERSION = 2  # 1: one flat table (checkpoints before the sections); 2: by section
TOP_FIELDS = ("seed", "device")
# each field's section ("" for the top-level seed and device)
SECTION_OF: dict[str, str] = {
    **{name: "" for name in TOP_FIELDS},
    **{f.name: s for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)},
}


@dataclass(frozen=True, init=False)
class SolverConfig:
    """Every hyper-parameter of a run; saved with each checkpoint. Step counts are gradient steps."""

    seed: int = 0  # seeds the networks' initialisation, the action/batch stream and the env resets
    device: str = "cpu"  # torch device of networks, buffer and training tensors
    networks: Networks = Networks()
    collection: Collection = Collection()
    optimisation: Optimisation = Optimisation()
    backup: Backup = Backup()
    schedule: Schedule = Schedule()
    leaderboard: Leaderboard = Leaderboard()
    logging: Logging = Logging()

    SECTION_NAMES: ClassVar[tuple[str, ...]] = tuple(SECTIONS)

    def __init__(self, seed: int = 0, device: str = "cpu", **given: Any) -> None:
        """Sections by name (a section object or a dict of its fields) and flat fields, applied over them."""
        sections = {s: given.pop(s, None) for s in SECTIONS}
        unknown = sorted(k for k in given if SECTION_OF.get(k, "") == "")
        if unknown:
            raise ValueError(f"unknown SolverConfig fields {unknown}; valid fields: {', '.join(field_names())}")
        object.__setattr__(self, "seed", seed)
        object.__setattr__(self, "device", device)
        for s, cls in SECTIONS.items():
            base = sections[s]
            base = cls(**base) if isinstance(base, dict) else (base if base is not None else cls())
            mine = {k: v for k, v in given.items() if SECTION_OF[k] == s}
            object.__setattr__(self, s, dataclasses.replace(base, **mine) if mine else base)
        self.validate()

    def __getattr__(self, name: str) -> Any:
        section = SECTION_OF.get(name)
        if not section:  # not a field, or a top-level one (found without this method)
            raise AttributeError(f"SolverConfig has no field {name!r}")
        return getattr(object.__getattribute__(self, section), name)

    @classmethod
    def paper(cls) -> SolverConfig:
        """The arm game's settings, those of the shipped policies (one schedule for all three methods, so
        their tables compare policies trained equally long); the networks have 3 hidden layers of 256."""
        return cls(
            networks=Networks(hidden=256, depth=3),
            collection=Collection(
                n_envs=128, buffer_size=500_000, learning_starts=20_000, batch_size=256, reset_pool=1024
            ),
            optimisation=Optimisation(lr_critic=5e-4, lr_actor=3e-4),
            backup=Backup(gamma_start=0.9, gamma_end=0.99, gamma_anneal_steps=25_000, terminal_margin=0.05),
            schedule=Schedule(
                pretrain_robot_steps=12_000,
                pretrain_adversary_steps=4_000,
                alternate_steps=24_000,
                adversary_block=2_000,
                robot_block=2_000,
            ),
            leaderboard=Leaderboard(eval_envs=256),
            logging=Logging(log_every=1_000, checkpoint_every=2_000),
        )

    @classmethod
    def quick(cls) -> SolverConfig:
        """The paper's settings at tiny sizes, for tests and smoke runs (seconds on a laptop core)."""
        return cls.paper().replace(
            hidden=32,
            depth=2,
            n_envs=16,
            buffer_size=4_000,
            learning_starts=200,
            batch_size=64,
            pretrain_robot_steps=40,
            pretrain_adversary_steps=20,
            alternate_steps=40,
            adversary_block=10,
            robot_block=10,
            eval_envs=8,
            eval_steps=20,
            log_every=20,
            checkpoint_every=40,
            gamma_anneal_steps=100,
        )

    @property
    def total_steps(self) -> int:
        s = self.schedule
        return s.pretrain_robot_steps + s.pretrain_adversary_steps + s.alternate_steps

    def validate(self) -> None:
        """Raise ValueError on an inconsistent configuration (each section checks its own fields when made)."""
        from ..checks import check_seed

        check_seed("SolverConfig.seed", self.seed)
        _check_device(self.device)

    def replace(self, **changes: Any) -> SolverConfig:
        """This config with some fields changed: flat field names, seed, device or whole sections."""
        current = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return type(self)(**{**current, **changes})

    def flat(self) -> dict[str, Any]:
        """Every field by its name (seed, device, then each section's), as `--set` names them."""
        return {name: getattr(self, name) for name in field_names()}

    def to_dict(self) -> dict[str, Any]:
        """The saved form: versioned, by section (read back by `config_from_dict`)."""
        return {"version": CONFIG_VERSION, **dataclasses.asdict(self)}


def _check_device(name: str) -> None:
    """A device name torch can parse (whether this machine has it is the command's check)."""
    import torch

    try:
        torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"SolverConfig.device {name!r} is not a torch device; use cpu or cuda (cuda:0, ...)") from None


def phase_at(cfg: SolverConfig, step: int) -> str:
    """'robot' (pretrain), 'adversary' (pretrain), 'alt_adversary' or 'alt_robot' at a gradient step."""
    s = cfg.schedule
    if step < s.pretrain_robot_steps:
        return "robot"
    if step < s.pretrain_robot_steps + s.pretrain_adversary_steps:
        return "adversary"
    j = (step - s.pretrain_robot_steps - s.pretrain_adversary_steps) % (s.adversary_block + s.robot_block)
    return "alt_adversary" if j < s.adversary_block else "alt_robot"


def cycle_start(cfg: SolverConfig, step: int, offset: int = 0) -> bool:
    """Whether `step` lies `offset` steps into a cycle (adversary block, then robot block) of the
    alternating phase: 0 is an adversary block's start, adversary_block the leaderboard's update."""
    s = cfg.schedule
    j = step - s.pretrain_robot_steps - s.pretrain_adversary_steps
    return j >= 0 and j % (s.adversary_block + s.robot_block) == offset


def gamma_at(cfg: SolverConfig, step: int) -> float:
    """Discount at a gradient step: log-linear in 1 - γ, from gamma_start to gamma_end."""
    b = cfg.backup
    frac = min(max(step, 0) / b.gamma_anneal_steps, 1.0)
    return 1.0 - (1.0 - b.gamma_start) * ((1.0 - b.gamma_end) / (1.0 - b.gamma_start)) ** frac


def field_names() -> list[str]:
    """Every field's name: seed, device, then each section's in order (unique across sections)."""
    return list(SECTION_OF)


def field_help(name: str) -> str:
    """A field's one-line help."""
    section = SECTION_OF[name]
    if not section:
        return {"seed": "networks' initialisation, actions, batches and env resets", "device": "torch device"}[name]
    return next(f.metadata["help"] for f in dataclasses.fields(SECTIONS[section]) if f.name == name)
