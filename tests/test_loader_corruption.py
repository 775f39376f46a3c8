"""Loaders refuse bad content with one line naming the file: a table of corruptions, each written into a
copy of the shipped artefacts ($SLIDE_CHECKPOINTS), each raising ArtifactError with the file in its
message, and no file written or changed by the refusal."""

import io
import json
import shutil
from pathlib import Path

import pytest
import torch

from comparisons.calibrate_filter import FILTER_NAME, load_filter_config
from comparisons.cli import main
from comparisons.manifest import read_manifest
from comparisons.reports.sweep_report import read_eval_record
from slide import paths
from slide.io import ArtifactError
from slide.policy_io import file_sha256, load_policy
from slide.predictor_io import load_predictor
from slide.train_policy import read_run_record

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / paths.DEFAULT_ROOT


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    """A copy of the shipped policies and predictors that the loaders find through $SLIDE_CHECKPOINTS."""
    root = tmp_path / "checkpoints"
    for part in ("robust-ra", "slide", "predictors"):
        shutil.copytree(SHIPPED / part, root / part)
    monkeypatch.setenv(paths.ENV_VAR, str(root))
    return root


def _torch_bytes(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _rewrite_policy(root: Path, change) -> None:
    """Change the robust-ra export's content, and record its new checksum (as a re-export would), so
    that the loader's content checks are reached rather than the checksum's."""
    folder = root / "robust-ra"
    sd = torch.load(folder / "policy.pt", weights_only=True)
    change(sd)
    (folder / "policy.pt").write_bytes(_torch_bytes(sd))
    meta = json.loads((folder / "meta.json").read_text())
    meta["policy_sha256"] = file_sha256(folder / "policy.pt")
    (folder / "meta.json").write_text(json.dumps(meta))


def _set_meta(root: Path, change) -> None:
    meta = json.loads((root / "robust-ra/meta.json").read_text())
    change(meta)
    (root / "robust-ra/meta.json").write_text(json.dumps(meta))


def _nan_critic(sd):
    first = next(iter(sd["nets"]["critic"]))
    sd["nets"]["critic"][first] = torch.full_like(sd["nets"]["critic"][first], float("nan"))


def _cut_critic(sd):
    first = next(iter(sd["nets"]["critic"]))
    sd["nets"]["critic"][first] = sd["nets"]["critic"][first][..., :-1]


def _rewrite_predictor(root: Path, change) -> None:
    path = root / "predictors/cbp.pt"
    ck = torch.load(path, weights_only=True)
    change(ck)
    path.write_bytes(_torch_bytes(ck))


def _nan_predictor(ck):
    name = next(k for k, v in ck["state_dict"].items() if v.is_floating_point() and v.numel() > 3)
    ck["state_dict"][name] = ck["state_dict"][name].clone()
    ck["state_dict"][name].view(-1)[:3] = float("nan")


def _write(rel: str, data):
    def corrupt(root: Path) -> None:
        (root / rel).write_bytes(data(root / rel) if callable(data) else data)

    return corrupt


def _policy(root):
    load_policy("robust-ra")


def _predictor(root):
    load_predictor(paths.predictor_path("cbp"), kind="cbp")


def _filter(root):
    load_filter_config(root / "slide" / FILTER_NAME)


POLICY, META, PREDICTOR, FILTER = "robust-ra/policy.pt", "robust-ra/meta.json", "predictors/cbp.pt", "slide/filter.json"
CASES = {
    # name: (corrupt the copy, load, the file named, what the message says)
    "meta empty": (_write(META, b""), _policy, META, "is empty"),
    "meta truncated": (_write(META, lambda p: p.read_bytes()[:50]), _policy, META, "not valid JSON"),
    "meta a list": (_write(META, b"[]"), _policy, META, "holds list, not a JSON object"),
    "meta null": (_write(META, b"null"), _policy, META, "holds NoneType"),
    "meta config null": (_write(META, b'{"config": null}'), _policy, META, "config of the wrong type"),
    "meta game a list": (
        lambda r: _set_meta(r, lambda m: m["config"].update(game=[])),
        _policy,
        META,
        "config.game of the wrong type",
    ),
    "meta NaN": (_write(META, b'{"wall_time_s": NaN}'), _policy, META, "non-finite number NaN"),
    "policy altered": (_write(POLICY, lambda p: p.read_bytes()[:-1] + b"x"), _policy, POLICY, "does not match"),
    "policy non-finite": (lambda r: _rewrite_policy(r, _nan_critic), _policy, POLICY, "non-finite values in critic.*"),
    "policy no nets": (lambda r: _rewrite_policy(r, lambda sd: sd.pop("nets")), _policy, POLICY, "'nets' entry"),
    "policy no robot": (
        lambda r: _rewrite_policy(r, lambda sd: sd["nets"].pop("robot")),
        _policy,
        POLICY,
        "network robot missing",
    ),
    "policy wrong shape": (
        lambda r: _rewrite_policy(r, _cut_critic),
        _policy,
        POLICY,
        "critic does not fit the network",
    ),
    "predictor empty": (_write(PREDICTOR, b""), _predictor, PREDICTOR, "is empty"),
    "predictor truncated": (_write(PREDICTOR, lambda p: p.read_bytes()[:1000]), _predictor, PREDICTOR, "unreadable"),
    "predictor a list": (_write(PREDICTOR, _torch_bytes([1, 2])), _predictor, PREDICTOR, "does not hold a dict"),
    "predictor config null": (
        lambda r: _rewrite_predictor(r, lambda ck: ck.update(predictor_config=None)),
        _predictor,
        PREDICTOR,
        "is not a slide-predictor/1 file",
    ),
    "predictor non-finite": (
        lambda r: _rewrite_predictor(r, _nan_predictor),
        _predictor,
        PREDICTOR,
        "3 non-finite values in",
    ),
    "predictor wrong shape": (
        lambda r: _rewrite_predictor(r, lambda ck: ck["predictor_config"].update(hidden=[7])),
        _predictor,
        PREDICTOR,
        "does not match the predictor architecture",
    ),
    "filter empty": (_write(FILTER, b""), _filter, FILTER, "is empty"),
    "filter a list": (_write(FILTER, b"[0.1]"), _filter, FILTER, "holds list"),
    "filter no threshold": (_write(FILTER, b"{}"), _filter, FILTER, "no 'threshold' entry"),
    "filter threshold null": (_write(FILTER, b'{"threshold": null}'), _filter, FILTER, "holds NoneType"),
    "filter threshold a string": (_write(FILTER, b'{"threshold": "0.1"}'), _filter, FILTER, "holds str"),
    "filter threshold Infinity": (_write(FILTER, b'{"threshold": Infinity}'), _filter, FILTER, "Infinity"),
    "filter threshold a bool": (_write(FILTER, b'{"threshold": true}'), _filter, FILTER, "finite number"),
}


def _snapshot(root: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_corrupted_artefact_is_refused_naming_the_file(shipped, case):
    corrupt, load, rel, says = CASES[case]
    load(shipped)  # the intact copy loads
    corrupt(shipped)
    before = _snapshot(shipped)
    with pytest.raises(ArtifactError) as e:
        load(shipped)
    msg = str(e.value)
    assert str(shipped / rel) in msg and says in msg and "\n" not in msg, msg
    assert _snapshot(shipped) == before  # nothing written, nothing changed


RUN = {"command": "slide train-policy --method robust-ra", "preset": "quick", "options": {"out": "x"}}
MANIFEST = {"request": {}, "runs": {}, "progress": {}, "sessions": []}
EVAL = {"collision": [False], "completion": [True], "end_step": [3], "dt": 0.05, "eval_seed": 1}
READERS = {
    # name: (reader, intact content, corrupted content, what the message says)
    "run.json a list": (read_run_record, RUN, [], "holds list"),
    "run.json options null": (read_run_record, RUN, {**RUN, "options": None}, "options of the wrong type"),
    "run.json empty": (read_run_record, RUN, "", "is empty"),
    "manifest no request": (read_manifest, MANIFEST, {k: v for k, v in MANIFEST.items() if k != "request"}, "request"),
    "manifest runs null": (read_manifest, MANIFEST, {**MANIFEST, "runs": None}, "'runs' holds NoneType"),
    "manifest sessions a dict": (read_manifest, MANIFEST, {**MANIFEST, "sessions": {}}, "'sessions' holds dict"),
    "manifest truncated": (read_manifest, MANIFEST, '{"request": {', "not valid JSON"),
    "eval lengths differ": (read_eval_record, EVAL, {**EVAL, "end_step": [3, 4]}, "different lengths"),
    "eval no dt": (read_eval_record, EVAL, {k: v for k, v in EVAL.items() if k != "dt"}, "no 'dt' entry"),
    "eval null": (read_eval_record, EVAL, None, "holds NoneType"),
    "eval dt zero": (read_eval_record, EVAL, {**EVAL, "dt": 0}, "dt must be a positive number"),
}


@pytest.mark.parametrize("case", sorted(READERS))
def test_a_corrupted_run_record_manifest_or_eval_record_is_refused_naming_the_file(tmp_path, case):
    reader, good, bad, says = READERS[case]
    path = tmp_path / "record.json"
    path.write_text(json.dumps(good))
    assert reader(path) == good
    path.write_text(bad if isinstance(bad, str) else json.dumps(bad))
    before = path.read_bytes()
    with pytest.raises(ArtifactError) as e:
        reader(path)
    assert str(path) in str(e.value) and says in str(e.value) and "\n" not in str(e.value), str(e.value)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["record.json"]


def test_a_policy_loaded_as_another_method_is_refused_naming_both(shipped, capsys):
    """`slide evaluate --methods marginal-ra --policy-dir marginal-ra=<a SLIDE export>` exits 2 naming both."""
    argv = ["evaluate", "--methods", "marginal-ra", "--trials", "2", "--policy-dir", f"marginal-ra={shipped / 'slide'}"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "records a slide policy, but it was loaded as marginal-ra" in err and str(shipped / "slide") in err


def test_a_nan_predictor_is_refused_at_load(tmp_path):
    """A predictor whose weights went NaN in memory and was saved is refused when loaded again."""
    from slide.predictor_io import save_predictor
    from slide.train_predictor import TrainConfig

    model = load_predictor(SHIPPED / "predictors/marginal.pt", kind="marginal")
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    meta = model.meta
    path = tmp_path / "nan.pt"
    save_predictor(
        model,
        path,
        scene_config=meta["scene_config"],
        data_config=meta["data_config"],
        train_config=TrainConfig(),
        metrics={},
        command="test",
    )
    n = next(model.parameters()).numel()
    with pytest.raises(ArtifactError, match=rf"nan\.pt: {n} non-finite values in "):
        load_predictor(path)


def test_a_resume_from_a_damaged_run_json_exits_2_naming_it(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("[]")
    assert main(["train-policy", "--method", "robust-ra", "--resume", "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"training run record {run / 'run.json'} holds list" in err and "\n" not in err.strip()
    assert sorted(p.name for p in run.iterdir()) == ["run.json"]


@pytest.mark.parametrize("config", [None, [], "x"])
def test_a_dataset_without_its_data_config_is_refused_naming_it(tmp_path, config):
    from slide.data import ARRAY_KEYS, DATA_FORMAT, load_dataset

    path = tmp_path / "d.pt"
    path.write_bytes(
        _torch_bytes({"format": DATA_FORMAT, "data_config": config} | {k: torch.zeros(1) for k in ARRAY_KEYS})
    )
    with pytest.raises(ArtifactError, match=rf"{path} is not a {DATA_FORMAT} file"):
        load_dataset(path)
