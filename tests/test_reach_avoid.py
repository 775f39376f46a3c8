"""Reach-avoid solver: backup, terminal handling, projection, checkpoints, and the known-answer game."""

from __future__ import annotations

import copy
import json
import math
import os
import time

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from solver_configs import tiny_config

from comparisons.bench.double_integrator import DoubleIntegratorGame, solve_grid
from slide.reach_avoid import (
    CheckpointError,
    ReachAvoidSolver,
    SolverConfig,
    gamma_at,
    reach_avoid_target,
    validate_game,
)
from slide.reach_avoid.buffer import ReplayBuffer
from slide.reach_avoid.networks import SquashedGaussianActor, to_box


class CounterGame:
    """x counts steps; the target is x >= reach (never if reach is None); the failure never happens."""

    obs_dim, robot_action_dim, adversary_action_dim = 1, 1, 1

    def __init__(self, reach: float | None, max_steps: int) -> None:
        self.reach, self.max_steps = reach, max_steps

    def robot_box(self):
        return torch.tensor([-1.0]), torch.tensor([1.0])

    def adversary_full_box(self):
        return torch.tensor([-2.0]), torch.tensor([2.0])

    def adversary_box(self, state):
        # a per-state box inside the full box: [-(1 + x/10), 0.5] clipped to [-2, 2]
        lo = (-(1.0 + state[:, :1] / 10)).clamp(min=-2.0)
        return lo, torch.full_like(lo, 0.5)

    def reset(self, n, generator):
        return torch.zeros(n, 1)

    def step(self, state, u_robot, u_adv):
        return state + 1.0

    def observe(self, state):
        return state / 10

    def target_margin(self, state):
        if self.reach is None:
            return torch.ones(state.shape[0])
        return self.reach - state[:, 0]

    def failure_margin(self, state):
        return -torch.ones(state.shape[0])


# ---------------------------------------------------------------------------- backup
def test_backup_matches_hand_computed_values():
    l = torch.tensor([0.5, 0.3, 0.3, -0.2, 0.5])
    g = torch.tensor([-0.2, -0.5, -0.1, -0.4, 0.1])
    q = torch.tensor([-0.1, 0.8, -0.7, 5.0, -5.0])
    term = torch.tensor([False, False, False, True, True])
    y = reach_avoid_target(l, g, q, term, gamma=0.9)
    # 0.1*0.5 + 0.9*max(-0.2, min(0.5, -0.1)) ; 0.1*0.3 + 0.9*max(-0.5, min(0.3, 0.8));
    # 0.1*0.3 + 0.9*max(-0.1, min(0.3, -0.7)) ; terminal max(l, g) twice
    expected = torch.tensor([0.05 - 0.09, 0.03 + 0.27, 0.03 - 0.09, -0.2, 0.5])
    torch.testing.assert_close(y, expected)


def test_terminal_margin_moves_only_terminal_targets_away_from_zero():
    # rows: continuing; reached (l <= 0); failed (g > 0); reached and failed in one step (failure wins)
    l = torch.tensor([0.5, -0.01, 0.2, -0.02])
    g = torch.tensor([-0.2, -0.3, 0.004, 0.001])
    q = torch.tensor([-0.1, 5.0, -5.0, -5.0])
    term = torch.tensor([False, True, True, True])
    y = reach_avoid_target(l, g, q, term, gamma=0.9, terminal_margin=0.05)
    expected = torch.tensor([0.05 - 0.09, -0.01 - 0.05, 0.2 + 0.05, 0.001 + 0.05])
    torch.testing.assert_close(y, expected)
    # the sign of every terminal target is the sign of max(l, g): the reach-avoid set is unchanged
    plain = reach_avoid_target(l, g, q, term, gamma=0.9)
    assert torch.equal(torch.sign(y[term]), torch.sign(plain[term]))


def test_terminal_margin_is_validated():
    with pytest.raises(ValueError, match="terminal_margin"):
        tiny_config(terminal_margin=-0.1).validate()


def test_failure_penalty_raises_only_failed_terminal_targets():
    # same rows as above: only the failed rows (g > 0) move, by margin + penalty; signs unchanged
    l = torch.tensor([0.5, -0.01, 0.2, -0.02])
    g = torch.tensor([-0.2, -0.3, 0.004, 0.001])
    q = torch.tensor([-0.1, 5.0, -5.0, -5.0])
    term = torch.tensor([False, True, True, True])
    y = reach_avoid_target(l, g, q, term, gamma=0.9, terminal_margin=0.05, failure_penalty=0.3)
    expected = torch.tensor([0.05 - 0.09, -0.01 - 0.05, 0.2 + 0.35, 0.001 + 0.35])
    torch.testing.assert_close(y, expected)
    # at the collision itself a shallow one now costs more than keeping clear 0.3 m away (one step
    # earlier Eq. 6 caps it again: next test)
    assert y[3] > 0.3
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="failure_penalty"):
            tiny_config(failure_penalty=bad).validate()


def test_failure_penalty_is_capped_one_step_before_a_collision_unless_propagated():
    # Hand chain: B (l = 0.1, clear) steps into C (a collision, terminal). Eq. 6's continuation
    # max(g, min(l, Q')) caps C's penalised value at B's l, so the race that ends in C is worth 0.1,
    # below W, a state waiting clear 0.4 m from any object (its fixed point is its l, 0.4): the
    # shallow collision stays the cheaper loss. Propagated, B is worth about C's value.
    gamma, pen, margin = 0.99, 1.5, 0.05
    y_c = reach_avoid_target(
        torch.tensor([0.08]), torch.tensor([0.002]), torch.tensor([0.0]), torch.tensor([True]), gamma, margin, pen
    )
    torch.testing.assert_close(y_c, torch.tensor([0.08 + margin + pen]))
    l_b, g_b = torch.tensor([0.1]), torch.tensor([-0.01])
    capped = reach_avoid_target(l_b, g_b, y_c, torch.tensor([False]), gamma, margin, pen)
    propagated = reach_avoid_target(l_b, g_b, y_c, torch.tensor([False]), gamma, margin, pen, propagate_failure=True)
    torch.testing.assert_close(capped, torch.tensor([0.1]))
    torch.testing.assert_close(propagated, (1 - gamma) * 0.1 + gamma * y_c)
    l_w, g_w = torch.tensor([0.4]), torch.tensor([-0.3])
    for flag in (False, True):  # W's value is its own fixed point, 0.4, with either continuation
        torch.testing.assert_close(
            reach_avoid_target(l_w, g_w, l_w, torch.tensor([False]), gamma, margin, pen, flag), l_w
        )
    assert capped < l_w < propagated
    # where Q' <= l (every winning state, and a lost one whose future is no worse) nothing changes
    l, g, q = torch.tensor([0.3, 0.2]), torch.tensor([-0.1, -0.2]), torch.tensor([-0.04, 0.15])
    never = torch.tensor([False, False])
    torch.testing.assert_close(
        reach_avoid_target(l, g, q, never, gamma, margin, pen, True),
        reach_avoid_target(l, g, q, never, gamma, margin, pen, False),
    )


def test_backup_fixed_point_is_reach_avoid_value_for_gamma_one():
    # A state in the target that stays safe keeps V = l; one that will fail keeps V >= g.
    l, g = torch.tensor([-0.3, 0.4]), torch.tensor([-0.5, 0.2])
    y = reach_avoid_target(l, g, torch.tensor([-0.3, -1.0]), torch.tensor([False, False]), 1.0)
    torch.testing.assert_close(y, torch.tensor([-0.3, 0.2]))


def test_gamma_schedule_anneals_monotonically():
    cfg = tiny_config(gamma_start=0.9, gamma_end=0.999, gamma_anneal_steps=100)
    gs = [gamma_at(cfg, k) for k in range(0, 150, 10)]
    assert gs[0] == pytest.approx(0.9) and gs[-1] == pytest.approx(0.999)
    assert all(b >= a for a, b in zip(gs, gs[1:]))
    assert gamma_at(cfg, 50) == pytest.approx(1 - 0.1 * 0.01**0.5)


# ---------------------------------------------------------------------------- terminals
def test_target_transition_is_terminal_and_env_resets():
    s = ReachAvoidSolver(CounterGame(reach=3.0, max_steps=50), tiny_config(n_envs=1, learning_starts=0))
    s._init_training()
    for _ in range(9):
        s._collect(None)
    b = s.buffer.data
    xs = (b["obs"][:9, 0] * 10).round().tolist()
    assert xs == [0, 1, 2, 3, 0, 1, 2, 3, 0]  # reset right after the terminal transition
    assert b["terminal"][:9].tolist() == [x >= 3 for x in xs]
    torch.testing.assert_close(b["l"][:9], 3.0 - torch.tensor(xs))
    # the critic target of a terminal row ignores the bootstrap entirely
    y = reach_avoid_target(b["l"][:4], b["g"][:4], torch.full((4,), -9.0), b["terminal"][:4], 0.9)
    assert y[3] == pytest.approx(max(0.0, -1.0))


def test_time_limit_is_a_truncation_not_a_terminal():
    s = ReachAvoidSolver(CounterGame(reach=None, max_steps=4), tiny_config(n_envs=2, learning_starts=0))
    s._init_training()
    for _ in range(6):
        s._collect(None)
    b = s.buffer.data
    assert not b["terminal"][:12].any()
    obs = (b["obs"][:12:2, 0] * 10).round().tolist()
    nxt = (b["next_obs"][:12:2, 0] * 10).round().tolist()
    assert obs == [0, 1, 2, 3, 0, 1]
    assert nxt == [1, 2, 3, 4, 1, 2]  # the truncated transition keeps its true next state (bootstrap)


@pytest.mark.parametrize("deterministic", [False, True])
def test_critic_target_bootstraps_on_the_robot_mean_only_when_asked(deterministic):
    # the robot's next action in the target is the deployed policy (tanh of the actor's mean) with
    # deterministic_robot_target, else a sample of the actor, which differs from the mean
    s = ReachAvoidSolver(
        CounterGame(reach=None, max_steps=50),
        tiny_config(n_envs=8, learning_starts=0, deterministic_robot_target=deterministic),
    )
    s._init_training()
    for _ in range(8):
        s._collect(None)
    seen = []
    twins = s.critic_target.twins  # the update's call of the target critic: on [obs, a_R, a_A]

    def spy(x, detached=False):
        obs, a_r = x[:, : s.obs_dim], x[:, s.obs_dim : s.obs_dim + s.robot_dim]
        seen.append((a_r.clone(), s.robot.deterministic(obs).detach()))
        return twins(x, detached)

    s.critic_target.twins = spy
    s._update("robot")
    ((a_r, mean),) = seen
    if deterministic:
        torch.testing.assert_close(a_r, mean)
    else:
        assert (a_r - mean).abs().max() > 1e-3


def test_mean_action_share_makes_the_last_environments_play_the_actors_mean():
    # 8 environments, share 0.25: the last 2 act with tanh of the actor's mean (stored normalised),
    # the first 6 with samples, which differ from it
    s = ReachAvoidSolver(
        CounterGame(reach=None, max_steps=50), tiny_config(n_envs=8, learning_starts=0, mean_action_share=0.25)
    )
    s._init_training()
    obs = s._obs.clone()
    s._collect("robot")
    stored, mean = s.buffer.data["a_r"][:8], s.robot.deterministic(obs).detach()
    torch.testing.assert_close(stored[6:], mean[6:])
    assert (stored[:6] - mean[:6]).abs().max(dim=1).values.min() > 1e-4
    with pytest.raises(ValueError, match="mean_action_share"):
        tiny_config(mean_action_share=1.5).validate()


def _scalar_chain_backup(ls, gs, terms, q, gamma, margin=0.0, penalty=0.0):
    """The reach-avoid backup of a chain, one float at a time, last step first (the reference)."""
    y = q
    for l, g, term in reversed(list(zip(ls, gs, terms))):
        stop = max(l, g)
        if term:
            y = stop + (margin + penalty if g > 0 else -margin)
        else:
            y = (1 - gamma) * stop + gamma * max(g, min(l, y))
    return y


def test_mean_rows_follow_their_own_episode_for_n_steps():
    # 3 environments into a ring of 20 rows (wrapping, not a multiple of 3), episodes of 4 steps,
    # the last environment acting with the mean. The reference is a ledger of which batched step
    # and environment wrote each row: a mean row's chain is its environment's next rows, as many
    # as n, the steps left in its episode and the steps collected since allow; other rows get 1.
    n_envs, cap, max_steps, n_step, calls = 3, 20, 4, 3, 17
    s = ReachAvoidSolver(
        CounterGame(reach=None, max_steps=max_steps),
        tiny_config(
            n_envs=n_envs,
            buffer_size=cap,
            batch_size=4,
            learning_starts=0,
            mean_action_share=1 / 3,
            mean_rows_n_step=n_step,
        ),
    )
    s._init_training()
    ledger = {}
    for t in range(calls):
        for e in range(n_envs):
            ledger[(t * n_envs + e) % cap] = (t, e)
        s._collect("robot")
    idx = torch.arange(cap)
    rows, length = s._chains(idx, s.buffer.data["mean_row"][idx])
    where = {v: k for k, v in ledger.items()}
    for i in range(cap):
        t, e = ledger[i]
        x = round(float(s.buffer.data["obs"][i, 0]) * 10)  # steps into its episode
        want = min(n_step, max_steps - x, calls - t) if e == n_envs - 1 else 1
        assert int(length[i]) == want, (i, t, e, x)
        for j in range(want):
            assert int(rows[i, j]) == where[(t + j, e)]
            assert float(s.buffer.data["obs"][rows[i, j], 0]) == pytest.approx((x + j) / 10)
    assert bool(s.buffer.data["mean_row"][idx].any()) and (length > 1).any()


def test_chain_backup_matches_a_scalar_recursion_and_the_hover_closed_form():
    s = ReachAvoidSolver(
        CounterGame(reach=None, max_steps=50),
        tiny_config(buffer_size=64, terminal_margin=0.05, failure_penalty=1.5, mean_rows_n_step=4),
    )
    s._init_training()
    gen = torch.Generator().manual_seed(3)
    data = s.buffer.data
    data["l"][:] = torch.rand(64, generator=gen) - 0.3
    data["g"][:] = torch.rand(64, generator=gen) - 0.9
    data["terminal"][:] = (data["l"] <= 0) | (data["g"] > 0)
    rows = torch.randint(64, (40, 4), generator=gen)
    length = torch.randint(1, 5, (40,), generator=gen)
    q = torch.rand(40, generator=gen) - 0.5
    y = s._chain_backup(rows, length, q, 0.97)
    for b in range(40):
        r = rows[b, : length[b]].tolist()
        want = _scalar_chain_backup(
            data["l"][r].tolist(), data["g"][r].tolist(), data["terminal"][r].tolist(), float(q[b]), 0.97, 0.05, 1.5
        )
        assert float(y[b]) == pytest.approx(want, abs=1e-6)
    # hovering n steps at l with a value q <= l to bootstrap on: (1 - γ^n) l + γ^n q
    data["l"][:4], data["g"][:4], data["terminal"][:4] = 0.036, -1.0, False
    y = s._chain_backup(torch.arange(4)[None], torch.tensor([4]), torch.tensor([-0.024]), 0.99)
    assert float(y) == pytest.approx((1 - 0.99**4) * 0.036 + 0.99**4 * -0.024, abs=1e-7)


def test_n_step_changes_nothing_without_mean_rows():
    # no environment plays the mean, so every chain has length 1: training is bitwise one-step
    game = CounterGame(reach=7.0, max_steps=12)
    a = ReachAvoidSolver(game, tiny_config(mean_rows_n_step=1))
    b = ReachAvoidSolver(game, tiny_config(mean_rows_n_step=5))
    a.train(progress=False)
    b.train(progress=False)
    for pa, pb in zip(a.critic.parameters(), b.critic.parameters()):
        assert torch.equal(pa, pb)
    with pytest.raises(ValueError, match="mean_rows_n_step"):
        tiny_config(mean_rows_n_step=0).validate()


@pytest.mark.parametrize("n, shaping", [(1, 0.0), (8, 0.0), (1, 0.05), (8, 0.05)])
def test_update_targets_of_a_hover_follow_the_closed_form(n, shaping, monkeypatch):
    # a game the robot cannot leave (l = 0.036 for ever) and critics that say -0.024 everywhere:
    # the update's targets are (1 - γ^L) l + γ^L (-0.024), L = 1 one-step and the chain's length
    # (n for nearly every mean-acting row) with n-step targets: an optimistic hover value meets l sooner.
    # With margin shaping l is seen as c log(1 + l/c), computed here by hand.
    from slide.reach_avoid import update as update_module

    game = CounterGame(reach=None, max_steps=200)
    game.target_margin = lambda state: torch.full((state.shape[0],), 0.036)
    s = ReachAvoidSolver(
        game,
        tiny_config(
            n_envs=4,
            learning_starts=0,
            mean_action_share=1.0,
            mean_rows_n_step=n,
            gamma_start=0.9,
            gamma_end=0.9,
            margin_shaping=shaping,
        ),
    )
    s._init_training()
    for _ in range(40):
        s._collect("robot")
    with torch.no_grad():
        out = s.critic_target.layers[-1]  # both twins' output layer
        out.weight.zero_(), out.bias.fill_(-0.024)
    seen, loss = [], update_module.critic_loss
    monkeypatch.setattr(update_module, "critic_loss", lambda q, y: seen.append(y) or loss(q, y))
    s.rng.manual_seed(5)
    s._update("robot")
    s.rng.manual_seed(5)
    idx = s.buffer.sample_index(s.cfg.batch_size, s.rng)
    length = s._chains(idx, s.buffer.data["mean_row"][idx])[1] if n > 1 else torch.ones(len(idx))
    l = shaping * math.log(1 + 0.036 / shaping) if shaping else 0.036
    want = (1 - 0.9**length) * l + 0.9**length * -0.024
    torch.testing.assert_close(seen[0], want.float(), atol=1e-6, rtol=0)
    assert int(length.median()) == n


@pytest.mark.parametrize("reach, outcome", [(3.0, "success"), (None, "timeout")])
def test_leaderboard_logs_the_deterministic_robots_outcomes(reach, outcome):
    # the counter reaches x = 3 whatever anyone does (success), or never (every rollout times out)
    s = ReachAvoidSolver(CounterGame(reach=reach, max_steps=12), tiny_config())
    recs = [r for r in s.train(progress=False) if "success_vs_current" in r]
    assert recs
    for r in recs:
        got = {
            "success": r["success_vs_current"],
            "failure": r["failure_vs_current"],
            "timeout": r["timeout_vs_current"],
        }
        assert got == {k: float(k == outcome) for k in got}


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.one_of(st.just(0.0), st.floats(1e-9, 2), st.floats(-2, -1e-9)), min_size=2, max_size=30),
    st.floats(0.001, 1.0),
)
def test_margin_shaping_is_odd_increasing_and_the_identity_near_zero(ms, c):
    # margins in metres, zero or at least a nanometre from it (subnormal floats underflow in log1p)
    from slide.reach_avoid import shape_margin

    m = torch.tensor(sorted(ms), dtype=torch.float64)
    phi = shape_margin(m, c)
    assert torch.equal(torch.sign(phi), torch.sign(m))
    torch.testing.assert_close(shape_margin(-m, c), -phi)
    assert (phi.diff() >= 0).all() and ((m.diff() > 1e-9) <= (phi.diff() > 0)).all()
    tiny = torch.tensor([1e-7 * c], dtype=torch.float64)
    torch.testing.assert_close(shape_margin(tiny, c), tiny, rtol=1e-6, atol=0)
    assert torch.equal(shape_margin(m, 0.0), m)


def test_shaped_margins_give_the_same_reach_avoid_game_by_brute_force():
    # A 5-step game on a grid, solved by exhaustive min-max recursion (undiscounted reach-avoid:
    # V = max(g, min(l, min_r max_d V'))): with margins shaped by φ the value is φ(V), and the robot's
    # optimal moves are the same at every state and stage.
    from slide.reach_avoid import shape_margin

    rng = np.random.default_rng(0)
    xs, ys = range(-3, 4), range(-3, 4)
    l = {(x, y): float(v) for (x, y), v in zip([(x, y) for x in xs for y in ys], rng.uniform(-0.1, 0.8, 49))}
    g = {(x, y): float(v) for (x, y), v in zip([(x, y) for x in xs for y in ys], rng.uniform(-0.6, 0.1, 49))}

    def phi(v):
        return float(shape_margin(torch.tensor(v, dtype=torch.float64), 0.05))

    def clip(v):
        return max(-3, min(3, v))

    def solve(lm, gm):
        v = {s: max(lm[s], gm[s]) for s in lm}
        best = []
        for _ in range(5):
            q = {s: {r: max(v[(clip(s[0] + r), clip(s[1] + d))] for d in (-1, 0, 1)) for r in (-1, 0, 1)} for s in v}
            v = {s: max(gm[s], min(lm[s], min(q[s].values()))) for s in v}
            best.append({s: {r for r in q[s] if q[s][r] == min(q[s].values())} for s in v})
        return v, best

    v, best = solve(l, g)
    v_phi, best_phi = solve({s: phi(x) for s, x in l.items()}, {s: phi(x) for s, x in g.items()})
    for s in v:
        assert v_phi[s] == pytest.approx(phi(v[s]), abs=1e-12)
    assert best_phi == best
    assert 0 < sum(x <= 0 for x in v.values()) < len(v)  # both outcomes occur


# ---------------------------------------------------------------------------- projection
@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(0, 3), st.floats(-1, 1)), min_size=1, max_size=20))
def test_to_box_keeps_actions_in_per_state_box(rows):
    lo = torch.tensor([[r[0]] for r in rows])
    hi = lo + torch.tensor([[r[1]] for r in rows])
    a = torch.tensor([[r[2]] for r in rows])
    u = to_box(a, lo, hi)
    assert ((u >= lo - 1e-6) & (u <= hi + 1e-6)).all()
    assert torch.allclose(to_box(-torch.ones_like(a), lo, hi), lo)
    assert torch.allclose(to_box(torch.ones_like(a), lo, hi), hi)


def test_collected_and_queried_adversary_actions_respect_per_state_box():
    game = CounterGame(reach=None, max_steps=30)
    s = ReachAvoidSolver(game, tiny_config(n_envs=4, learning_starts=0))
    s._init_training()
    for phase in (None, "robot", "adversary", "alt_robot", "alt_adversary"):
        for _ in range(5):
            s._collect(phase)
    b = s.buffer.data
    n = s.buffer.size
    lo_full, hi_full = game.adversary_full_box()
    u = lo_full + (b["a_a"][:n] + 1) / 2 * (hi_full - lo_full)  # stored normalised by the full box
    lo, hi = game.adversary_box(b["obs"][:n] * 10)
    assert ((u >= lo - 1e-5) & (u <= hi + 1e-5)).all()
    obs = torch.linspace(0, 3, 7)[:, None]
    lo, hi = game.adversary_box(obs * 10)
    ua = s.adversary_policy(obs, lo, hi)
    assert ((ua >= lo) & (ua <= hi)).all()
    ur = s.robot_policy(obs, deterministic=False, generator=torch.Generator().manual_seed(0))
    assert ((ur >= -1) & (ur <= 1)).all()


def test_squashed_gaussian_log_prob_matches_change_of_variables():
    actor = SquashedGaussianActor(3, 2, hidden=8, depth=1)
    obs = torch.randn(5, 3, generator=torch.Generator().manual_seed(1))
    a, logp = actor.sample(obs, torch.Generator().manual_seed(2))
    mean, log_std = actor._dist(obs)
    pre = torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6))
    ref = torch.distributions.Normal(mean, log_std.exp()).log_prob(pre) - torch.log1p(-a.pow(2))
    torch.testing.assert_close(logp, ref.sum(-1), rtol=1e-3, atol=1e-3)


# ---------------------------------------------------------------------------- checkpoints
def _all_params(s: ReachAvoidSolver) -> list[torch.Tensor]:
    out = [p.detach().clone() for m in (s.critic, s.critic_target, s.robot, s.adversary) for p in m.parameters()]
    out += [v.detach().clone() for v in s.log_alpha.values()]
    out += [p.detach().clone() for m in s._lb_modules for p in m.parameters()]
    return out


def test_robot_snapshots_are_the_robot_at_each_cycle_start_and_survive_a_checkpoint(tmp_path):
    game = DoubleIntegratorGame()
    cfg = tiny_config(average_robot=2)
    full = ReachAvoidSolver(game, cfg)
    full.train(checkpoint_path=tmp_path / "run.pt", progress=False)
    starts = list(
        range(
            cfg.pretrain_robot_steps + cfg.pretrain_adversary_steps,
            cfg.total_steps,
            cfg.adversary_block + cfg.robot_block,
        )
    )
    assert [m["born"] for m in full.robot_snapshots] == starts
    for m in full.robot_snapshots:  # an independent run stopped there holds the same robot
        part = ReachAvoidSolver(game, cfg)
        part.train(until=m["born"], progress=False)
        for a, b in zip(part.robot.parameters(), m["actor"].parameters(), strict=True):
            assert torch.equal(a, b)
    back = ReachAvoidSolver.load(tmp_path / "run.pt", game)
    assert [m["born"] for m in back.robot_snapshots] == starts
    for m, n in zip(back.robot_snapshots, full.robot_snapshots, strict=True):
        assert all(torch.equal(a, b) for a, b in zip(m["actor"].parameters(), n["actor"].parameters(), strict=True))
    plain = ReachAvoidSolver(game, tiny_config())
    plain.train(progress=False)
    assert plain.robot_snapshots == []  # off by default: nothing kept


def test_robot_average_is_the_parameter_mean_of_the_last_k_candidates():
    s = ReachAvoidSolver(DoubleIntegratorGame(), tiny_config(average_robot=3))
    s.train(progress=False)
    record, avg = s.average_robot_snapshots(3)
    assert record == {"k": 3, "averaged_borns": [60, 80, 100]}
    by_hand = zip(
        s.robot_snapshots[-2]["actor"].parameters(),
        s.robot_snapshots[-1]["actor"].parameters(),
        s.robot.parameters(),
        avg.parameters(),
        strict=True,
    )
    for a, b, c, mean in by_hand:
        torch.testing.assert_close(mean, (a + b + c) / 3, rtol=0, atol=1e-7)
    obs = torch.rand(16, 2) * 2 - 1
    assert not torch.allclose(avg.deterministic(obs), s.robot.deterministic(obs))  # a new network, not the final one
    with pytest.raises(ValueError, match="needs at least 9 candidates; this run has 4"):
        s.average_robot_snapshots(9)
    with pytest.raises(ValueError, match="K >= 2"):
        tiny_config(average_robot=1).validate()


def test_reset_pool_hands_out_game_resets_in_order():
    """The pool's states are game.reset's rows, a pool at a time, in order, whatever the demand;
    their cached observation and margins are the game's."""
    game = DoubleIntegratorGame()
    s = ReachAvoidSolver(game, tiny_config(reset_pool=5))
    s._init_training()
    gen = torch.Generator()
    gen.set_state(s.env_rng.get_state())
    ref = torch.cat([game.reset(5, gen) for _ in range(4)])
    got = [s._fresh_states(k) for k in (2, 3, 4, 7)]  # the last needs two refills
    torch.testing.assert_close(torch.cat([g[0] for g in got]), ref[:16], rtol=0, atol=0)
    states, (obs, l, g, lo, hi) = got[-1]
    torch.testing.assert_close(obs, game.observe(states).float())
    torch.testing.assert_close(l, game.target_margin(states).float())
    torch.testing.assert_close(g, game.failure_margin(states).float())
    assert s._pool[0].shape[0] == 4
    with pytest.raises(ValueError, match="reset_pool"):
        tiny_config(reset_pool=-1).validate()


@pytest.mark.parametrize("reset_pool", [0, 5])
def test_resume_reproduces_an_uninterrupted_run(tmp_path, reset_pool):
    game = DoubleIntegratorGame()
    cfg = tiny_config(reset_pool=reset_pool)
    straight = ReachAvoidSolver(game, cfg)
    rec_a = straight.train(progress=False)
    ck = tmp_path / "run.pt"
    first = ReachAvoidSolver(game, cfg)
    rec_first = first.train(until=cfg.total_steps // 2, checkpoint_path=ck, progress=False)
    assert first.grad_steps < cfg.total_steps
    assert [p.name for p in tmp_path.iterdir()] == ["run.pt"]  # atomic write left no temp file
    resumed = ReachAvoidSolver.resume(ck, game)
    rec_b = resumed.train(progress=False)
    assert resumed.grad_steps == straight.grad_steps == cfg.total_steps
    assert resumed.env_steps == straight.env_steps
    assert len(straight.leaderboard) >= 1
    assert resumed.leaderboard == straight.leaderboard
    for a, b in zip(_all_params(straight), _all_params(resumed), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(straight.buffer.data["obs"], resumed.buffer.data["obs"])
    drop_time = lambda recs: [{k: v for k, v in r.items() if k not in ("wall_time_s", "time_split_s")} for r in recs]  # noqa: E731
    assert drop_time(rec_a) == drop_time(rec_first + rec_b)
    assert len(rec_a) == cfg.total_steps // cfg.log_every


def test_extended_run_equals_a_run_scheduled_that_long(tmp_path):
    game = DoubleIntegratorGame()
    # the short schedule ends on a log boundary, so the two runs' logs aggregate the same steps
    long = ReachAvoidSolver(game, tiny_config(alternate_steps=80, log_every=20))
    rec_long = long.train(progress=False)
    short = ReachAvoidSolver(game, tiny_config(alternate_steps=40, log_every=20))
    rec_short = short.train(checkpoint_path=tmp_path / "run.pt", progress=False)
    extended = ReachAvoidSolver.resume(tmp_path / "run.pt", game)
    extended.extend(40)
    rec_ext = extended.train(progress=False)
    assert extended.grad_steps == long.grad_steps == 120 and extended.cfg == long.cfg
    for a, b in zip(_all_params(long), _all_params(extended), strict=True):
        assert torch.equal(a, b)
    drop_time = lambda recs: [{k: v for k, v in r.items() if k not in ("wall_time_s", "time_split_s")} for r in recs]  # noqa: E731
    assert drop_time(rec_long) == drop_time(rec_short + rec_ext)
    with pytest.raises(ValueError, match="positive"):
        extended.extend(0)


def test_save_load_roundtrip_without_game(tmp_path):
    game = DoubleIntegratorGame()
    s = ReachAvoidSolver(game, tiny_config(pretrain_robot_steps=10, pretrain_adversary_steps=0, alternate_steps=0))
    s.train(progress=False)
    p = tmp_path / "sub" / "policy.pt"
    s.save(p)
    t = ReachAvoidSolver.load(p)
    obs = torch.rand(6, 2) * 2 - 1
    torch.testing.assert_close(s.state_value(obs), t.state_value(obs))
    torch.testing.assert_close(s.robot_policy(obs), t.robot_policy(obs))
    assert t.cfg == s.cfg
    with pytest.raises(ValueError, match="game"):
        t.train()
    small = tmp_path / "policy_only.pt"
    s.save(small, training_state=False)
    assert os.path.getsize(small) < os.path.getsize(p)
    torch.testing.assert_close(
        ReachAvoidSolver.load(small, DoubleIntegratorGame()).state_value(obs), s.state_value(obs)
    )


def test_missing_and_truncated_checkpoints_raise_clear_errors(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="nope.pt"):
        ReachAvoidSolver.load(missing)
    s = ReachAvoidSolver(DoubleIntegratorGame(), tiny_config())
    good = tmp_path / "good.pt"
    s.save(good)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(good.read_bytes()[: os.path.getsize(good) // 2])
    with pytest.raises(CheckpointError, match="bad.pt"):
        ReachAvoidSolver.load(bad)
    junk = tmp_path / "junk.pt"
    torch.save({"hello": 1}, junk)
    with pytest.raises(CheckpointError, match="junk.pt"):
        ReachAvoidSolver.load(junk)


def test_public_inputs_are_validated():
    s = ReachAvoidSolver(DoubleIntegratorGame(), tiny_config())
    with pytest.raises(ValueError, match="shape"):
        s.state_value(torch.zeros(3, 5))
    with pytest.raises(ValueError, match="NaN"):
        s.robot_policy(torch.tensor([[0.0, math.nan]]))
    with pytest.raises(ValueError, match="Tensor"):
        s.state_value(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="u_adv"):
        s.value(torch.zeros(2, 2), torch.zeros(2, 1), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="low"):
        s.adversary_policy(torch.zeros(2, 2), torch.ones(2, 1), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="gamma"):
        SolverConfig(gamma_start=0.99, gamma_end=0.9).validate()
    with pytest.raises(ValueError, match="hidden"):
        ReachAvoidSolver(DoubleIntegratorGame(), SolverConfig(hidden=0))


def test_games_are_validated():
    validate_game(DoubleIntegratorGame())
    validate_game(CounterGame(reach=3.0, max_steps=5))

    class Broken(CounterGame):
        def failure_margin(self, state):
            return torch.zeros(state.shape[0], 1)

    with pytest.raises(ValueError, match="failure_margin"):
        validate_game(Broken(reach=3.0, max_steps=5))


# ---------------------------------------------------------------------------- known answer
def test_grid_value_has_expected_signs():
    sol = solve_grid(n=40, n_actions=21)
    V = sol.value
    i = lambda x: int(np.argmin(np.abs(sol.p - x)))  # noqa: E731
    assert V[i(0.65), i(0.0)] <= 0  # inside the target
    assert V[i(0.0), i(0.0)] > 0  # inside the obstacle
    assert V[i(0.95), i(0.9)] > 0  # too fast to stop before the wall
    assert V[i(-0.9), i(0.0)] <= 0  # room to speed up over the obstacle, then brake
    assert 0.3 < (V <= 0).mean() < 0.8
    assert sol.converged


def sign_agreement(solver: ReachAvoidSolver, n: int = 100) -> float:
    """Fraction of the n x n grid states (cell centres, none on a set boundary, none excluded)
    where the learned state value and the grid value agree on V <= 0."""
    ref = solve_grid(solver.game.params, n=n, n_actions=21)
    pts = torch.tensor(ref.states(), dtype=torch.float32)
    learned = solver.state_value(pts).numpy().reshape(n, n)
    return float(((learned <= 0) == (ref.value <= 0)).mean())


# 9,000 gradient steps: the smallest schedule measured to clear the 0.90 bar at several seeds (seed 0: 0.9216);
# the shorter ones and two env steps per batched step tried in experiments/plans/di_known_answer_schedule.md
# fall below 0.92 at some seed
DI_TEST_CONFIG = dict(
    hidden=64,
    depth=2,
    n_envs=64,
    buffer_size=300_000,
    learning_starts=2_500,
    batch_size=256,
    lr_critic=1e-3,
    lr_actor=1e-3,
    lr_alpha=1e-3,
    tau=0.05,
    pretrain_robot_steps=3_000,
    pretrain_adversary_steps=1_500,
    alternate_steps=4_500,
    adversary_block=750,
    robot_block=750,
    gamma_anneal_steps=6_000,
    eval_envs=128,
    log_every=3_000,
)


@pytest.mark.slow
def test_learned_value_matches_grid_reach_avoid_set():
    t0 = time.perf_counter()
    solver = ReachAvoidSolver(DoubleIntegratorGame(), SolverConfig(seed=0, **DI_TEST_CONFIG))
    solver.train(progress=False)
    frac = sign_agreement(solver)
    print(f"sign agreement {frac:.4f} in {time.perf_counter() - t0:.0f} s")
    assert frac >= 0.90


def test_time_breakdown_counts_the_games_timers_only_inside_env_steps():
    # a game whose timer also runs outside env steps (a first-reset compile) must not push the
    # simulation share negative: the split is attributed per env step, and sums to env
    class TimedGame(DoubleIntegratorGame):
        def __init__(self):
            super().__init__()
            self.timers = {"plan": 100.0}  # as if 100 s had been spent before training began

        def step(self, x, u_r, u_a):  # times a part of its step, as the belief games do
            t = time.perf_counter()
            out = super().step(x, u_r, u_a)
            self.timers["plan"] += time.perf_counter() - t
            return out

    solver = ReachAvoidSolver(TimedGame(), tiny_config())
    solver.train(progress=False)
    split = solver.time_breakdown()
    assert 0 < split["plan"] < 100 and split["simulate"] >= 0
    assert split["plan"] + split["simulate"] == pytest.approx(solver.time_split["env"], abs=1e-3)


# ---------------------------------------------------------------------------- removed options, exports, log
def test_checkpoints_with_removed_options_load_when_off_and_are_refused_when_on(tmp_path):
    # an older checkpoint saved the removed fields (and an empty robot EMA); at their
    # off values it loads as the run it is, with one on it is refused by name
    from slide.reach_avoid import config_from_dict

    s = ReachAvoidSolver(DoubleIntegratorGame(), tiny_config(pretrain_adversary_steps=0, alternate_steps=0))
    s.train(progress=False)
    sd = s.state_dict()
    old_fields = dict(
        greedy_actor_weight=0.0,
        greedy_actor_rows=32,
        greedy_actor_grid=9,
        greedy_actor_gap=0.002,
        select_robot=False,
        select_envs=0,
        ema_robot=0.0,
        deploy_ema=False,
        ema_robot_acts=False,
    )
    sd["config"] = {**s.cfg.flat(), **old_fields}  # an older checkpoint: its config one flat table (version 1)
    sd["robot_ema"] = None
    torch.save(sd, tmp_path / "old.pt")
    back = ReachAvoidSolver.load(tmp_path / "old.pt", DoubleIntegratorGame())
    assert back.cfg == s.cfg
    assert all(torch.equal(a, b) for a, b in zip(_all_params(back), _all_params(s), strict=True))
    for knob, on in (("select_robot", True), ("ema_robot", 0.001), ("greedy_actor_weight", 0.1), ("deploy_ema", True)):
        torch.save({**sd, "config": {**sd["config"], knob: on}}, tmp_path / "on.pt")
        with pytest.raises(CheckpointError, match=f"on.pt: option {knob}={on!r} was removed.*checkout"):
            ReachAvoidSolver.load(tmp_path / "on.pt")
    with pytest.raises(ValueError, match=r"unknown SolverConfig fields \['warp'\]; valid fields: seed, device"):
        config_from_dict({**sd["config"], "warp": 1})


def test_policy_export_holds_what_deployment_needs_and_answers_as_the_solver(tmp_path):
    s = ReachAvoidSolver(DoubleIntegratorGame(), tiny_config())
    s.train(progress=False)
    assert s.leaderboard  # something the export leaves out
    s.save(tmp_path / "policy.pt", training_state=False)
    sd = torch.load(tmp_path / "policy.pt", weights_only=True)
    assert sd["kind"] == "policy" and set(sd["nets"]) == {"critic", "robot", "adversary"}
    assert not {"optim", "leaderboard", "robot_snapshots", "train"} & set(sd)
    t = ReachAvoidSolver.load(tmp_path / "policy.pt")
    obs = torch.rand(9, 2) * 2 - 1
    assert torch.equal(t.state_value(obs), s.state_value(obs))
    assert torch.equal(t.robot_policy(obs), s.robot_policy(obs))
    u_a = t.adversary_policy(obs, *DoubleIntegratorGame().adversary_box(obs))
    assert torch.equal(u_a, s.adversary_policy(obs, *DoubleIntegratorGame().adversary_box(obs)))
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty.pt is empty"):
        ReachAvoidSolver.load(tmp_path / "empty.pt")


def test_log_truncation_keeps_the_records_up_to_the_checkpoint(tmp_path):
    from slide.reach_avoid.jsonl import read_jsonl, truncate_jsonl

    log = tmp_path / "metrics.jsonl"
    log.write_text(
        "".join(json.dumps({"grad_steps": k, "x": k / 10}) + "\n" for k in (20, 40, 60, 80)) + '{"grad_steps": 100, "x"'
    )  # a line torn by a kill
    assert truncate_jsonl(log, 40) == 3
    assert [r["grad_steps"] for r in read_jsonl(log)] == [20, 40]
    assert log.read_text().endswith("}\n") and [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]
    assert truncate_jsonl(tmp_path / "none.jsonl", 40) == 0


def test_fields_parse_by_their_type_and_unknown_ones_name_the_valid_fields():
    from slide.reach_avoid.config_io import parse_field

    assert parse_field("seed", "3") == 3 and parse_field("gamma_end", "0.95") == 0.95
    assert parse_field("propagate_failure", "true") is True and parse_field("learn_alpha", "0") is False
    assert parse_field("buffer_size", "4_000") == 4000 and parse_field("device", "cpu") == "cpu"
    assert parse_field("terminal_margin", 1) == 1.0  # a TOML integer for a float field
    for name, value, msg in (
        ("seed", "1.5", "seed takes an int"),
        ("learn_alpha", "maybe", "true or false"),
        ("seed", True, "seed takes an int"),
        ("gamma_end", "x", "takes a float"),
    ):
        with pytest.raises(ValueError, match=msg):
            parse_field(name, value)
    hint = r"'select_robot' \(removed: measured, not adopted\); valid fields: seed, device"
    with pytest.raises(ValueError, match=hint):
        parse_field("select_robot", "true")


# ---------------------------------------------------------------------------- per-step fast paths, bit for bit
@pytest.mark.parametrize("n", [1, 7, 100, 256, 1000])
def test_temperature_gradient_is_autograds_to_the_bit(n):
    from slide.reach_avoid.update import temperature_grad

    g = torch.Generator().manual_seed(n)
    for _ in range(20):
        x = torch.randn(n, generator=g) * 3.0 - 2.0
        log_alpha = torch.tensor(math.log(0.05) + float(torch.randn((), generator=g)), requires_grad=True)
        (-(log_alpha * x).mean()).backward()
        assert torch.equal(temperature_grad(x), log_alpha.grad)
        assert temperature_grad(x).shape == ()


def _adam_pair(**options):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    twin = copy.deepcopy(net)
    return (net, torch.optim.Adam(net.parameters(), lr=1e-2, **options)), (
        twin,
        torch.optim.Adam(twin.parameters(), lr=1e-2, **options),
    )


@pytest.mark.parametrize(
    "options",
    [
        {"fused": True},
        {"fused": True, "betas": (0.8, 0.9), "eps": 1e-6},
        {},
        {"fused": True, "amsgrad": True},
        {"fused": True, "weight_decay": 0.1},
    ],
)
def test_lean_adam_step_takes_optimizer_steps_to_the_bit(options):
    # fused one-group Adam: the kernels called directly; any other option falls back to opt.step()
    from torch.optim.optimizer import register_optimizer_step_post_hook

    from slide.reach_avoid.update import adam_step

    (net, opt), (twin, twin_opt) = _adam_pair(**options)
    x = torch.randn(64, 3, generator=torch.Generator().manual_seed(1))
    fallbacks, step_method = [], twin_opt.step
    twin_opt.step = lambda: (fallbacks.append(1), step_method())
    for _ in range(5):
        for m, o, step in ((net, opt, opt.step), (twin, twin_opt, lambda: adam_step(twin_opt))):
            o.zero_grad(set_to_none=True)
            m(x).square().mean().backward()
            step()
    for a, b in zip(net.parameters(), twin.parameters(), strict=True):
        assert torch.equal(a, b)
    sd, twin_sd = opt.state_dict()["state"], twin_opt.state_dict()["state"]
    assert all(torch.equal(sd[k][f], twin_sd[k][f]) for k in sd for f in sd[k])
    assert float(twin_sd[0]["step"]) == 5
    lean = options.get("fused") and not (options.get("amsgrad") or options.get("weight_decay"))
    assert len(fallbacks) == (1 if lean else 5)  # the lean path from the second step on (the state exists)
    # a step hook registered for every optimiser is honoured: such steps go through opt.step()
    seen: list[int] = []
    handle = register_optimizer_step_post_hook(lambda *a: seen.append(1))
    try:
        adam_step(twin_opt)
    finally:
        handle.remove()
    assert seen == [1]


def test_replay_buffer_rows_and_the_ring_wrap_match_index_assignment():
    spec = {"x": ((2,), torch.float32), "f": ((), torch.bool), "l": ((), torch.float32)}
    buf = ReplayBuffer(10, spec)
    ref = {"x": torch.zeros(10, 2), "f": torch.zeros(10, dtype=torch.bool), "l": torch.zeros(10)}
    g = torch.Generator().manual_seed(0)
    ptr = 0
    for n in (4, 4, 4, 3, 10, 1):  # the third add wraps, the fifth fills the whole ring from ptr 5
        batch = {
            "x": torch.randn(n, 2, generator=g),
            "f": torch.rand(n, generator=g) > 0.5,
            "l": torch.randn(n, generator=g),
        }
        rows = [(ptr + i) % 10 for i in range(n)]
        for k in ref:
            ref[k][rows] = batch[k]
        ptr = (ptr + n) % 10
        buf.add(batch)
        assert buf.ptr == ptr and all(torch.equal(buf.data[k], ref[k]) for k in ref)
    idx = torch.randint(10, (25,), generator=g)
    got = buf.take(idx)
    assert all(torch.equal(got[k], ref[k][idx]) and got[k].dtype == ref[k].dtype for k in ref)
    assert set(buf.take(idx, ("l",))) == {"l"}


def test_an_actors_act_is_its_samples_action_from_the_same_draw():
    actor = SquashedGaussianActor(3, 2, hidden=8, depth=2)
    obs = torch.randn(50, 3)
    a = actor.act(obs, torch.Generator().manual_seed(4))
    b, _ = actor.sample(obs, torch.Generator().manual_seed(4))
    assert torch.equal(a, b)
