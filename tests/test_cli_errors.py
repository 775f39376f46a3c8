"""Bad command-line input fails before any work: one line naming the input, a non-zero exit, and no
file written or changed (issue 29's rows, one test each)."""

import os
import shutil
from pathlib import Path

import pytest

from comparisons.cli import main

ROOT = Path(__file__).resolve().parents[1]


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def fails_cleanly(argv: list[str], capsys, match: str, folder: Path) -> str:
    """Run `slide argv`: exit 2 (argparse or the command), one error line matching `match`, `folder`
    unchanged."""
    before = tree(folder)
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (argv, err)
    assert err and match in err[-1], err
    assert "Traceback" not in "\n".join(err)
    assert tree(folder) == before, "a failing command wrote or changed files"
    return err[-1]


def test_out_naming_a_folder_fails_before_the_evaluation(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results").mkdir()
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "results"],
        capsys,
        "--out results is a folder",
        tmp_path,
    )


def test_out_under_a_file_fails_before_the_evaluation(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "file.txt/r.json"],
        capsys,
        "file.txt is a file, not a folder",
        tmp_path,
    )


def test_bad_histogram_fails_before_the_json_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "r.json", "--histogram", "file.txt/h.png"],
        capsys,
        "--histogram",
        tmp_path,
    )
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "r.json", "--histogram", "h.txt"],
        capsys,
        ".png, .pdf or .svg",
        tmp_path,
    )


def test_policy_dir_for_a_method_not_requested_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    fails_cleanly(
        [
            "evaluate",
            "--methods",
            "nosafety",
            "--trials",
            "5",
            "--policy-dir",
            "robust-ra=paper_results/checkpoints/robust-ra",
        ],
        capsys,
        "--policy-dir names robust-ra, which --methods does not request",
        tmp_path,
    )


@pytest.mark.parametrize("seed", ["-1", str(2**63), "1e3"])
def test_out_of_range_seed_names_the_range(seed, tmp_path, capsys):
    fails_cleanly(["evaluate", "--methods", "nosafety", "--trials", "5", "--seed", seed], capsys, "--seed", tmp_path)


def test_a_broken_later_checkpoint_fails_before_earlier_methods_run(tmp_path, capsys, monkeypatch):
    """Every controller is built (every checkpoint loaded) before the first method runs: a truncated
    policy named last fails at once, not after NoSafety's 1000 trials. One worker: the methods run in
    this process, where the patched closed loop would see a run (spawned workers would not)."""
    monkeypatch.chdir(ROOT)
    bad = tmp_path / "robust-ra"
    shutil.copytree(ROOT / "paper_results/checkpoints/robust-ra", bad)
    (bad / "policy.pt").write_bytes(b"")
    calls = []
    import comparisons.reports.tables as tables

    monkeypatch.setattr(tables, "run_closed_loop", lambda *a, **k: calls.append(1))
    fails_cleanly(
        [
            "evaluate",
            "--methods",
            "nosafety,robust-ra",
            "--trials",
            "1000",
            "--policy-dir",
            f"robust-ra={bad}",
            "--workers",
            "1",
        ],
        capsys,
        "policy.pt",
        tmp_path,
    )
    assert not calls


def test_missing_checkpoint_outside_the_repository_says_where_it_looked(tmp_path, capsys, monkeypatch):
    import slide.paths

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SLIDE_CHECKPOINTS", raising=False)
    monkeypatch.setattr(slide.paths, "installed_root", lambda: None, raising=False)  # no installed copy either
    line = fails_cleanly(["evaluate", "--methods", "robust-ra", "--trials", "5"], capsys, "robust-ra", tmp_path)
    assert str(tmp_path.resolve()) in line or "SLIDE_CHECKPOINTS" in line


def test_train_predictor_never_writes_into_the_shipped_checkpoints_unasked(tmp_path, capsys, monkeypatch):
    shipped = tmp_path / "shipped"
    shutil.copytree(ROOT / "paper_results/checkpoints/predictors", shipped / "predictors")
    monkeypatch.setenv("SLIDE_CHECKPOINTS", str(shipped))
    monkeypatch.chdir(tmp_path)
    fails_cleanly(
        ["train-predictor", "--kind", "cbp", "--data", "missing.pt", "--out", str(shipped / "predictors" / "cbp.pt")],
        capsys,
        "--overwrite-shipped",
        tmp_path,
    )


@pytest.mark.parametrize(
    "argv, match",
    [
        (["reproduce", "--out", "file.txt", "--trials", "2"], "file.txt is a file"),
        (["bench", "--out", "."], "is a folder"),
        (["data", "--trajectories", "2", "--out", "file.txt/d.pt"], "file.txt is a file"),
    ],
)
def test_other_commands_check_their_outputs_first(argv, match, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    fails_cleanly(argv, capsys, match, tmp_path)
    assert os.listdir(tmp_path) == ["file.txt"]


# --- every value and every output checked before any work: one table, one line each ------------------

HUGE = str(10**12)  # trials no machine holds


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    """A small copy of the shipped checkpoints inside the test's folder (so the no-change check covers
    it), named by SLIDE_CHECKPOINTS; the working directory is the test's folder, with one plain file."""
    root = tmp_path / "shipped"
    for rel in ("robust-ra/meta.json", "slide/meta.json", "slide/filter.json", "predictors/cbp.meta.json"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / "paper_results/checkpoints" / rel, root / rel)
    monkeypatch.setenv("SLIDE_CHECKPOINTS", str(root))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    (tmp_path / "folder").mkdir()
    return root


def _no_cuda() -> bool:
    import torch

    return not torch.cuda.is_available()


BAD_VALUES = [
    # train-predictor: counts >= 1, finite positive learning rate, non-negative cap, outputs
    (["train-predictor", "--kind", "cbp", "--epochs", "0"], "--epochs"),
    (["train-predictor", "--kind", "cbp", "--epochs", "-3"], "--epochs"),
    (["train-predictor", "--kind", "cbp", "--epochs", "1.5"], "--epochs"),
    (["train-predictor", "--kind", "cbp", "--patience", "-1"], "--patience"),
    (["train-predictor", "--kind", "cbp", "--max-minutes", "-1"], "--max-minutes"),
    (["train-predictor", "--kind", "cbp", "--max-minutes", "nan"], "--max-minutes"),
    (["train-predictor", "--kind", "cbp", "--lr", "inf"], "--lr"),
    (["train-predictor", "--kind", "cbp", "--lr", "nan"], "--lr"),
    (["train-predictor", "--kind", "cbp", "--lr", "0"], "--lr"),
    (["train-predictor", "--kind", "cbp", "--batch-size", "0"], "--batch-size"),
    (["train-predictor", "--kind", "cbp", "--threads", "0"], "--threads"),
    (["train-predictor", "--kind", "cbp", "--seed", "-1"], "--seed"),
    (["train-predictor", "--kind", "cbp", "--out", "folder"], "--out folder is a folder"),
    (["train-predictor", "--kind", "cbp", "--out", "file.txt/cbp.pt"], "file.txt is a file"),
    (["train-predictor", "--kind", "cbp", "--out", "p.pt", "--data", "missing.pt"], "--data missing.pt"),
    (["train-predictor", "--kind", "cbp", "--out", "{shipped}/predictors/cbp.pt"], "--overwrite-shipped"),
    # train-policy: seeds, SolverConfig fields by name, devices, outputs
    (["train-policy", "--method", "robust-ra", "--seed", "-1"], "--seed"),
    (["train-policy", "--method", "robust-ra", "--seed", str(2**63)], "--seed"),
    (["train-policy", "--method", "robust-ra", "--set", "lr_critic=inf", "--set", "lr_actor=inf"], "lr_critic"),
    (["train-policy", "--method", "robust-ra", "--set", "lr_actor=nan"], "lr_actor"),
    (["train-policy", "--method", "robust-ra", "--set", "lr_alpha=0"], "lr_alpha"),
    (["train-policy", "--method", "robust-ra", "--set", "seed=-1"], "SolverConfig.seed"),
    (["train-policy", "--method", "robust-ra", "--set", "grad_clip=-1"], "grad_clip"),
    (["train-policy", "--method", "robust-ra", "--set", "alpha_robot=inf"], "alpha_robot"),
    (["train-policy", "--method", "robust-ra", "--set", "device=bogus"], "device 'bogus'"),
    (["train-policy", "--method", "robust-ra", "--threads", "0"], "--threads"),
    (["train-policy", "--method", "robust-ra", "--failure-buffer", "nan"], "--failure-buffer"),
    (["train-policy", "--method", "robust-ra", "--failure-buffer", "-0.1"], "--failure-buffer"),
    (["train-policy", "--method", "robust-ra", "--extend", "-1"], "--extend"),
    (["train-policy", "--method", "robust-ra", "--quick", "--out", "file.txt"], "--out file.txt is a file"),
    (["train-policy", "--method", "robust-ra", "--quick", "--out", "r", "--run-dir", "r"], "both name r"),
    (["train-policy", "--method", "robust-ra", "--quick", "--run-dir", "file.txt"], "--run-dir file.txt"),
    (["train-policy", "--method", "robust-ra", "--quick", "--out", "{shipped}/robust-ra"], "--overwrite-shipped"),
    # calibrate-filter: seeds, finite thresholds, a tolerance in [0, 1], the shipped filter.json guarded
    (["calibrate-filter", "--tolerance", "nan"], "--tolerance"),
    (["calibrate-filter", "--tolerance", "-0.1"], "--tolerance"),
    (["calibrate-filter", "--seeds", ""], "--seeds"),
    (["calibrate-filter", "--seeds", "0,1"], "seed 0"),
    (["calibrate-filter", "--seeds", "99999999999999999999999"], "--seeds"),
    (["calibrate-filter", "--thresholds", ""], "--thresholds"),
    (["calibrate-filter", "--thresholds", "0,nan"], "--thresholds"),
    (["calibrate-filter", "--thresholds", "0,abc"], "--thresholds"),
    (["calibrate-filter", "--trials", HUGE, "--filter-out", "f.json"], "--trials"),
    (["calibrate-filter", "--seeds", "1", "--trials", "2", "--thresholds", "0.5"], "--overwrite-shipped"),
    (["calibrate-filter", "--out", "c.md", "--filter-out", "c.md"], "both name c.md"),
    # evaluate: no output over another or over a shipped file; trials that fit in memory
    (["evaluate", "--trials", "5", "--out", "X.png", "--histogram", "X.png"], "both name X.png"),
    (["evaluate", "--trials", "5", "--out", "{shipped}/robust-ra/meta.json"], "shipped checkpoints"),
    (["evaluate", "--trials", "5", "--out", "/proc/slide-results.json"], "cannot write in /proc"),
    (["evaluate", "--trials", HUGE], "--trials"),
    (["bench", "--out", "{shipped}/slide/meta.json"], "shipped checkpoints"),
    # sweep: seeds in range, seed lists and trials that fit, devices this machine has
    (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "s", "--eval-seeds", "9" * 23], "--eval-seeds"),
    (["sweep", "--methods", "robust-ra", "--seeds", "0-10000000000", "--out", "s"], "--seeds"),
    (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "s", "--trials", HUGE], "--trials"),
    (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "s", "--device", "bogus"], "--device"),
    (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "s", "--set", "device=cuda"], "--set"),
    (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "s", "--max-retries", "-1"], "--max-retries"),
    (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "file.txt"], "--out file.txt is a file"),
    (["sweep-report", "nothing-here"], "nothing-here does not exist"),
    # verify, calibrate-bound: folder outputs, counts, levels
    (["verify", "--method", "robust-ra", "--out", "file.txt"], "--out file.txt is a file"),
    (["verify", "--method", "robust-ra", "--out", "/proc/slide-verify"], "cannot write in /proc"),
    (["verify", "--method", "robust-ra", "--starts", HUGE], "--starts"),
    (["verify", "--method", "robust-ra", "--out", "{shipped}/robust-ra"], "shipped checkpoints"),
    (["calibrate-bound", "--out", "file.txt"], "--out file.txt is a file"),
    (["calibrate-bound", "--delta", "nan"], "--delta"),
    (["calibrate-bound", "--delta", "1"], "--delta"),
    (["calibrate-bound", "--seed", str(2**63 - 10)], "seed + 30"),
    # data, eval-predictors, reproduce
    (["data", "--trajectories", "0", "--out", "d.pt"], "--trajectories"),
    (["data", "--hazard", "2", "--out", "d.pt"], "--hazard"),
    (["data", "--hazard", "nan", "--out", "d.pt"], "--hazard"),
    (["data", "--out", "folder"], "--out folder is a folder"),
    (["eval-predictors", "--threads", "0"], "--threads"),
    (["eval-predictors", "--out", "file.txt"], "--out file.txt is a file"),
    (["reproduce", "--trials", HUGE], "--trials"),
    (["reproduce", "--out", "/proc/slide-paper"], "cannot write in /proc"),
]
if _no_cuda():
    BAD_VALUES += [
        (["train-policy", "--method", "robust-ra", "--set", "device=cuda"], "no usable CUDA GPU"),
        (["sweep", "--methods", "robust-ra", "--seeds", "0", "--out", "s", "--device", "cuda"], "no usable CUDA GPU"),
    ]


@pytest.mark.parametrize("argv, match", BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_every_bad_value_fails_in_one_line_before_any_work(argv, match, shipped, tmp_path, capsys):
    argv = [a.replace("{shipped}", str(shipped)) for a in argv]
    fails_cleanly(argv, capsys, match.replace("{shipped}", str(shipped)), tmp_path)
    assert sorted(os.listdir(tmp_path)) == ["file.txt", "folder", "shipped"]  # no folder made either


@pytest.mark.parametrize("value", ["", "abc", "1.5", "4,2", "0", "-2"])
def test_a_bad_omp_num_threads_is_one_line_naming_it_and_help_still_works(
    value, shipped, tmp_path, capsys, monkeypatch
):
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    fails_cleanly(["evaluate", "--trials", "5", "--out", "r.json"], capsys, "OMP_NUM_THREADS", tmp_path)
    for argv in (["--help"], ["evaluate", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0 and "usage: slide" in capsys.readouterr().out


def test_the_module_runs_as_the_slide_command_and_its_help_and_argument_errors_load_no_torch():
    """`python -m comparisons.cli` is the `slide` command: --help lists every command and exits 0, a bad
    value is one usage error and exit 2, both without importing torch (a command's modules load only
    when it runs)."""
    import subprocess
    import sys

    from comparisons.cli.main import COMMANDS

    def slide(*argv):
        cmd = [sys.executable, "-X", "importtime", "-m", "comparisons.cli", *argv]
        run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
        imported = {
            line.rsplit("|", 1)[1].strip() for line in run.stderr.splitlines() if line.startswith("import time")
        }
        errors = [line for line in run.stderr.splitlines() if not line.startswith("import time")]
        return run.returncode, run.stdout, errors, imported

    code, out, errors, imported = slide("--help")
    assert code == 0 and errors == [] and all(f"    {name} " in out for name, *_ in COMMANDS), out
    assert "comparisons.cli.args" in imported and "torch" not in imported and "comparisons.cli.animate" not in imported
    code, _, errors, imported = slide("evaluate", "--trials", "0")
    assert code == 2 and "--trials" in errors[-1] and "torch" not in imported, errors


def test_every_subcommand_help_shows_the_defaults(capsys):
    """Each option with a value by default shows it in --help (an independent reading: the parser's
    own defaults against the printed text)."""
    import argparse

    from comparisons.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in sub.choices.items():
        text = " ".join(parser.format_help().split())
        for act in parser._actions:
            d = act.default
            if not act.option_strings or d in (None, False, [], argparse.SUPPRESS) or act.dest == "help":
                continue
            shown = f"(default: {d})" in text or "default" in (act.help or "")
            assert shown, (name, act.option_strings, d)


def test_a_command_that_fails_mid_way_removes_what_it_created_and_keeps_what_was_there(shipped, tmp_path, capsys):
    """verify of a policy whose weights were cut short: the new --out folder goes again; an existing one
    (with its file) stays as it was."""
    bad = tmp_path / "folder" / "robust-ra"
    shutil.copytree(ROOT / "paper_results/checkpoints/robust-ra", bad)
    (bad / "policy.pt").write_bytes(b"")
    fails_cleanly(
        ["verify", "--method", "robust-ra", "--policy-dir", str(bad), "--out", "new/verify"],
        capsys,
        "policy.pt",
        tmp_path,
    )
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "keep.md").write_text("kept")
    fails_cleanly(
        ["verify", "--method", "robust-ra", "--policy-dir", str(bad), "--out", "old"], capsys, "policy.pt", tmp_path
    )
    assert (tmp_path / "old" / "keep.md").read_text() == "kept"


def test_evaluate_that_fails_after_writing_its_results_removes_them(shipped, tmp_path, capsys, monkeypatch):
    import comparisons.reports.tables as tables

    def broken(*a, **k):
        raise ValueError("the histogram could not be drawn")

    monkeypatch.setattr(tables, "save_histogram", broken)
    fails_cleanly(
        ["evaluate", "--trials", "3", "--out", "res/r.json", "--histogram", "res/h.png"], capsys, "histogram", tmp_path
    )
    assert not (tmp_path / "res").exists()


def test_the_memory_limit_is_a_quarter_of_the_machine(monkeypatch):
    """4 GiB of memory and 4 KiB per trial: 2**18 trials fit a quarter exactly, one more does not."""
    from slide import checks

    monkeypatch.setattr(checks, "machine_memory", lambda: 4 * 2**30)
    checks.check_fits_memory("--trials", 2**18, 4096)
    with pytest.raises(ValueError, match=r"--trials 262145 needs about 1\.0 GiB.*use at most 262144"):
        checks.check_fits_memory("--trials", 2**18 + 1, 4096)


@pytest.mark.parametrize(
    "config, field, value",
    [
        ("SolverConfig", "lr_critic", float("inf")),
        ("SolverConfig", "lr_actor", float("nan")),
        ("SolverConfig", "seed", 2**63),
        ("SolverConfig", "seed", -1),
        ("SolverConfig", "device", "bogus"),
        ("SolverConfig", "hidden", 2.5),
        ("SolverConfig", "alternate_steps", -1),
        ("SolverConfig", "grad_clip", float("inf")),
        ("TrainConfig", "epochs", 0),
        ("TrainConfig", "epochs", 2.0),
        ("TrainConfig", "lr", float("nan")),
        ("TrainConfig", "patience", -1),
        ("TrainConfig", "max_minutes", -1.0),
        ("TrainConfig", "seed", -1),
        ("TrainConfig", "val_fraction", 1.0),
    ],
)
def test_library_configs_refuse_the_same_values_at_construction(config, field, value):
    """A library user gets the command line's checks: the config itself refuses the value, by name."""
    from slide.reach_avoid.config import SolverConfig
    from slide.train_predictor import TrainConfig

    cls = {"SolverConfig": SolverConfig, "TrainConfig": TrainConfig}[config]
    with pytest.raises(ValueError, match=f"{config}.{field}"):
        cls(**{field: value})


def test_a_folder_made_for_an_output_stays_when_something_else_wrote_into_it(shipped, tmp_path, capsys, monkeypatch):
    """Only the command's own outputs go: a file another process put in the new folder meanwhile stays."""
    import comparisons.reports.tables as tables

    def broken(*a, **k):
        (tmp_path / "res" / "other.txt").write_text("someone else's")
        raise ValueError("the histogram could not be drawn")

    monkeypatch.setattr(tables, "save_histogram", broken)
    assert main(["evaluate", "--trials", "3", "--out", "res/r.json", "--histogram", "res/h.png"]) == 2
    assert sorted(os.listdir(tmp_path / "res")) == ["other.txt"]
