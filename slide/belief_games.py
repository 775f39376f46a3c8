"""Belief-space reach-avoid games (paper Eq. 5): Marginal-RA and SLIDE.

The extended state x_e = (x, b_R): the 24-D physical observation plus the 15-D belief (per GMM
mode, the predicted human end effector at the horizon end and the mode weight), recomputed from
the behaviour predictor at every step of every environment in one batched call. The adversary's
admissible box per state is the predictor's inferred control bound (Eq. 3-4): the marginal
predictor's for Marginal-RA; the CBP's, conditioned on the nominal robot plan toward the closest
object, for SLIDE. The game state carries the 1 s end-effector history the predictor reads:
columns 0-7 the joint state, then 10 robot and 10 human end-effector positions (oldest first).
"""

from __future__ import annotations

import os
import time
import weakref
from pathlib import Path

import torch

from .casadi_batch import compile_allowed
from .config import SceneConfig
from .games import ArmGame, ResetConfig
from .nominal import NominalPlan
from .predictors import BehaviorPredictor, make_features
from .scene import OBS_DIM, STATE_DIM

Tensor = torch.Tensor
PREDICTOR_FOR = {"marginal-ra": "marginal", "slide": "cbp"}
BELIEF_DIM = 15


def plan_substeps(config: SceneConfig) -> int:
    """RK4 substeps of the 2 s nominal plan in training loops. End-effector error against the
    scene's 8 on 512 training resets (mean / max): speed-limited scene, 4 substeps 0.35 / 7 mm
    (2: 1.1 / 24 mm; the speed limit bends the path where a coarse step cannot place it); viscous
    drives, 6 substeps 0.006 / 0.35 mm (5: 0.1 / 11 mm; 4: 3 / 181 mm, RK4 near its stability
    edge, h·b·λ_max(M⁻¹) ≈ 3.1)."""
    return 6 if any(config.robot.joint_friction) else 4


class BeliefGame(ArmGame):
    """The arm game on the extended state, the adversary boxed by a predictor's inferred bound."""

    obs_dim = OBS_DIM + BELIEF_DIM

    def __init__(
        self,
        predictor: BehaviorPredictor,
        scene_config: SceneConfig = SceneConfig(),
        reset: ResetConfig = ResetConfig(),
        jit: bool = False,
        failure_buffer: float = 0.0,
    ):
        """`jit` compiles the scene step and the nominal plan to C (training); without it the plan is
        compiled once a batch of many trials needs it (`NominalPlan`'s "auto": deployment's closed
        loops), unless SLIDE_NO_COMPILE=1."""
        super().__init__(scene_config, reset, failure_buffer, jit)
        self.predictor = predictor.eval().requires_grad_(False)
        self.hist = predictor.config.history_steps
        self.plan_steps = predictor.config.plan_steps
        # the 2 s plan was most of a SLIDE step's cost in torch
        self.plan_substeps = plan_substeps(scene_config)
        plan_jit = jit or ("auto" if compile_allowed() else False)
        self._plan = NominalPlan(self.scene, self.plan_steps, self.plan_substeps, jit=plan_jit)
        self.conditional = predictor.config.kind == "cbp"
        # deployment's closed loops (`slide.deploy.GameTracker`) set this: a trial that has ended keeps
        # its joint state, and its plan is the last one (the plan is a function of the row alone)
        self.reuse_plans = False
        self._last_plan: tuple[Tensor, Tensor] | None = None
        self._cache: tuple | None = None
        self.timers = {"plan": 0.0, "predictor": 0.0}  # cumulative seconds, read by the solver

    @classmethod
    def for_method(
        cls,
        method: str,
        directory: str | os.PathLike | None = None,
        jit: bool = False,
        scene_config: SceneConfig = SceneConfig(),
        failure_buffer: float = 0.0,
    ) -> BeliefGame:
        """The method's belief game on `scene_config`, with that scene's predictor from `directory`
        (default: the shipped predictors, `slide.paths.predictors_dir()`)."""
        from .paths import predictors_dir
        from .predictor_io import load_predictor

        directory = predictors_dir() if directory is None else directory

        kind = PREDICTOR_FOR[method]
        game = ArmGame(scene_config)  # for the scene the checkpoint is checked against
        predictor = load_predictor(Path(directory) / f"{kind}.pt", game.scene, kind)
        return cls(predictor, scene_config, jit=jit, failure_buffer=failure_buffer)

    def config_dict(self) -> dict:
        return super().config_dict() | {
            "predictor": self.predictor.config.to_dict(),
            "plan_substeps": self.plan_substeps,
        }

    # --- state layout ---
    def _with_history(self, x: Tensor, robot_hist: Tensor, human_hist: Tensor) -> Tensor:
        return torch.cat([x, robot_hist.flatten(1), human_hist.flatten(1)], dim=1)

    def _split(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        h = self.hist
        x = state[:, :STATE_DIM]
        rh = state[:, STATE_DIM : STATE_DIM + 2 * h].view(-1, h, 2)
        hh = state[:, STATE_DIM + 2 * h :].view(-1, h, 2)
        return x, rh, hh

    def _fresh(self, x: Tensor) -> Tensor:
        """History for arms that have been still: the current positions repeated (as in the data)."""
        r, h = self.end_effectors(x)
        return self._with_history(x, r[:, None].repeat(1, self.hist, 1), h[:, None].repeat(1, self.hist, 1))

    def _push(self, state: Tensor, x_next: Tensor) -> Tensor:
        _, rh, hh = self._split(state)
        r, h = self.end_effectors(x_next)
        return self._with_history(x_next, torch.cat([rh[:, 1:], r[:, None]], 1), torch.cat([hh[:, 1:], h[:, None]], 1))

    # --- game protocol ---
    def reset(self, n: int, generator: torch.Generator) -> Tensor:
        return self._fresh(super().reset(n, generator))

    def step(self, state: Tensor, u_robot: Tensor, u_adv: Tensor) -> Tensor:
        return self._push(state, super().step(state[:, :STATE_DIM], u_robot, u_adv))

    def track(self, state: Tensor | None, x: Tensor) -> Tensor:
        return self._fresh(x) if state is None else self._push(state, x)

    def features(self, state: Tensor) -> Tensor:
        x, rh, hh = self._split(state)
        t = time.perf_counter()
        plan = self.plan(x) if self.conditional else None
        self.timers["plan"] += time.perf_counter() - t
        return make_features(rh, hh, self.scene.objects, self.scene.object_classes, plan)

    def plan(self, x: Tensor) -> Tensor:
        """The nominal 2 s plan to the closest object, cheaply integrated. Rows where the coarse
        integration diverged (it did before the scene had joint speed limits, with the forearm
        spinning at tens of rad/s under random exploration torques) hold the current end
        effector instead, so no NaN can reach the replay buffer."""
        plan = self._plan_moved(x)
        bad = ~torch.isfinite(plan).flatten(1).all(1)
        if bad.any():
            plan[bad] = self.scene.end_effectors(x[bad])[0][:, None].expand(-1, self.plan_steps, -1).to(plan.dtype)
        return plan

    def _plan_moved(self, x: Tensor) -> Tensor:
        """The raw plan of x. With `reuse_plans`, the rows whose joint state is bitwise the last call's
        keep that call's plan and only the others are planned: the mapped plan computes each row on its
        own (`safefilters.casadi_map`), so the numbers are those of planning every row."""
        last, self._last_plan = self._last_plan, None
        if not self.reuse_plans or last is None or last[0].shape != x.shape:
            plan = self._plan(x)
        else:
            moved = ((x != last[0]) | (torch.signbit(x) != torch.signbit(last[0]))).any(1)  # NaN != NaN: moved
            plan = last[1].clone()
            if moved.any():
                plan[moved] = self._plan(x[moved])
        if self.reuse_plans:
            self._last_plan = (x.clone(), plan.clone())
        return plan

    @torch.no_grad()
    def _predict(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(belief (n, 15), bound low, bound high), computed once per state tensor."""
        # the same tensor object, unmodified (a weak reference cannot be fooled by a reused id)
        hit = self._cache is not None and self._cache[0]() is state and self._cache[1] == state._version
        if not hit:
            feats = self.features(state)
            t = time.perf_counter()
            belief, lo, hi = self.predictor.belief_and_bound(
                feats, self.scene.human_low.float(), self.scene.human_high.float()
            )
            self.timers["predictor"] += time.perf_counter() - t
            self._cache = (weakref.ref(state), state._version, belief, lo, hi)
        assert self._cache is not None  # a hit is a filled cache
        return self._cache[2:]

    def observe(self, state: Tensor) -> Tensor:
        belief, _, _ = self._predict(state)
        return torch.cat([super().observe(state), belief.float()], dim=1)

    def adversary_box(self, state: Tensor) -> tuple[Tensor, Tensor]:
        _, lo, hi = self._predict(state)
        return lo.float(), hi.float()
