"""The Gymnasium environment passes gymnasium's own checker and follows the batched scene exactly;
the safety-filter wrapper applies the filter's action and reports what the filter itself reports."""

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import slide  # noqa: F401  registers slide/Tabletop-v0
from safefilters.gym import SafetyFilterWrapper
from safefilters.ssa import SSAConfig, SSAFilter
from slide.config import SceneConfig
from slide.gym_env import ENV_ID, TabletopEnv
from slide.scene import Scene

FULL = os.environ.get("GYM_ENV_FULL") == "1"  # the default scene's whole episodes, as in the docstrings

# what check_env may say about these environments: the action space is the robot's torques in N·m
# (not normalised to [-1, 1], by design), and a wrapped environment is not its unwrapped one
EXPECTED_WARNINGS = ("recommend using a symmetric and normalized space", "is different from the unwrapped version")


def checker_warnings(env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]


def ssa_for(scene: Scene) -> SSAFilter:
    """The tuned SSA of comparisons.methods: the human arm is the obstacle, columns 4:8."""
    c = scene.config
    return SSAFilter(c.robot, c.human, SSAConfig(), (0, 1, 2, 3), (4, 5, 6, 7))


def test_registered_env_passes_check_env_with_render_modes():
    env = gym.make(ENV_ID, human="influenceable")
    assert isinstance(env.unwrapped, TabletopEnv) and env.unwrapped.metadata["render_fps"] == 10
    assert checker_warnings(env) == []  # also makes it in each declared render mode and renders
    assert checker_warnings(gym.make(ENV_ID, human="stubborn").unwrapped) == []  # the raw env, its spec kept


def test_wrapped_env_passes_check_env():
    env = gym.make(ENV_ID, human="adversarial")
    assert checker_warnings(SafetyFilterWrapper(env, ssa_for(env.unwrapped.scene))) == []


def test_rgb_array_frame_and_human_mode_headless():
    env = TabletopEnv("influenceable", render_mode="rgb_array", frame_size=(320, 240))
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    env.set_belief(np.array([[0.0, 0.45, 1.0]]))
    with_belief = env.render()
    changed = np.any(frame != with_belief, -1)
    assert 20 < changed.sum() < 2000  # one dot, nothing else redrawn differently
    # its inside: tab:purple (148, 103, 189) at alpha 0.7 over the white table
    blend = 0.7 * np.array([148, 103, 189]) + 0.3 * 255
    colours, counts = np.unique(with_belief[changed], axis=0, return_counts=True)
    np.testing.assert_allclose(colours[counts.argmax()], blend, atol=2)
    human = TabletopEnv("influenceable", render_mode="human")  # the Agg backend here: draws, no window
    human.reset(seed=0)
    assert human.render() is None
    human.step(np.zeros(2, np.float32))
    human.close()


def test_observation_bounds_hold_the_observation_of_any_state_within_the_speed_envelope():
    """Brute force: random joint angles anywhere and speeds up to the envelope give observations
    inside observation_space; the end-effector speed bound is reached with both joints at the envelope."""
    env = TabletopEnv("stubborn", max_joint_speed=5.0)
    scene, gen = env.scene, np.random.default_rng(0)
    n = 20_000
    q = gen.uniform(-np.pi, np.pi, (n, 4))
    qd = gen.uniform(-5.0, 5.0, (n, 4))
    x = torch.as_tensor(np.c_[q[:, :2], qd[:, :2], q[:, 2:], qd[:, 2:]])
    obs = scene.observe(x).numpy().astype(np.float32)
    low, high = env.observation_space.low, env.observation_space.high
    assert np.all((obs >= low) & (obs <= high))
    # reach: robot base (0, 0), links 0.35 + 0.35; ee velocity at |q̇| = 5 both joints: (0.35 + 0.7) * 5
    np.testing.assert_allclose(high[[8, 9]], [0.7, 0.7], atol=1e-5)
    np.testing.assert_allclose(high[[4, 5, 10, 11, 22, 23]], [5, 5, 5.25, 5.25, 5.25, 5.25], atol=1e-5)
    tight = torch.tensor([[-np.pi / 2, 0.0, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    assert abs(float(scene.observe(tight)[0, 10]) - 5.25) < 1e-9  # both links moving along +x at full speed
    fast = x[:1].clone()
    fast[0, 2] = 5.5
    assert not env.observation_space.contains(scene.observe(fast)[0].numpy().astype(np.float32))


def test_steps_margins_and_episode_end_follow_the_scene():
    """Replayed with the batched scene and the same (scripted) human torques, the environment's
    observations and margins match step for step; it terminates exactly at the first collision or
    reach, and otherwise truncates exactly at the scene's step count, never before; stepping on
    after the end raises. Each end is met: on a 3 s scene (30 steps) start 3 collides, 9 reaches, 0
    runs out of time (GYM_ENV_FULL=1: the default 15 s scene, starts 0-5, 772 steps instead of 79)."""
    scene = Scene() if FULL else Scene(SceneConfig(episode_time=3.0))
    ends = set()
    for seed in range(6) if FULL else (0, 3, 9):
        human = lambda x: torch.full((1, 2), 3.0, dtype=torch.float64)  # noqa: E731  a steady push
        env = TabletopEnv(human, scene.config)
        obs, info = env.reset(seed=seed)
        x = env._x.clone()  # the start state, replayed independently below
        u = np.array([6.0, -4.0], np.float32)
        for t in range(1, scene.config.steps + 1):
            obs, r, term, trunc, info = env.step(u)
            x = scene.step(x, torch.from_numpy(u.astype(np.float64))[None], human(x))
            np.testing.assert_allclose(obs, scene.observe(x)[0].numpy(), rtol=1e-6, atol=1e-6)
            assert env.observation_space.contains(obs)
            g, l = float(scene.failure_margin(x)[0]), float(scene.target_margin(x)[0])
            assert (info["g"], info["l"]) == (g, l) and info["collision"] == (g > 0)
            assert term == (g > 0 or l <= 0) and r == (-1.0 if g > 0 else 1.0 if l <= 0 else 0.0)
            assert trunc == (t == scene.config.steps and not term)
            if term or trunc:
                break
        assert t == scene.config.steps or term
        ends.add("collision" if info["collision"] else "reached" if info["reached"] else "time")
        with pytest.raises(RuntimeError, match="episode has ended"):
            env.step(u)
    assert ends == {"collision", "reached", "time"}


@pytest.mark.parametrize(
    "human, reason",
    [
        (lambda x: torch.full((1, 2), float("nan"), dtype=torch.float64), "human's torque is not finite"),
        (lambda x: torch.full((1, 2), float("inf"), dtype=torch.float64), "human's torque is not finite"),
    ],
)
def test_a_non_finite_human_ends_the_episode_as_a_failure(human, reason):
    env = TabletopEnv(human)
    obs0, _ = env.reset(seed=0)
    obs, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert term and not trunc and r == -1.0
    assert reason in info["invalid"] and info["collision"] is True and np.isnan(info["g"]) and np.isnan(info["l"])
    np.testing.assert_array_equal(obs, obs0)  # held at the last valid state, inside the space
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(np.zeros(2, np.float32))


def test_a_non_finite_next_state_ends_the_episode_as_a_failure(monkeypatch):
    env = TabletopEnv("influenceable")
    obs0, _ = env.reset(seed=0)
    monkeypatch.setattr(env.scene, "step", lambda x, u_r, u_h: torch.full_like(x, float("nan")))
    obs, r, term, _, info = env.step(np.zeros(2, np.float32))
    assert term and r == -1.0 and info["collision"] and "next state is not finite" in info["invalid"]
    np.testing.assert_array_equal(obs, obs0)


def test_a_state_beyond_the_speed_envelope_is_invalid():
    env = TabletopEnv(lambda x: torch.full((1, 2), 10.0, dtype=torch.float64), max_joint_speed=0.05)
    env.reset(seed=0)
    _, r, term, _, info = env.step(np.full(2, 20.0, np.float32))  # 20 N·m for 0.1 s: well past 0.05 rad/s
    assert term and r == -1.0 and info["collision"] and "outside the observation bounds" in info["invalid"]


def test_bad_actions_and_options_are_refused():
    env = TabletopEnv("stubborn")
    env.reset(seed=0)
    for bad in (np.array([np.nan, 0.0]), np.zeros(3)):
        with pytest.raises(ValueError, match="2 finite torques"):
            env.step(bad)
    with pytest.raises(ValueError, match="render_mode"):
        TabletopEnv(render_mode="video")
    with pytest.raises(ValueError, match="max_joint_speed"):
        TabletopEnv(max_joint_speed=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        TabletopEnv().step(np.zeros(2))


def test_callable_adversary_has_no_goal():
    env = TabletopEnv(lambda x: torch.zeros(1, 2, dtype=torch.float64))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(2, np.float32))
    assert "human_goal" not in info


def test_wrapper_reports_what_the_filter_reports_and_applies_its_action():
    """Against a scripted human (so the step can be replayed), every step: the wrapper's info equals
    the report of a second SSA called directly on the same joint state and action, and the
    environment's next state is the scene stepped with that filter's action; the cost is 1 exactly
    on a collision or a relaxed/failed step. Two episodes of a 3.5 s scene (70 steps) meet the
    filter passing, solving and relaxing (GYM_ENV_FULL=1: four of the default 15 s scene, 600 steps)."""
    human = lambda x: torch.tensor([[6.0, -3.0]], dtype=torch.float64)  # noqa: E731  pushes toward the robot
    base = TabletopEnv(human, SceneConfig() if FULL else SceneConfig(episode_time=3.5))
    scene = base.scene
    env = SafetyFilterWrapper(base, ssa_for(scene))
    reference = ssa_for(scene)
    rng = np.random.default_rng(3)
    statuses = set()
    for seed in range(4) if FULL else (1, 3):
        env.reset(seed=seed)
        done = False
        while not done:
            x = base.filter_state()
            u = rng.uniform(-20, 20, 2).astype(np.float32)
            _, _, term, trunc, info = env.step(u)
            done = term or trunc
            safe, report = reference.filter(x, u[None].astype(float))
            assert info["intervened"] == bool(report.intervened[0])
            assert info["fallback_used"] == bool(report.fallback_used[0])
            assert info["solver_status"] == report.solver_status[0]
            assert info["safety_value"] == float(report.safety_value[0])
            np.testing.assert_array_equal(info["action"], safe[0].astype(np.float32))
            np.testing.assert_array_equal(info["nominal_action"], u.astype(float))
            x_next = scene.step(torch.as_tensor(x), torch.as_tensor(safe.astype(np.float32)), human(None))
            np.testing.assert_array_equal(base.filter_state(), x_next.numpy())
            unsafe = info["collision"] or report.solver_status[0] in ("relaxed", "failed")
            assert info["cost"] == (1.0 if unsafe else 0.0)
            statuses.add(info["solver_status"])
    assert {"passthrough", "solved", "relaxed"} <= statuses  # the random torques do get filtered, both ways


def test_wrapper_refuses_an_env_without_filter_state():
    env = SafetyFilterWrapper(gym.make("Pendulum-v1"), ssa_for(Scene()))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no filter_state"):
        env.step(np.zeros(1, np.float32))


def test_wrapper_reports_each_stage_of_a_chain():
    """A chain's per-filter reports go into info["stages"], each equal to that stage called directly."""
    from safefilters.interface import ActuatorBoxFilter, chain

    base = TabletopEnv(lambda x: torch.tensor([[6.0, -3.0]], dtype=torch.float64))
    c = base.scene.config
    box = ActuatorBoxFilter(-np.array([5.0, 5.0]), np.array([5.0, 5.0]))  # a tighter box than the robot's
    env = SafetyFilterWrapper(base, chain(ssa_for(base.scene), box))
    env.reset(seed=0)
    x = base.filter_state()
    u = np.array([18.0, -12.0], np.float32)
    _, _, _, _, info = env.step(u)
    first, r1 = ssa_for(base.scene).filter(x, u[None].astype(float))
    second, r2 = box.filter(x, first)
    assert [s["solver_status"] for s in info["stages"]] == [r1.solver_status[0], r2.solver_status[0]] != []
    assert [s["intervened"] for s in info["stages"]] == [bool(r1.intervened[0]), True]
    assert info["intervened"] and c.robot.torque_limit[0] > 5.0
    np.testing.assert_array_equal(info["action"], second[0].astype(np.float32))
    assert np.all(np.abs(info["action"]) <= 5.0)
