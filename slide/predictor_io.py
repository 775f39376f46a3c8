"""Predictor checkpoints: save and load (with the checks every loader makes), apart from training,
so that deploying a belief game never imports the trainer."""

from __future__ import annotations

from dataclasses import asdict

from .data import check_scene_config, safe_torch_load
from .io import ArtifactError, atomic_torch_save, git_commit, refuse_nonfinite
from .predictors import BehaviorPredictor, PredictorConfig
from .scene import Scene

CHECKPOINT_FORMAT = "slide-predictor/1"
DEFAULT_DATA = "runs/data/train.pt"


def train_command(kind: str, out, data=DEFAULT_DATA) -> str:
    """The command that trains a predictor of `kind` into `out` (quoted in every loader's error)."""
    return f"slide train-predictor --kind {kind} --data {data} --out {out}"


def save_predictor(
    model: BehaviorPredictor, path, *, scene_config: dict, data_config: dict, train_config, metrics: dict, command: str
) -> dict:
    """Write the checkpoint atomically; return its metadata (also what meta.json holds)."""
    meta = {
        "format": CHECKPOINT_FORMAT,
        "kind": model.config.kind,
        "command": command,
        "commit": git_commit(),
        "wall_time_s": float(metrics.get("wall_time_s", float("nan"))),
        "predictor_config": model.config.to_dict(),
        "train_config": asdict(train_config),
        "scene_config": scene_config,
        "data_config": data_config,
        "metrics": metrics,
    }
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    atomic_torch_save({**meta, "state_dict": state}, path)
    return meta


def _checked_contents(path, ck: dict, how: str) -> None:
    """Refuse a checkpoint without its parts (format, kind, config, weights) or with non-finite weights."""
    parts = {"predictor_config": dict, "state_dict": dict, "kind": str}
    if ck.get("format") != CHECKPOINT_FORMAT or any(not isinstance(ck.get(k), t) for k, t in parts.items()):
        raise ArtifactError(f"predictor checkpoint {path} is not a {CHECKPOINT_FORMAT} file; produce it with `{how}`")
    groups: dict = {}
    for name, tensor in ck["state_dict"].items():
        groups.setdefault(str(name).split(".")[0], {})[name] = tensor
    try:
        refuse_nonfinite(path, groups)
    except ArtifactError as e:
        raise ArtifactError(f"predictor checkpoint {e}; produce it with `{how}`") from None


def load_predictor(path, scene: Scene | None = None, kind: str | None = None) -> BehaviorPredictor:
    """Load a checkpoint; errors name the file and the command that produces it: missing
    (FileNotFoundError), or empty, truncated, damaged, non-finite, another scene's or another kind's
    (ArtifactError)."""
    how = train_command(kind or "marginal|cbp", path)
    ck = safe_torch_load(path, "predictor checkpoint", how)
    _checked_contents(path, ck, how)
    how = train_command(ck["kind"], path)
    if kind is not None and ck["kind"] != kind:
        raise ArtifactError(
            f"predictor checkpoint {path} holds a {ck['kind']} predictor, not {kind}; "
            f"produce one with `{train_command(kind, path)}`"
        )
    if scene is not None:
        check_scene_config(ck, scene, path, "predictor checkpoint", how)
    try:
        model = BehaviorPredictor(PredictorConfig.from_dict(ck["predictor_config"]))
        model.load_state_dict(ck["state_dict"])
    except (KeyError, RuntimeError, TypeError, ValueError) as e:
        raise ArtifactError(
            f"predictor checkpoint {path} does not match the predictor architecture "
            f"({str(e).splitlines()[0]}); produce it with `{how}`"
        ) from None
    model.eval()
    model.meta = {k: v for k, v in ck.items() if k != "state_dict"}
    return model
