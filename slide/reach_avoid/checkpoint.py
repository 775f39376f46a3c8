"""Checkpoint I/O: a training checkpoint (everything `--resume` needs) and a policy export (what
deployment needs), both written atomically and read back with one-line errors.

A *training* checkpoint holds the networks (target critic included), optimisers, temperatures,
leaderboard, robot snapshots, counters, random-generator states, environment states and the
replay buffer, so a resumed run ends bitwise where an uninterrupted one would. A *policy* export
holds the actors, the critic and the temperatures with the config, dimensions and counters: no
target critic, leaderboard, snapshots, optimiser or training state. Exports written before the
distinction (with those parts) still load; their extra parts are ignored.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Protocol, TypeVar

import torch

from ..io import ArtifactError, refuse_nonfinite, to_json
from . import collection
from .config import SolverConfig
from .config_io import config_from_dict
from .game import ReachAvoidGame
from .stacked import StackedTwinCritic, optimizer_state_from_reference, optimizer_state_to_reference
from .state import TrainState, optimisers


class _HoldsState(Protocol):
    """What `restore` fills: a solver holding its TrainState (ReachAvoidSolver)."""

    state: TrainState


Solver = TypeVar("Solver", bound=_HoldsState)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "training_state",
    "policy_state",
    "slim_policy_state",
    "read_state",
    "restore",
]

CHECKPOINT_FORMAT = "slide.reach_avoid/1"
POLICY_NETS = ("critic", "robot", "adversary")


class CheckpointError(ArtifactError):
    """A checkpoint file is missing, truncated, not a solver checkpoint, or holds unusable content
    (a missing part, weights of the wrong shape, non-finite weights)."""


def _base(state: TrainState, cfg: SolverConfig, game: ReachAvoidGame | None, kind: str) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "kind": kind,
        "config": cfg.to_dict(),
        "dims": state.spaces.dims,
        "log_alpha": {k: v.detach().clone() for k, v in state.log_alpha.items()},
        "counters": {
            "grad_steps": state.grad_steps,
            "env_steps": state.env_steps,
            "wall_time": state.wall_time,
            "eval_count": state.eval_count,
            "time_split": dict(state.time_split),
            "game_timers": dict(getattr(game, "timers", None) or {}),
        },
    }


def training_state(state: TrainState, cfg: SolverConfig, game: ReachAvoidGame | None) -> dict:
    """Everything a resumed run needs (the training part only once training has started)."""
    sd = _base(state, cfg, game, "training")
    sd["nets"] = {
        "critic": state.critic.state_dict(),
        "critic_target": state.critic_target.state_dict(),
        "robot": state.robot.state_dict(),
        "adversary": state.adversary.state_dict(),
    }
    sd["optim"] = {k: _saved_optimizer_state(state, k, o.state_dict()) for k, o in optimisers(state, cfg).items()}
    sd["leaderboard"] = [dict(m, actor=a.state_dict()) for m, a in zip(state.leaderboard, state.lb_modules)]
    sd["robot_snapshots"] = [{"born": m["born"], "actor": m["actor"].state_dict()} for m in state.robot_snapshots]
    sd["train"] = None
    if (envs := state.envs) is not None:
        sd["train"] = {
            "rng": envs.rng.get_state(),
            "env_rng": envs.env_rng.get_state(),
            "env_state": envs.states,
            "env_t": envs.t,
            "env_adv": envs.adv,
            "reset_pool": envs.pool,
            "chunk": dict(state.chunk),
            "last_eval": to_json(state.last_eval, "the training state's last evaluation"),
            "buffer": envs.buffer.state_dict() if cfg.checkpoint_buffer else None,
        }
    return sd


def policy_state(
    state: TrainState, cfg: SolverConfig, game: ReachAvoidGame | None, robot: torch.nn.Module | None = None
) -> dict:
    """What deployment needs: actors, critic, temperatures, config; `robot` replaces the final robot."""
    sd = _base(state, cfg, game, "policy")
    sd["nets"] = {
        "critic": state.critic.state_dict(),
        "robot": (robot or state.robot).state_dict(),
        "adversary": state.adversary.state_dict(),
    }
    return sd


def slim_policy_state(sd: dict) -> dict:
    """An export's state dict without what deployment does not read (a target critic, leaderboard,
    snapshots, optimiser or training state), everything kept bit for bit; the saved config as saved."""
    keep = ("format", "config", "dims", "log_alpha", "counters")
    return {**{k: sd[k] for k in keep}, "kind": "policy", "nets": {k: sd["nets"][k] for k in POLICY_NETS}}


def _saved_optimizer_state(train: TrainState, name: str, state: dict) -> dict:
    """An optimiser's state as checkpoints hold it whatever the critic's layout: the reference
    (`TwinCritic`) parameter order for the critic and a default Adam's kernel options, so
    checkpoints of either layout load into both."""
    if name == "critic" and isinstance(train.critic, StackedTwinCritic):
        return optimizer_state_to_reference(state, len(train.critic.layers))
    return {"state": state["state"], "param_groups": [dict(g, foreach=None, fused=None) for g in state["param_groups"]]}


def _loaded_optimizer_state(train: TrainState, name: str, state: dict) -> dict:
    """The inverse of `_saved_optimizer_state` for this state (its layout and Adam options)."""
    options = {"foreach": None, "fused": None, **train.adam_options}
    if name == "critic" and isinstance(train.critic, StackedTwinCritic):
        return optimizer_state_from_reference(state, len(train.critic.layers), options)
    return {"state": state["state"], "param_groups": [dict(g, **options) for g in state["param_groups"]]}


def read_state(path: str | os.PathLike, device: str | None = None) -> dict:
    """The state dict at `path`, or a CheckpointError naming the file and what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no reach-avoid checkpoint at {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path} is empty (0 bytes: an interrupted write?)")
    try:
        sd = torch.load(path, map_location=device or "cpu", weights_only=True)
    except Exception as e:  # truncated / not a torch file
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"cannot read reach-avoid checkpoint {path} (truncated or corrupt?): {first}") from None
    if not isinstance(sd, dict) or sd.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    _check_contents(sd, path)
    return sd


def _check_contents(sd: dict, path: Path) -> None:
    """Refuse a checkpoint that lacks a part every loader reads, or whose weights are not finite."""
    for key in ("config", "dims", "nets", "log_alpha", "counters"):
        if not isinstance(sd.get(key), dict):
            raise CheckpointError(f"{path}: its {key!r} entry is missing or not a dict (a damaged checkpoint)")
    missing = [k for k in POLICY_NETS if not isinstance(sd["nets"].get(k), dict)]
    if missing:
        raise CheckpointError(f"{path}: the network{'s' if len(missing) > 1 else ''} {', '.join(missing)} missing")
    try:
        refuse_nonfinite(path, {**sd["nets"], "log_alpha": sd["log_alpha"]})
    except ArtifactError as e:
        raise CheckpointError(str(e)) from None


def _load_nets(state: TrainState, nets: dict, path: str | os.PathLike) -> None:
    """The networks' weights from a checkpoint's `nets`; a mismatch (shape, names) names the network."""
    parts = [("critic", state.critic), ("robot", state.robot), ("adversary", state.adversary)]
    parts.append(("critic_target", state.critic_target))
    for name, net in parts:
        state = nets.get(name, nets["critic"]) if name == "critic_target" else nets[name]  # an export has no target
        try:
            net.load_state_dict(state)
        except RuntimeError as e:
            first = str(e).strip().splitlines()
            raise CheckpointError(
                f"{path}: {name} does not fit the network ({first[1].strip() if len(first) > 1 else first[0]})"
            ) from None


def restore(
    cls: Callable[..., Solver], path: str | os.PathLike, game: ReachAvoidGame | None = None, device: str | None = None
) -> Solver:
    """A solver (made by `cls(game, config, _dims=...)`) from the checkpoint or export at `path`; with
    `game` and a training checkpoint it continues via `train()` (resume)."""
    sd = read_state(path, device)
    cfg_d = dict(sd["config"])
    if device is not None:
        cfg_d["device"] = device
    try:
        cfg = config_from_dict(cfg_d, source=str(path))
    except ValueError as e:  # a removed option that was on, or a field this code does not know
        raise CheckpointError(str(e)) from None
    try:
        solver = cls(game, cfg, _dims=sd["dims"])
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: its dims entry is unusable ({type(e).__name__}: {e})") from None
    if game is not None:
        for k in ("obs_dim", "robot_dim", "adv_dim"):
            if solver.state.spaces.dims[k] != sd["dims"][k]:
                raise ValueError(f"{path}: game {k}={solver.state.spaces.dims[k]} but checkpoint has {sd['dims'][k]}")
    _restore_networks(solver.state, cfg, sd, path)
    _restore_counters(solver.state, sd["counters"], game)
    tr = sd.get("train")
    if game is not None and tr is not None:
        if tr["buffer"] is None:
            raise CheckpointError(f"{path} has no replay buffer (checkpoint_buffer=False); cannot resume")
        solver.state.envs = _restore_envs(tr, game, cfg, solver.state)
    return solver


def _restore_networks(state: TrainState, cfg: SolverConfig, sd: dict, path: str | os.PathLike) -> None:
    """Networks, temperatures, optimisers, leaderboard and robot snapshots from a state dict."""
    _load_nets(state, sd["nets"], path)
    with torch.no_grad():
        for k, v in sd["log_alpha"].items():
            state.log_alpha[k].copy_(v)
    if sd.get("optim") is not None:  # policy exports carry no optimiser state
        for k, o in optimisers(state, cfg).items():
            o.load_state_dict(_loaded_optimizer_state(state, k, sd["optim"][k]))
    state.leaderboard, state.lb_modules = [], []
    for m in sd.get("leaderboard", []):
        a = copy.deepcopy(state.adversary)
        a.load_state_dict(m["actor"])
        state.lb_modules.append(a.requires_grad_(False))
        state.leaderboard.append({"score": float(m["score"]), "born": int(m["born"])})
    for m in sd.get("robot_snapshots", []):
        a = copy.deepcopy(state.robot)
        a.load_state_dict(m["actor"])
        state.robot_snapshots.append({"born": int(m["born"]), "actor": a.requires_grad_(False)})


def _restore_counters(state: TrainState, cnt: dict, game: ReachAvoidGame | None) -> None:
    state.grad_steps, state.env_steps = int(cnt["grad_steps"]), int(cnt["env_steps"])
    state.wall_time, state.eval_count = float(cnt["wall_time"]), int(cnt["eval_count"])
    state.time_split.update(cnt.get("time_split", {}))
    timers = getattr(game, "timers", None)  # a game's own timers (optional), restored with the run
    if timers is not None:
        timers.update(cnt.get("game_timers", {}))


def _restore_envs(tr: dict, game: ReachAvoidGame, cfg: SolverConfig, state: TrainState) -> collection.EnvBatch:
    """The training environments, buffer and generators of a checkpoint's `train` part."""
    envs = collection.init_training(game, cfg, state.spaces)
    envs.rng.set_state(tr["rng"])
    envs.env_rng.set_state(tr["env_rng"])
    envs.states, envs.t, envs.adv = tr["env_state"], tr["env_t"], tr["env_adv"]
    envs.pool = tr.get("reset_pool")  # absent in checkpoints from before the pool
    state.chunk = dict(tr["chunk"])
    state.chunk.pop("greedy_share", None)  # a removed option's log field
    state.last_eval = json.loads(tr["last_eval"])
    envs.buffer.load_state_dict(tr["buffer"])
    collection.refresh_cache(envs, game, state.spaces.device)
    return envs
