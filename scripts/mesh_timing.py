"""Issue #18's timing: the particles of a 1 M-particle scene whose obstacle is a 100,000-triangle mesh.

A UV sphere of radius 0.3 m (200 x 250 facets: 99,500 triangles) in the paper's 3-D dam-break tank at l0 = 0.01 m
(the fluid block, the tank's walls and ghosts, and the sphere's), built by the solver's own path
(geometry.build_particles), timed by phase: reading the mesh, the inside test over the sphere's lattice box, the depth
of the inside points, and the whole build.  Numpy on the host (no Taichi), so it reads the host CPU.

    python scripts/mesh_timing.py [OUT_DIR]      # writes sphere.stl and timing.json there (default /tmp/mesh_timing)
"""
import json
import os
import platform
import sys
import time
from pathlib import Path

import meshio
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from taichi_mps import geometry, mesh  # noqa: E402
from taichi_mps.config import load_case  # noqa: E402


def uv_sphere(n_lat=200, n_lon=250, r=1.0):
    th = np.pi * np.arange(1, n_lat) / n_lat
    ph = 2 * np.pi * np.arange(n_lon) / n_lon
    V = [[0.0, 0.0, r]]
    for t in th:
        V += [[r * np.sin(t) * np.cos(p), r * np.sin(t) * np.sin(p), r * np.cos(t)] for p in ph]
    V.append([0.0, 0.0, -r])
    V = np.array(V)
    F = []
    ring = lambda k, j: 1 + k * n_lon + (j % n_lon)        # noqa: E731
    for j in range(n_lon):
        F.append([0, ring(0, j), ring(0, j + 1)])
    for k in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = ring(k, j), ring(k, j + 1), ring(k + 1, j), ring(k + 1, j + 1)
            F += [[a, c, d], [a, d, b]]
    s = len(V) - 1
    for j in range(n_lon):
        F.append([s, ring(n_lat - 2, j + 1), ring(n_lat - 2, j)])
    return V, np.array(F)


def main():
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/mesh_timing")
    out.mkdir(parents=True, exist_ok=True)
    V, F = uv_sphere()
    stl = out / "sphere.stl"
    meshio.write(stl, meshio.Mesh(V, [("triangle", F)]), binary=True)
    case = load_case("dambreak", dim=3, overrides={
        "numerics.l0": 0.01,
        "geometry.obstacles": [{"mesh": str(stl), "scale": 0.3, "translate": [2.2, 0.495, 0.3]}]})
    ob = case.obstacles[0]
    t = {}
    t0 = time.perf_counter()
    Vm, Fm = mesh.load_mesh(ob.path, ob.scale, ob.rotate, ob.translate)
    t["read_s"] = time.perf_counter() - t0
    axes = geometry._lattice_axes(ob.lo, ob.hi, case.l0)
    t0 = time.perf_counter()
    ins = mesh.inside(Vm, Fm, axes)
    t["inside_s"] = time.perf_counter() - t0
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    band = (1 + case.ghost_layers) * case.l0
    t0 = time.perf_counter()
    mesh.depth(g[ins.reshape(-1)], Vm, Fm, band)
    t["depth_s"] = time.perf_counter() - t0
    geometry._mesh_lattice_cached.cache_clear()
    t0 = time.perf_counter()
    ps = geometry.build_particles(case)
    t["build_particles_s"] = time.perf_counter() - t0
    res = {"triangles": int(len(Fm)), "sphere_lattice_points": int(g.shape[0]), "inside_points": int(ins.sum()),
           "particles": int(len(ps.x)), "by_kind": {int(k): int((ps.kind == k).sum()) for k in np.unique(ps.kind)},
           **{k: round(v, 2) for k, v in t.items()}, "cpu": platform.processor() or platform.machine(),
           "cores": os.cpu_count()}
    (out / "timing.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res))


if __name__ == "__main__":
    main()
