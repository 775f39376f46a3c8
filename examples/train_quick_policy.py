"""Train a reach-avoid policy with the `quick` preset (seconds), then deploy it for a few steps.

`slide.train_policy.train_policy` is what `slide train-policy --method robust-ra --preset quick`
runs: it trains Robust-RA's robot policy against its adversary, writes checkpoints to the run folder
and exports the policy (policy.pt, meta.json) to `<run>/export`. The export is then loaded like a
shipped policy (`load_policy(method, export_dir)`) and run from a few starts. The quick preset is a
smoke test: its policy is not expected to be good (the shipped ones train 40,000 gradient steps).

    python examples/train_quick_policy.py                 # the quick preset
    python examples/train_quick_policy.py --quick         # the quick preset, cut shorter still
    python examples/train_quick_policy.py --run-dir runs/quick   # keep the run (default: a temporary folder)
"""

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import torch

from slide.deploy import policy_controller
from slide.policy_io import load_policy
from slide.presets import preset
from slide.scene import Scene
from slide.train_policy import TrainRun, train_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer gradient steps than the quick preset")
    p.add_argument("--run-dir", default=None, help="where the run and its export go")
    a = p.parse_args()
    config = preset("quick")
    if a.quick:
        config = replace(config, pretrain_robot_steps=20, pretrain_adversary_steps=10, alternate_steps=20)

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(a.run_dir or Path(tmp) / "robust-ra")
        meta = train_policy(TrainRun("robust-ra", run_dir=run, config=config, progress=False, threads=1))
        print(f"trained {meta.get('method', 'robust-ra')} and exported it to {run / 'export'}")

        scene = Scene()
        solver, game = load_policy("robust-ra", run / "export")
        controller = policy_controller(solver, game)
        x, _ = scene.sample_starts(4, torch.Generator().manual_seed(0))
        controller.reset(4)
        for _ in range(5):
            u = torch.as_tensor(controller(x.numpy()))
            x = scene.step(x, u, torch.zeros_like(u))  # a still human, for brevity
        margin = scene.target_margin(x).numpy().round(3)
        print(f"after 0.5 s the target margins l (m to the nearest object past its 5 cm radius) are {margin}")
        print(f"evaluate it: slide evaluate --methods robust-ra --policy-dir robust-ra={run / 'export'} --trials 100")


if __name__ == "__main__":
    main()
