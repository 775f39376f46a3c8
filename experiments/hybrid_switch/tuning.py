import json
import sys
import time

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from safefilters.hybrid import SwitchConfig
from slide.hybrid_deploy import hybrid_controller
from slide.policy_io import load_policy
from slide.scene import Scene

torch.set_num_threads(1)

sc = Scene()
n = int(sys.argv[1])
cfgs = json.loads(sys.argv[2])  # a JSON list of SwitchConfig field dicts
ss, sg = load_policy("slide", None, sc.config)
rs, rg = load_policy("robust-ra", None, sc.config)
tr = Trials.sample(sc, n, int(sys.argv[3]))
for human in ("influenceable", "stubborn", "adversarial"):
    for cfg in cfgs:
        ctl = hybrid_controller(ss, sg, rs, rg, SwitchConfig(**cfg))
        ex = []
        rob = []

        def on_step(k, x, ur, uh, active):
            r = ctl.last_report
            a = active.numpy()
            o = r.extras["observed"]
            ex.append(r.safety_value[a & o])
            rob.append(r.fallback_used[a])

        t = time.time()
        out = run_closed_loop(sc, ctl, human, tr, on_step=on_step)
        e = np.concatenate(ex)
        rb = np.concatenate(rob)
        print(
            human,
            cfg,
            f"coll {out.collision.mean():.3f} compl {out.completion.mean():.3f} time {out.end_step[out.completion].mean() * 0.1:.3f} viol>0 {np.mean(e > 0):.3f} >0.5 {np.mean(e > 0.5):.3f} robust-share {rb.mean():.3f} wall {time.time() - t:.0f}s",
            flush=True,
        )
