"""Train the reach-avoid policies (Robust-RA, Marginal-RA, SLIDE) and ship them as small checkpoints.

A run lives in a run directory (`runs/<method>/`): the full training checkpoint with the replay
buffer (written atomically as it goes, so `--resume` continues it to the same result), the metrics
log (JSONL) and the learning curve. At the end the policy is exported without the training state
to `paper_results/checkpoints/<method>/` with a `meta.json` (command, wall time, commit, configs,
final metrics), so `slide evaluate --methods <method>` can load it.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch

from .config import ADDED_OPTIONS, SceneConfig
from .data import config_differences
from .games import ArmGame
from .io import atomic_torch_save, atomic_write_text, git_commit, save_figure
from .reach_avoid.solver import CheckpointError, ReachAvoidSolver, SolverConfig

POLICY_METHODS = ("robust-ra", "marginal-ra", "slide")
SHIPPED = Path("paper_results/checkpoints")
# SolverConfig fields that only choose which robot the export deploys: an export of a finished run may set them
EXPORT_FIELDS = ("select_robot", "average_robot", "deploy_ema")

# The arm game's solver settings. The paper's networks are 4-layer MLPs of width 256 (3 hidden
# layers, depth=3 here); on this 2-core machine the
# wall-time bars of the issues decide the sizes (see DESIGN.md Sec. 6 and the benchmark file).
ARM_SOLVER = SolverConfig(
    hidden=256, depth=3, n_envs=128, buffer_size=500_000, learning_starts=20_000, batch_size=256,
    lr_critic=5e-4, lr_actor=3e-4, gamma_start=0.9, gamma_end=0.99, gamma_anneal_steps=25_000,
    pretrain_robot_steps=12_000, pretrain_adversary_steps=4_000, alternate_steps=24_000,
    adversary_block=2_000, robot_block=2_000, eval_envs=256, log_every=1_000, checkpoint_every=2_000,
    # terminal values ±0.05 (m): without it the learned value was positive at 96% of start states
    # (Robust-RA, seed 1) although the robot won 70% of rollouts; with it 74%, no start state with
    # V <= 0 collided, and collisions fell from 6.8% to 5.5% (pilot, 1000 trials, seed 1)
    terminal_margin=0.05,
    # fresh states a pool at a time: the solver's 128-env step of the belief game 1.6x faster (slide bench)
    reset_pool=1024,
)
# One schedule for all three methods, so their tables compare policies trained equally long. The
# belief games cost more per environment step (a predictor forward and, for SLIDE, a 2 s nominal
# plan, compiled in training), but fit the 90-minute bar at this size (benchmarks.md).
SOLVERS = {"robust-ra": ARM_SOLVER, "marginal-ra": ARM_SOLVER, "slide": ARM_SOLVER}
# tiny sizes for tests and smoke runs
QUICK_SOLVER = replace(ARM_SOLVER, hidden=32, depth=2, n_envs=16, buffer_size=4_000, learning_starts=200,
                       batch_size=64, pretrain_robot_steps=40, pretrain_adversary_steps=20, alternate_steps=40,
                       adversary_block=10, robot_block=10, eval_envs=8, eval_steps=20, log_every=20,
                       checkpoint_every=40, gamma_anneal_steps=100)


def check_method(method: str) -> str:
    if method not in POLICY_METHODS:
        raise ValueError(f"unknown policy method {method!r}; choose from {', '.join(POLICY_METHODS)}")
    return method


def make_game(method: str, training: bool = False, scene_config: SceneConfig | None = None,
              predictor_dir: str | os.PathLike | None = None, failure_buffer: float = 0.0):
    """The game each method is trained on, on `scene_config` (default: the default scene), its
    predictor from `predictor_dir` (default: the shipped ones); `training` compiles the scene step
    and SLIDE's nominal plan to C (unless SLIDE_NO_COMPILE=1; about 10 s each), which pays off over
    a training run but not a test."""
    check_method(method)
    scene_config = scene_config or SceneConfig()
    jit = training and os.environ.get("SLIDE_NO_COMPILE") != "1"
    if method == "robust-ra":
        return ArmGame(scene_config, failure_buffer=failure_buffer, jit=jit)
    from .belief_games import PREDICTOR_DIR, BeliefGame  # Marginal-RA and SLIDE need the trained predictors

    return BeliefGame.for_method(method, predictor_dir or PREDICTOR_DIR, jit, scene_config, failure_buffer)


def train_command(method: str) -> str:
    return f"slide train-policy --method {method}"


def train_policy(method: str, run_dir: str | os.PathLike | None = None, out_dir: str | os.PathLike | None = None,
                 resume: bool = False, quick: bool = False, config: SolverConfig | None = None,
                 progress: bool = True, command: str | None = None, export_only: bool = False,
                 extend: int = 0, failure_buffer: float = 0.0, scene_config: SceneConfig | None = None,
                 predictor_dir: str | os.PathLike | None = None, export_changes: dict | None = None) -> dict:
    """Train (or resume) a policy, export it, and return its meta record.

    `export_only` (with `resume`) exports the run's last checkpoint as it stands, e.g. a run cut
    short by a time limit; its meta then records fewer gradient steps than the schedule's.
    `extend` (with `resume`) lengthens the alternating phase by that many gradient steps, as if
    the run had been scheduled that long from the start. `scene_config` (default: the default scene)
    and `predictor_dir` (the belief games' predictors, trained on that scene) are as in `make_game`.
    `export_changes` (with `export_only`) sets the SolverConfig fields that only choose the exported
    robot (EXPORT_FIELDS), e.g. a weight average of a finished run's snapshots."""
    check_method(method)
    run = Path(run_dir or f"runs/{method}")
    out = Path(out_dir or SHIPPED / method)
    ckpt, log = run / "checkpoint.pt", run / "metrics.jsonl"
    game = make_game(method, training=not (quick or export_only), scene_config=scene_config,
                     predictor_dir=predictor_dir, failure_buffer=failure_buffer)
    if resume:
        if not ckpt.is_file():
            raise FileNotFoundError(f"nothing to resume: {ckpt} does not exist (start with `{train_command(method)}`)")
        solver = ReachAvoidSolver.resume(ckpt, game)
        if extend:
            solver.extend(extend)
        if export_changes:
            if not export_only or set(export_changes) - set(EXPORT_FIELDS):
                raise ValueError(f"only {', '.join(EXPORT_FIELDS)} may change on a resumed run, and only "
                                 f"with export_only; got {sorted(export_changes)}")
            solver.cfg = replace(solver.cfg, **export_changes)
            solver.cfg.validate()
    else:
        if extend:
            raise ValueError("--extend continues an existing run: pass --resume too")
        if ckpt.exists():
            raise ValueError(f"{ckpt} exists: pass --resume to continue it, or remove {run}/ to start over")
        run.mkdir(parents=True, exist_ok=True)
        log.unlink(missing_ok=True)
        cfg = config or (QUICK_SOLVER if quick else SOLVERS[method])
        solver = ReachAvoidSolver(game, cfg)
    if not export_only:
        solver.train(log_path=log, checkpoint_path=ckpt, progress=progress)
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    meta = {
        "method": method,
        "command": command or train_command(method),
        "wall_time_s": round(solver.wall_time, 1),
        "commit": git_commit(),
        "config": {"solver": asdict(solver.cfg), "game": game.config_dict()},
        "grad_steps": solver.grad_steps,
        "schedule_steps": solver.cfg.total_steps,
        "env_steps": solver.env_steps,
        # where the wall time went (seconds) and the whole-run rates
        "time_split_s": solver.time_breakdown(),
        "grad_steps_per_s": round(solver.grad_steps / max(solver.wall_time, 1e-9), 2),
        "env_steps_per_s": round(solver.env_steps / max(solver.wall_time, 1e-9), 1),
        "final_metrics": records[-1] if records else {},
    }
    if predictor_dir is not None:  # the belief games' predictors, for load_policy to find again
        meta["predictor_dir"] = str(predictor_dir)
    robot = None
    if solver.cfg.select_robot:  # deploy the best robot snapshot in the game (SolverConfig.select_robot)
        t0 = time.perf_counter()
        record, robot = solver.select_robot_snapshot()
        meta["robot_selection"] = {**record, "wall_s": round(time.perf_counter() - t0, 1)}
    elif solver.cfg.average_robot:  # deploy the weight average of the last K (SolverConfig.average_robot)
        meta["robot_average"], robot = solver.average_robot_snapshots(solver.cfg.average_robot)
    elif solver.cfg.deploy_ema:  # deploy the robot's weight EMA (SolverConfig.ema_robot)
        if solver.robot_ema is None:
            c = solver.cfg
            first = c.pretrain_robot_steps + c.pretrain_adversary_steps + c.adversary_block
            raise ValueError(f"{ckpt} has no robot EMA yet (it starts at the alternating phase's first robot "
                             f"step, {first}): train further, or export another robot (--average-robot 0: the final)")
        meta["robot_ema"], robot = {"rate": solver.cfg.ema_robot}, solver.robot_ema
    export_policy(solver, out, meta, log, robot=robot)
    return meta


def export_policy(solver: ReachAvoidSolver, out: Path, meta: dict, log: Path, robot=None) -> None:
    """Write the policy without its replay buffer and optimiser state, plus meta, log and curve;
    `robot` (an actor network) replaces the solver's final robot in the export."""
    out.mkdir(parents=True, exist_ok=True)
    sd = solver.state_dict()
    sd["train"] = None
    sd["optim"] = None
    sd["robot_snapshots"], sd["robot_ema"] = [], None  # training history: the run's checkpoint keeps it
    if robot is not None:
        sd["nets"]["robot"] = robot.state_dict()
    atomic_torch_save(sd, out / "policy.pt")
    if log.is_file():
        shutil.copyfile(log, out / "metrics.jsonl")
        plot_learning_curve(log, out / "learning_curve.png", meta["method"])
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=2, default=str) + "\n")


def load_policy(method: str, directory: str | os.PathLike | None = None,
                scene_config: SceneConfig | None = None) -> tuple[ReachAvoidSolver, object]:
    """The solver in `directory` (default: the shipped one) and its game on `scene_config`
    (default: the default scene), which must be the scene its meta.json records. A belief game
    takes its predictor from a `predictors/` folder beside `directory` when there is one (so an
    archived set of checkpoints stays together), else from the folder it was trained with
    (`--predictors`, recorded in meta.json) if that exists, else the shipped one. A missing
    checkpoint says which command trains it."""
    check_method(method)
    folder = Path(directory or SHIPPED / method)
    path = folder / "policy.pt"
    if not path.is_file():
        raise FileNotFoundError(f"no {method} checkpoint at {path}; train it with `{train_command(method)}`")
    scene_config = scene_config or SceneConfig()
    meta = policy_meta(folder)
    recorded = meta.get("config", {}).get("game", {})
    check_policy_scene(recorded, folder, method, scene_config)
    # the failure buffer it was trained with (0 where none is recorded), so its value keeps its meaning
    game = make_game(method, scene_config=scene_config, predictor_dir=_predictor_dir(folder, meta),
                     failure_buffer=float(recorded.get("failure_buffer", 0.0)))
    try:
        solver = ReachAvoidSolver.load(path)
    except CheckpointError as e:
        raise FileNotFoundError(f"{e}; retrain with `{train_command(method)}`") from None
    if solver.obs_dim != game.obs_dim:
        raise ValueError(f"{path} expects {solver.obs_dim}-D observations but the {method} game has "
                         f"{game.obs_dim}; retrain with `{train_command(method)}`")
    return solver, game


def _predictor_dir(folder: Path, meta: dict) -> Path | None:
    """Where a policy's belief game finds its predictors (see `load_policy`); None = the shipped ones."""
    beside = folder.parent / "predictors"
    if beside.is_dir():
        return beside
    trained = meta.get("predictor_dir")
    return Path(trained) if trained and Path(trained).is_dir() else None


def policy_meta(folder: Path) -> dict:
    """The policy's meta.json ({} for a bare export without one)."""
    meta = folder / "meta.json"
    return json.loads(meta.read_text()) if meta.is_file() else {}


def check_policy_scene(recorded: dict, folder: Path, method: str, scene_config: SceneConfig) -> None:
    """Refuse a policy whose recorded game config names another scene than `scene_config`, naming
    the differences (a policy without a recorded scene, e.g. a bare run export, is not checked)."""
    saved = recorded.get("scene")
    if saved is None:
        return
    diff = config_differences(saved, scene_config.to_dict(), added=ADDED_OPTIONS)
    if diff:
        raise ValueError(f"{folder} holds a {method} policy trained on a different scene "
                         f"({'; '.join(diff[:3])}{'; ...' if len(diff) > 3 else ''}); evaluate it on its "
                         f"own scene (`slide evaluate --scene NAME`) or retrain with "
                         f"`{train_command(method)}`")


def plot_learning_curve(log: Path, png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    if not recs:
        return
    steps = [r["grad_steps"] for r in recs]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.2))
    axs[0].plot(steps, [r["critic_loss"] for r in recs])
    axs[0].set_yscale("log")
    axs[0].set_title("critic loss")
    axs[1].plot(steps, [r.get("q_mean") for r in recs])
    axs[1].set_title("mean Q (≤ 0: safe and reaching)")
    for key, label in (("train_success_frac", "training episodes reached"),
                       ("train_failure_frac", "training episodes failed"),
                       ("success_vs_current", "eval vs current adversary"),
                       ("success_vs_leaderboard_min", "eval vs strongest leaderboard adversary"),
                       ("timeout_vs_current", "eval timeouts vs current adversary")):
        pts = [(s, r[key]) for s, r in zip(steps, recs) if r.get(key) is not None]
        if pts:
            axs[2].plot(*zip(*pts), label=label)
    axs[2].set_title("episode outcomes")
    axs[2].legend()
    for ax in axs:
        ax.set_xlabel("gradient steps")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, png, dpi=100)
