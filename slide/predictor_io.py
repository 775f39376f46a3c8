"""Predictor checkpoints: save and load (with the checks every loader makes), apart from training,
so that deploying a belief game never imports the trainer."""

from __future__ import annotations

from dataclasses import asdict

from .data import check_scene_config, safe_torch_load
from .io import atomic_torch_save, git_commit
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


def load_predictor(path, scene: Scene | None = None, kind: str | None = None) -> BehaviorPredictor:
    """Load a checkpoint; errors (missing, truncated, other scene, other kind) name the file and
    the command that produces it."""
    how = train_command(kind or "marginal|cbp", path)
    ck = safe_torch_load(path, "predictor checkpoint", how)
    if ck.get("format") != CHECKPOINT_FORMAT or "state_dict" not in ck or "predictor_config" not in ck:
        raise ValueError(f"predictor checkpoint {path} is not a {CHECKPOINT_FORMAT} file; produce it with `{how}`")
    how = train_command(ck["kind"], path)
    if kind is not None and ck["kind"] != kind:
        raise ValueError(
            f"predictor checkpoint {path} holds a {ck['kind']} predictor, not {kind}; "
            f"produce one with `{train_command(kind, path)}`"
        )
    if scene is not None:
        check_scene_config(ck, scene, path, "predictor checkpoint", how)
    model = BehaviorPredictor(PredictorConfig.from_dict(ck["predictor_config"]))
    try:
        model.load_state_dict(ck["state_dict"])
    except RuntimeError as e:
        raise ValueError(
            f"predictor checkpoint {path} does not match the predictor architecture "
            f"({str(e).splitlines()[0]}); produce it with `{how}`"
        ) from None
    model.eval()
    model.meta = {k: v for k, v in ck.items() if k != "state_dict"}
    return model
