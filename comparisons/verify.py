"""`slide verify`: post-verification of a learned safe set.

A reach-avoid value claims V(x0) <= 0 => the robot reaches an object without a collision whatever
the admissible human does. This module checks the claim empirically on sampled start states:

1. sample N start states (`Trials.sample`, the evaluation's own distribution) and compute
   V(x0) = Q(x0, π_R(x0), π_A(x0)) with the trained adversary projected into the game's admissible
   box at x0 (`solver.state_value(obs, low, high)`; the inferred bound for the belief games);
2. roll the policy out from every start against its trained adversary inside the game's box
   (the game's own dynamics, belief and box recomputed every step) and against each simulated
   human (influenceable, stubborn, adversarial) in the closed loop;
3. per opponent, the empirical rate at which certified starts (V <= 0) stay safe AND reach within
   the episode (= completion: a collision or a timeout is a failure), with an exact one-sided
   Clopper-Pearson lower 95% confidence bound, and the same for uncertified starts.

The rate speaks for the start distribution sampled here; it is not a proof for every state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import beta

from comparisons.evaluate import Outcomes, Trials, run_closed_loop, scene_margins
from slide.config import scene_config
from slide.deploy import policy_controller
from slide.humans import HUMAN_KINDS
from slide.io import atomic_write_json, atomic_write_text, git_commit, undefined_as_null
from slide.policy_io import check_method, load_policy, make_game
from slide.rollout import rollout
from slide.scene import Scene

OPPONENTS = ("learned adversary", *HUMAN_KINDS)


def clopper_pearson_lower(successes: int, trials: int, confidence: float = 0.95) -> float:
    """Exact one-sided lower confidence bound of a binomial proportion: the p below which
    P(X >= successes | p) < 1 − confidence, i.e. Beta(1 − confidence; k, n − k + 1); 0 when k = 0."""
    for name, v in (("successes", successes), ("trials", trials)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
            raise ValueError(f"{name} must be an integer, got {v!r}")
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {successes} of {trials}")
    if not (isinstance(confidence, float) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be a float in (0, 1), got {confidence!r}")
    if successes == 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, successes, trials - successes + 1))


def rate_record(success: np.ndarray, rows: np.ndarray) -> dict:
    """{'n', 'safe_and_reach', 'rate', 'lower95'} over the selected rows (rate None when n = 0)."""
    n, k = int(rows.sum()), int((success & rows).sum())
    if n == 0:
        return {"n": 0, "safe_and_reach": 0, "rate": None, "lower95": None}
    return {"n": n, "safe_and_reach": k, "rate": k / n, "lower95": clopper_pearson_lower(k, n)}


@torch.no_grad()
def start_values(solver, game, states: torch.Tensor) -> torch.Tensor:
    """V(x0) (B,), the adversary inside the game's admissible box at x0."""
    game_state = game.track(None, states)
    lo, hi = game.adversary_box(game_state)
    return solver.state_value(game.observe(game_state), lo, hi)


@torch.no_grad()
def adversary_rollout(solver, game, states: torch.Tensor, steps: int) -> Outcomes:
    """The policy against its trained adversary (deterministic, projected into the game's box at
    every step), with the closed loop's termination (slide.rollout): a collision (g > 0) ends a trial
    as a failure, reaching an object (l <= 0) first as a success, the time limit as a timeout."""

    def step(k: int, s: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        obs = game.observe(s)
        lo, hi = game.adversary_box(s)
        return game.step(s, solver.robot_policy(obs).double(), solver.adversary_policy(obs, lo, hi).double())

    def margins(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return scene_margins(game.scene)(s[:, :8])

    ep, _ = rollout(game.track(None, states), steps, step, margins)
    zeros = np.zeros(states.shape[0], dtype=int)
    return Outcomes(ep.collision.numpy(), ep.completion.numpy(), ep.end_step.numpy(), zeros)


@dataclass
class Verification:
    """Everything `slide verify` measured for one policy."""

    method: str
    scene: str
    starts: int
    seed: int
    values: np.ndarray  # (N,) V(x0)
    states: np.ndarray  # (N, 8) start states
    outcomes: dict  # opponent -> Outcomes

    def record(self) -> dict:
        cert = self.values <= 0
        out: dict[str, Any] = {
            "method": self.method,
            "scene": self.scene,
            "starts": self.starts,
            "seed": self.seed,
            "certified": int(cert.sum()),
            "certified_share": float(cert.mean()),
            "confidence": "one-sided 95% Clopper-Pearson lower bound",
            "opponents": {},
        }
        for name, o in self.outcomes.items():
            ok = o.completion.astype(bool)
            out["opponents"][name] = {
                "certified": rate_record(ok, cert) | {"collisions": int((o.collision & cert).sum())},
                "uncertified": rate_record(ok, ~cert) | {"collisions": int((o.collision & ~cert).sum())},
            }
        return out


def verify_policy(
    method: str,
    scene: Scene,
    scene_name: str,
    policy_dir=None,
    starts: int = 500,
    seed: int = 0,
    progress: bool | None = False,
    predictor_dir=None,
) -> Verification:
    """Sample `starts` start states at `seed`, certify them, roll out against every opponent.
    `predictor_dir` rebuilds a belief game's predictor from that folder (e.g. calibrated
    checkpoints from `slide calibrate-bound --write-alpha`): its bound is then the adversary's box
    in V(x0) and in the adversary rollout (the humans' rollouts are unchanged: the policy reads
    only the belief, which does not depend on the bound's width)."""
    check_method(method)
    if not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"starts must be a positive integer, got {starts!r}")
    solver, game = load_policy(method, policy_dir, scene.config)
    if predictor_dir is not None:
        if method == "robust-ra":
            raise ValueError("--predictors applies to the belief games (marginal-ra, slide), not robust-ra")
        game = make_game(
            method, scene_config=scene.config, predictor_dir=predictor_dir, failure_buffer=game.failure_buffer
        )
    trials = Trials.sample(scene, int(starts), seed)
    values = start_values(solver, game, trials.states).double().numpy()
    outcomes = {"learned adversary": adversary_rollout(solver, game, trials.states, scene.config.steps)}
    for human in HUMAN_KINDS:
        outcomes[human] = run_closed_loop(
            scene, policy_controller(solver, game), human, trials, progress=progress, desc=f"{method} vs {human}"
        )
    return Verification(method, scene_name, int(starts), int(seed), values, trials.states.numpy(), outcomes)


def _fmt(r: dict) -> str:
    if r["n"] == 0:
        return "— (none)"
    return f"{100 * r['rate']:.1f}% ({r['safe_and_reach']}/{r['n']}; ≥ {100 * r['lower95']:.1f}%)"


def markdown(records: list[dict], command: str, commit: str) -> str:
    lines = [
        "# Post-verification of the learned safe sets (`slide verify`)",
        "",
        "Per policy: start states sampled as the evaluation samples them; *certified* means V(x0) <= 0 "
        "with the trained adversary inside the game's admissible box. Each cell: the rate at which "
        "starts stayed safe AND reached an object within the episode (safe-and-reach k/n; ≥ the exact "
        "one-sided Clopper-Pearson lower 95% bound).",
        "",
        "| Policy | Certified | Opponent | Certified starts: safe & reach | Uncertified starts: safe & reach |",
        "|---|---|---|---|---|",
    ]
    for rec in records:
        for i, (name, r) in enumerate(rec["opponents"].items()):
            head = (
                f"{rec['method']} | {100 * rec['certified_share']:.1f}% ({rec['certified']}/{rec['starts']})"
                if i == 0
                else " | "
            )
            lines.append(f"| {head} | {name} | {_fmt(r['certified'])} | {_fmt(r['uncertified'])} |")
    dirs = sorted({r["predictors"] for r in records if r.get("predictors")})
    if dirs:
        lines += [
            "",
            f"The belief games' predictors (their bound is the adversary's box) come from `{', '.join(dirs)}`.",
        ]
    lines += [
        "",
        "Collisions among certified starts: "
        + "; ".join(
            f"{rec['method']} " + ", ".join(f"{n} {r['certified']['collisions']}" for n, r in rec["opponents"].items())
            for rec in records
        )
        + ".",
        "",
        f"Produced by `{command}` at commit `{commit}`.",
        "",
    ]
    return "\n".join(lines)


def plot_failures(v: Verification, scene: Scene, path: Path) -> None:
    """Robot and human end-effector start positions of the certified starts, per opponent,
    coloured by outcome (reached / collided / timed out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = torch.as_tensor(v.states)
    r_ee, h_ee = (e.numpy() for e in scene.end_effectors(x))
    cert = v.values <= 0
    fig, axes = plt.subplots(1, len(v.outcomes), figsize=(4 * len(v.outcomes), 4), sharex=True, sharey=True)
    objects = np.asarray(scene.config.objects)
    for ax, (name, o) in zip(np.atleast_1d(axes), v.outcomes.items()):
        for mask, colour, label in (
            (o.completion, "tab:green", "reached"),
            (o.collision, "tab:red", "collided"),
            (~o.completion & ~o.collision, "tab:orange", "timed out"),
        ):
            m = mask.astype(bool) & cert
            ax.scatter(
                r_ee[m, 0],
                r_ee[m, 1],
                s=8 if label == "reached" else 22,
                c=colour,
                marker="o",
                alpha=0.35 if label == "reached" else 0.9,
                label=f"robot ee, {label} ({m.sum()})",
            )
            ax.scatter(
                h_ee[m, 0],
                h_ee[m, 1],
                s=8 if label == "reached" else 22,
                c=colour,
                marker="^",
                alpha=0.35 if label == "reached" else 0.9,
            )
        ax.scatter(objects[:, 0], objects[:, 1], c="k", marker="s", s=30, label="objects")
        ax.set_title(f"{v.method} vs {name}", fontsize=9)
        ax.set_aspect("equal")
        ax.legend(fontsize=6, loc="lower left")
    fig.suptitle(
        f"Certified starts (V(x0) <= 0) by outcome; circles robot, triangles human end effector "
        f"({v.starts} starts, seed {v.seed})",
        fontsize=9,
    )
    fig.tight_layout()
    from io import BytesIO

    from slide.io import atomic_write_bytes

    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run_verify(
    methods: list[str],
    scene_name: str,
    out_dir: Path,
    command: str,
    policy_dir=None,
    starts: int = 500,
    seed: int = 0,
    predictor_dir=None,
) -> list[dict]:
    """Verify each policy in the named scene; write verify.json, verify.md and one failure map per policy
    into out_dir."""
    scene = Scene(scene_config(scene_name))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    commit = git_commit()
    records = []
    for m in methods:
        t = time.perf_counter()
        v = verify_policy(m, scene, scene_name, policy_dir, starts, seed, predictor_dir=predictor_dir)
        rec = v.record() | {
            "wall_time_s": round(time.perf_counter() - t, 1),
            "predictors": None if predictor_dir is None else str(predictor_dir),
        }
        records.append(rec)
        plot_failures(v, scene, out_dir / f"certified_starts_{m}.png")
        print(f"verify {m}: certified {rec['certified']}/{starts} in {rec['wall_time_s']:.0f} s", flush=True)
    meta = {"command": command, "commit": commit, "records": records}
    atomic_write_json(out_dir / "verify.json", undefined_as_null(meta))  # an undefined statistic: null
    md = markdown(records, command, commit)
    atomic_write_text(out_dir / "verify.md", md)
    print(md)
    return records
