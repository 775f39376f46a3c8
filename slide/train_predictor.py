"""Train a marginal or conditional behaviour predictor, save and load checkpoints.

Adam on minibatches, a validation split by trajectory (points of one trajectory are strongly
correlated, so they never straddle the split), early stopping on the validation loss (the best
state is kept), a learning-rate halving on plateaus and an optional wall-time cap. The checkpoint holds the
weights with the normalisation statistics, the predictor and training configs, the scene and data
configs, the metrics and the wall time; it is written atomically.
"""

from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from .data import load_dataset
from .io import atomic_write_json
from .predictor_io import save_predictor, train_command
from .predictors import (
    BehaviorPredictor,
    PredictorConfig,
    check_kind,
    dataset_examples,
    displacement_errors,
    predictor_loss,
)
from .scene import Scene
from .training_checks import check_finite_parameters, finite_scalar


@dataclass(frozen=True)
class TrainConfig:
    # 30: what the shipped CBP ran (the shipped predictors stopped at the former default, a 15-min
    # wall-time cap, after 33 and 30 epochs); a count, not a clock, so every machine trains the same
    epochs: int = 30
    batch_size: int = 512
    lr: float = 1e-3
    val_fraction: float = 0.1
    patience: int = 6  # epochs without a better validation loss before stopping
    lr_patience: int = 2  # epochs without improvement before halving the learning rate
    max_minutes: float | None = None  # optional wall-time cap (the result then depends on the machine)
    seed: int = 0

    def __post_init__(self):
        from safefilters.interface import check_number

        from .checks import check_count, check_seed

        for name, low in (("epochs", 1), ("batch_size", 1), ("patience", 1), ("lr_patience", 0)):
            check_count(f"TrainConfig.{name}", getattr(self, name), low)
        check_number("TrainConfig.lr", self.lr, 0.0, strict_low=True)
        check_number("TrainConfig.val_fraction", self.val_fraction, 0.0, high=1.0)
        if self.val_fraction == 1.0:
            raise ValueError("TrainConfig.val_fraction must be < 1 (some trajectories must train), got 1.0")
        if self.max_minutes is not None:
            check_number("TrainConfig.max_minutes", self.max_minutes, 0.0)
        check_seed("TrainConfig.seed", self.seed)


@torch.no_grad()
def _evaluate(model: BehaviorPredictor, feats, targets, batch: int = 8192) -> dict:
    tot = {"loss": 0.0, "nll": 0.0, "mse": 0.0, "ade": 0.0, "fde": 0.0}
    n = feats.shape[0]
    for i in range(0, n, batch):
        f, y = feats[i : i + batch], targets[i : i + batch]
        logits, mean, std = model(f)
        loss, nll, mse = predictor_loss(logits, mean, std, model.normalise_targets(y))
        gmm = model.predict(f)
        now = model.current_human_ee(f)
        ade, fde = displacement_errors(gmm, y[..., :2] + now[:, None])
        k = f.shape[0]
        for key, v in (("loss", loss), ("nll", nll), ("mse", mse), ("ade", ade.mean()), ("fde", fde.mean())):
            tot[key] += float(v) * k
    return {k: v / n for k, v in tot.items()}


def _predictor_config(data: dict, kind: str, pcfg: PredictorConfig | None) -> PredictorConfig:
    """`pcfg`, or the default one of `kind` for the dataset's scene; a ValueError if it disagrees with the data."""
    pcfg = pcfg or PredictorConfig(kind=kind, n_objects=len(data["scene_config"]["objects"]))
    if pcfg.kind != kind:
        raise ValueError(f"predictor config kind {pcfg.kind} != {kind}")
    dc = data["data_config"]
    for k in ("history_steps", "pred_steps", "plan_steps"):
        if dc[k] != getattr(pcfg, k):
            raise ValueError(f"dataset {k} = {dc[k]} but the predictor expects {getattr(pcfg, k)}")
    return pcfg


def _split(n: int, val_fraction: float, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """A random split of n trajectories into (validation, training) indices (none validate when n = 1)."""
    perm = torch.randperm(n, generator=g)
    n_val = max(1, int(round(val_fraction * n))) if n > 1 else 0
    val_tr, train_tr = perm[:n_val], perm[n_val:]
    if train_tr.numel() == 0:
        raise ValueError("the dataset is too small for a training/validation split")
    return val_tr, train_tr


def _train_epoch(model: BehaviorPredictor, opt, tr: dict, batch_size: int, g: torch.Generator, epoch: int) -> float:
    """One pass over the training points in a random order; their mean training loss."""
    x_train, y_train = tr["features"], tr["targets"]
    p = x_train.shape[0]
    model.train()
    order = torch.randperm(p, generator=g)
    run = 0.0
    for i in range(0, p, batch_size):
        idx = order[i : i + batch_size]
        logits, mean, std = model(x_train[idx])
        loss, _, _ = predictor_loss(logits, mean, std, model.normalise_targets(y_train[idx]))
        value = finite_scalar(loss, "training loss", f"epoch {epoch + 1}, batch {i // batch_size + 1}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        run += value * idx.numel()
    return run / p


def _epoch_bar(epochs: int, kind: str, show: bool):
    """The epochs as a tqdm progress bar (disabled unless `show`)."""
    from tqdm import tqdm

    return tqdm(range(epochs), desc=f"train {kind}", disable=not show)


def _validate(model: BehaviorPredictor, va: dict, epoch: int) -> dict:
    """The validation metrics after an epoch; a ValueError naming the epoch if the loss or a weight is not finite."""
    model.eval()
    val = _evaluate(model, va["features"], va["targets"])
    finite_scalar(val["loss"], "validation loss", f"epoch {epoch + 1}")
    check_finite_parameters({"predictor": model}, f"epoch {epoch + 1}")
    return val


def _log_epoch(row: dict, log) -> None:
    """One line of an epoch's history row (when there is no progress bar)."""
    log(
        f"epoch {row['epoch']}: train {row['train_loss']:.4f} val {row['val_loss']:.4f} "
        f"ade {row['val_ade']:.4f} fde {row['val_fde']:.4f} ({row['time_s']:.0f} s)"
    )


def _stop_reason(cfg: TrainConfig, since_best: int, t0: float) -> str | None:
    """Why training stops after this epoch (early stop, wall-time cap), or None to go on."""
    if since_best >= cfg.patience:
        return f"early stop (no better validation loss for {cfg.patience} epochs)"
    if cfg.max_minutes is not None and time.time() - t0 > 60 * cfg.max_minutes:
        return f"wall-time cap ({cfg.max_minutes} min)"
    return None


def train_predictor(
    data: dict,
    kind: str,
    cfg: TrainConfig = TrainConfig(),
    pcfg: PredictorConfig | None = None,
    progress: bool | None = None,
    log=print,
) -> tuple[BehaviorPredictor, dict]:
    """Train on a dataset dict (from `load_dataset`); return the best model and its metrics."""
    check_kind(kind)
    t0 = time.time()
    g = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    pcfg = _predictor_config(data, kind, pcfg)
    val_tr, train_tr = _split(data["state"].shape[0], cfg.val_fraction, g)
    tr = dataset_examples(data, pcfg, train_tr)
    va = dataset_examples(data, pcfg, val_tr) if val_tr.numel() else tr
    model = BehaviorPredictor(pcfg)
    model.set_statistics(tr["features"], tr["targets"])
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=cfg.lr_patience)
    best, best_state, since_best, history = math.inf, None, 0, []
    show = sys.stderr.isatty() if progress is None else progress
    bar = _epoch_bar(cfg.epochs, kind, show)
    stop_reason = "max epochs"
    for epoch in bar:
        train_loss = _train_epoch(model, opt, tr, cfg.batch_size, g, epoch)
        val = _validate(model, va, epoch)
        sched.step(val["loss"])
        row = {"epoch": epoch + 1, "train_loss": train_loss, **{f"val_{k}": v for k, v in val.items()}}
        row.update(lr=opt.param_groups[0]["lr"], time_s=time.time() - t0)
        history.append(row)
        bar.set_postfix(train=f"{row['train_loss']:.3f}", val=f"{val['loss']:.3f}", fde=f"{val['fde']:.3f}")
        if not show and log is not None:
            _log_epoch(row, log)
        if val["loss"] < best - 1e-4:
            best, best_state, since_best = val["loss"], copy.deepcopy(model.state_dict()), 0
        else:
            since_best += 1
        stop = _stop_reason(cfg, since_best, t0)
        if stop is not None:
            stop_reason = stop
            break
    bar.close()
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    metrics = {
        "train_trajectories": int(train_tr.numel()),
        "val_trajectories": int(val_tr.numel()),
        "train_points": int(tr["features"].shape[0]),
        "val_points": int(va["features"].shape[0]),
        "epochs_run": len(history),
        "stop_reason": stop_reason,
        "best_val": _evaluate(model, va["features"], va["targets"]),
        "history": history,
        "wall_time_s": time.time() - t0,
    }
    return model, metrics


def train_from_file(
    data_path,
    kind: str,
    out,
    cfg: TrainConfig = TrainConfig(),
    scene: Scene | None = None,
    progress: bool | None = None,
    command: str | None = None,
) -> dict:
    """The `slide train-predictor` body: load, train, save checkpoint and `<out>.meta.json`."""

    scene = scene or Scene()
    data = load_dataset(data_path, scene)
    model, metrics = train_predictor(data, kind, cfg, progress=progress)
    command = command or train_command(kind, out, data_path)
    meta = save_predictor(
        model,
        out,
        scene_config=scene.config.to_dict(),
        data_config=data["data_config"],
        train_config=cfg,
        metrics=metrics,
        command=command,
    )
    short = {k: v for k, v in meta.items() if k != "metrics"}
    short["metrics"] = {k: v for k, v in metrics.items() if k != "history"}
    out = Path(out)
    atomic_write_json(out.with_name(out.stem + ".meta.json"), short, sort_keys=True)
    return short
