"""Mesh obstacles (issue #18, taichi_mps/mesh.py): a box mesh gives a box obstacle's particles exactly; a turned
cube keeps the fluid's PND at n0 next to its faces; the inside test and the point-triangle distance against
independent answers; bad meshes refused with a clear message."""
import math

import meshio
import numpy as np
import pytest

from taichi_mps.config import CaseError, load_case, resolve
from taichi_mps.geometry import FLUID, GHOST, WALL, build_particles, obstacle_particles
from taichi_mps.mesh import _point_triangle_distance, depth, inside, load_mesh

CUBE_F = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],
                   [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])


def box_vertices(lo, hi):
    return np.array([[(lo, hi)[i & 1][0], (lo, hi)[(i >> 1) & 1][1], (lo, hi)[(i >> 2) & 1][2]] for i in range(8)],
                    float)


def write(path, V, F):
    meshio.write(str(path), meshio.Mesh(np.asarray(V, float), [("triangle", np.asarray(F))]))
    return str(path)


def case_with(obstacle, dim=3, l0=0.04, fluid_max=(0.3, 0.4, 0.3), tank=(1.0, 0.4, 0.6), precision="f32"):
    raw = {"geometry": {"tank": list(tank), "fluid": [{"min": [0, 0, 0], "max": list(fluid_max)}],
                        "obstacles": [obstacle]}, "numerics": {"l0": l0, "precision": precision}}
    return resolve(raw, dim)


def test_box_mesh_gives_the_box_obstacles_particles(tmp_path):
    """The same wall and ghost particles as the [[geometry.obstacles]] box it describes (an STL with duplicated
    vertices, translated): guards against an off-by-half lattice, a wrong depth for the wall/ghost split, or an
    inside test that drops a face's layer."""
    path = write(tmp_path / "box.stl", box_vertices([0, 0, 0], [0.16, 0.4, 0.16]), CUBE_F)
    xm, km = obstacle_particles(case_with({"mesh": path, "translate": [0.6, 0.0, 0.0]}))
    xb, kb = obstacle_particles(case_with({"min": [0.6, 0.0, 0.0], "max": [0.76, 0.4, 0.16]}))
    assert len(xm) == len(xb) > 100 and np.count_nonzero(km == WALL) > 50 and np.count_nonzero(km == GHOST) > 10
    A = sorted(map(tuple, np.round(np.c_[xm, km], 9)))
    B = sorted(map(tuple, np.round(np.c_[xb, kb], 9)))
    assert A == B


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0])
def test_turned_cube_keeps_the_fluids_pnd(tmp_path, ti64, angle):
    """A cube turned about z stands in still water: every fluid particle next to its faces, edges and corners has
    PND n0 (to 1e-9; measured: exactly), because fluid and solid share one lattice and the solid's layers reach
    deeper than the kernel; no fluid particle lies inside it; its wall layer lies within l0 of the surface.
    Guards against a lattice seam (PND deficits of several percent), fluid left inside the solid, or too few
    ghost layers at an inclined face."""
    from taichi_mps.solver import MPSSolver
    path = write(tmp_path / "cube.obj", box_vertices([-0.12, -0.12, 0.0], [0.12, 0.12, 0.3]), CUBE_F)
    c = case_with({"mesh": path, "rotate": [0.0, 0.0, angle], "translate": [0.5, 0.3, 0.0]}, l0=0.02,
                  fluid_max=(1.0, 0.6, 0.5), tank=(1.0, 0.6, 0.6), precision="f64")
    s = MPSSolver(c)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    n = s.state.n.to_numpy() / s.n0
    x, k = s.particles.x, s.particles.kind
    ob = c.obstacles[0]
    V, F = load_mesh(ob.path, ob.scale, ob.rotate, ob.translate)
    f = (k == FLUID) & (x[:, 2] > 0.1) & (x[:, 2] < 0.2)
    d = depth(x[f], V, F, 3 * c.l0)
    near = d < 1.5 * c.l0
    assert near.sum() > 200
    np.testing.assert_allclose(n[f][near], 1.0, atol=1e-9)
    c0, s0 = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    r = x - [0.5, 0.3, 0.0]
    u, v = c0 * r[:, 0] + s0 * r[:, 1], -s0 * r[:, 0] + c0 * r[:, 1]       # the cube's own axes
    in_cube = (np.abs(u) < 0.12) & (np.abs(v) < 0.12) & (x[:, 2] < 0.3) & (x[:, 2] > 0)
    assert not np.any(in_cube & (k == FLUID))
    w = k == WALL
    solid_w = w & in_cube
    assert solid_w.sum() > 100
    gap = np.minimum.reduce([0.12 - np.abs(u[solid_w]), 0.12 - np.abs(v[solid_w]), 0.3 - x[solid_w, 2],
                             x[solid_w, 2]])
    assert gap.max() < c.l0 + 1e-9 and gap.min() >= 0


def test_inside_and_depth_of_a_sphere():
    """A UV sphere of radius 0.3 (40 x 80 facets): inside() agrees with |x - c| < R for every lattice point more than
    the facets' sagitta from the surface, and depth() with R - |x - c| there to that sagitta."""
    R, c = 0.3, np.array([0.5, 0.5, 0.5])
    nt, npp = 40, 80
    th = np.pi * np.arange(1, nt) / nt
    ph = 2 * np.pi * np.arange(npp) / npp
    V = [[0, 0, R], [0, 0, -R]]
    V += [[R * np.sin(a) * np.cos(b), R * np.sin(a) * np.sin(b), R * np.cos(a)] for a in th for b in ph]
    V = np.array(V) + c
    F = []
    idx = lambda i, j: 2 + i * npp + j % npp
    for j in range(npp):
        F.append([0, idx(0, j), idx(0, j + 1)])
        F.append([1, idx(nt - 2, j + 1), idx(nt - 2, j)])
        for i in range(nt - 2):
            F += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    F = np.array(F)
    axes = [np.arange(0.125, 0.9, 0.025)] * 3
    ins = inside(V, F, axes)
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    rr = np.linalg.norm(g - c, axis=1)
    sag = R * (1 - np.cos(np.pi / nt))
    clear = np.abs(rr - R) > 2 * sag
    np.testing.assert_array_equal(ins.reshape(-1)[clear], (rr < R)[clear])
    m = (rr < R) & (rr > R - 0.08)
    np.testing.assert_allclose(depth(g[m], V, F, 0.1), R - rr[m], atol=2 * sag)


def test_point_triangle_distance_against_sampling():
    """The closed-form distance against the nearest of many points sampled on the triangle and its edges."""
    rng = np.random.default_rng(1)
    for _ in range(10):
        a, b, c = rng.normal(size=(3, 3))
        P = rng.normal(size=(100, 3)) * 2
        u = rng.random((40000, 2))
        flip = u.sum(axis=1) > 1
        u[flip] = 1 - u[flip]
        t = np.linspace(0, 1, 1001)[:, None]
        S = np.concatenate([a + np.outer(u[:, 0], b - a) + np.outer(u[:, 1], c - a),
                            a + t * (b - a), b + t * (c - b), c + t * (a - c)])
        brute = np.array([np.sqrt(((S - p) ** 2).sum(axis=1).min()) for p in P])
        d = _point_triangle_distance(P, a, b, c)
        assert np.all(d <= brute + 1e-12) and np.all(brute - d < 0.05)


def test_depth_is_the_nearest_triangles_distance():
    """depth() (points bucketed, triangle-point pairs batched, pairs beyond the band of a triangle's box skipped)
    equals the minimum of the point-triangle distance over every triangle, capped at the band, for points inside,
    outside and far away, with a batch small enough to split the pairs.  Guards the pairing: a pair lost between
    cells or batches leaves a point at the band, a wrong triangle gives it a larger depth."""
    rng = np.random.default_rng(3)
    V = box_vertices([0.2, 0.25, 0.3], [0.7, 0.65, 0.8]) + rng.normal(scale=0.02, size=(8, 3))
    P = rng.random((3000, 3))
    band = 0.12
    brute = np.minimum(band, np.min([_point_triangle_distance(P, *V[f]) for f in CUBE_F], axis=0))
    for batch in (400_000, 500):
        np.testing.assert_allclose(depth(P, V, CUBE_F, band, pairs_per_batch=batch), brute, atol=1e-12)
    # a triangle per point (the batched form) gives each point its own triangle's distance
    tri = V[CUBE_F[rng.integers(0, 12, len(P))]]
    per_point = _point_triangle_distance(P, tri[:, 0], tri[:, 1], tri[:, 2])
    one_by_one = np.array([_point_triangle_distance(P[[k]], *tri[k])[0] for k in range(len(P))])
    np.testing.assert_allclose(per_point, one_by_one, atol=1e-12)


def test_mesh_path_is_relative_to_the_case_file(tmp_path):
    write(tmp_path / "box.stl", box_vertices([0, 0, 0], [0.16, 0.4, 0.16]), CUBE_F)
    (tmp_path / "c.toml").write_text(
        'dim = 3\n[geometry]\ntank = [1.0, 0.4, 0.6]\n[[geometry.fluid]]\nmin = [0, 0, 0]\nmax = [0.3, 0.4, 0.3]\n'
        '[[geometry.obstacles]]\nmesh = "box.stl"\ntranslate = [0.6, 0.0, 0.0]\n[numerics]\nl0 = 0.04\n')
    c = load_case(str(tmp_path / "c.toml"))
    assert c.obstacles[0].path == str(tmp_path / "box.stl") and c.obstacles[0].lo[0] == pytest.approx(0.6)


def test_fluid_block_loses_what_a_mesh_obstacle_holds(tmp_path):
    """A fluid block may overlap a mesh obstacle (not a box): the lattice points inside the mesh are solid."""
    path = write(tmp_path / "box.stl", box_vertices([0.0, 0.0, 0.0], [0.16, 0.4, 0.16]), CUBE_F)
    c = case_with({"mesh": path, "translate": [0.08, 0.0, 0.0]}, fluid_max=(0.4, 0.4, 0.32))
    p = build_particles(c)
    f = p.x[p.kind == FLUID]
    assert not np.any((f[:, 0] > 0.08) & (f[:, 0] < 0.24) & (f[:, 2] < 0.16))
    assert len(f) == 10 * 10 * 8 - 4 * 10 * 4          # the block's lattice less the box's


@pytest.mark.parametrize("make,needle", [
    (lambda d: write(d / "open.stl", box_vertices([0, 0, 0], [0.2, 0.2, 0.2]), CUBE_F[:-1]), "is not closed"),
    (lambda d: str(d / "missing.stl"), "not found"),
])
def test_bad_mesh_is_refused(tmp_path, make, needle):
    with pytest.raises(CaseError) as e:
        case_with({"mesh": make(tmp_path), "translate": [0.5, 0.1, 0.0]})
    assert needle in str(e.value) and "geometry.obstacles[0]" in str(e.value)


def test_mesh_obstacle_needs_3d_and_known_keys(tmp_path):
    path = write(tmp_path / "box.stl", box_vertices([0, 0, 0], [0.2, 0.2, 0.2]), CUBE_F)
    with pytest.raises(CaseError, match="needs the 3-D form"):
        case_with({"mesh": path}, dim=2)
    raw = {"forms": [4], "geometry": {"tank": [1, 1, 1], "fluid": [{"min": [0, 0, 0], "max": [0.5, 1, 0.5]}]},
           "numerics": {"l0": 0.05}}
    with pytest.raises(CaseError, match="forms: the case's dimensions"):
        resolve(raw, 3)
    with pytest.raises(CaseError, match="unknown key 'scaling'"):
        case_with({"mesh": path, "scaling": 2.0})


def test_run_folder_keeps_its_mesh(tmp_path, ti32):
    """The run folder holds a copy of the mesh and a case.toml that names it there: it reruns alone."""
    from taichi_mps.simulation import run_case
    src = tmp_path / "src"
    src.mkdir()
    path = write(src / "box.stl", box_vertices([0, 0, 0], [0.16, 0.4, 0.16]), CUBE_F)
    run = tmp_path / "run"
    res = run_case(case_with({"mesh": path, "translate": [0.6, 0.0, 0.0]}), run, max_steps=2)
    assert res.status == "ok"
    assert (run / "meshes" / "box.stl").is_file() and 'mesh = "meshes/box.stl"' in (run / "case.toml").read_text()
    (src / "box.stl").unlink()
    again = load_case(str(run / "case.toml"))
    assert again.obstacles[0].path == str(run / "meshes" / "box.stl")


def test_tank_from_a_box_mesh_matches_the_box_tank(tmp_path, ti64):
    """[[geometry.walls]] with a box mesh of the tank's own size: its wall layer is the closed box tank's, its ghosts
    are the box tank's within reach of the fluid (the box tank also keeps corner ghosts farther than the layers'
    depth, which no kernel reaches), the fluid is the same, and every fluid particle next to a wall, edge or corner
    has PND n0.  Guards against walls on the wrong side of the surface, a missing layer, or fluid outside the mesh."""
    from taichi_mps.solver import MPSSolver
    L = (0.4, 0.24, 0.32)
    path = write(tmp_path / "tank.ply", box_vertices([0, 0, 0], L), CUBE_F)
    base = {"geometry": {"tank": list(L), "lid": True, "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.24, 0.2]}]},
            "numerics": {"l0": 0.02, "precision": "f64"}}
    box = build_particles(resolve(base, 3))
    mesh_case = resolve({**base, "geometry": {**base["geometry"], "walls": [{"mesh": path}]}}, 3)
    mesh = build_particles(mesh_case)
    key = lambda p, kinds: sorted(map(tuple, np.round(p.x[np.isin(p.kind, kinds)], 9)))
    assert key(mesh, [FLUID]) == key(box, [FLUID]) and key(mesh, [WALL]) == key(box, [WALL])
    bg, mg = set(key(box, [GHOST])), set(key(mesh, [GHOST]))
    assert mg <= bg and len(mg) > 1000
    band = 3 * 0.02
    far = np.array(sorted(bg - mg))
    out = np.maximum(np.maximum(-far, far - np.array(L)), 0.0)
    assert np.all(np.linalg.norm(out, axis=1) >= band - 1e-9)           # only ghosts beyond the layers' depth
    s = MPSSolver(mesh_case)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    n = s.state.n.to_numpy() / s.n0
    f = (s.particles.kind == FLUID) & (s.particles.x[:, 2] < 0.12)
    np.testing.assert_allclose(n[f], 1.0, atol=1e-9)


def test_walls_must_be_meshes_inside_the_box(tmp_path):
    path = write(tmp_path / "tank.stl", box_vertices([0, 0, 0], [0.5, 0.2, 0.2]), CUBE_F)
    raw = {"geometry": {"tank": [0.4, 0.2, 0.2], "fluid": [{"min": [0, 0, 0], "max": [0.2, 0.2, 0.1]}],
                        "walls": [{"mesh": path}]}, "numerics": {"l0": 0.02}}
    with pytest.raises(CaseError, match="must lie within the box tank"):
        resolve(raw, 3)
    raw["geometry"]["walls"] = [{"min": [0, 0, 0], "max": [0.4, 0.2, 0.2]}]
    with pytest.raises(CaseError, match="a wall is a closed surface mesh"):
        resolve(raw, 3)


@pytest.mark.parametrize("angle", [17.0, 30.0])
def test_pressure_probe_on_an_inclined_mesh_face_reads_the_field(tmp_path, ti64, angle):
    """Probes on a turned cube's face (a mesh obstacle) read a prescribed linear pressure field at their points, as
    probes on a box face do: exactly with the least-squares plane (``fit = "linear"``).  The mean of the particles
    in range (``fit = "mean"``) reads it up to 0.4 l0 off the face, because the lattice's particles near an inclined
    face are not centred on the point: the bug this catches.  ``fit = "auto"`` takes the plane within 3 l0 of an
    inclined face and the mean elsewhere."""
    from taichi_mps.probes import ProbeSet
    from taichi_mps.solver import MPSSolver
    path = write(tmp_path / "cube.obj", box_vertices([-0.12, -0.12, 0.0], [0.12, 0.12, 0.3]), CUBE_F)
    a = math.radians(angle)
    n, t = np.array([math.cos(a), math.sin(a), 0.0]), np.array([-math.sin(a), math.cos(a), 0.0])
    pts = [np.array([0.5, 0.3, z]) + 0.12 * n + s * t for s in (-0.07, -0.02, 0.03, 0.06) for z in (0.12, 0.19)]
    probes = [{"name": f"{fit}{k}", "kind": "pressure", "position": list(p), "fit": fit}
              for fit in ("linear", "mean") for k, p in enumerate(pts)]
    probes.append({"name": "auto0", "kind": "pressure", "position": list(pts[0])})
    probes.append({"name": "floor_mean", "kind": "pressure", "position": [0.85, 0.3, 0.0], "fit": "mean"})
    probes.append({"name": "floor_linear", "kind": "pressure", "position": [0.85, 0.3, 0.0], "fit": "linear"})
    probes.append({"name": "floor_auto", "kind": "pressure", "position": [0.85, 0.3, 0.0]})
    raw = {"geometry": {"tank": [1.0, 0.6, 0.6], "fluid": [{"min": [0, 0, 0], "max": [1.0, 0.6, 0.5]}],
                        "obstacles": [{"mesh": path, "rotate": [0.0, 0.0, angle], "translate": [0.5, 0.3, 0.0]}]},
           "numerics": {"l0": 0.02, "precision": "f64"}, "probes": probes}
    c = resolve(raw, 3)
    fits = {p.name: p.fit for p in c.probes}
    assert fits["auto0"] == "linear" and fits["floor_auto"] == "mean"   # auto: the plane by inclined faces only
    s = MPSSolver(c)
    grad = 5000.0 * n + 700.0 * t + np.array([0.0, 0.0, -9810.0])     # Pa/m: across, along and down the face
    x = s.state.x.to_numpy()
    s.state.p.from_numpy(1.0e4 + x @ grad)
    s.grid.build(s.state.x, s.state.active)
    vals = dict(zip([p.name for p in c.probes], ProbeSet(s, c.probes).sample()))
    worst_mean = 0.0
    for k, p in enumerate(pts):
        want = 1.0e4 + p @ grad
        assert vals[f"linear{k}"] == pytest.approx(want, rel=1e-9), k
        worst_mean = max(worst_mean, abs(vals[f"mean{k}"] - want))
    assert vals["auto0"] == pytest.approx(vals["linear0"], rel=1e-12)
    assert worst_mean > 0.1 * c.l0 * 5000.0                    # the mean reads the field off the face
    floor = 1.0e4 + np.array([0.85, 0.3, 0.0]) @ grad             # on a box face both read the field
    assert vals["floor_mean"] == pytest.approx(floor, rel=1e-9)
    assert vals["floor_linear"] == pytest.approx(floor, rel=1e-9)
