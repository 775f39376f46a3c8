"""Train stable-baselines3's SAC inside the SSA safety filter on the registered tabletop environment.

The agent's actions in [-1, 1] are rescaled to the robot's torques (N·m), then filtered by the tuned
SSA (`safefilters.gym.SafetyFilterWrapper`), so every torque the arm receives is the filter's. The
wrapper's `info` carries the filter's report for the step (`intervened`, `safety_value`,
`solver_status`, `fallback_used`) and a safety `cost` (1.0 on a collision or a step where the SSA's
constraint could not be met). At the end: the share of steps the filter intervened on, the episodes'
collisions and completions. Needs stable-baselines3 (`pip install stable-baselines3`).

    python examples/gym_sb3.py            # 3,000 environment steps (a few minutes on one core)
    python examples/gym_sb3.py --quick    # 300
"""

import argparse

import gymnasium as gym
import numpy as np
import torch

import slide  # noqa: F401  registers slide/Tabletop-v0
from safefilters.gym import SafetyFilterWrapper
from safefilters.ssa import SSAConfig, SSAFilter


def make_env() -> gym.Env:
    env = gym.make("slide/Tabletop-v0", human="influenceable")
    c = env.unwrapped.scene.config  # the human arm is the obstacle, its joint state in columns 4:8
    ssa = SSAFilter(c.robot, c.human, SSAConfig(), (0, 1, 2, 3), (4, 5, 6, 7))
    unit = np.ones(2, np.float32)  # the agent acts in [-1, 1]; the wrapper below sees N·m
    return gym.wrappers.RescaleAction(SafetyFilterWrapper(env, ssa), -unit, unit)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="300 environment steps")
    p.add_argument("--steps", type=int, default=None, help="environment steps (default 3,000; --quick 300)")
    a = p.parse_args()
    steps = a.steps or (300 if a.quick else 3000)
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    class SafetyLog(BaseCallback):
        """Counts, over training, the steps the filter intervened on and the episodes' ends."""

        def __init__(self):
            super().__init__()
            self.steps = self.intervened = self.cost = self.collisions = self.reached = 0

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                self.steps += 1
                self.intervened += info["intervened"]
                self.cost += info["cost"]
                self.collisions += done and info["collision"]
                self.reached += done and info["reached"]
            return True

    torch.set_num_threads(1)
    env = make_env()
    model = SAC("MlpPolicy", env, learning_starts=min(100, steps // 2), seed=0, device="cpu", verbose=0)
    log = SafetyLog()
    model.learn(total_timesteps=steps, callback=log)
    print(
        f"{log.steps} steps: the SSA intervened on {log.intervened / log.steps:.1%} of them "
        f"(cost {log.cost:.0f}); episodes ended {log.reached} reached, {log.collisions} in collision"
    )
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert np.all(np.abs(action) <= 1.0)


if __name__ == "__main__":
    main()
