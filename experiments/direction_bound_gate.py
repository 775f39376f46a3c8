"""Does a bound on where the human goes, not how hard it pushes, stop an intercepting human? Gate G3
of `contested_gate.py` for `slide-ee-tube` (registered in docs/research-log.md, 2026-12-23): a
position tube on the CBP's predicted human end effector, beside the held-out coverage of that tube.

The tube at a prediction time t0: per kept mode m (weight >= epsilon, the likeliest always, as Eq. 4)
the boxes |p_k - mu_{m,k}| <= z * sigma_{m,k} (x and y) at t0 + k, k = 1..H; the human must stay in
one mode's tube for the whole horizon (a mode is dropped once its end effector leaves it), and the
prediction is held for its horizon (re-made every H steps). z comes from split conformal on the
tube's score (`tube_scores`: the smallest z whose tube holds a point's whole next second of motion).

    python experiments/direction_bound_gate.py --predictors runs/h6/predictors --out experiments/results/direction_bound
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from contested_gate import g3_passes, intercept_collisions  # noqa: E402

from comparisons.evaluate import Trials  # noqa: E402
from safefilters.interface import check_number  # noqa: E402
from safefilters.qp_exact import solve_relaxed_2d  # noqa: E402
from slide.conformal import conformal_quantile, kept_modes  # noqa: E402
from slide.scene import Scene  # noqa: E402

__all__ = [
    "TubeConfig",
    "HeldTube",
    "tube_scores",
    "position_mixture",
    "linearised_next_ee",
    "tube_rows",
    "g3_tube",
    "coverage",
]

Tensor = torch.Tensor
INSIDE_TOL = 1e-6  # m: an end effector this close to a tube's box counts as inside (rounding of the step)


@dataclass(frozen=True)
class TubeConfig:
    """The tube's settings; the defaults are the registered ones."""

    alpha: float = 0.1  # miscoverage the conformal z is calibrated to
    delta: float = 0.05  # training-conditional level of that z
    epsilon: float = 0.05  # mode weight threshold (Eq. 4's)
    newton_iters: int = 3  # linearise, solve, re-linearise at the answer (twice): ~1e-9 m off the tube's box
    fd_step: float = 1e-3  # N·m: finite-difference step of the next end effector in the torque

    def __post_init__(self):
        for name in ("alpha", "delta"):
            check_number(f"TubeConfig.{name}", getattr(self, name), low=0.0, strict_low=True, high=1.0 - 1e-12)
        check_number("TubeConfig.epsilon", self.epsilon, low=0.0, strict_low=True, high=1.0)
        check_number("TubeConfig.fd_step", self.fd_step, low=0.0, strict_low=True)
        if not (
            isinstance(self.newton_iters, int) and not isinstance(self.newton_iters, bool) and self.newton_iters >= 1
        ):
            raise ValueError(f"TubeConfig.newton_iters must be an integer >= 1, got {self.newton_iters!r}")


def tube_scores(logits: Tensor, mean: Tensor, std: Tensor, positions: Tensor, epsilon: float) -> Tensor:
    """s (P,): the smallest z >= 0 at which some kept mode's tube (mean, std (P, M, H, 2)) holds every
    position of `positions` (P, H, 2): min over kept modes of max over steps and coordinates |p - mu|/sigma."""
    if mean.shape != std.shape or mean.shape[0] != positions.shape[0] or mean.shape[2:] != positions.shape[1:]:
        raise ValueError(f"mixture {tuple(mean.shape)} and positions {tuple(positions.shape)} do not match")
    per_mode = ((positions[:, None] - mean).abs() / std).flatten(2).amax(-1)  # (P, M)
    inf = torch.tensor(float("inf"), dtype=per_mode.dtype)
    return torch.where(kept_modes(logits, epsilon), per_mode, inf).amin(-1)


@torch.no_grad()
def position_mixture(model, features: Tensor, chunk: int = 8192) -> tuple[Tensor, Tensor, Tensor]:
    """(logits (P, M), position mean, position std (P, M, H, 2)), world metres, in chunks (memory)."""
    outs = [model.predict(features[i : i + chunk]) for i in range(0, features.shape[0], chunk)]
    return (
        torch.cat([g.logits for g in outs]),
        torch.cat([g.positions for g in outs]).double(),
        torch.cat([g.std[..., :2] for g in outs]).double(),
    )


def linearised_next_ee(scene: Scene, x: Tensor, u_r: Tensor, u_h: Tensor, step: float) -> tuple[Tensor, Tensor]:
    """The human's next end effector e0 (B, 2) under torque u_h (B, 2) and its Jacobian in the torque
    J (B, 2, 2), by one-sided differences taken toward the box's inside (the step clips the torque)."""
    e0 = scene.end_effectors(scene.step(x, u_r, u_h))[1]
    cols = []
    for j in range(2):
        d = torch.where(u_h[:, j] > 0, -step, step)
        u = u_h.clone()
        u[:, j] += d
        cols.append((scene.end_effectors(scene.step(x, u_r, u))[1] - e0) / d[:, None])
    return e0, torch.stack(cols, -1)


def tube_rows(jac: Tensor, e0: Tensor, u0: Tensor, lo: Tensor, hi: Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Half-planes g·u <= h (B, 4, 2), (B, 4) of lo <= e0 + J (u - u0) <= hi (positions (B, 2))."""
    c = e0 - (jac @ u0[..., None])[..., 0]  # e(u) = c + J u
    g = torch.cat([jac, -jac], 1)
    h = torch.cat([hi - c, c - lo], 1)
    return g.numpy(), h.numpy()


class HeldTube:
    """The `restrict` of `contested_gate.intercept_collisions`: the nearest torque (Euclidean, N·m, in
    the box) whose next end effector lies in a kept mode's tube, the tube held for the horizon.

    Counts, over active rows: steps, steps the torque had to change, steps whose next end effector left
    every kept tube (the human could not stay inside), and predictions made."""

    def __init__(self, game, z: float, config: TubeConfig = TubeConfig()):
        from slide.deploy import GameTracker

        check_number("HeldTube z", z, low=0.0)
        self.game, self.z, self.config = game, float(z), config
        self.tracker = GameTracker(game)
        self.horizon = game.predictor.config.pred_steps
        self.calls = 0
        self.counts = {"steps": 0, "changed": 0, "left_tube": 0, "predictions": 0}

    def _refresh(self) -> None:
        feats = self.game.features(self.tracker.state)
        g = self.game.predictor.predict(feats)
        self.mean, self.std = g.positions.double(), g.std[..., :2].double()
        self.alive = kept_modes(g.logits, self.config.epsilon)
        self.counts["predictions"] += 1

    def _boxes(self, k: int) -> tuple[Tensor, Tensor]:
        """Step k's boxes (B, M, 2) x 2 of every mode."""
        m, s = self.mean[:, :, k], self.std[:, :, k]
        return m - self.z * s, m + self.z * s

    def _inside(self, ee: Tensor, k: int) -> Tensor:
        lo, hi = self._boxes(k)
        e = ee[:, None]
        return ((e >= lo - INSIDE_TOL) & (e <= hi + INSIDE_TOL)).all(-1)  # (B, M)

    def _drop_left_modes(self, ee: Tensor, k: int) -> None:
        """Keep the modes whose step-k box holds the end effector; where none does, the nearest one."""
        lo, hi = self._boxes(k)
        gap = (torch.clamp(lo - ee[:, None], min=0) + torch.clamp(ee[:, None] - hi, min=0)).amax(-1)
        gap = torch.where(self.alive, gap, torch.tensor(float("inf"), dtype=gap.dtype))
        nearest = torch.nn.functional.one_hot(gap.argmin(-1), gap.shape[1]).bool()
        inside = self.alive & (gap <= INSIDE_TOL)
        self.alive = torch.where(inside.any(-1, keepdim=True), inside, nearest)

    def _project(self, x: Tensor, u_r: Tensor, u_int: Tensor, k: int, rows: Tensor) -> Tensor:
        """The projected torques of the rows `rows` (bool (B,)) of the batch."""
        c, scene = self.config, self.game.scene
        x, u_r, u_int, alive = x[rows], u_r[rows], u_int[rows], self.alive[rows]
        n, modes = u_int.shape[0], alive.shape[1]
        low, high = scene.human_low.double().numpy(), scene.human_high.double().numpy()
        lo, hi = (b[rows].flatten(0, 1) for b in self._boxes(k))
        u = u_int
        for _ in range(c.newton_iters):
            e0, jac = linearised_next_ee(scene, x, u_r, u, c.fd_step)
            rep = lambda t: t.repeat_interleave(modes, 0)  # noqa: E731  (B, ...) -> (B * M, ...)
            g, h = tube_rows(rep(jac), rep(e0), rep(u), lo, hi)
            cand, viol = solve_relaxed_2d(np.eye(2), rep(u_int).numpy(), g, h, np.ones(h.shape, bool), low, high)
            cand, viol = torch.as_tensor(cand).view(n, modes, 2), torch.as_tensor(viol).view(n, modes)
            dist = (cand - u_int[:, None]).norm(dim=-1)
            # least violation first (metres outside the box; zero within rounding), then nearest to the intent
            key = torch.where(viol.clamp(min=0) <= 1e-9, dist, 1e3 + 1e3 * viol)
            key = torch.where(alive, key, torch.tensor(float("inf"), dtype=key.dtype))
            u = cand[torch.arange(n), key.argmin(-1)]
        return u

    def __call__(self, x: Tensor, u_r: Tensor, u_h: Tensor, active: Tensor) -> Tensor:
        self.tracker.update(x)
        k = self.calls % self.horizon
        if k == 0:
            self._refresh()
        else:
            self._drop_left_modes(self.game.scene.end_effectors(x)[1], k - 1)
        self.calls += 1
        u = u_h.double().clone()  # finished trials keep theirs (their state no longer moves)
        if active.any():
            u[active] = self._project(x, u_r.double(), u_h.double(), k, active)
        if not torch.isfinite(u).all():
            raise FloatingPointError("the tube's projection returned a non-finite torque")
        ee_next = self.game.scene.end_effectors(self.game.scene.step(x, u_r, u))[1]
        left = ~(self._inside(ee_next, k) & self.alive).any(-1)
        self.counts["steps"] += int(active.sum())
        self.counts["changed"] += int(((u - u_h).abs().amax(-1) > 1e-6)[active].sum())
        self.counts["left_tube"] += int(left[active].sum())
        return u


def g3_tube(scene: Scene, batch: Trials, game, z: float, config: TubeConfig = TubeConfig()) -> dict:
    """The intercepting human against the direct reach inside the held tube at `z`, with its counts."""
    tube = HeldTube(game, z, config)
    res = intercept_collisions(scene, batch, restrict=tube)
    steps = max(tube.counts["steps"], 1)
    return res | {
        "z": z,
        "active_steps": tube.counts["steps"],
        "changed_share": tube.counts["changed"] / steps,
        "left_tube_share": tube.counts["left_tube"] / steps,
        "predictions": tube.counts["predictions"],
    }


@torch.no_grad()
def coverage(model, examples: dict, z: float, epsilon: float) -> dict:
    """Share of `examples`' points (from `slide.predictors.dataset_examples`) whose real next-second
    end-effector path lies in the tube at `z`, and the tube's mean half-width (m) at the first and last
    step, over kept modes."""
    logits, mean, std = position_mixture(model, examples["features"])
    now = model.current_human_ee(examples["features"]).double()
    real = examples["targets"][..., :2].double() + now[:, None]  # targets are relative to the end effector at t
    s = tube_scores(logits, mean, std, real, epsilon)
    keep = kept_modes(logits, epsilon)[..., None]
    half = (z * std).mean(-1)  # (P, M, H)
    width = [float(half[..., k][keep[..., 0]].mean()) for k in (0, -1)]
    return {"z": z, "points": int(s.numel()), "coverage": float((s <= z).double().mean()), "half_width_m": width}


def calibration_and_tests(scene: Scene, model, config: TubeConfig, seed: int = 101) -> tuple[dict, dict]:
    """The calibration examples (2000 trajectories at `seed`, one point each) and test examples (500 per
    human at seed + 10, + 20, + 30), generated like the predictor's own training data."""
    from slide.conformal import one_point_per_trajectory
    from slide.data import DataConfig, generate_interactions
    from slide.humans import HUMAN_KINDS
    from slide.predictors import dataset_examples

    trained = model.meta.get("data_config", {})
    like = dict(
        robot_goal_hazard=float(trained.get("robot_goal_hazard", DataConfig.robot_goal_hazard)),
        robot_mix=tuple((str(n), float(w)) for n, w in trained.get("robot_mix", DataConfig.robot_mix)),
    )
    cal = generate_interactions(scene, DataConfig(trajectories=2000, seed=seed, **like))
    tests = {
        h: dataset_examples(
            generate_interactions(scene, DataConfig(trajectories=500, seed=seed + 10 * (i + 1), human_kind=h, **like)),
            model.config,
        )
        for i, h in enumerate(HUMAN_KINDS)
    }
    return one_point_per_trajectory(cal, model, seed), tests


def run(predictors: str, scene_name: str, trials: int, seed: int, config: TubeConfig = TubeConfig()) -> dict:
    """Calibrate z, measure coverage on held-out data, then G3 with the tube (and the references)."""
    from slide.belief_games import BeliefGame
    from slide.config import scene_config
    from slide.predictor_io import load_predictor

    scene = Scene(scene_config(scene_name))
    model = load_predictor(Path(predictors) / "cbp.pt", scene, "cbp")
    t0 = time.perf_counter()
    cal, tests = calibration_and_tests(scene, model, config)
    logits, mean, std = position_mixture(model, cal["features"])
    real = cal["targets"][..., :2].double() + model.current_human_ee(cal["features"]).double()[:, None]
    z = conformal_quantile(tube_scores(logits, mean, std, real, config.epsilon), config.alpha, config.delta)
    if not math.isfinite(z):
        raise ValueError("the conformal z is infinite: too few calibration points for this alpha")
    rec = {"z_calibrated": z, "coverage": {}, "coverage_at_prediction_times": {}, "coverage_z2": {}}
    horizon = model.config.pred_steps
    for h, ex in tests.items():
        at = {k: v[ex["step"] % horizon == 0] for k, v in ex.items()}  # the held tube's prediction times
        rec["coverage"][h] = coverage(model, ex, z, config.epsilon)
        rec["coverage_at_prediction_times"][h] = coverage(model, at, z, config.epsilon)
        rec["coverage_z2"][h] = coverage(model, ex, 2.0, config.epsilon)
    rec["coverage_wall_s"] = round(time.perf_counter() - t0, 1)
    t1 = time.perf_counter()
    batch = Trials.sample(scene, trials, seed)
    game = BeliefGame.for_method("slide", predictors, scene_config=scene.config)
    rec["full_box"] = intercept_collisions(scene, batch)
    rec["cbp_torque_bound"] = intercept_collisions(scene, batch, game)
    rec["tube"] = g3_tube(scene, batch, game, z, config)
    rec["tube_z2"] = g3_tube(scene, batch, game, 2.0, config)
    rec["g3_wall_s"] = round(time.perf_counter() - t1, 1)
    f = rec["full_box"]["collision_rate"]
    rec["G3_tube"] = g3_passes(f, rec["tube"]["collision_rate"])
    rec["coverage_rule"] = bool(
        min(rec[k]["influenceable"]["coverage"] for k in ("coverage", "coverage_at_prediction_times"))
        >= 1 - config.alpha
    )
    rec["passes"] = bool(rec["G3_tube"] and rec["coverage_rule"])
    return rec


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictors", required=True, help="the scene's predictors folder (cbp.pt)")
    ap.add_argument("--scene", default="contested-wide-near")
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1, help="the G3 trials' seed (the calibration data use 101-131)")
    ap.add_argument("--out", default=None, help="folder for direction_bound.json")
    a = ap.parse_args(argv)
    if not (Path(a.predictors) / "cbp.pt").is_file():
        raise SystemExit(f"--predictors {a.predictors}: no cbp.pt there")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    rec = {"command": "python experiments/direction_bound_gate.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    rec |= {"scene": a.scene, "trials": a.trials, "seed": a.seed, "config": TubeConfig().__dict__}
    rec |= run(a.predictors, a.scene, a.trials, a.seed)
    rec["wall_time_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(rec, indent=1))
    if a.out:
        from slide.io import atomic_write_text

        Path(a.out).mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(a.out) / "direction_bound.json", json.dumps(rec, indent=2) + "\n")
        print(f"wrote {Path(a.out) / 'direction_bound.json'}")
    return rec


if __name__ == "__main__":
    main()
