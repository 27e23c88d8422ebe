"""Watch the fastest fluid particles of the 3-D dam break with eq. 4's gradient, Xu shifting and p = 0 on the surface
(the 2-D default's models), to find where a run that blows up first goes wrong (issue #15):

    python scripts/blowup_watch.py ARCH L0 T_WATCH [numerics.KEY=VALUE ...]

Every step: dt, CG iterations, the largest fluid speed and the largest fluid pressure (in the column's rho g H)
with its place; from T_WATCH on also the four fastest fluid particles (position, velocity, pressure, n*/n0, surface
flag; the nearest particle, its kind (0 fluid, 1 wall, 2 ghost), distance and pressure).  Stops at t = 0.2 s (or
$BLOWUP_T_END) or at 50 m/s; $BLOWUP_CASE names another case than the dam break."""
import os
import sys

import numpy as np

import taichi_mps as tm

arch = sys.argv[1]; l0 = float(sys.argv[2]); t_watch = float(sys.argv[3]); extra = sys.argv[4:]
ov = {"numerics.l0": l0, "numerics.t_end": 0.2, "numerics.gradient": "sum", "numerics.shifting": "xu",
      "numerics.surface_pressure": "zero"}
ov = [f"{k}={v}" for k, v in ov.items()] + extra      # KEY=VALUE strings, as the CLI's --set
tm.init(arch, "f32")
case = tm.load_case(os.environ.get("BLOWUP_CASE", "dambreak"), dim=3, overrides=ov)
rgh = case.density * case.gravity * max(b.hi[-1] for b in case.fluid)     # the column's rho g H
with tm.Simulation(case) as sim:
    s = sim.solver.state
    n = 0
    while sim.t < float(os.environ.get("BLOWUP_T_END", 0.2)):
        info = sim.step(); n += 1
        v = s.v.to_numpy(); sp = np.linalg.norm(v, axis=1); kind = s.kind.to_numpy(); p = s.p.to_numpy()
        x = s.x.to_numpy()
        sp[kind != 0] = 0
        pf = np.where(kind == 0, p, -np.inf)
        k = int(np.argmax(pf))
        print(f"step {n} t {sim.t:.4f} dt {info.dt:.2e} cg {info.cg.iterations} umax {sp.max():.2f} "
              f"pmax {pf[k] / rgh:.2f} rho g H at {np.round(x[k], 3)}", flush=True)
        if sim.t >= t_watch:
            nn = s.n.to_numpy(); sf = s.surface.to_numpy()
            for i in np.argsort(sp)[-4:][::-1]:
                d = np.linalg.norm(x - x[i], axis=1)
                d[i] = np.inf
                j = int(np.argmin(d))
                print(f"   i {i} x {np.round(x[i],4)} u {np.round(v[i],2)} p {p[i]:.0f} n/n0 {nn[i]/sim.solver.n0:.3f} "
                      f"surf {sf[i]} | nearest {j} kind {kind[j]} at {d[j] / l0:.2f} l0, p {p[j]:.0f}", flush=True)
        if np.isnan(info.max_speed) or info.max_speed > 50:
            break
