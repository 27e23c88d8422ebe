"""How far the fluid stays from the far wall's particle layer while the 2-D dam break loads it (t* 2.5-5.5), at
P1's height: the distances (in l0) at which scripts/wall_corrugation.py's swings apply.  Runs the dam break on the
CPU (python scripts/wall_gap.py [l0], default 0.02 m; about 2 minutes on 2 cores).  Quoted in docs/method.md."""
import numpy as np, taichi as ti, sys
ti.init(arch=ti.cpu, offline_cache=True)
import taichi_mps as tm
l0=float(sys.argv[1]) if len(sys.argv)>1 else 0.02
case = tm.load_case("dambreak", dim=2, overrides={"numerics.l0": l0, "numerics.t_end": 1.42})
L = case.tank[0]; H=0.6
print("tank", case.tank)
hist=[]; near=[]
with tm.Simulation(case) as sim:
    sim.advance_to(0.62)   # t* 2.5
    while sim.t < 1.36:
        sim.step()
        x = sim.solver.state.x.to_numpy(); k = sim.solver.state.kind.to_numpy(); 
        f = k == 0
        xf = x[f]
        wall_layer = L + l0/2
        d = (wall_layer - xf[:,0]) / l0
        sel = (np.abs(xf[:,1]-0.16) < 0.1) & (d < 3)
        hist.append(d[sel])
        # the nearest fluid particle's distance at each height band
        sel2 = (np.abs(xf[:,1]-0.16) < 2*l0) & (d<2)
        if sel2.any(): near.append(d[sel2].min())
allv=np.concatenate(hist)
print("fluid within 3 l0 of the wall layer, 0.06<z<0.26, t* 2.5-5.5: d/l0 percentiles 1,5,25,50:", np.percentile(allv,[1,5,25,50]).round(3))
first=allv[allv<1.5]
print("first layer (d<1.5): mean %.3f sd %.3f; fraction d<0.8: %.3f, d<0.9: %.3f" % (first.mean(), first.std(), (first<0.8).mean(), (first<0.9).mean()))
print("nearest to P1 (|z-0.16|<2 l0): mean %.3f, percentiles 5/50 %s" % (np.mean(near), np.percentile(near,[5,50]).round(3)))
