"""Marginal and conditional behaviour predictors (paper Sec. IV-V).

Both are 3-layer MLPs (three linear layers: input -> 256 -> 256 -> output, ReLU) that output a
Gaussian mixture with M = 5 modes and diagonal covariances over the human's next 1 s:

- positions: the human end effector at t+1 .. t+10, *relative to its end effector at t* inside the
  network (so the net learns displacements, which do not depend on where the arm is); `predict`
  adds the current end effector back, so a `GMM` holds absolute world positions (m);
- torques: the human's torques at t .. t+9 (N·m, absolute), which the control bound needs.

Inputs (one flat vector per point, `make_features`; raw units, the predictor normalises with
statistics stored in its checkpoint):

    [robot ee t-9..t (10 x 2), human ee t-9..t (10 x 2), object positions (G x 2), object classes (G)]
    + for the CBP: [robot ee plan t+1..t+20 (20 x 2)]

The goal positions and classes are constant in this scene (the paper feeds them anyway); their
normalisation has a floor on the std so they are harmless constants. Loss (the paper's, after
Tolstaya et al.): GMM negative log-likelihood + MSE of the most likely (largest weight) mode, both
per output dimension in normalised units.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .bounds import control_bound_from_torques

Tensor = torch.Tensor
PREDICTOR_KINDS = ("marginal", "cbp")
CHANNELS = 4  # per predicted step: human ee x, y (m) and torques u1, u2 (N·m)


def check_kind(kind: str) -> str:
    if kind not in PREDICTOR_KINDS:
        raise ValueError(f"unknown predictor kind {kind!r}; choose marginal or cbp")
    return kind


@dataclass(frozen=True)
class PredictorConfig:
    kind: str = "cbp"
    modes: int = 5
    hidden: tuple[int, ...] = (256, 256)  # 3 linear layers in all
    history_steps: int = 10
    pred_steps: int = 10
    plan_steps: int = 20
    n_objects: int = 4
    min_std: float = 1e-3  # normalised units
    # the control bound (paper Eq. 3-4): delta-likely = mean ± z·std per step and joint; modes of
    # weight >= epsilon (the likeliest always) are united
    bound_z: float = 2.0
    bound_epsilon: float = 0.05
    # the predicted steps the bound's time-wise min and max run over: 0 = the whole horizon (Eq. 3,
    # the next second); 1 = the next control step only (the box the adversary's next action needs)
    bound_steps: int = 0

    def __post_init__(self):
        if not 0 <= self.bound_steps <= self.pred_steps:
            raise ValueError(
                f"PredictorConfig.bound_steps must lie in [0, pred_steps = {self.pred_steps}], got {self.bound_steps}"
            )

    @property
    def input_dim(self) -> int:
        d = 4 * self.history_steps + 3 * self.n_objects
        return d + 2 * self.plan_steps if self.kind == "cbp" else d

    @property
    def output_dim(self) -> int:
        return self.modes * (1 + 2 * self.pred_steps * CHANNELS)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PredictorConfig:
        d = dict(d)
        d["hidden"] = tuple(d["hidden"])
        return cls(**d)


def make_features(
    robot_hist: Tensor, human_hist: Tensor, objects: Tensor, classes: Tensor, plan: Tensor | None = None
) -> Tensor:
    """Flat predictor input (B, D), float32.

    robot_hist, human_hist: (B, 10, 2) end effectors t-9 .. t (oldest first); objects (G, 2);
    classes (G,); plan (B, 20, 2) robot end effector t+1 .. t+20 (CBP only).
    """
    b = robot_hist.shape[0]
    parts = [
        robot_hist.reshape(b, -1),
        human_hist.reshape(b, -1),
        objects.reshape(1, -1).expand(b, -1),
        classes.reshape(1, -1).to(robot_hist.dtype).expand(b, -1),
    ]
    if plan is not None:
        parts.append(plan.reshape(b, -1))
    return torch.cat([p.to(torch.float32) for p in parts], dim=1)


@dataclass
class GMM:
    """A batch of Gaussian mixtures over the human's next 1 s, in physical units.

    logits (B, M); mean, std (B, M, H, 4) with channels (ee x, ee y) absolute world metres and
    (u1, u2) N·m; positions are at t+1 .. t+H, torques at t .. t+H-1."""

    logits: Tensor
    mean: Tensor
    std: Tensor

    @property
    def weights(self) -> Tensor:
        return torch.softmax(self.logits, dim=-1)

    @property
    def positions(self) -> Tensor:
        return self.mean[..., :2]

    @property
    def torques(self) -> Tensor:
        return self.mean[..., 2:]

    @property
    def torque_std(self) -> Tensor:
        return self.std[..., 2:]

    def most_likely(self) -> Tensor:
        """Mean (B, H, 4) of the largest-weight mode."""
        idx = self.logits.argmax(-1)
        return self.mean[torch.arange(self.mean.shape[0]), idx]


def belief_features(gmm: GMM) -> Tensor:
    """The paper's 15-D belief (B, 15): per mode m (network order), [x_end, y_end, weight], where
    (x_end, y_end) is the mode's predicted human end effector at the horizon end (world, m)."""
    end = gmm.positions[:, :, -1, :]  # (B, M, 2)
    return torch.cat([end, gmm.weights[..., None]], dim=-1).flatten(1)


def gmm_nll(logits: Tensor, mean: Tensor, std: Tensor, y: Tensor) -> Tensor:
    """-log p(y) (B,) of a diagonal GMM: logits (B, M), mean/std (B, M, ...), y (B, ...)."""
    dims = tuple(range(2, mean.ndim))
    z = (y[:, None] - mean) / std
    log_n = (-0.5 * z * z - torch.log(std) - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(dims)
    return -torch.logsumexp(torch.log_softmax(logits, -1) + log_n, dim=-1)


def predictor_loss(logits: Tensor, mean: Tensor, std: Tensor, y: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(loss, nll, mse): NLL per dimension + MSE of the largest-weight mode (normalised units)."""
    d = y[0].numel()
    nll = gmm_nll(logits, mean, std, y).mean() / d
    best = mean[torch.arange(mean.shape[0]), logits.argmax(-1).detach()]
    mse = ((best - y) ** 2).mean()
    return nll + mse, nll, mse


class BehaviorPredictor(nn.Module):
    """MLP -> GMM. Normalisation statistics are buffers, so they travel with the state dict."""

    x_mean: Tensor  # buffers, registered in __init__
    x_std: Tensor
    y_mean: Tensor
    y_std: Tensor
    meta: dict  # the checkpoint's other entries, set by predictor_io.load_predictor

    def __init__(self, config: PredictorConfig):
        super().__init__()
        check_kind(config.kind)
        self.config = c = config
        dims = (c.input_dim, *c.hidden)
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(dims[-1], c.output_dim))
        self.net = nn.Sequential(*layers)
        h = c.pred_steps
        self.register_buffer("x_mean", torch.zeros(c.input_dim))
        self.register_buffer("x_std", torch.ones(c.input_dim))
        self.register_buffer("y_mean", torch.zeros(h, CHANNELS))
        self.register_buffer("y_std", torch.ones(h, CHANNELS))
        hist = c.history_steps
        # where the human's current end effector sits in the feature vector
        self._human_now = slice(2 * hist + 2 * (hist - 1), 4 * hist)

    def set_statistics(self, x: Tensor, y: Tensor, floor_x: float = 1e-2, floor_y: float = 1e-4) -> None:
        """Normalisation from training inputs x (P, D) and raw targets y (P, H, 4)."""
        self.x_mean.copy_(x.mean(0))
        self.x_std.copy_(x.std(0).clamp_min(floor_x))
        self.y_mean.copy_(y.mean(0))
        self.y_std.copy_(y.std(0).clamp_min(floor_y))

    def statistics(self) -> dict:
        return {k: getattr(self, k).clone() for k in ("x_mean", "x_std", "y_mean", "y_std")}

    def current_human_ee(self, features: Tensor) -> Tensor:
        return features[:, self._human_now]

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Raw features (B, D) -> (logits (B, M), mean, std (B, M, H, 4)) in *normalised* target units."""
        c = self.config
        out = self.net((features - self.x_mean) / self.x_std)
        m, h = c.modes, c.pred_steps
        logits = out[:, :m]
        rest = out[:, m:].view(-1, m, 2, h, CHANNELS)
        mean, std = rest[:, :, 0], F.softplus(rest[:, :, 1]) + c.min_std
        return logits, mean, std

    def normalise_targets(self, y: Tensor) -> Tensor:
        return (y - self.y_mean) / self.y_std

    def predict(self, features: Tensor) -> GMM:
        """Batched prediction in physical units (positions absolute in the world)."""
        features = features.to(torch.float32)
        logits, mean, std = self(features)
        mean = mean * self.y_std + self.y_mean
        std = std * self.y_std
        now = self.current_human_ee(features)
        pos = mean[..., :2] + now[:, None, None, :]
        return GMM(logits, torch.cat([pos, mean[..., 2:]], -1), std)

    def bound(
        self, features: Tensor, low: Tensor, high: Tensor, z: float | None = None, epsilon: float | None = None
    ) -> tuple[Tensor, Tensor]:
        """The inferred human control bound (B, 2) x 2 from features, in one batched call.

        Only the mixture weights and the torque heads of the last layer are evaluated."""
        _, lo, hi = self._fast_outputs(features, low, high, z, epsilon, belief=False)
        return lo, hi

    def belief_and_bound(
        self, features: Tensor, low: Tensor, high: Tensor, z: float | None = None, epsilon: float | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """(belief (B, 15) as `belief_features(predict(f))`, bound low, bound high) in one call,
        evaluating only the heads they need (weights, end positions, torques)."""
        return self._fast_outputs(features, low, high, z, epsilon, belief=True)

    def _fast_outputs(self, features, low, high, z, epsilon, belief: bool):
        c = self.config
        z = c.bound_z if z is None else z
        epsilon = c.bound_epsilon if epsilon is None else epsilon
        features = features.to(torch.float32)
        rows_mean, rows_std = self._torque_head_rows()
        linears = [mod for mod in self.net if isinstance(mod, nn.Linear)]
        first, last = linears[0], linears[-1]
        # the input normalisation folded into the first layer; ReLUs in place (fewer big allocations)
        w0 = first.weight / self.x_std
        hidden = F.linear(features, w0, first.bias - w0 @ self.x_mean).relu_()
        for lin in linears[1:-1]:
            hidden = F.linear(hidden, lin.weight, lin.bias).relu_()
        m, h = c.modes, c.pred_steps
        # small products with contiguous outputs (elementwise kernels are much slower on strided views)
        logits = F.linear(hidden, last.weight[:m], last.bias[:m])
        bel = None
        if belief:
            rows_end = (torch.arange(m)[:, None] * (2 * h * CHANNELS) + (h - 1) * CHANNELS + torch.arange(2)) + m
            end = F.linear(hidden, last.weight[rows_end.flatten()], last.bias[rows_end.flatten()]).view(-1, m, 2)
            end = end * self.y_std[-1, :2] + self.y_mean[-1, :2] + self.current_human_ee(features)[:, None]
            bel = torch.cat([end, torch.softmax(logits, -1)[..., None]], -1).flatten(1)
        hb = c.bound_steps or h  # the steps the bound covers (rows_mean/rows_std hold only those)
        ys, ym = self.y_std[:hb, 2:].T.reshape(1, 1, 2, hb), self.y_mean[:hb, 2:].T.reshape(1, 1, 2, hb)
        mean = F.linear(hidden, last.weight[rows_mean], last.bias[rows_mean]).view(-1, m, 2, hb).mul_(ys).add_(ym)
        std = F.softplus(F.linear(hidden, last.weight[rows_std], last.bias[rows_std])).view(-1, m, 2, hb)
        std.add_(c.min_std).mul_(ys)
        lo, hi = control_bound_from_torques(logits, mean, std, low, high, z, epsilon, time_dim=-1)
        return bel, lo, hi

    def _torque_head_rows(self) -> tuple[Tensor, Tensor]:
        """Rows of the last layer for the torque means and for the torque stds, each ordered
        (mode, joint, step) so the bound's reductions over time run on contiguous memory."""
        rows = getattr(self, "_torque_rows", None)
        if rows is None:
            c = self.config
            m, h = c.modes, c.pred_steps
            full = torch.arange(m * 2 * h * CHANNELS).view(m, 2, h, CHANNELS)[..., 2:] + m  # (m, mean|std, h, joint)
            full = full.transpose(-1, -2)[..., : c.bound_steps or h]  # (m, mean|std, joint, steps the bound covers)
            rows = self._torque_rows = (full[:, 0].flatten(), full[:, 1].flatten())
        return rows


# --- examples from a dataset --------------------------------------------------------------------


def point_indices(data: dict, cfg: PredictorConfig):
    """Index tensors for every prediction point of a dataset (see slide.data's time line)."""
    n = data["state"].shape[0]
    p = int(data["episode_steps"]) - cfg.pred_steps
    t = torch.arange(p)
    hist = (t[:, None] + torch.arange(-cfg.history_steps + 1, 1)[None]).clamp_min(0)  # (P, 10)
    fut = t[:, None] + torch.arange(1, cfg.pred_steps + 1)[None]  # (P, 10)
    tq = t[:, None] + torch.arange(cfg.pred_steps)[None]
    plan = t[:, None] + torch.arange(1, cfg.plan_steps + 1)[None]  # (P, 20)
    return n, p, t, hist, fut, tq, plan


def dataset_examples(data: dict, cfg: PredictorConfig, trajectories: Tensor | None = None) -> dict:
    """Flattened examples of (a subset of) a dataset: features (P, D), raw targets (P, H, 4)
    (relative positions, torques), the interactive mask (P,), trajectory and step indices (P,)."""
    n, p, t, hist, fut, tq, plan = point_indices(data, cfg)
    tr = torch.arange(n) if trajectories is None else trajectories
    r_ee, h_ee = data["robot_ee"][tr], data["human_ee"][tr]
    objects = torch.as_tensor(data["scene_config"]["objects"], dtype=torch.float32)
    classes = torch.as_tensor(data["scene_config"]["object_classes"], dtype=torch.float32)
    k = tr.numel()
    rh = r_ee[:, hist].reshape(k * p, cfg.history_steps, 2)
    hh = h_ee[:, hist].reshape(k * p, cfg.history_steps, 2)
    pl = r_ee[:, plan].reshape(k * p, cfg.plan_steps, 2) if cfg.kind == "cbp" else None
    feats = make_features(rh, hh, objects, classes, pl)
    now = h_ee[:, t][:, :, None, :]
    pos = (h_ee[:, fut] - now).reshape(k * p, cfg.pred_steps, 2)
    torque = data["human_torque"][tr][:, tq].reshape(k * p, cfg.pred_steps, 2)
    return {
        "features": feats,
        "targets": torch.cat([pos, torque], -1).float(),
        "interactive": data["interactive"][tr][:, :p].reshape(-1),
        "trajectory": tr[:, None].expand(k, p).reshape(-1),
        "step": t[None].expand(k, p).reshape(-1),
    }


def displacement_errors(gmm: GMM, true_pos: Tensor) -> tuple[Tensor, Tensor]:
    """ADE and FDE (B,) in metres of the most likely mode against true positions (B, H, 2)."""
    d = (gmm.most_likely()[..., :2] - true_pos).norm(dim=-1)
    return d.mean(-1), d[:, -1]
