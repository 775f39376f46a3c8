"""Tables II and III (open-loop prediction error, inferred control-bound size) and Fig. 4.

`write_prediction_tables(out_dir, data, marginal, cbp)` evaluates both shipped predictors on the
held-out trajectories (a file from `slide data`, or, with `data=None`, the default held-out set
regenerated in memory: 100 trajectories, seed 1000) and writes

    table2_prediction_error.{md,json}, table3_control_bounds.{md,json}, fig4_cbp_predictions.png

JSON (both tables hold the same object):
    {"marginal"|"cbp": {"all"|"interactive"|"non_interactive": {"ade", "fde", "bound_size": [j1, j2], "points"}}}
ADE/FDE: metres, most likely mode; bound_size: mean width per joint (N·m) of the inferred bound.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import torch

from comparisons.reports.paper_numbers import TABLE2, TABLE2_POINTS, TABLE3
from slide.bounds import bound_size
from slide.data import DataConfig, generate_interactions, load_dataset
from slide.io import atomic_write_text, git_commit, save_figure, to_json, undefined_as_null
from slide.nominal import nominal_plan
from slide.paths import predictor_path
from slide.predictor_io import load_predictor
from slide.predictors import BehaviorPredictor, dataset_examples, displacement_errors, make_features
from slide.scene import Scene

HELD_OUT = DataConfig(trajectories=100, seed=1000)
SUBSETS = ("all", "interactive", "non_interactive")
SUBSET_NAMES = {"all": "All data", "interactive": "Interactive", "non_interactive": "Non-interactive"}


@torch.no_grad()
def per_point_errors(model: BehaviorPredictor, data: dict, scene: Scene, batch: int = 8192) -> dict:
    """ADE, FDE (P,), bound size (P, 2), interactive mask and trajectory index (P,) of every point."""
    ex = dataset_examples(data, model.config)
    f, y = ex["features"], ex["targets"]
    ade, fde, size = [], [], []
    for i in range(0, f.shape[0], batch):
        fb = f[i : i + batch]
        gmm = model.predict(fb)
        now = model.current_human_ee(fb)
        a, e = displacement_errors(gmm, y[i : i + batch, :, :2] + now[:, None])
        lo, hi = model.bound(fb, scene.human_low, scene.human_high)
        ade.append(a)
        fde.append(e)
        size.append(bound_size(lo, hi))
    return {
        "ade": torch.cat(ade),
        "fde": torch.cat(fde),
        "bound_size": torch.cat(size),
        "interactive": ex["interactive"],
        "trajectory": ex["trajectory"],
    }


def summarise(points: dict) -> dict:
    inter = points["interactive"]
    out = {}
    for name, m in (("all", torch.ones_like(inter)), ("interactive", inter), ("non_interactive", ~inter)):
        k = int(m.sum())
        out[name] = {
            "ade": float(points["ade"][m].mean()) if k else float("nan"),
            "fde": float(points["fde"][m].mean()) if k else float("nan"),
            "bound_size": [float(v) for v in points["bound_size"][m].mean(0)] if k else [float("nan")] * 2,
            "points": k,
        }
    return out


def evaluate_predictor(model: BehaviorPredictor, data: dict, scene: Scene) -> dict:
    """ADE, FDE and mean bound size per joint on all / interactive / non-interactive points."""
    return summarise(per_point_errors(model, data, scene))


def paired_difference(a: dict, b: dict, key: str, subset: str, reps: int = 2000, seed: int = 0):
    """Mean of b[key] - a[key] over a subset's points, with a 95% bootstrap interval that resamples
    whole trajectories (points of one trajectory are correlated)."""
    inter = a["interactive"]
    m = {"all": torch.ones_like(inter), "interactive": inter, "non_interactive": ~inter}[subset]
    d = (b[key] - a[key]).double()
    if d.ndim > 1:
        d = d.mean(-1)
    tr = a["trajectory"]
    n = int(tr.max()) + 1
    sums = torch.zeros(n, dtype=torch.float64).index_add_(0, tr[m], d[m])
    counts = torch.zeros(n, dtype=torch.float64).index_add_(0, tr[m], torch.ones(int(m.sum()), dtype=torch.float64))
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(n, (reps, n), generator=g)
    boot = sums[idx].sum(1) / counts[idx].sum(1).clamp_min(1)
    lo, hi = torch.quantile(boot, torch.tensor([0.025, 0.975], dtype=torch.float64)).tolist()
    return float(sums.sum() / counts.sum().clamp_min(1)), lo, hi


def _fmt_err(r: dict) -> str:
    return f"{r['ade']:.4f} ({r['fde']:.3f})"


def _diff_lines(diffs: dict, key: str, unit: str) -> list[str]:
    return [
        f"- {SUBSET_NAMES[sub]}: {v:+.4f} {unit} (95% interval over trajectories [{lo:+.4f}, {hi:+.4f}])"
        for (k, sub), (v, lo, hi) in diffs.items()
        if k == key
    ]


def _predictor_rows(res: dict, ours, paper) -> list[str]:
    """A table's header over the subsets (with our point counts) and a row per predictor, ours then the
    paper's; `ours(kind, subset)` and `paper(kind, subset)` write one cell."""
    pts = res["marginal"]
    rows = [
        "| Predictor | " + " | ".join(f"{SUBSET_NAMES[s]} ({pts[s]['points']:,} pts)" for s in SUBSETS) + " |",
        "|" + "---|" * (len(SUBSETS) + 1),
    ]
    for source, cell in (("ours", ours), ("paper", paper)):
        for kind in ("marginal", "cbp"):
            name = "CBP" if kind == "cbp" else "Marginal"
            rows.append(f"| {name} ({source}) | " + " | ".join(cell(kind, s) for s in SUBSETS) + " |")
    return rows


def table2_markdown(res: dict, provenance: str, diffs: dict | None = None) -> str:
    lines = [
        "# Table II: open-loop prediction error, ADE (FDE) in metres",
        "",
        "Most likely mode, human end effector over the next 1 s. Ours on the held-out set; "
        "the paper's below (its point counts: "
        + ", ".join(f"{SUBSET_NAMES[s].lower()} {TABLE2_POINTS[s]:,}" for s in SUBSETS)
        + ").",
        "",
        *_predictor_rows(
            res,
            ours=lambda k, s: _fmt_err(res[k][s]),
            paper=lambda k, s: f"{TABLE2[k][s][0]} ({TABLE2[k][s][1]})",
        ),
    ]
    if diffs:
        lines += ["", "Paired difference CBP − marginal in FDE on the same points:"] + _diff_lines(diffs, "fde", "m")
        v, lo, hi = diffs[("fde", "interactive")]
        lines += [
            "",
            "The paper's finding (CBP's FDE on interactive points below the marginal's): "
            + ("reproduced" if hi < 0 else "not reproduced")
            + f" here ({v:+.4f} m).",
        ]
    return "\n".join(lines + ["", provenance, ""])


def table3_markdown(
    res: dict, provenance: str, bench: str, diffs: dict | None = None, torque_limit: tuple[float, float] = (10.0, 10.0)
) -> str:
    """Table III; `torque_limit` is the scene's human torque box (±, per joint), which the bound is clipped to."""

    def per_joint(v: tuple[float, ...]) -> str:  # "20", or "[20, 36]" where the joints differ
        return f"{v[0]:g}" if v[0] == v[1] else "[{:g}, {:g}]".format(*v)

    lim, full = per_joint(torque_limit), per_joint(tuple(2 * t for t in torque_limit))
    lines = [
        f"# Table III: inferred human control-bound size per joint (N·m; the full range is {full})",
        "",
        "Mean width [joint 1, joint 2] of the bound of paper Eq. 3-4 (δ-likely = mean ± 2 std, "
        f"modes of weight ≥ 0.05, clipped to [-{lim}, {lim}]). Ours on the held-out set; the paper's below.",
        "",
        *_predictor_rows(
            res,
            ours=lambda k, s: "[{:.1f}, {:.1f}]".format(*res[k][s]["bound_size"]),
            paper=lambda k, s: "[{}, {}]".format(*TABLE3[k][s]),
        ),
    ]
    if diffs:
        lines += ["", "Paired difference CBP − marginal in bound size (mean of the two joints, N·m):"] + _diff_lines(
            diffs, "bound_size", "N·m"
        )
        v, lo, hi = diffs[("bound_size", "all")]
        lines += [
            "",
            "The paper's finding (CBP's bound smaller on all data): "
            + ("reproduced" if hi < 0 else "not reproduced")
            + f" here ({v:+.2f} N·m).",
        ]
    return "\n".join(lines + ["", bench, "", provenance, ""])


def time_bound(model: BehaviorPredictor, scene: Scene, n: int = 4096, repeats: int = 20) -> tuple[float, float]:
    """(median, fastest) seconds for the bound of n states, from features (network forward included).

    The fastest of the repeats is what the code costs; the median also shows contention on a
    shared machine."""
    f = torch.randn(n, model.config.input_dim) * model.x_std + model.x_mean
    times = []
    with torch.inference_mode():
        model.bound(f, scene.human_low, scene.human_high)
        for _ in range(repeats):
            t = time.perf_counter()
            model.bound(f, scene.human_low, scene.human_high)
            times.append(time.perf_counter() - t)
    return statistics.median(times), min(times)


def bench_predictor_bound(quick: bool = False, path=None):
    """Rows for `slide bench`: the bound for 4096 states (uses an untrained net if none is shipped)."""
    from slide.predictors import PredictorConfig

    scene = Scene()
    try:
        model = load_predictor(predictor_path("cbp") if path is None else path, scene)
        what = "shipped CBP"
    except (FileNotFoundError, ValueError):
        model, what = BehaviorPredictor(PredictorConfig(kind="cbp")).eval(), "untrained CBP"
    med, best = time_bound(model, scene, 4096, 5 if quick else 20)
    return [
        (
            f"inferred human control bound, 4096 states ({what}, forward included, {torch.get_num_threads()} threads)",
            f"{med * 1e3:.1f} ms/call (fastest {best * 1e3:.1f} ms)",
        )
    ]


# --- Fig. 4 ----------------------------------------------------------------------------------------


@torch.no_grad()
def cbp_under_plans(
    model: BehaviorPredictor, scene: Scene, data: dict, traj: torch.Tensor, step: torch.Tensor, goals=None
):
    """The CBP's most likely human path (K, G, H, 2) and the plans (K, G, 20, 2), for points
    (traj[k], step[k]) of a dataset under nominal plans toward each goal in `goals`."""
    c = model.config
    goals = list(range(scene.config.n_objects)) if goals is None else list(goals)
    hist = (step[:, None] + torch.arange(-c.history_steps + 1, 1)[None]).clamp_min(0)
    rh = data["robot_ee"][traj[:, None], hist]
    hh = data["human_ee"][traj[:, None], hist]
    x = data["state"][traj, step]
    k = traj.numel()
    paths, plans = [], []
    for g in goals:
        plan = nominal_plan(scene, x, c.plan_steps, torch.full((k,), g, dtype=torch.long))
        f = make_features(rh, hh, scene.objects.float(), scene.object_classes.float(), plan.float())
        paths.append(model.predict(f).most_likely()[..., :2])
        plans.append(plan.float())
    return torch.stack(paths, 1), torch.stack(plans, 1)


def choose_fig4_state(model: BehaviorPredictor, scene: Scene, data: dict, stride: int = 5):
    """The held-out point (away from contact) where the CBP's predictions under the four plans are
    the most spread out (mean pairwise end-point distance). Returns (traj, step, spread, median)."""
    n, p = data["state"].shape[0], int(data["episode_steps"]) - model.config.pred_steps
    tr, st = torch.meshgrid(torch.arange(n), torch.arange(model.config.history_steps, p, stride), indexing="ij")
    tr, st = tr.flatten(), st.flatten()
    ok = ~data["collision"][tr, st]
    tr, st = tr[ok], st[ok]
    paths, _ = cbp_under_plans(model, scene, data, tr, st)
    end = paths[:, :, -1]
    spread = torch.cdist(end, end).mean((1, 2))
    i = int(spread.argmax())
    return int(tr[i]), int(st[i]), float(spread[i]), float(spread.median())


def _draw_scene(ax, scene: Scene, data: dict, point: tuple[int, int], history_steps: int, colors: list) -> None:
    """The workspace, both arms at the data point (trajectory, step), their end effectors' last
    `history_steps` (dotted) and the objects (mug: square, bottle: triangle) in their goal colours."""
    import matplotlib.pyplot as plt

    tr, st = point
    r_links, h_links = scene.links(data["state"][tr : tr + 1, st])
    ax.add_patch(plt.Rectangle((-0.55, 0.1), 1.1, 0.7, color="0.93", zorder=0))
    for links, col, name in ((r_links[0], "0.25", "robot"), (h_links[0], "tab:brown", "human")):
        pts = torch.cat([links[:, 0], links[-1:, 1]]).numpy()
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=col, lw=6, alpha=0.55, ms=5, solid_capstyle="round", label=name)
    h0 = max(0, st - history_steps + 1)
    for key, col in (("robot_ee", "0.25"), ("human_ee", "tab:brown")):
        tr_hist = data[key][tr, h0 : st + 1].numpy()
        ax.plot(tr_hist[:, 0], tr_hist[:, 1], ":", color=col, lw=1.5)
    for g, (obj, cls) in enumerate(zip(scene.objects.numpy(), scene.object_classes.tolist())):
        ax.scatter(
            obj[0],
            obj[1],
            s=260,
            marker="s" if cls == 0 else "^",
            facecolor="none",
            edgecolor=colors[g],
            lw=2,
            zorder=3,
        )
        ax.annotate(
            f"{'mug' if cls == 0 else 'bottle'} {g}",
            obj,
            xytext=(0, -18),
            textcoords="offset points",
            ha="center",
            fontsize=8,
            color=colors[g],
        )


def _draw_predictions(ax, plans: torch.Tensor, paths: torch.Tensor, colors: list) -> None:
    """Each goal's robot plan (dashed) and the CBP's most likely human path under it (solid), one colour per goal."""
    for g in range(plans.shape[1]):
        pl, pa = plans[0, g].numpy(), paths[0, g].numpy()
        ax.plot(pl[:, 0], pl[:, 1], "--", color=colors[g], lw=1.5)
        ax.plot(pa[:, 0], pa[:, 1], "-", color=colors[g], lw=2.5)
        ax.scatter(pa[-1, 0], pa[-1, 1], color=colors[g], s=30, zorder=4)
    ax.plot([], [], "k--", lw=1.5, label="robot plan (2 s, nominal to goal)")
    ax.plot([], [], "k-", lw=2.5, label="CBP most likely human path (1 s)")


def save_fig4(model: BehaviorPredictor, scene: Scene, data: dict, path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr, st, spread, median = choose_fig4_state(model, scene, data)
    paths, plans = cbp_under_plans(model, scene, data, torch.tensor([tr]), torch.tensor([st]))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(5.5, 6))
    _draw_scene(ax, scene, data, (tr, st), model.config.history_steps, colors)
    _draw_predictions(ax, plans, paths, colors)
    ax.set_aspect("equal")
    ax.set_xlim(-0.6, 0.6)
    ax.set_ylim(-0.05, 0.95)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"CBP predictions under four robot plans\n(held-out trajectory {tr}, t = {st * scene.config.dt:.1f} s)",
        fontsize=10,
    )
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=130)
    ends = paths[0, :, -1]
    return {
        "trajectory": tr,
        "step": st,
        "spread_m": spread,
        "median_spread_m": median,
        "end_points": ends.tolist(),
        "human_goal": int(data["human_goal"][tr, st]),
    }


def _held_out_data(data, scene: Scene) -> tuple[dict, str]:
    """The held-out dataset and its description: `data` (a dict, or a file from `slide data`), or with
    `data=None` the default held-out set regenerated in memory."""
    if data is None:
        return (
            generate_interactions(scene, HELD_OUT),
            f"{HELD_OUT.trajectories} held-out trajectories regenerated in memory (seed {HELD_OUT.seed})",
        )
    if isinstance(data, dict):
        return data, "a dataset passed in memory"
    data_dict = load_dataset(data, scene)
    dc = data_dict["data_config"]
    return data_dict, f"`{data}` ({dc['trajectories']} trajectories, seed {dc['seed']})"


def _fig4_markdown(fig: dict, dt: float, provenance: str) -> str:
    """fig4_cbp_predictions.md: what the figure shows, the chosen state and the predicted end points."""
    ends = "; ".join(f"goal {g}: ({e[0]:.3f}, {e[1]:.3f})" for g, e in enumerate(fig["end_points"]))
    return "\n".join(
        [
            "# Fig. 4: the CBP's most likely mode under different robot plans",
            "",
            "![CBP predictions](fig4_cbp_predictions.png)",
            "",
            f"One held-out state (trajectory {fig['trajectory']}, t = {fig['step'] * dt:.1f} s, "
            f"the human heading for object {fig['human_goal']}); dashed: the robot's 2 s nominal plan "
            "(`nominal_plan(scene, x, 20, goal)`) toward each of the four objects; solid, same colour: the "
            "CBP's most likely human end-effector path over the next 1 s given that plan; dotted: the last 1 s.",
            "",
            "The state is chosen by the script, not by hand: among held-out states away from contact "
            "(every 5th step), the one where the four predicted end points are most spread out "
            f"(mean pairwise distance {fig['spread_m']:.3f} m; "
            f"the median state's is {fig['median_spread_m']:.3f} m).",
            f"Predicted end points: {ends}.",
            "",
            provenance,
            "",
        ]
    )


def _write_tables(out: Path, res: dict, diffs: dict, notes: tuple[str, str], torque_limit) -> list[Path]:
    """Tables II and III (Markdown, and the results as JSON beside each) into `out`; `notes`: the
    provenance and the benchmark line. Returns the files."""
    provenance, bench = notes
    files = []
    text = to_json(undefined_as_null(res), out, indent=2) + "\n"  # an empty bin's error: null
    for name, md in (
        ("table2_prediction_error", table2_markdown(res, provenance, diffs)),
        ("table3_control_bounds", table3_markdown(res, provenance, bench, diffs, torque_limit)),
    ):
        atomic_write_text(out / f"{name}.json", text)
        atomic_write_text(out / f"{name}.md", md)
        files += [out / f"{name}.json", out / f"{name}.md"]
    return files


def write_prediction_tables(
    out_dir="paper_results", data=None, marginal=None, cbp=None, command: str | None = None
) -> dict:
    """Evaluate both predictors (default: the shipped ones) on held-out data; write Tables II/III
    (Markdown + JSON) and Fig. 4."""
    marginal = predictor_path("marginal") if marginal is None else marginal
    cbp = predictor_path("cbp") if cbp is None else cbp
    scene = Scene()
    data_dict, data_desc = _held_out_data(data, scene)
    models = {"marginal": load_predictor(marginal, scene, "marginal"), "cbp": load_predictor(cbp, scene, "cbp")}
    points = {k: per_point_errors(m, data_dict, scene) for k, m in models.items()}
    res = {k: summarise(p) for k, p in points.items()}
    diffs = {
        (key, sub): paired_difference(points["marginal"], points["cbp"], key, sub)
        for key in ("fde", "bound_size")
        for sub in SUBSETS
    }
    share = res["cbp"]["interactive"]["points"] / res["cbp"]["all"]["points"]
    command = command or "slide eval-predictors"
    provenance = (
        f"Held-out data: {data_desc}; interactive share {100 * share:.1f}% (paper 17.5%). "
        f"Produced by `{command}` at commit `{git_commit()}`. "
        f"Checkpoints: `{marginal}` (`{models['marginal'].meta['command']}`), "
        f"`{cbp}` (`{models['cbp'].meta['command']}`)."
    )
    # timings vary run to run, so they are measured by `slide bench` (benchmarks.md), not here
    bench = "The bound's cost for 4096 states is in `benchmarks.md` (`slide bench`)."
    out = Path(out_dir)
    files = _write_tables(out, res, diffs, (provenance, bench), scene.config.human.torque_limit)
    fig = save_fig4(models["cbp"], scene, data_dict, out / "fig4_cbp_predictions.png")
    atomic_write_text(out / "fig4_cbp_predictions.md", _fig4_markdown(fig, scene.config.dt, provenance))
    files += [out / "fig4_cbp_predictions.png", out / "fig4_cbp_predictions.md"]
    return {
        "results": res,
        "diffs": {f"{k}/{s}": v for (k, s), v in diffs.items()},
        "files": [str(f) for f in files],
        "fig4": fig,
        "interactive_share": share,
    }
