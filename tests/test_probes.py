"""Probes on prescribed particle sets (no time stepping): a pressure probe on a wall reads the wall's pressure, the wave
gauge reads the surface height, the front ignores detached droplets, and the volume diagnostic sees compression."""
import numpy as np
import pytest

from taichi_mps.config import CaseError, apply_overrides, load_case, load_raw, resolve
from taichi_mps.geometry import FLUID
from taichi_mps.probes import ProbeSet
from taichi_mps.solver import MPSSolver

RHO, G = 1000.0, 9.81
F64 = 'numerics.precision="f64"'      # the ti64 fixture's precision: the solver refuses another


def _hydrostatic_field(s, H):
    """p = rho g (H - z) on every particle below the surface (fluid, wall and ghost), 0 above."""
    x = s.state.x.to_numpy()
    p = RHO * G * np.clip(H - x[:, -1], 0.0, None)
    s.state.p.from_numpy(p.astype(x.dtype))
    s.grid.build(s.state.x, s.state.active)


@pytest.mark.parametrize("dim", [2, 3])
def test_wall_pressure_probes_read_rho_g_depth(ti64, dim):
    l0 = 0.05 if dim == 3 else 0.02
    raw = load_raw("hydrostatic")
    for name, pos in (("side_low", [0.0, 0.25, 0.1]), ("side_mid", [1.0, 0.25, 0.25]),
                      ("side_high", [0.0, 0.25, 0.4])):
        raw["probes"].append({"name": name, "kind": "pressure", "position": pos})
    raw["probes"].append({"name": "gauge", "kind": "wave_gauge", "position": [0.31, 0.2, 0.0], "method": "highest"})
    case = resolve(apply_overrides(raw, [f"numerics.l0={l0}", f"dim{dim}.numerics.l0={l0}", F64]), dim)
    s = MPSSolver(case)
    H = 0.5
    _hydrostatic_field(s, H)
    probes = ProbeSet(s, case.probes)
    vals = dict(zip(probes.names, probes.sample()))
    # the sensor disc holds fluid layers in front of the face and their mirror images (wall, ghosts) behind it:
    # symmetric about the face, so a linear pressure field is read exactly where the sensor is
    assert vals["P_bottom"] == pytest.approx(RHO * G * H, rel=1e-5)
    for name, z in (("side_low", 0.1), ("side_mid", 0.25), ("side_high", 0.4)):
        assert vals[name] == pytest.approx(RHO * G * (H - z), rel=1e-5), name
    assert vals["gauge"] == pytest.approx(H, abs=1e-6)


def test_pressure_probe_without_walls_would_read_low(ti64):
    """The probe must include the solid particles: the fluid alone, on one side of a floor sensor, reads lower by
    more than 0.4 l0 of depth; the mean over fluid, wall and ghost particles is exact."""
    case = load_case("hydrostatic", dim=2, overrides=[F64])
    s = MPSSolver(case)
    _hydrostatic_field(s, 0.5)
    x = s.state.x.to_numpy()
    kind = s.particles.kind
    near = np.hypot(x[:, 0] - 0.5, x[:, 1]) < 1.6 * case.l0
    p = s.state.p.to_numpy()
    fluid_only = p[near & (kind == FLUID)].mean()
    probe = ProbeSet(s, case.probes).sample()[0]
    assert fluid_only < RHO * G * (0.5 - 0.4 * case.l0)
    assert probe == pytest.approx(RHO * G * 0.5, rel=1e-5)


def test_front_ignores_detached_droplets(ti64):
    """The front is the furthest fluid particle with enough fluid neighbours: droplets thrown ahead do not move it, a
    coherent tongue does.  The banded search (neighbours counted only near the leading edge, the band widened
    until one qualifies) gives the full pass's answer at each stage, including the droplets' stage, where the band
    must widen to reach the column (catches a band that stops short, or that skips the widening)."""
    case = load_case("martin_moyce", overrides=["numerics.l0=0.02", F64])
    s = MPSSolver(case)
    probes = ProbeSet(s, case.probes)
    front = probes.reader("front")
    pr = case.probes[0]
    lo = float(s.origin[0])

    def full_pass():
        return front._front(1.0, 0.0, 0.0, pr.min_neighbours, lo, -1e30)
    a = 0.2
    s.grid.build(s.state.x, s.state.active)
    assert probes.sample()[0] == pytest.approx(a, abs=1e-6)
    assert front._front_along((1.0, 0.0, 0.0), pr.min_neighbours, lo) == full_pass()
    # throw two fluid particles far ahead (a spray of droplets): the front must not jump
    x = s.state.x.to_numpy()
    fluid = np.nonzero(s.particles.kind == FLUID)[0]
    x[fluid[0]] = [0.76, 0.01]
    x[fluid[1]] = [0.78, 0.01]
    s.state.x.from_numpy(x)
    s.grid.build(s.state.x, s.state.active)
    assert probes.sample()[0] == pytest.approx(a, abs=1e-6)
    assert front._front_along((1.0, 0.0, 0.0), pr.min_neighbours, lo) == full_pass()
    assert 0.78 - 8 * s.re_pnd > a             # the first band (8 re behind the droplets) misses the column
    # a coherent tongue of water (a block of 3 x 2 particles) does count
    for k, (dx, dz) in enumerate([(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1)]):
        x[fluid[2 + k]] = [0.5 + dx * case.l0, 0.01 + dz * case.l0]
    s.state.x.from_numpy(x)
    s.grid.build(s.state.x, s.state.active)
    assert probes.sample()[0] == pytest.approx(0.5 + 2.5 * case.l0, abs=1e-6)
    assert front._front_along((1.0, 0.0, 0.0), pr.min_neighbours, lo) == full_pass()


def test_volume_diagnostic_sees_compression(ti64):
    case = load_case("hydrostatic", dim=2, overrides=[F64])
    s = MPSSolver(case)
    probes = ProbeSet(s, case.probes)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    s.detect_surface(case.beta_low, case.beta_surface, case.alpha_surface * s.f0)
    v0 = probes.diagnostics()[2]
    n_fluid = int(np.sum(s.particles.kind == FLUID))
    # the lattice at rest: n* = n0 inside, so the volume is the block's area (particles x l0^2); the layer just
    # below the surface, not flagged but short of neighbours above, lowers the mean n* a little (measured +0.4 %)
    assert n_fluid * case.l0 ** 2 == pytest.approx(1.0 * 0.5, rel=1e-9)
    assert v0 == pytest.approx(0.5, rel=0.01)
    # squeeze every fluid particle 1 % towards the floor: PND rises, the volume diagnostic drops by about 1 %
    x = s.state.x.to_numpy()
    f = s.particles.kind == FLUID
    x[f, 1] *= 0.99
    s.state.x.from_numpy(x)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    v1 = probes.diagnostics()[2]
    assert 0.005 < 1 - v1 / v0 < 0.02, v1 / v0


def test_diagnostics_gpu_form_matches(ti64):
    """The diagnostics as built for a GPU (per-warp partial sums, folded) give the CPU form's sums, run here on the
    CPU: energies, volume and counts of a stirred 2-D dam break with surface particles and one excluded particle."""
    case = load_case("dambreak", dim=2, overrides=[F64])
    out = {}
    for gpu in (False, True):
        s = MPSSolver(case, gpu_path=gpu)
        probes = ProbeSet(s, case.probes)
        assert probes.partials == gpu and (not gpu or probes._diag_sums.n > 40)
        rng = np.random.default_rng(11)
        v = np.zeros((s.N, 2))
        v[: s.n_fluid] = rng.normal(0, 1.0, (s.n_fluid, 2))
        s.state.v.from_numpy(v)
        v = s.state.v.to_numpy().astype(np.float64)             # as stored (f32 here)
        act = s.state.active.to_numpy()
        act[3] = 0
        s.state.active.from_numpy(act)
        s.grid.build(s.state.x, s.state.active)
        s.pnd()
        s.detect_surface(case.beta_low, case.beta_surface, case.alpha_surface * s.f0)
        assert 0 < s.state.surface.to_numpy()[: s.n_fluid].sum() < s.n_fluid
        out[gpu] = (probes.diagnostics(), probes.diagnostics())    # twice: the partials are zeroed after use
        ke = 0.5 * case.density * case.l0 ** 2 * (v[: s.n_fluid][act[: s.n_fluid] == 1] ** 2).sum()
        assert out[gpu][0][0] == pytest.approx(ke, rel=1e-6)                 # |u|^2 is formed in f32
    for k in range(2):
        np.testing.assert_allclose(out[True][k], out[False][0], rtol=1e-12)


def _gauge_case(dim, l0, depth, extra_probes=()):
    raw = load_raw("hydrostatic")
    raw["geometry"]["fluid"] = [{"min": [0, 0, 0], "max": [1.0, 0.5, depth]}]
    raw["probes"] = [{"name": "g", "kind": "wave_gauge", "position": [0.31, 0.2, 0.0]},
                     {"name": "top", "kind": "wave_gauge", "position": [0.31, 0.2, 0.0], "method": "highest"},
                     *extra_probes]
    return resolve(apply_overrides(raw, [f"numerics.l0={l0}", F64, "geometry.headroom=0.5"], dim), dim)


def _place(s, sel, at):
    """Move the fluid particles ``sel`` (taken from far from the gauge) to the points ``at``: spray over the gauge."""
    x = s.state.x.to_numpy()
    x[sel] = at
    s.state.x.from_numpy(x)
    s.grid.build(s.state.x, s.state.active)


@pytest.mark.parametrize("dim", [2, 3])
def test_fraction_gauge_reads_water_not_spray(ti64, dim):
    """The default gauge reads the free surface of the water below it: still water of depth h within 0.05 l0; a
    droplet 0.3 m above the water, then a detached sheet two layers thick, leave the reading unchanged (the old
    "highest particle" gauge jumps by 0.3 m); a deeper tank reads deeper.  (The spray is fluid taken from the far
    end of the tank, beyond the kernel's reach.)  Guards against a gauge that counts spray, or that reads the
    centre of the top particle instead of the surface."""
    l0 = 0.02 if dim == 2 else 0.05
    h = 0.3
    s = MPSSolver(_gauge_case(dim, l0, h))
    s.grid.build(s.state.x, s.state.active)
    probes = ProbeSet(s, s.case.probes)
    g0, top0 = probes.sample()
    assert g0 == pytest.approx(h, abs=0.05 * l0) and top0 == pytest.approx(h, abs=1e-9)
    x = s.particles.x
    far = np.nonzero((s.particles.kind == FLUID) & (x[:, 0] > 0.75))[0]
    centre = np.array([0.31, 0.2, 0.0])[[0, 1, 2] if dim == 3 else [0, 2]]
    drop = centre.copy()
    drop[-1] = h + 0.3
    _place(s, far[:1], drop[None, :])
    g1, top1 = probes.sample()
    assert g1 == pytest.approx(g0, abs=1e-9) and top1 > h + 0.25
    # a sheet: two layers of 9 (2-D) or 9 x 9 (3-D) particles on the lattice, 0.3 m above the water
    k = np.arange(-4, 5) * l0
    pts = [(a, b) for a in k for b in (k if dim == 3 else [0.0])]
    sheet = np.array([[centre[0] + a] + ([centre[1] + b] if dim == 3 else []) + [h + 0.3 + c]
                      for a, b in pts for c in (0.0, l0)])
    _place(s, far[1:1 + len(sheet)], sheet)
    g2, top2 = probes.sample()
    assert g2 == pytest.approx(g0, abs=1e-9) and top2 > h + 0.3
    deeper = MPSSolver(_gauge_case(dim, l0, h + 4 * l0))
    deeper.grid.build(deeper.state.x, deeper.state.active)
    assert ProbeSet(deeper, deeper.case.probes).sample()[0] == pytest.approx(h + 4 * l0, abs=0.05 * l0)


@pytest.mark.parametrize("dim", [2, 3])
def test_sensor_face_averages_over_its_disc(ti64, dim):
    """A pressure sensor with ``diameter`` D averages over a disc (segment in 2-D) of the wall: it reads a linear
    field's value at its centre, as the point sensor does, and a load concentrated in a band one spacing high
    at its centre in proportion to the band's share of the face (a wider face reads a narrower spike lower).
    Guards against a face that is not centred, not on the wall, or not an average."""
    l0 = 0.02 if dim == 2 else 0.05
    D = 6 * l0 if dim == 2 else 4 * l0            # the face and its reach stay clear of the floor and surface
    probes = [{"name": "pt", "kind": "pressure", "position": [0.0, 0.25, 0.25]},
              {"name": "face", "kind": "pressure", "position": [0.0, 0.25, 0.25], "diameter": D}]
    s = MPSSolver(_gauge_case(dim, l0, 0.5, probes))
    _hydrostatic_field(s, 0.5)
    ps = ProbeSet(s, s.case.probes)
    _, _, pt, face = ps.sample()
    assert pt == pytest.approx(RHO * G * 0.25, rel=1e-5) and face == pytest.approx(RHO * G * 0.25, rel=1e-5)
    x = s.state.x.to_numpy()
    spike = np.where(np.abs(x[:, -1] - 0.25) < 0.5 * l0, 1.0e4, 0.0)
    s.state.p.from_numpy(spike.astype(x.dtype))
    _, _, pt, face = ps.sample()
    assert 0.6 * 1e4 > pt > 0.1 * 1e4                     # the point sensor sees the band over its own radius
    assert 0.0 < face < 0.6 * pt                          # the face spreads it over D


def test_sensor_face_must_lie_on_a_tank_face():
    raw = {"geometry": {"tank": [1.0, 0.5, 0.6], "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.3]}]},
           "numerics": {"l0": 0.05},
           "probes": [{"name": "P", "kind": "pressure", "position": [0.5, 0.25, 0.2], "diameter": 0.02}]}
    with pytest.raises(CaseError, match="probes\\[0\\].diameter: a sensor face needs the probe on one tank face"):
        resolve(raw, 3)


def _obstacle_case(dim, l0):
    """A tank full of water (H = 0.5 m) with a box obstacle floating inside it (3-D: clear of every wall, so its
    faces, edges and corners all meet fluid; 2-D: its faces and corners), the fluid as the blocks around it."""
    if dim == 3:
        ob = ([0.4, 0.1, 0.1], [0.6, 0.3, 0.3])
        blocks = [([0, 0, 0], [0.4, 0.4, 0.5]), ([0.6, 0, 0], [1.0, 0.4, 0.5]),
                  ([0.4, 0, 0], [0.6, 0.1, 0.5]), ([0.4, 0.3, 0], [0.6, 0.4, 0.5]),
                  ([0.4, 0.1, 0], [0.6, 0.3, 0.1]), ([0.4, 0.1, 0.3], [0.6, 0.3, 0.5])]
    else:
        ob = ([0.4, 0.0, 0.1], [0.6, 0.4, 0.3])
        blocks = [([0, 0, 0], [0.4, 0.4, 0.5]), ([0.6, 0, 0], [1.0, 0.4, 0.5]),
                  ([0.4, 0, 0], [0.6, 0.4, 0.1]), ([0.4, 0, 0.3], [0.6, 0.4, 0.5])]
    raw = {"geometry": {"tank": [1.0, 0.4, 0.7], "fluid": [{"min": a, "max": b} for a, b in blocks],
                        "obstacles": [{"min": ob[0], "max": ob[1]}]},
           "numerics": {"l0": l0, "precision": "f64"},
           "probes": [{"name": "top", "kind": "pressure", "position": [0.5, 0.2, 0.3]},
                      {"name": "side", "kind": "pressure", "position": [0.6, 0.2, 0.2]},
                      {"name": "under", "kind": "pressure", "position": [0.5, 0.2, 0.1]}]}
    return resolve(raw, dim)


@pytest.mark.parametrize("dim", [2, 3])
def test_obstacle_faces_edges_and_corners_see_a_full_lattice(ti64, dim):
    """Obstacle boxes snap to the lattice as the tank does, with their wall and ghost layers: every fluid particle
    within re of the obstacle (faces, edges, corners) has PND = n0 exactly.  Guards against obstacle particles off
    the fluid's lattice (a gap or an overlap at a face) and against too few ghost layers inside the box."""
    from taichi_mps.geometry import GHOST, WALL
    l0 = 0.05 if dim == 3 else 0.025
    case = _obstacle_case(dim, l0)
    s = MPSSolver(case)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    x, kind = s.particles.x, s.particles.kind
    solid_ob = (kind != FLUID) & np.all((x > np.array(case.obstacles[0].lo) - 1e-9) &
                                        (x < np.array(case.obstacles[0].hi) + 1e-9), axis=1)
    assert np.any(kind[solid_ob] == WALL) and np.any(kind[solid_ob] == GHOST)
    d_ob = np.min(np.linalg.norm(x[:, None, :] - x[None, solid_ob, :], axis=2), axis=1)
    near = (kind == FLUID) & (d_ob < s.re_pnd) & (x[:, -1] < 0.5 - s.re_pnd)
    assert near.sum() > (40 if dim == 2 else 150)
    np.testing.assert_allclose(s.state.n.to_numpy()[near], s.n0, rtol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_pressure_probe_on_obstacle_faces_reads_the_field(ti64, dim):
    """A probe on an obstacle's top, side and underside reads a prescribed hydrostatic field at the face (the
    obstacle's wall and ghost layers mirror the fluid in front of it).  Guards against obstacle particles missing
    from the probe, or a probe left off the snapped face."""
    l0 = 0.05 if dim == 3 else 0.025
    case = _obstacle_case(dim, l0)
    s = MPSSolver(case)
    _hydrostatic_field(s, 0.5)
    vals = dict(zip([p.name for p in case.probes], ProbeSet(s, case.probes).sample()))
    for name, z in (("top", 0.3), ("side", 0.2), ("under", 0.1)):
        assert vals[name] == pytest.approx(RHO * G * (0.5 - z), rel=1e-5), name


def test_obstacle_case_runs(ti32):
    """cases/obstacle.toml (the Kleefsman dam break onto a box) in 2-D at a coarse l0: the water reaches the box and
    loads its upstream face."""
    from taichi_mps.simulation import run_case
    case = load_case("obstacle", dim=2, overrides={"numerics.l0": 0.04, "numerics.t_end": 0.6})
    res = run_case(case, None, log=lambda m: None)
    assert res.status == "ok" and res.summary["excluded_particles"] == 0
    assert res.probes["P1"].max() > 1000.0 and res.probes["P1"][0] == 0.0
