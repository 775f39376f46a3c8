"""`slide reproduce`: regenerate the paper's tables and figures into paper_results/.

Every number is recomputed here from the shipped checkpoints; each artefact records the command,
seed and commit that produced it. Methods whose checkpoints are missing are left out, and the
report says which command trains them. Run twice, it writes identical tables (timings go to
`reproduce_meta.json` only).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from comparisons.evaluate import Outcomes, Trials, run_closed_loop, summarise_outcomes
from comparisons.methods import DISPLAY, build, missing_artifact
from comparisons.parallel import RunJob, default_workers, run_jobs
from comparisons.reports.headline import headline_summary
from comparisons.reports.intervals import intervals_record
from comparisons.reports.paper_numbers import TABLE1, TABLE4
from comparisons.reports.tables import markdown_table, save_histogram, write_results
from slide.io import atomic_write_json, atomic_write_text, git_commit, undefined_as_null
from slide.scene import Scene

TABLE1_METHODS = [
    "nosafety",
    "ssa-paper",
    "ssa",
    "cbf",
    "hocbf",
    "mpsf",
    "robust-ra",
    "marginal-ra",
    "slide",
    "slide-filter",
]
HUMANS = ["influenceable", "stubborn", "adversarial"]


class Reproduction:
    """One reproduction run: shared trials, one output folder, a log of what was left out."""

    def __init__(self, out: Path, trials: int, seed: int, progress: bool | None = None, workers: int | None = None):
        self.out, self.trials, self.seed, self.progress, self.workers = out, trials, seed, progress, workers
        self.scene = Scene()
        self.batch = Trials.sample(self.scene, trials, seed)
        self.command = f"slide reproduce --trials {trials} --seed {seed}"
        self.commit = git_commit()
        self.skipped: dict[str, str] = {}
        self.outcomes: dict[tuple[str, str], Outcomes] = {}

    def provenance(self) -> str:
        return f"Produced by `{self.command}` at commit `{self.commit}`."

    def available(self, methods: list[str]) -> list[str]:
        keep = []
        for m in methods:
            why = missing_artifact(m)
            if why:
                self.skipped[m] = why
            else:
                keep.append(m)
        return keep

    def run(self, method: str, human: str, record: bool = False) -> Outcomes:
        key = (method, human)
        if key not in self.outcomes or (record and not self.outcomes[key].trajectory):
            self.outcomes[key] = run_closed_loop(
                self.scene,
                build(method, self.scene),
                human,
                self.batch,
                record=record,
                progress=self.progress,
                desc=f"{method} vs {human}",
            )
        return self.outcomes[key]

    def jobs(self) -> list[RunJob]:
        """Every closed-loop run the tables and figures read (the record runs serve the tables too)."""
        figure_methods = self.available(["slide", "marginal-ra", "robust-ra"])
        jobs = [RunJob(m, "influenceable", self.trials, self.seed, record=True) for m in figure_methods]
        if self.available(["slide"]):
            jobs.append(RunJob("slide", "stubborn", self.trials, self.seed, record=True))
        for human in HUMANS:
            jobs += [RunJob(m, human, self.trials, self.seed) for m in self.available(TABLE1_METHODS)]
        recorded = {(j.method, j.human) for j in jobs if j.record}
        return [j for j in jobs if j.record or (j.method, j.human) not in recorded]

    def prefetch(self) -> None:
        """Run every job at once on `workers` processes (every core by default); the stages then read them."""
        for job, outcome in run_jobs(self.jobs(), self.scene.config, self.workers, self.progress).items():
            self.outcomes[(job.method, job.human)] = outcome

    def results(self, methods: list[str], human: str) -> dict:
        rows = {m: summarise_outcomes(self.run(m, human), self.scene.config.dt) for m in methods}
        return {"human": human, "trials": self.trials, "seed": self.seed, "methods": rows}

    # --- Table I and Fig. 3 ---
    def table1(self) -> None:
        methods = self.available(TABLE1_METHODS)
        res = self.results(methods, "influenceable")
        write_results(res, self.out / "table1_closed_loop.json")
        outs = {m: self.run(m, "influenceable") for m in methods}
        iv = intervals_record(outs, self.scene.config.dt, res)
        atomic_write_json(self.out / "table1_intervals.json", undefined_as_null(iv), sort_keys=True)
        md = [
            "# Table I: closed-loop results, influenceable human",
            "",
            f"{self.trials} paired trials (the same initial conditions and human noise for every method), "
            f"seed {self.seed}. Ours beside the paper's. In brackets: 95% intervals (rates: Wilson score; "
            "mean completion time: percentile bootstrap over the completed trials), also in `table1_intervals.json`.",
            "",
            markdown_table(res, TABLE1, iv["methods"]),
            self.provenance(),
            "",
        ]
        md += self._skipped_lines(TABLE1_METHODS)
        atomic_write_text(self.out / "table1_closed_loop.md", "\n".join(md) + "\n")
        if self.out.resolve() == Path("paper_results").resolve():  # the project's own results only
            readme = Path("README.md")
            embed_in_readme(readme, markdown_table(res, TABLE1) + "\n" + self.provenance())
            embed_in_readme(readme, headline_summary(res) + "\n" + self.provenance(), "headline")
            embed_in_readme(readme, scene_summary(self.scene.config), "scene")
        save_histogram(
            outs,
            self.scene.config.dt,
            self.out / "fig3_completion_times.png",
            f"Completion times, influenceable human, {self.trials} trials",
        )

    # --- Table IV ---
    def table4(self) -> None:
        if not self.available(["slide"]):
            return
        rows = {}
        for human in HUMANS:
            rows[human] = self.results(["slide"], human)["methods"]["slide"]
        res = {"method": "slide", "trials": self.trials, "seed": self.seed, "humans": rows}
        atomic_write_json(self.out / "table4_ood_humans.json", undefined_as_null(res), sort_keys=True)
        table = {"human": "-", "trials": self.trials, "seed": self.seed, "methods": rows}
        md = [
            "# Table IV: SLIDE against in- and out-of-distribution humans",
            "",
            f"{self.trials} trials per human, seed {self.seed}; the same initial conditions for each.",
            "",
            markdown_table(table, TABLE4).replace("| Method |", "| Human |"),
            self.provenance(),
            "",
        ]
        atomic_write_text(self.out / "table4_ood_humans.md", "\n".join(md) + "\n")

    # --- beyond the paper: every method against the out-of-distribution humans ---
    def ood_all_methods(self) -> None:
        methods = self.available(TABLE1_METHODS)
        md = [
            "# Every method against the stubborn and adversarial humans (beyond the paper)",
            "",
            f"{self.trials} paired trials per human, seed {self.seed}, the same initial conditions as Table I.",
            "",
        ]
        out = {}
        for human in HUMANS[1:]:
            res = self.results(methods, human)
            out[human] = res
            md += [f"## {human.capitalize()} human", "", markdown_table(res, None), ""]
        atomic_write_json(self.out / "ood_all_methods.json", undefined_as_null(out), sort_keys=True)
        atomic_write_text(self.out / "ood_all_methods.md", "\n".join(md + [self.provenance(), ""]))

    def _skipped_lines(self, names: list[str]) -> list[str]:
        lines = [f"- {DISPLAY.get(m, m)}: {self.skipped[m]}" for m in names if m in self.skipped]
        return (["Not in this table (checkpoint missing):", ""] + lines + [""]) if lines else []

    # --- Tables II, III and Fig. 4 ---
    def prediction_tables(self) -> None:
        why = missing_artifact("predictors")
        if why:
            self.skipped["predictors"] = why
            return
        from comparisons.reports.prediction_tables import write_prediction_tables

        write_prediction_tables(str(self.out), command=self.command)

    # --- Fig. 5 and Fig. 6 ---
    def figures(self) -> None:
        from comparisons.reports.figures import fig5_rollouts, fig6_stubborn

        methods = self.available(["slide", "marginal-ra", "robust-ra"])
        if methods:
            outs = {m: self.run(m, "influenceable", record=True) for m in methods}
            fig5_rollouts(self.scene, outs, self.out / "fig5_rollouts.png", self.provenance())
        if self.available(["slide"]):
            fig6_stubborn(
                self.scene,
                self.run("slide", "stubborn", record=True),
                self.out / "fig6_stubborn.png",
                self.provenance(),
            )


def scene_summary(c) -> str:
    """The README's scene paragraph, written from the scene's own config (no number typed in)."""
    r, h = c.robot, c.human
    table = abs(h.base[1] - r.base[1])
    speed = lambda arm: arm.torque_limit[0] / arm.joint_friction[0] if arm.joint_friction[0] else float("inf")  # noqa: E731
    return (
        f"Two 2-link planar arms (no gravity) face each other across a {table:g} m table with "
        f"{c.n_objects} objects between them (mugs and bottles). The robot's torques are boxed to "
        f"±{r.torque_limit[0]:g} N·m, the human's to ±{h.torque_limit[0]:g} N·m; viscous drives "
        f"(`M(q) q̈ + C(q, q̇) q̇ + b q̇ = u`, b = {r.joint_friction[0]:g} and {h.joint_friction[0]:g} N·m·s/rad) "
        f"make a held torque τ settle near joint speed τ/b, so the robot tops out near {speed(r):g} rad/s "
        f"and the human near {speed(h):g} rad/s. Links are capsules; a collision is any robot-link/human-link "
        f"overlap (failure margin `g > 0`); the robot completes when its end effector is within "
        f"{100 * c.target_radius:g} cm of any object (target margin `l <= 0`); an episode lasts "
        f"{c.episode_time:g} s at a {c.dt:g} s control period."
    )


def embed_in_readme(readme: Path, text: str, name: str = "table1") -> None:
    """Replace the README's block between `<!-- name:start -->` and `<!-- name:end -->`, if present."""
    if not readme.is_file():
        return
    doc = readme.read_text()
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    if start in doc and end in doc:
        head, rest = doc.split(start, 1)
        atomic_write_text(readme, head + start + "\n" + text.strip() + "\n" + end + rest.split(end, 1)[1])


def reproduce(
    out_dir: str = "paper_results",
    trials: int = 1000,
    seed: int = 0,
    progress: bool | None = None,
    retrain_wall_time_s: dict[str, float] | None = None,
    workers: int | None = None,
) -> dict:
    """Regenerate every table and figure whose checkpoints are present; return the run's record.

    `retrain_wall_time_s`: the stage times of a `--retrain` that produced the checkpoints."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r = Reproduction(out, trials, seed, progress, workers)
    timings = {}
    for name, step in (
        ("closed_loop_runs", r.prefetch),
        ("table1", r.table1),
        ("table4", r.table4),
        ("ood_all_methods", r.ood_all_methods),
        ("tables2_3", r.prediction_tables),
        ("figures", r.figures),
    ):
        t = time.perf_counter()
        print(f"reproduce: {name} ...", flush=True)  # stage by stage, also where no progress bar shows
        step()
        timings[name] = round(time.perf_counter() - t, 1)
        print(f"reproduce: {name} done in {timings[name]:.0f} s", flush=True)
    meta = {
        "command": r.command,
        "commit": r.commit,
        "seed": seed,
        "trials": trials,
        "wall_time_s": round(time.perf_counter() - t0, 1),
        "step_wall_time_s": timings,
        "skipped": r.skipped,
        "torch_threads": torch.get_num_threads(),
        "closed_loop_workers": default_workers() if workers is None else workers,
        "scene_config": r.scene.config.to_dict(),
    }
    if retrain_wall_time_s is not None:
        meta["retrain_wall_time_s"] = retrain_wall_time_s
    atomic_write_json(out / "reproduce_meta.json", meta)
    print((out / "table1_closed_loop.md").read_text())
    for what, why in r.skipped.items():
        print(f"skipped {what}: {why}")
    print(f"reproduce: wrote {out}/ in {meta['wall_time_s']:.0f} s")
    return meta
