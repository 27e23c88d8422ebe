"""PPE preconditioners side by side on the dam break (issue #16): CG iterations and time per step, mid-collapse.

    python scripts/precond_study.py [--arch cpu|cuda] [--sizes 3:0.06,3:0.04,2:0.02,2:0.01] [--pcs jacobi,multigrid]
                                    [--t0 0.3] [--steps 40] [--set key=value ...]

Each (size, preconditioner) runs the case untimed to t0 (the collapsing column: a PPE with a free surface that
moves), then times ``steps`` steps with the phase timer on.  Prints a Markdown table: unknowns, mean and max CG
iterations, ms per step and of it the PPE (assembly, multigrid setup, CG), and the mean dt.  Same process, same
machine: the ratios are from one run.
"""
import argparse
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--sizes", default="3:0.06,3:0.04,2:0.02,2:0.01")
    ap.add_argument("--pcs", default="jacobi,multigrid")
    ap.add_argument("--t0", type=float, default=0.3)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--case", default="dambreak")
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args()
    import taichi_mps as tm
    rows = []
    for spec in a.sizes.split(","):
        dim, l0 = int(spec.split(":")[0]), float(spec.split(":")[1])
        for pc in a.pcs.split(","):
            tm.init(a.arch, "f32")
            over = [f"numerics.l0={l0}", f"numerics.t_end={a.t0 + 10}", f'numerics.preconditioner="{pc}"'] + a.set
            case = tm.load_case(a.case, dim=dim, overrides=over)
            with tm.Simulation(case) as sim:
                s = sim.solver
                while sim.t < a.t0:
                    sim.step()
                s.timer.enabled = True
                for k in s.timer.totals:
                    s.timer.totals[k] = 0.0
                its, dts = [], []
                t_start = time.perf_counter()
                for _ in range(a.steps):
                    info = sim.step()
                    its.append(info.cg.iterations)
                    dts.append(info.dt)
                wall = (time.perf_counter() - t_start) / a.steps
                ppe = s.timer.totals["ppe_solve"] / a.steps
                rows.append((f"{dim}-D l0 = {l0}", pc, s.ppe.rows, np.mean(its), max(its), 1e3 * wall, 1e3 * ppe,
                             np.mean(dts), wall / np.mean(dts)))
                print(rows[-1], flush=True)
    print(f"\n{a.case}, {a.arch}, f32, {a.steps} steps from t = {a.t0} s" + (f", {' '.join(a.set)}" if a.set else ""))
    print("| case | preconditioner | PPE rows | CG its mean | max | ms/step | of it PPE | dt (s) | wall s per sim s |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:,} | {r[3]:.1f} | {r[4]} | {r[5]:.1f} | {r[6]:.1f} | {r[7]:.2e} | {r[8]:.0f} |")


if __name__ == "__main__":
    main()
