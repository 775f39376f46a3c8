import sys

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from comparisons.methods import build
from slide.scene import Scene

torch.set_num_threads(1)

sc = Scene()
tr = Trials.sample(sc, 1000, 0)
for human in sys.argv[1:]:
    ctl = build("slide-hybrid", sc)
    acts = []
    viol = []

    def on_step(k, x, ur, uh, a):
        r = ctl.last_report
        acts.append(r.fallback_used.copy())
        viol.append((r.safety_value > 0) & r.extras["observed"])

    out = run_closed_loop(sc, ctl, human, tr, on_step=on_step)
    A = np.stack(acts, 1)
    V = np.stack(viol, 1)
    c = np.flatnonzero(out.collision)
    print(human, "collisions", c.size)
    for i in c:
        e = out.end_step[i]
        print(
            f"  trial {i}: collided at step {e}, acting at last step {'robust' if A[i, e - 1] else 'slide'}, robust steps {A[i, :e].sum()}/{e}, first violation step {np.argmax(V[i, :e]) if V[i, :e].any() else None}"
        )
