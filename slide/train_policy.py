"""Train the reach-avoid policies (Robust-RA, Marginal-RA, SLIDE) and export them.

A run lives in a run directory (`runs/<method>/`): `run.json` (the command that started it), the
full training checkpoint with the replay buffer (written atomically as it goes, so `--resume`
continues it to the same result), the metrics log (JSONL) and the learning curve. At the end the
policy is exported without the training state to `--out` (default `<run-dir>/export`) with a
`meta.json` (command, wall time, commit, configs, final metrics, the policy's SHA-256), so
`slide evaluate --policy-dir METHOD=DIR` can load it. Nothing is written into the shipped
checkpoints (slide.paths.checkpoints_root) unless `overwrite_shipped` says so.
"""

from __future__ import annotations

import io
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from safefilters.interface import check_number

from . import presets
from .checks import check_count, check_device
from .config import DEFAULT_SCENE, SCENES, SceneConfig
from .io import ArtifactError, atomic_write_bytes, atomic_write_json, git_commit, read_json
from .learning_curve import plot_learning_curve
from .paths import checkpoints_root, inside_shipped
from .policy_io import check_method, make_game, policy_meta
from .reach_avoid.checkpoint import policy_state
from .reach_avoid.jsonl import read_jsonl, truncate_jsonl
from .reach_avoid.solver import ReachAvoidSolver, SolverConfig
from .threads import check_threads, default_threads, training_threads

__all__ = [
    "TrainRun",
    "train_policy",
    "run_paths",
    "read_run_record",
    "export_policy",
    "write_export",
    "slim_shipped_export",
    "remove_stale_temporaries",
    "scene_name",
    "EXPORT_FIELDS",
]

# SolverConfig fields that only choose which robot the export deploys: an export of a finished run may set them
EXPORT_FIELDS = ("average_robot",)
# files the atomic writer stages beside their destinations in a run or export folder
_STAGED = ("checkpoint.pt", "metrics.jsonl", "run.json", "policy.pt", "meta.json", "learning_curve.png")


def scene_name(scene_config: SceneConfig | None) -> str | None:
    """The name of a named scene (None for the default scene or an unnamed one)."""
    if scene_config is None:
        return None
    for name, make in SCENES.items():
        if make() == scene_config:
            return None if name == DEFAULT_SCENE else name
    return None


def remove_stale_temporaries(*folders: Path) -> list[Path]:
    """Delete the atomic writer's temporary files and folders (`.checkpoint.*.tmp.pt`, ...) a killed
    run left behind."""
    gone = []
    for folder in folders:
        for name in _STAGED:
            stem, suffix = os.path.splitext(name)
            for p in folder.glob(f".{stem}.*.tmp{suffix}") if folder.is_dir() else ():
                if p.is_dir():  # slide.io.atomic_torch_save stages torch files in a folder
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
                gone.append(p)
    return gone


def run_paths(
    method: str, run_dir: str | os.PathLike | None, out_dir: str | os.PathLike | None, resume: bool
) -> tuple[Path, Path]:
    """(run folder, export folder) of a training: `run_dir` (default runs/<method>) and `out_dir`,
    else, resumed, where the run was started to export, else <run folder>/export."""
    run = Path(run_dir or f"runs/{method}")
    recorded = {}
    if resume and (run / "run.json").is_file():
        recorded = read_run_record(run / "run.json")
    out = recorded.get("options", {}).get("out")
    return run, Path(out_dir or (out if isinstance(out, str) else None) or run / "export")


def read_run_record(path: Path) -> dict:
    """A run folder's run.json (how the run was started); unusable content (empty, not JSON, a
    command, preset or options of the wrong type) is an ArtifactError naming the file."""
    rec = read_json(path, "training run record")
    wrong = [
        k
        for k, kind in (("command", str), ("preset", str), ("options", dict))
        if not isinstance(rec.get(k, kind()), kind)
    ]
    if wrong:
        raise ArtifactError(
            f"training run record {path}: {', '.join(wrong)} of the wrong type; restore it or start over"
        )
    return rec


@dataclass(frozen=True)
class TrainRun:
    """What `train_policy` does: train (or resume) a policy of `method` and export it.

    The solver's settings are `config`, else the `preset` (default the method's; `quick` = preset
    "quick"). `run_dir` (default runs/<method>) holds the run; `out` (default where the run was
    started to export, else <run_dir>/export) the export. `resume` continues the run in `run_dir`
    with its own config; `export_only` (with `resume`) exports its last checkpoint as it stands;
    `extend` (with `resume`) lengthens the alternating phase by that many gradient steps, as if the
    run had been scheduled that long from the start; `export_changes` (with `resume` and
    `export_only`) sets EXPORT_FIELDS, e.g. a weight average of a finished run's snapshots.
    `scene_config`, `predictor_dir` and `failure_buffer` are as in `make_game`. `threads`: torch
    threads for the training (default `slide.threads.default_threads()`; a resumed run keeps the
    count it started with, which it needs to end bitwise as the uninterrupted run). An out folder
    inside the shipped checkpoints needs `overwrite_shipped`. Every field is checked here, before
    any work, with a ValueError naming it."""

    method: str
    run_dir: str | os.PathLike | None = None
    out: str | os.PathLike | None = None
    resume: bool = False
    quick: bool = False
    preset: str | None = None
    config: SolverConfig | None = None
    export_only: bool = False
    extend: int = 0
    failure_buffer: float = 0.0
    scene_config: SceneConfig | None = None
    predictor_dir: str | os.PathLike | None = None
    export_changes: Mapping[str, Any] | None = None
    overwrite_shipped: bool = False
    threads: int | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        check_method(self.method)
        if self.quick and self.preset not in (None, "quick"):
            raise ValueError(f"--quick is --preset quick; it conflicts with --preset {self.preset}")
        check_count("--extend", self.extend, 0)
        check_number("--failure-buffer", self.failure_buffer, 0.0)
        if self.threads is not None:
            check_threads(self.threads, "--threads")
        if self.config is not None:
            check_device("SolverConfig.device (--set device)", self.config.device)
        if self.export_only and not self.resume:
            raise ValueError("--export-only needs --resume (it exports an existing run)")
        if self.resume and self.config is not None:
            raise ValueError(
                "a resumed run keeps its own config: pass no config (--config, --set, --seed start a new run; "
                "only the exported robot may change, --average-robot with --export-only)"
            )
        if self.extend and not self.resume:
            raise ValueError("--extend continues an existing run: pass --resume too")
        if self.export_changes:
            self._check_export_changes(self.export_changes)

    def _check_export_changes(self, changes: Mapping[str, Any]) -> None:
        unknown = sorted(set(changes) - set(EXPORT_FIELDS))
        if unknown:
            raise ValueError(f"only {', '.join(EXPORT_FIELDS)} may change on a re-export; got {unknown}")
        if not (self.resume and self.export_only):
            raise ValueError(
                f"{', '.join(sorted(changes))} (--average-robot) chooses the exported robot of an existing run: "
                "pass --resume --export-only (to train with it use --set average_robot=K)"
            )

    @property
    def preset_name(self) -> str:
        """The preset this request names (a resumed run keeps the one it was started with)."""
        return "quick" if self.quick else (self.preset or presets.method_preset(self.method))


@dataclass(frozen=True)
class _Plan:
    """Where a run lives and how it was (or is now) started: the resolved side of a TrainRun."""

    run: Path
    out: Path
    preset: str
    options: dict[str, Any]
    recorded: dict

    @property
    def checkpoint(self) -> Path:
        return self.run / "checkpoint.pt"

    @property
    def log(self) -> Path:
        return self.run / "metrics.jsonl"


def _refuse_shipped(out: Path, overwrite_shipped: bool) -> None:
    if inside_shipped(out) and not overwrite_shipped:
        raise ValueError(
            f"--out {out} is inside the shipped checkpoints ({checkpoints_root()}); pass "
            "--overwrite-shipped to replace them, or choose another --out"
        )


def _check_same_game(recorded: dict, options: dict) -> None:
    """Refuse to resume a run on another game than it was started on (scene, predictors, buffer)."""
    saved = recorded.get("options")
    if not saved:
        return
    differ = [k for k in ("scene", "predictors", "failure_buffer") if saved.get(k) != options[k]]
    if differ:
        raise ValueError(
            f"the run in {options['run_dir']} was started with "
            + ", ".join(f"{k}={saved.get(k)!r}" for k in differ)
            + f"; resume it with the same options (started as "
            f"`{recorded.get('command')}`)"
        )


def _plan(req: TrainRun) -> _Plan:
    """The run and export folders, the preset and the recorded options of a request; a resumed run's
    own (checked against the request: a checkpoint to resume, the same game, preset and threads)."""
    run, out = run_paths(req.method, req.run_dir, req.out, req.resume)  # a resumed run exports where it started to
    recorded = read_run_record(run / "run.json") if req.resume and (run / "run.json").is_file() else {}
    _refuse_shipped(out, req.overwrite_shipped)
    options: dict[str, Any] = {
        "run_dir": str(run),
        "out": str(out),
        "predictors": None if req.predictor_dir is None else str(req.predictor_dir),
        "failure_buffer": req.failure_buffer,
        "scene": scene_name(req.scene_config),
        "threads": default_threads() if req.threads is None else req.threads,
    }
    plan = _Plan(run, out, req.preset_name, options, recorded)
    if not req.resume:
        if plan.checkpoint.exists():
            raise ValueError(f"{plan.checkpoint} exists: pass --resume to continue it, or remove {run}/ to start over")
        return plan
    return _resumed_plan(req, plan)


def _resumed_plan(req: TrainRun, plan: _Plan) -> _Plan:
    """A resumed run's plan: its recorded preset and options (threads included)."""
    recorded, options = plan.recorded, plan.options
    if not plan.checkpoint.is_file():
        start = recorded.get("command") or presets.command_line(
            req.method, plan.preset, presets.preset(plan.preset), **options
        )
        raise FileNotFoundError(
            f"nothing to resume: {plan.checkpoint} does not exist (the run stopped before its first "
            f"checkpoint); start it again with `{start}`"
        )
    _check_same_game(recorded, options)
    if (req.quick or req.preset) and recorded.get("preset", plan.preset) != plan.preset:
        raise ValueError(
            f"the run in {plan.run} was started with --preset {recorded['preset']}; a resumed run "
            f"keeps its own config (drop --preset/--quick)"
        )
    started = recorded.get("options", {}).get("threads")
    if req.threads is not None and started is not None and req.threads != started:
        raise ValueError(
            f"the run in {plan.run} was started with --threads {started}; a resumed run keeps its "
            f"thread count, so that it ends as the uninterrupted run (drop --threads)"
        )
    options = {**options, **recorded.get("options", {})}
    if started is None and req.threads is None:  # started before --threads: the old CLI's count, to resume bitwise
        options["threads"] = default_threads() if os.environ.get("OMP_NUM_THREADS", "").strip() else 1
    return replace(plan, preset=recorded.get("preset", plan.preset), options=options)


def _open_solver(req: TrainRun, plan: _Plan, game: Any) -> ReachAvoidSolver:
    """The resumed run's solver (its log cut back to its checkpoint, extended, export fields set), or
    a new one in a fresh run folder with its run.json."""
    if req.resume:
        solver = ReachAvoidSolver.resume(plan.checkpoint, game)
        truncate_jsonl(plan.log, solver.grad_steps)  # records after the checkpoint are logged again
        if req.extend:
            solver.extend(req.extend)
        if req.export_changes:
            solver.cfg = solver.cfg.replace(**req.export_changes)
            solver.cfg.validate()
        return solver
    cfg = req.config or presets.preset(plan.preset)
    solver = ReachAvoidSolver(game, cfg)
    plan.run.mkdir(parents=True, exist_ok=True)
    plan.log.unlink(missing_ok=True)
    command = presets.command_line(req.method, plan.preset, cfg, **plan.options)
    atomic_write_json(plan.run / "run.json", {"command": command, "preset": plan.preset, "options": plan.options})
    return solver


def _meta(req: TrainRun, plan: _Plan, solver: ReachAvoidSolver, game: Any) -> dict:
    """The export's meta record: command, timing, commit, configs, counters, final metrics."""
    records = read_jsonl(plan.log)
    wall = max(solver.wall_time, 1e-9)
    meta = {
        "method": req.method,
        # regenerated from the config, so a resumed, extended or re-exported run names what it is
        "command": presets.command_line(req.method, plan.preset, solver.cfg, **plan.options),
        "preset": plan.preset,
        "threads": plan.options["threads"],  # torch threads of the training (numpy's BLAS on one)
        "wall_time_s": round(solver.wall_time, 1),
        "commit": git_commit(),
        "config": {"solver": solver.cfg.to_dict(), "game": game.config_dict()},
        "grad_steps": solver.grad_steps,
        "schedule_steps": solver.cfg.total_steps,
        "env_steps": solver.env_steps,
        # where the wall time went (seconds; the parts sum to wall_time_s, see time_breakdown) and the rates
        "time_split_s": solver.time_breakdown(),
        "grad_steps_per_s": round(solver.grad_steps / wall, 2),
        "env_steps_per_s": round(solver.env_steps / wall, 1),
        "final_metrics": records[-1] if records else {},
    }
    if req.predictor_dir is not None:  # the belief games' predictors, for load_policy to find again
        meta["predictor_dir"] = str(req.predictor_dir)
    return meta


def train_policy(req: TrainRun) -> dict:
    """Train (or resume) a policy as `req` says (TrainRun), export it, and return its meta record."""
    plan = _plan(req)
    game = make_game(
        req.method,
        training=not (plan.preset == "quick" or req.export_only),
        scene_config=req.scene_config,
        predictor_dir=req.predictor_dir,
        failure_buffer=req.failure_buffer,
    )
    remove_stale_temporaries(plan.run, plan.out)
    solver = _open_solver(req, plan, game)
    if not req.export_only:
        with training_threads(plan.options["threads"]):
            solver.train(log_path=plan.log, checkpoint_path=plan.checkpoint, progress=req.progress)
    meta = _meta(req, plan, solver, game)
    robot = None
    if solver.cfg.average_robot:  # deploy the weight average of the last K (SolverConfig.average_robot)
        meta["robot_average"], robot = solver.average_robot_snapshots(solver.cfg.average_robot)
    export_policy(solver, plan.out, meta, plan.log, robot=robot)
    return {**meta, "out": str(plan.out)}


def export_policy(solver: ReachAvoidSolver, out: Path, meta: dict, log: Path, robot=None) -> None:
    """Write the policy export (actors and critic, see checkpoint.policy_state; `robot` replaces the
    final robot), then meta (with the export's SHA-256), log and curve, each atomically."""
    buf = io.BytesIO()
    torch.save(policy_state(solver.state, solver.cfg, solver.game, robot), buf)
    write_export(out, buf.getvalue(), meta)
    if log.is_file():
        atomic_write_bytes(out / "metrics.jsonl", log.read_bytes())
        plot_learning_curve(log, out / "learning_curve.png", meta["method"])


def write_export(out: Path, payload: bytes, meta: dict) -> None:
    """policy.pt from `payload`, then meta.json recording its SHA-256 (both atomic)."""
    import hashlib

    out.mkdir(parents=True, exist_ok=True)
    meta["policy_sha256"] = hashlib.sha256(payload).hexdigest()
    atomic_write_bytes(out / "policy.pt", payload)
    atomic_write_json(out / "meta.json", meta, default=str)


def slim_shipped_export(folder: Path) -> tuple[int, int]:
    """Rewrite a shipped export in place with only what deployment needs (no retraining): the same
    tensors bit for bit, its meta.json unchanged apart from the new policy_sha256. Returns the sizes."""
    from .reach_avoid.checkpoint import read_state, slim_policy_state

    path = folder / "policy.pt"
    before = path.stat().st_size
    buf = io.BytesIO()
    torch.save(slim_policy_state(read_state(path)), buf)
    write_export(folder, buf.getvalue(), policy_meta(folder))
    return before, path.stat().st_size
