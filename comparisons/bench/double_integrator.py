"""A double-integrator reach-avoid game with a known answer (grid value iteration), to check the solver.

State ``x = (p, v)``, dynamics over one step ``dt`` with constant acceleration ``a = u + d``::

    p+ = p + v dt + a dt^2 / 2,     v+ = v + a dt,     |u| <= u_max (robot),  |d| <= d_max (adversary)

Target: a box in (p, v) right of an obstacle box; failure: leaving the domain ``|p|, |v| <= 1``
or entering the obstacle.  To pass the obstacle (p in [-0.2, 0.2] at any v <= 0.6) the robot must
be fast, then shed speed before the target and the wall, against a disturbance that can take half
its authority.  Margins are signed box distances (L-infinity form, Lipschitz).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["DoubleIntegratorParams", "DoubleIntegratorGame", "GridSolution", "solve_grid"]


@dataclass(frozen=True)
class DoubleIntegratorParams:
    """Geometry and limits of the double-integrator game (SI-free toy units)."""

    dt: float = 0.2
    u_max: float = 1.0  # robot acceleration bound
    d_max: float = 0.5  # adversary (disturbance) acceleration bound
    p_lim: float = 1.0  # domain |p| <= p_lim
    v_lim: float = 1.0  # domain |v| <= v_lim
    target_p: tuple[float, float] = (0.4, 0.9)
    target_v: tuple[float, float] = (-0.3, 0.3)
    obstacle_p: tuple[float, float] = (-0.2, 0.2)
    obstacle_v: tuple[float, float] = (-1.0, 0.6)
    # The safe side of both margins (l <= 0, g <= 0) is scaled by safe_gain and floored at
    # -safe_floor.  Sign-preserving, so the exact reach-avoid set is unchanged; it lifts the small
    # safe-side values (a first-entry depth of one step) above the solver's known positive biases,
    # the discount's (1 - γ) sum_k l_k and the conservative twin-max critic target.
    safe_gain: float = 20.0
    safe_floor: float = 0.3
    max_steps: int = 50


def _box_margin(p, v, bp: tuple[float, float], bv: tuple[float, float]):
    """Signed L-inf distance to the box bp x bv: <= 0 inside, > 0 outside (numpy or torch)."""
    cp, hp = (bp[0] + bp[1]) / 2, (bp[1] - bp[0]) / 2
    cv, hv = (bv[0] + bv[1]) / 2, (bv[1] - bv[0]) / 2
    ap = abs(p - cp) - hp
    av = abs(v - cv) - hv
    return ap.maximum(av) if isinstance(ap, Tensor) else np.maximum(ap, av)


def _shape_safe_side(prm: DoubleIntegratorParams, m):
    """m where m > 0, else max(safe_gain * m, -safe_floor): monotone, sign-preserving, Lipschitz."""
    k, c = prm.safe_gain, prm.safe_floor
    if isinstance(m, Tensor):
        return torch.where(m > 0, m, (k * m).clamp(min=-c))
    return np.where(m > 0, m, np.maximum(k * m, -c))


def target_margin_pv(prm: DoubleIntegratorParams, p, v):
    """l(p, v): <= 0 inside the target box (safe side shaped, see DoubleIntegratorParams)."""
    return _shape_safe_side(prm, _box_margin(p, v, prm.target_p, prm.target_v))


def failure_margin_pv(prm: DoubleIntegratorParams, p, v):
    """g(p, v): > 0 outside the domain or inside the obstacle (safe side shaped)."""
    g_dom = _box_margin(p, v, (-prm.p_lim, prm.p_lim), (-prm.v_lim, prm.v_lim))
    g_obs = -_box_margin(p, v, prm.obstacle_p, prm.obstacle_v)
    m = g_dom.maximum(g_obs) if isinstance(g_dom, Tensor) else np.maximum(g_dom, g_obs)
    return _shape_safe_side(prm, m)


def step_pv(prm: DoubleIntegratorParams, p, v, a):
    """Exact one-step integration at constant acceleration a (numpy or torch)."""
    return p + v * prm.dt + 0.5 * a * prm.dt**2, v + a * prm.dt


class DoubleIntegratorGame:
    """The double integrator as a ReachAvoidGame (state = obs = (p, v); resets uniform on the domain)."""

    obs_dim = 2
    robot_action_dim = 1
    adversary_action_dim = 1

    def __init__(self, params: DoubleIntegratorParams | None = None) -> None:
        self.params = params or DoubleIntegratorParams()
        self.max_steps = int(self.params.max_steps)

    def robot_box(self) -> tuple[Tensor, Tensor]:
        m = self.params.u_max
        return torch.tensor([-m]), torch.tensor([m])

    def adversary_full_box(self) -> tuple[Tensor, Tensor]:
        m = self.params.d_max
        return torch.tensor([-m]), torch.tensor([m])

    def adversary_box(self, state: Tensor) -> tuple[Tensor, Tensor]:
        lo, hi = self.adversary_full_box()
        n = state.shape[0]
        return lo.expand(n, 1).clone(), hi.expand(n, 1).clone()

    def reset(self, n: int, generator: torch.Generator) -> Tensor:
        lim = torch.tensor([self.params.p_lim, self.params.v_lim])
        return (2 * torch.rand(n, 2, generator=generator) - 1) * lim

    def step(self, state: Tensor, u_robot: Tensor, u_adv: Tensor) -> Tensor:
        a = u_robot[:, 0] + u_adv[:, 0]
        p, v = step_pv(self.params, state[:, 0], state[:, 1], a)
        return torch.stack([p, v], dim=1)

    def observe(self, state: Tensor) -> Tensor:
        return state.clone()

    def target_margin(self, state: Tensor) -> Tensor:
        return target_margin_pv(self.params, state[:, 0], state[:, 1])

    def failure_margin(self, state: Tensor) -> Tensor:
        return failure_margin_pv(self.params, state[:, 0], state[:, 1])


@dataclass
class GridSolution:
    """Value on a (n_p, n_v) grid: ``value[i, j]`` at ``(p[i], v[j])``; V <= 0 is the reach-avoid set."""

    p: np.ndarray
    v: np.ndarray
    value: np.ndarray
    iterations: int
    converged: bool
    gamma: float
    order: str
    params: dict
    reach_steps: np.ndarray  # first iteration at which V <= 0 (worst-case steps to reach), -1 if never

    def states(self) -> np.ndarray:
        """All grid states as an (n_p * n_v, 2) array in ``value.ravel()`` order."""
        pp, vv = np.meshgrid(self.p, self.v, indexing="ij")
        return np.stack([pp.ravel(), vv.ravel()], axis=1)


def _check_game_options(order: str, gamma: float) -> None:
    if order not in ("minmax", "maxmin"):
        raise ValueError(f"order must be 'minmax' or 'maxmin', got {order!r}")
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")


def _acceleration_lattice(prm: DoubleIntegratorParams, n_actions: int) -> tuple[np.ndarray, int]:
    """The accelerations a = u + d (J,) of n_actions robot actions on [-u_max, u_max] and the disturbances
    on [-d_max, d_max] at the same spacing, and n_d, the disturbances on each side of zero."""
    du = 2 * prm.u_max / (n_actions - 1)
    n_d = int(round(prm.d_max / du))
    if n_d < 1 or abs(n_d * du - prm.d_max) > 1e-9:
        raise ValueError(f"d_max={prm.d_max} must be a positive multiple of the action spacing {du}")
    return -prm.u_max - prm.d_max + du * np.arange(n_actions + 2 * n_d), n_d


@dataclass(frozen=True)
class _Successors:
    """The successor of every (acceleration, node) (J, n, n): bilinear weights `w` on the node indices `idx`
    (the four corners) where it is inside the domain, else its exact terminal value max(l, g)."""

    inside: np.ndarray
    outside_value: np.ndarray
    idx: list
    w: list

    @classmethod
    def of(cls, prm: DoubleIntegratorParams, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> _Successors:
        n = p.size
        pp, vv = np.meshgrid(p, v, indexing="ij")
        pn, vn = step_pv(prm, pp[None], vv[None], a[:, None, None])  # (J, n, n)
        inside = (np.abs(pn) <= prm.p_lim) & (np.abs(vn) <= prm.v_lim)
        outside_value = np.maximum(target_margin_pv(prm, pn, vn), failure_margin_pv(prm, pn, vn))
        hp, hv = p[1] - p[0], v[1] - v[0]
        fi = np.clip((pn - p[0]) / hp, 0, n - 1 - 1e-9)
        fj = np.clip((vn - v[0]) / hv, 0, n - 1 - 1e-9)
        i0, j0 = np.floor(fi).astype(np.int64), np.floor(fj).astype(np.int64)
        wi, wj = fi - i0, fj - j0
        idx = [(i0 + di) * n + (j0 + dj) for di in (0, 1) for dj in (0, 1)]
        w = [(wi if di else 1 - wi) * (wj if dj else 1 - wj) for di in (0, 1) for dj in (0, 1)]
        return cls(inside, outside_value, idx, w)

    def values(self, value: np.ndarray) -> np.ndarray:
        """V(x+) (J, n, n) for a = u + d, from the node values (n, n)."""
        flat = value.ravel()
        nxt = sum(wk * flat[ik] for wk, ik in zip(self.w, self.idx))
        return np.where(self.inside, nxt, self.outside_value)


def _game_value(nxt: np.ndarray, n_actions: int, n_d: int, order: str) -> np.ndarray:
    """min over robot actions of max over disturbances of V(x+) ("minmax"; "maxmin": the robot moves second)."""
    # window k of the lattice: u_i + d_k = a_{i+k}, i over robot actions, k over disturbances
    win = np.stack([nxt[k : k + n_actions] for k in range(2 * n_d + 1)])  # (K, I, n, n)
    if order == "minmax":
        return win.max(axis=0).min(axis=0)
    return win.min(axis=1).max(axis=0)


def solve_grid(
    params: DoubleIntegratorParams | None = None,
    n: int = 200,
    n_actions: int = 41,
    gamma: float = 1.0,
    order: str = "minmax",
    tol: float = 1e-6,
    max_iter: int = 5000,
) -> GridSolution:
    """Reach-avoid value iteration on the n x n cell centres of the domain (independent of the solver).

    Backup, same terminal convention as the solver: at terminal nodes (l <= 0 or g > 0)
    ``V = max(l, g)``; elsewhere ``V = (1-γ) max(l, g) + γ max(g, min(l, min_u max_d V(x+)))``
    (γ = 1: the paper's Eq. 1; its sign equals Eq. 1 applied at terminal nodes too).
    Nodes are cell centres, so none lies on a set boundary (no exact ties V = 0).  ``V(x+)`` is
    bilinear in the node values (nearest node in the half-cell rim inside the walls); an ``x+``
    outside the domain is a failure (terminal) state, so its value ``max(l, g)`` is used exactly.
    Iterates until the largest change is below ``tol`` (the sequence decreases monotonically from
    ``max(l, g)``, so late changes only creep; ``converged`` and ``iterations`` report it).  The robot's action set is
    ``n_actions`` points on [-u_max, u_max]; the disturbance set uses the same spacing on
    [-d_max, d_max] (so a = u + d lies on one lattice).  ``order="maxmin"`` gives the value where
    the robot moves second (the other information pattern), for a discretisation diagnostic.
    """
    prm = params or DoubleIntegratorParams()
    _check_game_options(order, gamma)
    a, n_d = _acceleration_lattice(prm, n_actions)
    p = -prm.p_lim + (np.arange(n) + 0.5) * (2 * prm.p_lim / n)
    v = -prm.v_lim + (np.arange(n) + 0.5) * (2 * prm.v_lim / n)
    pp, vv = np.meshgrid(p, v, indexing="ij")
    l = target_margin_pv(prm, pp, vv)
    g = failure_margin_pv(prm, pp, vv)
    terminal = (l <= 0) | (g > 0)
    vmax = np.maximum(l, g)
    successors = _Successors.of(prm, p, v, a)

    value = vmax.copy()
    reach_steps = np.where(value <= 0, 0, -1)
    converged, it = False, 0
    for it in range(1, max_iter + 1):
        best = _game_value(successors.values(value), n_actions, n_d, order)
        new = (1 - gamma) * vmax + gamma * np.maximum(g, np.minimum(l, best))
        new = np.where(terminal, vmax, new)
        delta = np.abs(new - value).max()
        value = new
        reach_steps[(value <= 0) & (reach_steps < 0)] = it
        if delta < tol:
            converged = True
            break
    return GridSolution(
        p=p,
        v=v,
        value=value,
        iterations=it,
        converged=converged,
        gamma=gamma,
        order=order,
        params=asdict(prm),
        reach_steps=reach_steps,
    )
