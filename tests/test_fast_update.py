"""The fast gradient step (update.py, StackedTwinCritic, multi-tensor Adam) against the reference
one (comparisons/bench/reference.py: the plain update, TwinCritic, default Adam): same seeds give the same
losses, gradients and weights to float tolerance; checkpoints of either layout load into both."""

from __future__ import annotations

import glob

import pytest
import torch

from comparisons.bench.linear_game import LinearGame
from comparisons.bench.reference import ReferenceSolver
from slide.reach_avoid import SolverConfig
from slide.reach_avoid.networks import TwinCritic
from slide.reach_avoid.solver import ReachAvoidSolver
from slide.reach_avoid.stacked import StackedTwinCritic

RTOL, ATOL = 1e-5, 1e-6


def config(**kw) -> SolverConfig:
    base = dict(
        hidden=32,
        depth=2,
        n_envs=16,
        buffer_size=2048,
        learning_starts=0,
        batch_size=64,
        actor_every=1,
        pretrain_robot_steps=4,
        pretrain_adversary_steps=4,
        alternate_steps=8,
        adversary_block=2,
        robot_block=2,
        gamma_anneal_steps=10,
        seed=3,
    )
    base.update(kw)
    return SolverConfig(**base)


def pair(cfg: SolverConfig) -> tuple[ReachAvoidSolver, ReachAvoidSolver]:
    """A fast and a reference solver on one game, their buffers filled alike."""
    game = LinearGame(6, 2, 3, max_steps=20)
    out = []
    for cls in (ReachAvoidSolver, ReferenceSolver):
        s = cls(game, cfg)
        s._init_training()
        for _ in range(8):
            s._collect(None)
        out.append(s)
    return out[0], out[1]


def critic_grads(s: ReachAvoidSolver) -> dict[str, torch.Tensor]:
    """The critic's last gradients in TwinCritic's naming, whatever the layout."""
    if isinstance(s.critic, StackedTwinCritic):
        out = {}
        for i, layer in enumerate(s.critic.layers):
            for kind in ("weight", "bias"):
                g = getattr(layer, kind).grad
                out[f"q1.{2 * i}.{kind}"], out[f"q2.{2 * i}.{kind}"] = g[0], g[1]
        return out
    return {k: p.grad for k, p in s.critic.named_parameters()}


def assert_same_state(fast: ReachAvoidSolver, ref: ReachAvoidSolver) -> None:
    for name in ("critic", "critic_target", "robot", "adversary"):
        a, b = getattr(fast, name).state_dict(), getattr(ref, name).state_dict()
        assert list(a) == list(b)
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=RTOL, atol=ATOL, msg=f"{name}.{k}")
    for k in fast.log_alpha:
        torch.testing.assert_close(fast.log_alpha[k], ref.log_alpha[k], rtol=RTOL, atol=ATOL)


PHASES = ["robot", "robot", "adversary", "alt_adversary", "alt_robot", "alt_robot", "alt_adversary"]


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"mean_action_share": 0.5, "mean_rows_n_step": 3, "deterministic_robot_target": True},
        {
            "target_twin_weight": 0.3,
            "grad_clip": 0.5,
            "margin_shaping": 0.05,
            "terminal_margin": 0.05,
            "actor_every": 2,
            "activation": "tanh",
        },
        {"activation": "elu", "depth": 1},
    ],
)
def test_fast_update_gives_the_reference_losses_gradients_and_weights(options):
    fast, ref = pair(config(**options))
    assert isinstance(fast.critic, StackedTwinCritic) and isinstance(ref.critic, TwinCritic)
    assert_same_state(fast, ref)  # the same initial weights from the same seed
    for phase in PHASES:
        fast._update(phase)
        ref._update(phase)
        for k in ("critic_loss", "q_mean", "robot_loss", "adversary_loss"):
            assert fast._chunk[k] == pytest.approx(ref._chunk[k], rel=RTOL, abs=ATOL), (phase, k)
        gf, gr = critic_grads(fast), critic_grads(ref)
        for k in gr:
            torch.testing.assert_close(gf[k], gr[k], rtol=RTOL, atol=ATOL, msg=f"{phase}: critic grad {k}")
        for name in ("robot", "adversary"):
            for (k, pf), pr in zip(getattr(fast, name).named_parameters(), getattr(ref, name).parameters()):
                if pr.grad is not None:
                    torch.testing.assert_close(pf.grad, pr.grad, rtol=RTOL, atol=ATOL, msg=f"{phase}: {name}.{k}")
        assert_same_state(fast, ref)
    assert fast.grad_steps == ref.grad_steps and torch.equal(fast.rng.get_state(), ref.rng.get_state())


def test_stacked_critic_has_the_twin_critics_state_dict_and_numbers():
    torch.manual_seed(0)
    ref = TwinCritic(5, 2, 3, 16, 2)
    torch.manual_seed(0)
    fast = StackedTwinCritic(5, 2, 3, 16, 2)
    assert list(fast.state_dict()) == list(ref.state_dict())
    for k, v in ref.state_dict().items():
        assert torch.equal(fast.state_dict()[k], v)
    obs, a_r, a_a = torch.randn(7, 5), torch.randn(7, 2), torch.randn(7, 3)
    for qf, qr in zip(fast(obs, a_r, a_a), ref(obs, a_r, a_a)):
        assert torch.equal(qf, qr)  # forward (deployment's queries): bitwise the reference
    q = fast.twins(torch.cat([obs, a_r, a_a], 1))
    torch.testing.assert_close(q, torch.stack(ref(obs, a_r, a_a)), rtol=RTOL, atol=ATOL)
    other = StackedTwinCritic(5, 2, 3, 16, 2)
    other.load_state_dict(ref.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(other.parameters(), fast.parameters()))


@pytest.mark.parametrize("writer, reader", [(ReferenceSolver, ReachAvoidSolver), (ReachAvoidSolver, ReferenceSolver)])
def test_training_checkpoints_of_either_layout_resume_in_the_other(tmp_path, writer, reader):
    """Optimiser moments included: a resumed run goes on as the writer's own run does."""
    game = LinearGame(6, 2, 3, max_steps=20)
    cfg = config()
    a = writer(game, cfg)
    a.train(until=6, progress=False)
    a.save(tmp_path / "ckpt.pt")
    b = reader.load(tmp_path / "ckpt.pt", game=game)
    assert type(b.critic) is not type(a.critic)
    a.train(progress=False)
    b.train(progress=False)
    fast, ref = (a, b) if isinstance(a.critic, StackedTwinCritic) else (b, a)
    assert_same_state(fast, ref)


def test_shipped_exports_answer_as_the_reference_layout_bitwise():
    paths = sorted(glob.glob("paper_results/checkpoints/**/policy.pt", recursive=True))
    if not paths:
        pytest.skip("no shipped exports")
    for path in paths:
        fast, ref = ReachAvoidSolver.load(path), ReferenceSolver.load(path)
        g = torch.Generator().manual_seed(0)
        obs = torch.randn(32, fast.obs_dim, generator=g)
        u_r = (torch.rand(32, fast.robot_dim, generator=g) * 2 - 1) * fast.robot_high
        u_a = (torch.rand(32, fast.adv_dim, generator=g) * 2 - 1) * fast.adv_high
        assert torch.equal(fast.value(obs, u_r, u_a), ref.value(obs, u_r, u_a)), path
        assert torch.equal(fast.state_value(obs), ref.state_value(obs)), path
        assert torch.equal(fast.robot_policy(obs), ref.robot_policy(obs)), path


def test_update_rates_time_the_textbook_reference_and_fast_updates_side_by_side():
    from comparisons.bench.update import update_rates

    r = update_rates(obs_dim=4, hidden=8, depth=1, batch_size=16, rounds=1, steps_per_round=2, threads=(1,))
    assert set(r["rates"]) == {"textbook@1", "reference@1", "fast@1"}
    assert all(v["wall"] > 0 and v["cpu"] > 0 for v in r["rates"].values())
