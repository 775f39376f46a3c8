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
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from ..io import ArtifactError, refuse_nonfinite, to_json
from .config import config_from_dict
from .stacked import StackedTwinCritic, optimizer_state_from_reference, optimizer_state_to_reference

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


def _base(solver: Any, kind: str) -> dict[str, Any]:
    return {
        "format": CHECKPOINT_FORMAT,
        "kind": kind,
        "config": asdict(solver.cfg),
        "dims": solver.dims,
        "log_alpha": {k: v.detach().clone() for k, v in solver.log_alpha.items()},
        "counters": {
            "grad_steps": solver.grad_steps,
            "env_steps": solver.env_steps,
            "wall_time": solver.wall_time,
            "eval_count": solver.eval_count,
            "time_split": dict(solver.time_split),
            "game_timers": dict(getattr(solver.game, "timers", None) or {}),
        },
    }


def training_state(solver: Any) -> dict:
    """Everything a resumed run needs (the training part only once training has started)."""
    sd = _base(solver, "training")
    sd["nets"] = {
        "critic": solver.critic.state_dict(),
        "critic_target": solver.critic_target.state_dict(),
        "robot": solver.robot.state_dict(),
        "adversary": solver.adversary.state_dict(),
    }
    sd["optim"] = {k: _saved_optimizer_state(solver, k, o.state_dict()) for k, o in solver.opt.items()}
    sd["leaderboard"] = [dict(m, actor=a.state_dict()) for m, a in zip(solver.leaderboard, solver._lb_modules)]
    sd["robot_snapshots"] = [{"born": m["born"], "actor": m["actor"].state_dict()} for m in solver.robot_snapshots]
    sd["train"] = None
    if solver._train_ready:
        sd["train"] = {
            "rng": solver.rng.get_state(),
            "env_rng": solver.env_rng.get_state(),
            "env_state": solver.env_state,
            "env_t": solver.env_t,
            "env_adv": solver.env_adv,
            "reset_pool": solver._pool,
            "chunk": dict(solver._chunk),
            "last_eval": to_json(solver._last_eval, "the training state's last evaluation"),
            "buffer": solver.buffer.state_dict() if solver.cfg.checkpoint_buffer else None,
        }
    return sd


def policy_state(solver: Any, robot: torch.nn.Module | None = None) -> dict:
    """What deployment needs: actors, critic, temperatures, config; `robot` replaces the final robot."""
    sd = _base(solver, "policy")
    sd["nets"] = {
        "critic": solver.critic.state_dict(),
        "robot": (robot or solver.robot).state_dict(),
        "adversary": solver.adversary.state_dict(),
    }
    return sd


def slim_policy_state(sd: dict) -> dict:
    """An export's state dict without what deployment does not read (a target critic, leaderboard,
    snapshots, optimiser or training state), everything kept bit for bit; the saved config as saved."""
    keep = ("format", "config", "dims", "log_alpha", "counters")
    return {**{k: sd[k] for k in keep}, "kind": "policy", "nets": {k: sd["nets"][k] for k in POLICY_NETS}}


def _saved_optimizer_state(solver: Any, name: str, state: dict) -> dict:
    """An optimiser's state as checkpoints hold it whatever the solver's layout: the reference
    (`TwinCritic`) parameter order for the critic and a default Adam's kernel options, so
    checkpoints of either layout load into both."""
    if name == "critic" and isinstance(solver.critic, StackedTwinCritic):
        return optimizer_state_to_reference(state, len(solver.critic.layers))
    return {"state": state["state"], "param_groups": [dict(g, foreach=None, fused=None) for g in state["param_groups"]]}


def _loaded_optimizer_state(solver: Any, name: str, state: dict) -> dict:
    """The inverse of `_saved_optimizer_state` for this solver (its layout and Adam options)."""
    options = {"foreach": None, "fused": None, **solver.adam_options}
    if name == "critic" and isinstance(solver.critic, StackedTwinCritic):
        return optimizer_state_from_reference(state, len(solver.critic.layers), options)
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


def _load_nets(solver: Any, nets: dict, path: str | os.PathLike) -> None:
    """The networks' weights from a checkpoint's `nets`; a mismatch (shape, names) names the network."""
    parts = [("critic", solver.critic), ("robot", solver.robot), ("adversary", solver.adversary)]
    parts.append(("critic_target", solver.critic_target))
    for name, net in parts:
        state = nets.get(name, nets["critic"]) if name == "critic_target" else nets[name]  # an export has no target
        try:
            net.load_state_dict(state)
        except RuntimeError as e:
            first = str(e).strip().splitlines()
            raise CheckpointError(
                f"{path}: {name} does not fit the network ({first[1].strip() if len(first) > 1 else first[0]})"
            ) from None


def restore(cls: type, path: str | os.PathLike, game: Any = None, device: str | None = None) -> Any:
    """A solver from the checkpoint or export at `path`; with `game` and a training checkpoint it
    continues via `train()` (resume)."""
    sd = read_state(path, device)
    cfg_d = dict(sd["config"])
    if device is not None:
        cfg_d["device"] = device
    try:
        cfg = config_from_dict(cfg_d, source=str(path))
    except ValueError as e:  # a removed option that was on, or a field this code does not know
        raise CheckpointError(str(e)) from None
    try:
        self = cls(game, cfg, _dims=sd["dims"])
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: its dims entry is unusable ({type(e).__name__}: {e})") from None
    if game is not None:
        for k in ("obs_dim", "robot_dim", "adv_dim"):
            if self.dims[k] != sd["dims"][k]:
                raise ValueError(f"{path}: game {k}={self.dims[k]} but checkpoint has {sd['dims'][k]}")
    _load_nets(self, sd["nets"], path)
    with torch.no_grad():
        for k, v in sd["log_alpha"].items():
            self.log_alpha[k].copy_(v)
    if sd.get("optim") is not None:  # policy exports carry no optimiser state
        for k, o in self.opt.items():
            o.load_state_dict(_loaded_optimizer_state(self, k, sd["optim"][k]))
    self.leaderboard, self._lb_modules = [], []
    for m in sd.get("leaderboard", []):
        a = copy.deepcopy(self.adversary)
        a.load_state_dict(m["actor"])
        self._lb_modules.append(a.requires_grad_(False))
        self.leaderboard.append({"score": float(m["score"]), "born": int(m["born"])})
    for m in sd.get("robot_snapshots", []):
        a = copy.deepcopy(self.robot)
        a.load_state_dict(m["actor"])
        self.robot_snapshots.append({"born": int(m["born"]), "actor": a.requires_grad_(False)})
    cnt = sd["counters"]
    self.grad_steps, self.env_steps = int(cnt["grad_steps"]), int(cnt["env_steps"])
    self.wall_time, self.eval_count = float(cnt["wall_time"]), int(cnt["eval_count"])
    self.time_split.update(cnt.get("time_split", {}))
    if game is not None and getattr(game, "timers", None) is not None:
        game.timers.update(cnt.get("game_timers", {}))
    tr = sd.get("train")
    if game is not None and tr is not None:
        if tr["buffer"] is None:
            raise CheckpointError(f"{path} has no replay buffer (checkpoint_buffer=False); cannot resume")
        self._init_training()
        self.rng.set_state(tr["rng"])
        self.env_rng.set_state(tr["env_rng"])
        self.env_state, self.env_t, self.env_adv = tr["env_state"], tr["env_t"], tr["env_adv"]
        self._pool = tr.get("reset_pool")  # absent in checkpoints from before the pool
        self._chunk = dict(tr["chunk"])
        self._chunk.pop("greedy_share", None)  # a removed option's log field
        self._last_eval = json.loads(tr["last_eval"])
        self.buffer.load_state_dict(tr["buffer"])
        self._refresh_cache()
    return self
