"""Watch the fastest fluid particles of any case step by step, to see where a run that stops first goes wrong:

    python scripts/watch_fastest.py CASE_OR_TOML T_WATCH [KEY=VALUE ...]

From T_WATCH on, every step: dt, CG iterations, the largest fluid speed and pressure (with its place), and the
three fastest fluid particles (position, velocity, pressure, n*/n0, surface flag; the nearest particle, its kind --
0 fluid, 1 wall, 2 ghost --, distance in l0 and pressure).  When a step raises (a Courant stop, say), the state it
left: the eight fastest fluid particles, the five highest fluid pressures and the five highest wall/ghost ones.
Used on validate's 2-D sloshing check (docs/method.md, "Steps taken again"), with the run folder's case.toml:

    python scripts/watch_fastest.py RUN/sloshing-2d-surge/case.toml 2.462 numerics.reject_courant=0
"""
import sys

import numpy as np

import taichi_mps as tm


def fastest(s, l0, n0, k):
    v = s.v.to_numpy(); x = s.x.to_numpy(); p = s.p.to_numpy(); kind = s.kind.to_numpy()
    nn = s.n.to_numpy(); sf = s.surface.to_numpy()
    sp = np.linalg.norm(v, axis=1); sp[kind != 0] = 0
    for i in np.argsort(sp)[-k:][::-1]:
        d = np.linalg.norm(x - x[i], axis=1); d[i] = np.inf; j = int(np.argmin(d))
        print(f"   i {i} x {np.round(x[i], 4)} u {np.round(v[i], 2)} p {p[i]:.0f} n/n0 {nn[i] / n0:.3f} surf {sf[i]}"
              f" | nearest {j} kind {kind[j]} at {d[j] / l0:.2f} l0, p {p[j]:.0f}", flush=True)
    return x, p, kind, nn, sf


def main():
    path, t_watch, extra = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    tm.init("cpu", "f32")
    case = tm.load_case(path, overrides=extra)
    with tm.Simulation(case) as sim:
        s, n0 = sim.solver.state, sim.solver.n0
        while sim.t < case.t_end:
            try:
                info = sim.step()
            except tm.SimulationError as e:
                print("stopped:", e)
                x, p, kind, nn, sf = fastest(s, case.l0, n0, 8)
                pf = np.where(kind == 0, p, -np.inf)
                for k in np.argsort(pf)[-5:][::-1]:
                    print(f"   fluid p {p[k]:.0f} at {np.round(x[k], 4)} n/n0 {nn[k] / n0:.3f} surf {sf[k]}")
                pw = np.where(kind != 0, p, -np.inf)
                for k in np.argsort(pw)[-5:][::-1]:
                    print(f"   kind {kind[k]} p {p[k]:.0f} at {np.round(x[k], 4)}")
                return 1
            if sim.t < t_watch:
                continue
            p = s.p.to_numpy(); kind = s.kind.to_numpy(); x = s.x.to_numpy()
            pf = np.where(kind == 0, p, -np.inf); k = int(np.argmax(pf))
            print(f"step {sim.solver.step_count} t {sim.t:.4f} dt {info.dt:.2e} cg {info.cg.iterations} "
                  f"umax {info.max_speed:.2f} pmax {pf[k]:.0f} at {np.round(x[k], 3)} retried {info.rejected}",
                  flush=True)
            fastest(s, case.l0, n0, 3)
    return 0


if __name__ == "__main__":
    sys.exit(main())
