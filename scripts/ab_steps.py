"""A/B timing of case settings in one process, on the CPU: the configurations take turns (a fresh Taichi runtime and
Simulation each time), and each reports the ms per step of every turn, their minimum and median.  On a shared or
virtual machine whose timings move by 10-30 % from minute to minute, taking turns in one run is what makes a ratio
mean something (docs/performance.md):

    python scripts/ab_steps.py martin_moyce --set numerics.grid_subdivision=1 --set numerics.grid_subdivision=2
    python scripts/ab_steps.py dambreak --dim 3 --l0 0.06 --warmup 10 --steps 15 --turns 3 --set - --set KEY=V,KEY=V

Each ``--set`` is one configuration: comma-separated case overrides, or ``-`` for the defaults.  Prints one JSON
line."""
import argparse
import json
import statistics
import time

import taichi as ti

from taichi_mps.config import load_case
from taichi_mps.simulation import Simulation

ap = argparse.ArgumentParser()
ap.add_argument("case")
ap.add_argument("--dim", type=int, default=None)
ap.add_argument("--l0", type=float, default=None)
ap.add_argument("--warmup", type=int, default=30, help="untimed steps of each turn (compilation, start-up)")
ap.add_argument("--steps", type=int, default=40, help="timed steps of each turn")
ap.add_argument("--turns", type=int, default=5)
ap.add_argument("--threads", type=int, default=None)
ap.add_argument("--set", dest="configs", action="append", required=True,
                help="one configuration: KEY=VALUE[,KEY=VALUE...] or - for the defaults")
a = ap.parse_args()
ms = {c: [] for c in a.configs}
for _ in range(a.turns):
    for c in a.configs:
        over = ([f"numerics.l0={a.l0}"] if a.l0 else []) + ([] if c == "-" else c.split(","))
        case = load_case(a.case, dim=a.dim, overrides=over)
        kw = {"cpu_max_num_threads": a.threads} if a.threads else {}
        ti.init(arch=ti.cpu, default_fp=ti.f64 if case.precision == "f64" else ti.f32, log_level=ti.WARN, **kw)
        sim = Simulation(case, None, log=lambda m: None)
        for _ in range(a.warmup):
            sim.step()
        ti.sync()
        t = time.perf_counter()
        for _ in range(a.steps):
            sim.step()
        ti.sync()
        ms[c].append(1e3 * (time.perf_counter() - t) / a.steps)
        del sim
        ti.reset()
print(json.dumps({"case": a.case, "l0": a.l0, "warmup": a.warmup, "steps": a.steps, "turns": a.turns,
                  "ms_per_step": {c: {"min": round(min(v), 2), "median": round(statistics.median(v), 2),
                                      "turns": [round(x, 2) for x in v]} for c, v in ms.items()}}))
