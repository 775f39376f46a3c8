"""Every method of the paper as an interchangeable robot controller on the shared scene.

A method is a name and a factory `(scene) -> controller`; a controller maps a numpy state batch
(B, 8) to robot torques (B, 2) and may have `reset(batch)` and a `last_report` (filters).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from slide.nominal import NominalController
from slide.scene import Scene

MethodFactory = Callable[..., object]  # (scene, policy_dir=None) -> controller


def _nosafety(scene: Scene, policy_dir=None):
    return NominalController(scene)


def _ssa(scene: Scene, policy_dir=None):
    from safefilters.interface import Filtered
    from safefilters.ssa import SSAConfig, SSAFilter

    c = scene.config  # the human arm is the obstacle, its measured state in columns 4:8
    return Filtered(
        NominalController(scene),
        SSAFilter(c.robot, c.human, SSAConfig(index_backend="torch"), (0, 1, 2, 3), (4, 5, 6, 7)),
    )


# The paper's SSA (Sec. VI: "a naive version of SSA ... does not always respect the system's control
# limits"): the index of Liu & Tomizuka's Safe Set Algorithm, phi = d_min^2 - d^2 - k d_dot with
# phi_dot <= -eta where phi >= 0, set once by hand from the scene's scale, not searched: d_min = 0.1 m
# (a hand's width between the arms' surfaces), k = 2 d_min x 1 s = 0.2 m.s (phi turns positive about a
# second before an approach at constant speed closes d_min), eta = d_min^2 / 1 s = 0.01 m^2/s (an unsafe
# phi is brought back within about a second). Its QP sees no torque limits (an effectively unbounded
# robot box); the answer is clipped to the real box afterwards by an ActuatorBoxFilter, which reports
# the clip. The tuned, box-aware `ssa` is the better filter.
SSA_PAPER: dict[str, Any] = dict(d_min=0.1, k=0.2, eta=0.01)


def _ssa_paper(scene: Scene, policy_dir=None):
    from dataclasses import replace

    from safefilters.interface import ActuatorBoxFilter, Filtered, chain
    from safefilters.ssa import SSAConfig, SSAFilter

    c = scene.config
    unbounded = replace(c.robot, torque_limit=(1e6, 1e6))
    ssa = SSAFilter(unbounded, c.human, SSAConfig(**SSA_PAPER, index_backend="torch"), (0, 1, 2, 3), (4, 5, 6, 7))
    box = ActuatorBoxFilter(
        -np.asarray(c.robot.torque_limit, dtype=float), np.asarray(c.robot.torque_limit, dtype=float)
    )
    return Filtered(NominalController(scene), chain(ssa, box))


# CBF-QP and HOCBF on the capsule pairs (safefilters.systems.arm_pair), in the robot's torque box,
# nominal as for `ssa`. CBF: h = -phi of the tuned SSA's index (its d_min and k), phi_dot <= -alpha phi.
# HOCBF: h = d - (d_min + both radii) per pair, d_ddot + (a1 + a2) d_dot + a1 a2 h >= 0. The gains were
# chosen on evaluation seeds 1 and 2 (200 trials each, influenceable human; never seed 0, Table I's) among
# alpha in {0.5, 1, 2, 5} and (a1, a2) in {(1, 1), (2, 2), (4, 4), (2, 8)}: no collision on either seed
# first, then the highest completion rate. Larger gains finish sooner but time out more and collide.
CBF_ARM = dict(d_min=0.05, k=0.05, alpha=0.5)
HOCBF_ARM = dict(d_min=0.05, alpha1=1.0, alpha2=1.0)


def _cbf(scene: Scene, policy_dir=None):
    from safefilters.cbf import CBFConfig, CBFFilter
    from safefilters.interface import Filtered
    from safefilters.systems import ArmIndexBarrier

    c, g = scene.config, CBF_ARM
    barrier = ArmIndexBarrier(c.robot, c.human, g["d_min"], g["k"], backend="torch")
    return Filtered(
        NominalController(scene),
        CBFFilter(barrier, c.robot.torque_low, c.robot.torque_high, CBFConfig(alpha=g["alpha"])),
    )


def _hocbf(scene: Scene, policy_dir=None):
    from safefilters.cbf import HOCBFConfig, HOCBFFilter
    from safefilters.interface import Filtered
    from safefilters.systems import ArmDistanceBarrier

    c, g = scene.config, HOCBF_ARM
    barrier = ArmDistanceBarrier(c.robot, c.human, g["d_min"], backend="torch")
    config = HOCBFConfig(alpha1=g["alpha1"], alpha2=g["alpha2"])
    return Filtered(NominalController(scene), HOCBFFilter(barrier, c.robot.torque_low, c.robot.torque_high, config))


def _mpsf(scene: Scene, policy_dir=None):
    """The predictive safety filter (safefilters.mpsf) on NoSafety: the human arm a moving obstacle at its
    measured joint velocity over the horizon, capsule clearances kept with a margin, the robot at rest at the end
    (safefilters.mpsf_models.arm_model; horizon, margin and solver settings in ARM_MPSF_CONFIG)."""
    from safefilters.interface import Filtered
    from safefilters.mpsf import PredictiveSafetyFilter
    from safefilters.mpsf_models import ARM_MPSF_CONFIG, ARM_MPSF_SUBSTEPS, arm_model
    from slide.casadi_batch import build_function

    c = scene.config
    model = arm_model(c.robot, c.human, c.dt, ARM_MPSF_SUBSTEPS)
    mpsf = PredictiveSafetyFilter(model, ARM_MPSF_CONFIG, lambda name, i, o: build_function(name, i, o, jit=True)[0])
    return Filtered(NominalController(scene), mpsf)


def _learned(method: str) -> MethodFactory:
    """A shipped reach-avoid policy deployed directly, as in the paper (pi_R*(x_e))."""

    def factory(scene: Scene, policy_dir=None):
        from slide.deploy import policy_controller
        from slide.policy_io import load_policy

        solver, game = load_policy(method, policy_dir, scene.config)
        return policy_controller(solver, game)

    return factory


def _shielded(method: str) -> MethodFactory:
    """A shipped reach-avoid policy behind its own rollout shield (slide.deploy.ShieldedPolicyController):
    its torque is kept while a 1 s imagined rollout against its trained adversary, in its own
    admissible box, stays collision-free. An extension of the paper, which deploys pi_R* directly."""

    def factory(scene: Scene, policy_dir=None):
        from slide.deploy import shielded_policy_controller
        from slide.policy_io import load_policy

        solver, game = load_policy(method, policy_dir, scene.config)
        return shielded_policy_controller(solver, game)

    return factory


def _slide_filter(scene: Scene, policy_dir=None):
    """NoSafety wrapped by the SLIDE value filter: nominal torques while SLIDE's value says they are
    safe, at the threshold `slide calibrate-filter` chose (threshold 0 if it has not run).
    `policy_dir` swaps the SLIDE checkpoint (and reads its own filter.json if it has one)."""
    from comparisons.calibrate_filter import FILTER_NAME, load_filter_config
    from safefilters.interface import Filtered
    from slide.deploy import GameTracker, LearnedValueFilter, Tracking
    from slide.policy_io import load_policy

    solver, game = load_policy("slide", policy_dir, scene.config)
    config = load_filter_config(Path(policy_dir) / FILTER_NAME if policy_dir else None)[0]
    tracker = GameTracker(game)
    return Tracking(Filtered(NominalController(scene), LearnedValueFilter(solver, tracker, config)), tracker)


def _slide_hybrid(scene: Scene, policy_dir=None):
    """SLIDE's policy, handing control to Robust-RA's shipped policy while the person's torque
    (inferred from consecutive joint states) leaves SLIDE's inferred bound, and back after clean
    steps (slide.hybrid_deploy). `policy_dir` swaps the SLIDE checkpoint only."""
    from slide.hybrid_deploy import hybrid_controller
    from slide.policy_io import load_policy

    slide_solver, slide_game = load_policy("slide", policy_dir, scene.config)
    robust_solver, robust_game = load_policy("robust-ra", None, scene.config)
    return hybrid_controller(slide_solver, slide_game, robust_solver, robust_game)


# name -> factory; learned methods load their shipped checkpoints when built
METHODS: dict[str, MethodFactory] = {
    "nosafety": _nosafety,
    "ssa": _ssa,
    "ssa-paper": _ssa_paper,
    "cbf": _cbf,
    "hocbf": _hocbf,
    "mpsf": _mpsf,
    "robust-ra": _learned("robust-ra"),
    "marginal-ra": _learned("marginal-ra"),
    "slide": _learned("slide"),
    "slide-filter": _slide_filter,
    "robust-ra-shield": _shielded("robust-ra"),
    "marginal-ra-shield": _shielded("marginal-ra"),
    "slide-shield": _shielded("slide"),
    "slide-hybrid": _slide_hybrid,
}
# what each learned method needs on disk, and the command that produces it
NEEDS = {
    "robust-ra": ["robust-ra"],
    "marginal-ra": ["marginal-ra"],
    "slide": ["slide"],
    "slide-filter": ["slide"],
    "robust-ra-shield": ["robust-ra"],
    "marginal-ra-shield": ["marginal-ra"],
    "slide-shield": ["slide"],
    "slide-hybrid": ["slide", "robust-ra"],
}
# the display names of the paper
DISPLAY = {
    "nosafety": "NoSafety",
    "ssa": "SSA (tuned)",
    "ssa-paper": "SSA (paper's)",
    "cbf": "CBF-QP",
    "hocbf": "HOCBF",
    "mpsf": "Predictive SF",
    "robust-ra": "Robust-RA",
    "marginal-ra": "Marginal-RA",
    "slide": "SLIDE",
    "slide-filter": "SLIDE filter",
    "robust-ra-shield": "Robust-RA + shield",
    "marginal-ra-shield": "Marginal-RA + shield",
    "slide-shield": "SLIDE + shield",
    "slide-hybrid": "SLIDE-hybrid",
}


def parse_methods(spec: str | list[str]) -> list[str]:
    """'nosafety,ssa' -> ['nosafety', 'ssa'], with a clear error for unknown names."""
    names = [s.strip().lower() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not names:
        raise ValueError("no method given; choose from " + ", ".join(METHODS))
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown method {', '.join(map(repr, unknown))}; choose from {', '.join(METHODS)}")
    return names


# Methods whose controller computes each row of a batch from that row alone and keeps nothing between
# calls (the mapped CasADi nominal; the SSA's index and its exact QP, item by item): the closed loop
# asks them for the running trials only (`comparisons.evaluate.RunningRows`), with the whole batch's
# numbers (Table I's 1000 trajectories, every human, are bitwise those of the whole batch). Not the
# learned ones: a network's batched matrix product rounds a row differently at another batch size.
ROWWISE = frozenset({"nosafety", "ssa", "ssa-paper"})


def build(name: str, scene: Scene, policy_dir: str | None = None):
    """The controller of method `name`; `policy_dir` loads a learned method's checkpoint from
    there (e.g. a run's export) instead of paper_results/checkpoints/."""
    name = parse_methods([name])[0]
    if policy_dir is not None and name not in NEEDS:
        raise ValueError(f"{name} has no checkpoint to load: --policy-dir applies to {', '.join(NEEDS)}")
    controller = METHODS[name](scene, policy_dir)
    if name in ROWWISE:
        controller.rowwise = True  # type: ignore[attr-defined]
    return controller


def parse_policy_dirs(specs: list[str] | None) -> dict[str, str]:
    """['robust-ra=runs/x/export', ...] -> {'robust-ra': 'runs/x/export'}, with clear errors."""
    out: dict[str, str] = {}
    for spec in specs or []:
        method, sep, directory = spec.partition("=")
        method = method.strip().lower()
        if not sep or not directory:
            raise ValueError(f"--policy-dir expects METHOD=DIR, got {spec!r}")
        if method not in NEEDS:
            raise ValueError(f"--policy-dir: {method!r} has no checkpoint; choose from {', '.join(NEEDS)}")
        out[method] = directory
    return out


def missing_artifact(name: str) -> str | None:
    """None if `name` (a method, or "predictors") can run from shipped files; else what to run."""
    from slide.paths import policy_dir, predictor_path, where
    from slide.policy_io import train_command

    if name == "predictors":
        from slide.predictor_io import train_command as predictor_command

        for kind in ("marginal", "cbp"):
            path = predictor_path(kind)
            if not path.is_file():
                return f"no {where(path)}; or train it with `{predictor_command(kind, path)}`"
        return None
    needs = NEEDS.get(name, [])
    if any(p in ("marginal-ra", "slide") for p in needs) and missing_artifact("predictors"):
        return missing_artifact("predictors")
    for policy in needs:
        path = policy_dir(policy) / "policy.pt"
        if not path.is_file():
            return (
                f"no {where(path)}; or train it with `{train_command(policy)}` and pass --policy-dir "
                f"{policy}=runs/{policy}/export (or --out {policy_dir(policy)} --overwrite-shipped to replace it)"
            )
    return None
