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
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch

from . import presets
from .config import DEFAULT_SCENE, SCENES, SceneConfig
from .io import ArtifactError, atomic_write_bytes, atomic_write_json, git_commit, read_json
from .learning_curve import plot_learning_curve
from .paths import checkpoints_root, inside_shipped
from .policy_io import check_method, make_game, policy_meta
from .reach_avoid.checkpoint import policy_state
from .reach_avoid.jsonl import read_jsonl, truncate_jsonl
from .reach_avoid.solver import ReachAvoidSolver, SolverConfig
from .threads import check_threads, default_threads, training_threads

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


def train_policy(
    method: str,
    run_dir: str | os.PathLike | None = None,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    quick: bool = False,
    config: SolverConfig | None = None,
    progress: bool = True,
    export_only: bool = False,
    extend: int = 0,
    failure_buffer: float = 0.0,
    scene_config: SceneConfig | None = None,
    predictor_dir: str | os.PathLike | None = None,
    export_changes: dict | None = None,
    preset: str | None = None,
    overwrite_shipped: bool = False,
    threads: int | None = None,
) -> dict:
    """Train (or resume) a policy, export it, and return its meta record.

    The config is `config`, else the `preset` (default the method's; `quick` = "quick"). `resume`
    continues the run in `run_dir` with its own config; `export_only` (with `resume`) exports its
    last checkpoint as it stands; `extend` (with `resume`) lengthens the alternating phase by that
    many gradient steps, as if the run had been scheduled that long from the start; `export_changes`
    (with `export_only`) sets EXPORT_FIELDS, e.g. a weight average of a finished run's snapshots.
    `scene_config` and `predictor_dir` are as in `make_game`. `threads`: torch threads for the
    training (default `slide.threads.default_threads()`; a resumed run keeps the count it started with,
    which it needs to end bitwise as the uninterrupted run)."""
    check_method(method)
    run, out = run_paths(method, run_dir, out_dir, resume)  # a resumed run exports where it was started to
    ckpt, log, run_json = run / "checkpoint.pt", run / "metrics.jsonl", run / "run.json"
    recorded = read_run_record(run_json) if resume and run_json.is_file() else {}
    _refuse_shipped(out, overwrite_shipped)
    preset_name = "quick" if quick else (preset or presets.method_preset(method))
    options: dict[str, Any] = {
        "run_dir": str(run),
        "out": str(out),
        "predictors": None if predictor_dir is None else str(predictor_dir),
        "failure_buffer": failure_buffer,
        "scene": scene_name(scene_config),
        "threads": default_threads() if threads is None else check_threads(threads, "--threads"),
    }
    if resume:
        if config is not None:
            raise ValueError("a resumed run keeps its own config: pass no config (only export_changes may change)")
        if not ckpt.is_file():
            start = recorded.get("command") or presets.command_line(
                method, preset_name, config or presets.preset(preset_name), **options
            )
            raise FileNotFoundError(
                f"nothing to resume: {ckpt} does not exist (the run stopped before its first "
                f"checkpoint); start it again with `{start}`"
            )
        _check_same_game(recorded, options)
        if (quick or preset) and recorded.get("preset", preset_name) != preset_name:
            raise ValueError(
                f"the run in {run} was started with --preset {recorded['preset']}; a resumed run "
                f"keeps its own config (drop --preset/--quick)"
            )
        preset_name = recorded.get("preset", preset_name)
        started = recorded.get("options", {}).get("threads")
        if threads is not None and started is not None and threads != started:
            raise ValueError(
                f"the run in {run} was started with --threads {started}; a resumed run keeps its "
                f"thread count, so that it ends as the uninterrupted run (drop --threads)"
            )
        options = {**options, **recorded.get("options", {})}
        if started is None and threads is None:  # started before --threads: the old CLI's count, to resume bitwise
            options["threads"] = default_threads() if os.environ.get("OMP_NUM_THREADS", "").strip() else 1
    elif extend:
        raise ValueError("--extend continues an existing run: pass --resume too")
    elif ckpt.exists():
        raise ValueError(f"{ckpt} exists: pass --resume to continue it, or remove {run}/ to start over")
    threads = options["threads"]
    quick_game = preset_name == "quick"
    game = make_game(
        method,
        training=not (quick_game or export_only),
        scene_config=scene_config,
        predictor_dir=predictor_dir,
        failure_buffer=failure_buffer,
    )
    remove_stale_temporaries(run, out)
    if resume:
        solver = ReachAvoidSolver.resume(ckpt, game)
        truncate_jsonl(log, solver.grad_steps)  # records after the checkpoint are logged again
        if extend:
            solver.extend(extend)
        if export_changes:
            if not export_only or set(export_changes) - set(EXPORT_FIELDS):
                raise ValueError(
                    f"only {', '.join(EXPORT_FIELDS)} may change on a resumed run, and only "
                    f"with export_only; got {sorted(export_changes)}"
                )
            solver.cfg = replace(solver.cfg, **export_changes)
            solver.cfg.validate()
    else:
        cfg = config or presets.preset(preset_name)
        solver = ReachAvoidSolver(game, cfg)
        run.mkdir(parents=True, exist_ok=True)
        log.unlink(missing_ok=True)
        command = presets.command_line(method, preset_name, cfg, **options)
        atomic_write_json(run_json, {"command": command, "preset": preset_name, "options": options})
    if not export_only:
        with training_threads(threads):
            solver.train(log_path=log, checkpoint_path=ckpt, progress=progress)
    records = read_jsonl(log)
    meta = {
        "method": method,
        # regenerated from the config, so a resumed, extended or re-exported run names what it is
        "command": presets.command_line(method, preset_name, solver.cfg, **options),
        "preset": preset_name,
        "threads": threads,  # torch threads of the training (numpy's BLAS on one)
        "wall_time_s": round(solver.wall_time, 1),
        "commit": git_commit(),
        "config": {"solver": asdict(solver.cfg), "game": game.config_dict()},
        "grad_steps": solver.grad_steps,
        "schedule_steps": solver.cfg.total_steps,
        "env_steps": solver.env_steps,
        # where the wall time went (seconds; the parts sum to wall_time_s, see time_breakdown) and the rates
        "time_split_s": solver.time_breakdown(),
        "grad_steps_per_s": round(solver.grad_steps / max(solver.wall_time, 1e-9), 2),
        "env_steps_per_s": round(solver.env_steps / max(solver.wall_time, 1e-9), 1),
        "final_metrics": records[-1] if records else {},
    }
    if predictor_dir is not None:  # the belief games' predictors, for load_policy to find again
        meta["predictor_dir"] = str(predictor_dir)
    robot = None
    if solver.cfg.average_robot:  # deploy the weight average of the last K (SolverConfig.average_robot)
        meta["robot_average"], robot = solver.average_robot_snapshots(solver.cfg.average_robot)
    export_policy(solver, out, meta, log, robot=robot)
    return {**meta, "out": str(out)}


def export_policy(solver: ReachAvoidSolver, out: Path, meta: dict, log: Path, robot=None) -> None:
    """Write the policy export (actors and critic, see checkpoint.policy_state; `robot` replaces the
    final robot), then meta (with the export's SHA-256), log and curve, each atomically."""
    buf = io.BytesIO()
    torch.save(policy_state(solver, robot), buf)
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
