"""`slide train-policy`: train Robust-RA, Marginal-RA or SLIDE and ship the checkpoint."""
from __future__ import annotations

import argparse
import shlex

from .cmd_predictors import scene_arg


# The flags that override a SolverConfig field (argparse dest = field name), in the order the recorded
# command lists them; each starts a new run. A switch (store_true) left off sets nothing.
SOLVER_FLAGS: dict[str, dict] = {
    "seed": dict(type=int, help="solver seed (networks, actions, resets); default: the method's config, 0"),
    "failure_penalty": dict(type=float, metavar="P",
                            help="raise a collision's terminal value by P (SolverConfig.failure_penalty; "
                                 "default the method's)"),
    "propagate_failure": dict(action="store_true",
                              help="let a collision's penalty propagate back through states the robot cannot win "
                                   "(SolverConfig.propagate_failure; differs from the paper's Eq. 6 only there)"),
    "gamma_end": dict(type=float, metavar="G",
                      help="the discount the schedule anneals to (SolverConfig.gamma_end; default the method's): "
                           "a lower one makes the value prefer reaching sooner"),
    "terminal_margin": dict(type=float, metavar="M",
                            help="push terminal targets M further from zero (SolverConfig.terminal_margin; default "
                                 "the method's): a larger one makes finishing a reach worth more than hovering"),
    "deterministic_robot_target": dict(action="store_true",
                                       help="bootstrap the critic on the robot actor's mean (the deployed policy) "
                                            "instead of a sample (SolverConfig.deterministic_robot_target)"),
    "mean_action_share": dict(type=float, metavar="S",
                              help="the share of training environments in which the robot plays its actor's mean, "
                                   "the deployed policy (SolverConfig.mean_action_share; default the method's, 0)"),
    "mean_rows_n_step": dict(type=int, metavar="N",
                             help="critic targets of the mean-acting environments' transitions follow their own "
                                  "next N steps before bootstrapping (SolverConfig.mean_rows_n_step; default 1)"),
    "margin_shaping": dict(type=float, metavar="C",
                           help="the backup sees the margins through sign(m) C log(1 + |m|/C): the same reach-avoid "
                                "sets, with far states compressed (SolverConfig.margin_shaping, metres; default 0, off)"),
    "greedy_actor_weight": dict(type=float, metavar="W",
                                help="also pull the robot actor's mean toward the critic's lowest-Q torque on a grid "
                                     "where that beats the mean (SolverConfig.greedy_actor_weight; default 0, off)"),
    "select_robot": dict(action="store_true",
                         help="export the robot snapshot (one per robot block, and the final one) that does best "
                              "in paired game rollouts against the final adversaries (SolverConfig.select_robot)"),
    "average_robot": dict(type=int, metavar="K",
                          help="export the weight average of the last K robot snapshots, the final robot included "
                               "(SolverConfig.average_robot; with --resume --export-only, of a run that kept them; "
                               "there 0 exports the final robot)"),
    "ema_robot": dict(type=float, metavar="R",
                      help="keep an exponential moving average of the robot's weights through the alternating "
                           "phase, moved R toward the robot per actor step (SolverConfig.ema_robot; 0.001 = a "
                           "mean age of one robot block); training is unchanged"),
    "ema_robot_acts": dict(action="store_true",
                           help="the robot's weight EMA also plays the mean-acting environments and the "
                                "critic target's next action (SolverConfig.ema_robot_acts; needs --ema-robot; "
                                "changes training)"),
    "deploy_ema": dict(action="store_true",
                       help="export the robot's weight EMA (SolverConfig.deploy_ema; needs --ema-robot, or "
                            "--resume --export-only of a run trained with it)"),
}
SOLVER_OVERRIDES = tuple(SOLVER_FLAGS)
SOLVER_SWITCHES = tuple(f for f, kw in SOLVER_FLAGS.items() if kw.get("action") == "store_true")


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", required=True, help="robust-ra | marginal-ra | slide")
    p.add_argument("--run-dir", default=None, help="training state, log and curve (default runs/<method>)")
    p.add_argument("--out", default=None, help="shipped checkpoint folder (default paper_results/checkpoints/<method>)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its checkpoint")
    p.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test")
    for field, kw in SOLVER_FLAGS.items():
        p.add_argument(_flag(field), **({} if kw.get("action") else {"default": None}), **kw)
    p.add_argument("--failure-buffer", type=float, default=0.0, metavar="M",
                   help="train with arms closer than M metres counted as a collision (evaluation unchanged)")
    p.add_argument("--predictors", default=None, metavar="DIR",
                   help="the scene's trained predictors (marginal-ra, slide; default paper_results/checkpoints/predictors)")
    scene_arg(p)
    p.add_argument("--export-only", action="store_true",
                   help="with --resume: export the run's last checkpoint without training further")
    p.add_argument("--extend", type=int, default=0, metavar="STEPS",
                   help="with --resume: lengthen the alternating phase by STEPS gradient steps")


def _flag(field: str) -> str:
    return "--" + field.replace("_", "-")


def _solver_changes(a: argparse.Namespace) -> dict:
    """The SolverConfig fields the command line sets (a switch left off sets nothing)."""
    values = {f: getattr(a, f) for f in SOLVER_OVERRIDES}
    for f in SOLVER_SWITCHES:
        values[f] = values[f] or None
    return {f: v for f, v in values.items() if v is not None}


def _command(a: argparse.Namespace) -> str:
    """The train-policy command line that reproduces this run, rebuilt from its arguments."""
    from slide.config import DEFAULT_SCENE

    parts = ["slide", "train-policy", "--method", a.method]
    valued = [f for f in SOLVER_OVERRIDES if f not in SOLVER_SWITCHES]
    for flag, value in (("--run-dir", a.run_dir), ("--out", a.out),
                        *((_flag(f), getattr(a, f)) for f in valued), ("--predictors", a.predictors)):
        if value is not None:
            parts += [flag, str(value)]
    parts += [flag for flag, on in (("--resume", a.resume), ("--quick", a.quick), ("--export-only", a.export_only),
                                    *((_flag(f), getattr(a, f)) for f in SOLVER_SWITCHES)) if on]
    if a.extend:
        parts += ["--extend", str(a.extend)]
    if a.failure_buffer:
        parts += ["--failure-buffer", str(a.failure_buffer)]
    if a.scene != DEFAULT_SCENE:
        parts += ["--scene", a.scene]
    return " ".join(shlex.quote(p) for p in parts)


def run(a: argparse.Namespace) -> None:
    from dataclasses import replace

    from slide.config import scene_config
    from slide.train_policy import EXPORT_FIELDS, QUICK_SOLVER, SOLVERS, check_method, train_policy

    check_method(a.method)
    changes = _solver_changes(a)
    export_changes = None
    if changes and a.resume:
        if a.export_only and set(changes) <= set(EXPORT_FIELDS):  # they choose the exported robot only:
            # the export command's choice replaces the run's
            changes, export_changes = {}, {"select_robot": False, "average_robot": 0, "deploy_ema": False, **changes}
        else:
            flags = [_flag(f) for f in SOLVER_OVERRIDES if f not in EXPORT_FIELDS]
            raise ValueError(f"{', '.join(flags[:-1])} and {flags[-1]} start a new run; a resumed run keeps "
                             f"its own config (only {' and '.join(map(_flag, EXPORT_FIELDS))} may change, "
                             "with --export-only)")
    config = replace(QUICK_SOLVER if a.quick else SOLVERS[a.method], **changes) if changes else None
    command = _command(a)
    if a.export_only and not a.resume:
        raise ValueError("--export-only needs --resume (it exports an existing run)")
    meta = train_policy(a.method, a.run_dir, a.out, resume=a.resume, quick=a.quick, command=command, config=config,
                        export_only=a.export_only, extend=a.extend, failure_buffer=a.failure_buffer,
                        scene_config=scene_config(a.scene), predictor_dir=a.predictors, export_changes=export_changes)
    print(f"{a.method}: {meta['grad_steps']} gradient steps, {meta['env_steps']} env steps, "
          f"{meta['wall_time_s']:.0f} s; exported to {a.out or 'paper_results/checkpoints/' + a.method}")
