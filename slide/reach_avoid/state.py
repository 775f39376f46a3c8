"""The solver's training state as one typed object: what a run holds and a checkpoint saves.

`TrainState` holds the networks (critic, target critic, both actors, temperatures), the optimisers
(made at first use), the adversary leaderboard and robot snapshots, the counters and the time split,
the log record's running sums (`chunk`) and, once training starts, the batch of training environments
(`EnvBatch`: replay buffer, random generators, environment states and their cached observations,
margins and adversary boxes). The steps that change it (collection.collect, update.fast_update,
leaderboard.update_leaderboard) take it with the config and the game; `ReachAvoidSolver` is the facade
that keeps one and forwards its attributes.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import cast

import torch
from torch import Tensor, nn

from .buffer import ReplayBuffer
from .config import SolverConfig
from .networks import SquashedGaussianActor

__all__ = ["Spaces", "EnvBatch", "TrainState", "new_chunk", "optimisers", "TIME_PARTS"]

# the parts of train() whose seconds time_split counts (see ReachAvoidSolver.time_breakdown)
TIME_PARTS = ("act", "env", "update", "evaluate", "checkpoint", "log")


@dataclass(frozen=True)
class Spaces:
    """A game's sizes and action boxes (on the training device); `dims` is the dict checkpoints keep."""

    dims: dict
    device: torch.device
    obs_dim: int
    robot_dim: int
    adv_dim: int
    robot_low: Tensor
    robot_high: Tensor
    adv_low: Tensor
    adv_high: Tensor

    @classmethod
    def from_dims(cls, dims: dict, device: torch.device) -> Spaces:
        return cls(
            dims,
            device,
            dims["obs_dim"],
            dims["robot_dim"],
            dims["adv_dim"],
            dims["robot_low"].to(device),
            dims["robot_high"].to(device),
            dims["adv_low"].to(device),
            dims["adv_high"].to(device),
        )


@dataclass
class EnvBatch:
    """The training environments, stepped together, and what collection keeps between steps: each
    environment's state, step count, adversary (-1 the current one, else a leaderboard slot) and cached
    observation, margins and adversary box, the pool of fresh states (SolverConfig.reset_pool), the
    replay buffer and the two random generators (actions, batches and leaderboard draws on the
    training device; environment resets on the CPU)."""

    buffer: ReplayBuffer
    rng: torch.Generator
    env_rng: torch.Generator
    states: Tensor
    t: Tensor
    adv: Tensor
    obs: Tensor
    l: Tensor
    g: Tensor
    low: Tensor
    high: Tensor
    pool: list[Tensor] | None = None


def new_chunk() -> dict[str, float]:
    """The running sums of one log record (losses, Q, episode outcomes) and their counts."""
    return {
        "critic_loss": 0.0,
        "n_critic": 0,
        "robot_loss": 0.0,
        "n_robot": 0,
        "adversary_loss": 0.0,
        "n_adversary": 0,
        "episodes": 0,
        "successes": 0,
        "failures": 0,
        "timeouts": 0,
        "q_mean": 0.0,
    }


@dataclass
class TrainState:
    """Everything a run holds between gradient steps (see the module docstring)."""

    spaces: Spaces
    critic: nn.Module
    critic_target: nn.Module
    robot: SquashedGaussianActor
    adversary: SquashedGaussianActor
    log_alpha: dict[str, Tensor]
    # each network's parameters, in the order its optimiser (and the Polyak average) holds them
    params: dict[str, list[Tensor]]
    adam_options: dict[str, bool]
    opt: dict[str, torch.optim.Adam] | None = None  # made at first use: see `optimisers`
    leaderboard: list[dict] = field(default_factory=list)  # {"score": robot success rate vs it, "born": grad step}
    lb_modules: list[SquashedGaussianActor] = field(default_factory=list)  # the members' frozen networks
    # robot actors at the start of each alternating cycle (SolverConfig.average_robot): {"born", "actor"}
    robot_snapshots: list[dict] = field(default_factory=list)
    grad_steps: int = 0
    env_steps: int = 0
    wall_time: float = 0.0
    eval_count: int = 0
    # seconds of train() per part (TIME_PARTS), and "env.<timer>" for the game's own timers
    time_split: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIME_PARTS, 0.0))
    chunk: dict[str, float] = field(default_factory=new_chunk)
    last_eval: dict = field(default_factory=dict)  # the last leaderboard evaluation's log fields
    envs: EnvBatch | None = None  # the training environments, from collection.init_training

    @classmethod
    def create(
        cls, cfg: SolverConfig, spaces: Spaces, critic_class: type[nn.Module], adam_options: dict[str, bool]
    ) -> TrainState:
        """Networks initialised from the seed (without touching the global RNG stream), the target
        critic a copy of the critic, the temperatures at their initial values, zero counters."""
        dev = spaces.device
        hidden, depth, activation = cfg.hidden, cfg.depth, cfg.activation
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            critic = critic_class(spaces.obs_dim, spaces.robot_dim, spaces.adv_dim, hidden, depth, activation).to(dev)
            robot = SquashedGaussianActor(spaces.obs_dim, spaces.robot_dim, hidden, depth, activation).to(dev)
            adversary = SquashedGaussianActor(spaces.obs_dim, spaces.adv_dim, hidden, depth, activation).to(dev)
        log_alpha = {
            "robot": torch.tensor(math.log(cfg.alpha_robot), device=dev, requires_grad=True),
            "adversary": torch.tensor(math.log(cfg.alpha_adversary), device=dev, requires_grad=True),
        }
        target = copy.deepcopy(critic).requires_grad_(False)
        nets = {"critic": critic, "robot": robot, "adversary": adversary, "critic_target": target}
        params: dict[str, list[Tensor]] = {k: list(m.parameters()) for k, m in nets.items()}
        return cls(spaces, critic, target, robot, adversary, log_alpha, params, dict(adam_options))

    def alpha(self, who: str) -> Tensor:
        """The temperature of "robot" or "adversary", detached."""
        return self.log_alpha[who].detach().exp()

    def training_envs(self) -> EnvBatch:
        """The training environments; a ValueError before collection.init_training made them."""
        if self.envs is None:
            raise ValueError("training has not started: the training environments are made by init_training")
        return self.envs


def optimisers(state: TrainState, cfg: SolverConfig) -> dict[str, torch.optim.Adam]:
    """Adam for the critic, both actors and both temperatures, made at first use (training, or a
    checkpoint's optimiser state): a loaded policy that is only evaluated never builds them, and so
    never pays the ~2 s import of torch._dynamo that the first `torch.optim.Adam` of a process triggers."""
    if state.opt is None:
        adam = cast(dict, state.adam_options)  # Adam's keyword options (the kernel's: fused, foreach)
        state.opt = {
            "critic": torch.optim.Adam(state.critic.parameters(), lr=cfg.lr_critic, **adam),
            "robot": torch.optim.Adam(state.robot.parameters(), lr=cfg.lr_actor, **adam),
            "adversary": torch.optim.Adam(state.adversary.parameters(), lr=cfg.lr_actor, **adam),
            "alpha_robot": torch.optim.Adam([state.log_alpha["robot"]], lr=cfg.lr_alpha, **adam),
            "alpha_adversary": torch.optim.Adam([state.log_alpha["adversary"]], lr=cfg.lr_alpha, **adam),
        }
    return state.opt
