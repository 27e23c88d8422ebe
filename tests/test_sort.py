"""Renumbering the fluid in cell order (numerics.sort_every, solver.sort_fluid) and the cell-ordered initial set:
nothing is lost or mixed up, the order is the grid's, and a sorted run is the same flow as an unsorted one."""
import numpy as np
import pytest

from taichi_mps.config import resolve
from taichi_mps.geometry import build_particles
from taichi_mps.simulation import run_case
from taichi_mps.solver import MPSSolver

RAW = {"geometry": {"tank": [0.6, 0.2, 0.4], "headroom": 0.1, "fluid": [{"min": [0, 0, 0], "max": [0.3, 0.2, 0.2]}]},
       "numerics": {"l0": 0.02, "sort_every": 0}}
FIELDS = ["x", "v", "acc", "p", "n", "surface", "active", "kind"]


@pytest.mark.parametrize("dim", [2, 3])
def test_initial_particles_in_kind_then_cell_order(dim):
    case = resolve(RAW, dim)
    ps = build_particles(case)
    assert np.all(np.diff(ps.kind) >= 0)                       # fluid, wall, ghost
    h = max(case.re_pnd, case.re_lap) * case.l0
    c = np.floor((ps.x - ps.domain_lo) / h).astype(np.int64)
    shape = np.ceil((ps.domain_hi - ps.domain_lo) / h).astype(np.int64)
    cid = np.ravel_multi_index(tuple(c.T), tuple(shape))       # row-major, as grid.cell_id
    for k in np.unique(ps.kind):
        assert np.all(np.diff(cid[ps.kind == k]) >= 0)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_sort_moves_whole_particles_into_cell_order(ti_debug, dim):
    """Under debug (bounds-checked): after a shuffle-producing flow and one excluded particle, sort_fluid keeps
    every fluid particle's whole record, leaves walls and ghosts alone, puts the fluid in cell order and the
    excluded particle last."""
    s = MPSSolver(resolve(RAW, dim))
    v = np.zeros((s.N, dim), np.float32)
    rng = np.random.default_rng(3)
    nf = s.n_fluid
    v[:nf] = rng.normal(0, 0.5, (nf, dim))                   # stir: particles change cells
    s.state.v.from_numpy(v)
    for _ in range(20):
        s.step(1e-3)
    act = s.state.active.to_numpy()
    act[5] = 0                                               # one excluded fluid particle
    s.state.active.from_numpy(act)
    before = {f: getattr(s.state, f).to_numpy() for f in FIELDS}
    s.grid.build(s.state.x, s.state.active)
    assert s.sort_fluid()
    after = {f: getattr(s.state, f).to_numpy() for f in FIELDS}
    # one particle's record = its fields side by side; the fluid's records are the same set, in a new order
    rec = lambda d: np.column_stack([d[f].reshape(len(d[f]), -1).astype(np.float64) for f in FIELDS])
    rb, ra = rec(before), rec(after)
    assert np.array_equal(rb[nf:], ra[nf:])                 # walls and ghosts untouched
    sb, sa = rb[:nf][np.lexsort(rb[:nf].T)], ra[:nf][np.lexsort(ra[:nf].T)]
    assert np.array_equal(sb, sa)
    assert not np.array_equal(rb[:nf], ra[:nf])             # and it did move something
    assert after["active"][nf - 1] == 0 and after["active"][: nf - 1].all()
    s.grid.build(s.state.x, s.state.active)
    cell = s.grid.particle_cell.to_numpy()[: nf - 1]
    assert np.all(np.diff(cell) >= 0)
    assert not s.sort_fluid()                                # already in order: nothing to do


@pytest.mark.slow
def test_sorted_run_is_the_same_flow(ti64):
    """A 2-D dam break (f64) renumbered every step agrees with the unsorted run: only the order of the sums
    differs, so the probes agree to well below the flow's own scales (the CG tolerance is 1e-8 here).  The flow
    carries that round-off up as it goes, through the thresholds of the collision model and the surface test
    (measured: the fronts 5.6 % of a spacing apart after 0.15 s with the default models, 1.5 % with eq. 5's
    divergence at the wall, where the two runs agree to 0.6 % until a threshold flips at t = 0.1 s; 0.1 % with the
    p^-form gradient, no shifting and Courant 0.1); a renumbering that mixed up particles would move them by
    spacings."""
    raw = {"geometry": RAW["geometry"], "numerics": {"l0": 0.02, "t_end": 0.15, "cg_tol": 1e-8, "precision": "f64"},
           "probes": [{"name": "P", "kind": "pressure", "position": [0.6, 0.1, 0.02]},
                      {"name": "front", "kind": "front", "axis": "x"}]}
    runs = {}
    for every in (0, 1):
        r = {**raw, "numerics": {**raw["numerics"], "sort_every": every}}
        runs[every] = run_case(resolve(r, 2), None)
        assert runs[every].status == "ok"
    a, b = runs[0].probes, runs[1].probes
    assert len(a["time"]) == len(b["time"])
    assert np.max(np.abs(a["front"] - b["front"])) < 0.1 * 0.02           # well under a spacing
    assert np.max(np.abs(a["fluid_volume"] - b["fluid_volume"])) < 5e-3 * a["fluid_volume"][0]   # measured 0.2 %
    rho_g_h = 1000 * 9.81 * 0.2
    assert np.max(np.abs(a["P"] - b["P"])) < 0.02 * rho_g_h
