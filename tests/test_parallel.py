"""Issue #19: one simulation over several MPI ranks (taichi_mps/parallel).  The slabs' arithmetic in-process; the
runs under ``mpirun`` (mpi4py and mpich come with the test extras), each against a one-process run of the same case
(``python -m taichi_mps.parallel.agree``: f64, Jacobi on both sides).

The bound.  The two runs differ only in the order of their sums: a rank sums its own rows and the dot products are
summed per rank, then over the ranks.  Where the flow crosses no threshold that is all: still water on 2 ranks,
53 steps, pressures within 4e-11 of rho g H, the kinetic energy (of a near-zero value) within 5e-9 of its largest,
the same CG iterations every step; the 2-D dam break's first 0.1 s (58 steps) within 3e-15 on 2 ranks.  A violent
flow then carries round-off up through its thresholds (a CG that stops one iteration earlier moves the pressure by
the CG's tolerance, a surface flag or a collision flips): the one-process run renumbered every step, a pure change
of summation order, already differs by 1.0 % in kinetic energy and 0.2 % in volume by the impact (docs/parallel.md).
So the tests hold (a) every probe within BOUND = 1e-7 of its largest magnitude, and the CG iterations within 2 per
step, over still water and over a violent flow's first 0.1 s, and (b) over a violent flow to the impact (long tier)
the energies and volume within 3x the renumbering's spread, the arrival at the wall within two probe samples.
Where (a) holds, (c) every particle's end state as well: positions within BOUND l0, velocities and pressures within
BOUND of their largest magnitudes (the 2-D dam break's first 0.1 s on 2 ranks: 2.3e-12 l0, 6.7e-13, 1.5e-13).
Measured bug sizes (dam break, 2 ranks, first 0.1 s): a halo of 6 l0 instead of 17.3 (before the mid-step exchange)
moved the kinetic energy by 1.5e-7 at t = 0.016 s (caught by (a)); with the mid-step exchange, a halo of 4.1 l0
(the chain after the exchange cut short) moves the probes by 2.4e-5 and the particles by 6e-3 l0 (caught by (a) and
(c)), while one of 7.2 or 8.0 l0 instead of 11.1 (the chain before it cut short: the shift -> viscosity -> PND
path, whose sensitivities multiply) stays at round-off in both; a CG vector not refreshed on the halo rows leaves
the PPE unconverged (the run fails).  A dot product counted on two ranks, or a probe summed over the halo copies,
doubles a share of it.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from taichi_mps.parallel.decomp import SlabDecomposition

ROOT = Path(__file__).resolve().parent.parent
BOUND = 1e-7


def _mpirun():
    here = Path(sys.executable).parent
    for name in ("mpirun", "mpiexec"):
        p = here / name
        if p.exists():
            return str(p)
        w = shutil.which(name)
        if w:
            return w
    return None


def _mpi_ok() -> bool:
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        return False
    return _mpirun() is not None


needs_mpi = pytest.mark.skipif(not _mpi_ok(), reason="needs mpi4py and an MPI launcher (pip install mpi4py mpich)")


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    for k in [k for k in env if k.startswith("PYTEST_XDIST")]:
        env.pop(k)
    return env


def mpi(n: int, *args, timeout=900):
    cmd = [_mpirun(), "-n", str(n), sys.executable] + [str(a) for a in args]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout, env=_env())
    if r.returncode != 0:
        raise AssertionError(f"exit {r.returncode}: {' '.join(cmd)}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return r


def agree(tmp_path, n, case, *args, timeout=900):
    out = tmp_path / f"agree-{case}-{n}.json"
    mpi(n, "-m", "taichi_mps.parallel.agree", case, *args, "--out", out, timeout=timeout)
    return json.loads(out.read_text())


def check_agreement(res, nf_total):
    assert res["status"] == ["ok", "ok"], res["status"]
    assert res["steps"][0] == res["steps"][1]
    assert res["cg_iterations_max_diff"] <= 2
    for k, v in res["probes"].items():
        assert "error" not in v, (k, v)
        assert v["rel"] <= BOUND, (k, v)
    st = res["state"]                    # every particle, not only the probes' sums over many of them
    assert st["excluded_differ"] == 0 and st["x_max_diff_l0"] <= BOUND, st
    assert st["v_max_diff_rel"] <= BOUND and st["p_max_diff_rel"] <= BOUND, st
    par = res["parallel"]
    # a real decomposition: every rank owns fluid, and the halo does not hand every rank the whole fluid
    assert par["ranks"] == res["ranks"] and len(par["cuts"]) == res["ranks"] - 1
    assert min(par["owned_fluid_at_start"]) > 0 and sum(par["owned_fluid_at_start"]) == nf_total, par
    assert par["zone_fluid_min"] < nf_total, par


# -- the slabs ------------------------------------------------------------------------------------------------------
def test_slab_owner_zone_and_balance():
    """Cuts on cell boundaries, the owner of a coordinate, the zone (slab + halo), and a balance that equalises the
    work: catches an off-by-one at a cut (a particle on two owners or none) and a balance that ignores the load."""
    d = SlabDecomposition(size=4, axis=0, origin=0.0, h=0.1, ncell=40, halo=0.25)
    assert list(d.cells) == [0, 10, 20, 30, 40]
    x = np.array([-5.0, 0.0, 0.999999, 1.0, 2.05, 3.9, 7.0, np.nan])
    assert list(d.owner(x)) == [0, 0, 0, 1, 2, 3, 3, 0]
    z = d.in_zone(np.array([0.74, 0.76, 1.0, 2.24, 2.26]), 1)     # rank 1 owns [1, 2), zone [0.75, 2.25)
    assert list(z) == [False, True, True, True, False]
    # all the work in the first 8 cells: 2 cells per rank there, the last rank takes the empty rest
    w = np.zeros(40)
    w[:8] = 1.0
    cells = d.balance(w)
    assert list(cells) == [0, 2, 4, 6, 40]
    owners = d.owner(np.arange(40) * 0.1 + 0.05)
    d.cells = cells
    owners = d.owner(np.arange(40) * 0.1 + 0.05)
    loads = np.bincount(owners, weights=w, minlength=4)
    assert d.imbalance(loads) == 1.0
    # no load at all: even cuts; every slab keeps at least one cell
    assert list(d.balance(np.zeros(40))) == [0, 10, 20, 30, 40]
    w = np.zeros(40)
    w[0] = 1.0
    c = d.balance(w)
    assert np.all(np.diff(c) >= 1) and c[-1] == 40


def test_start_plan_holds_each_zone_and_no_more():
    """The 3-D dam break (l0 = 0.04) planned on 4 ranks without running them: every particle is held by its owner
    (the held counts sum to at least the scene), no zone holds all the walls or ghosts (each holds its own), and
    a rank's slots are HEADROOM over its zone's counts plus SLACK, never more than the scene's."""
    from taichi_mps.config import load_case
    from taichi_mps.geometry import build_particles
    from taichi_mps.parallel import rank
    case = load_case("dambreak", overrides=["numerics.l0=0.04"])
    g = build_particles(case)
    n_kind = np.bincount(g.kind, minlength=3)[:3]
    plan = rank.start_plan(case, g, 4)
    held = plan["held"]
    assert np.all(held.sum(axis=0) >= n_kind)
    assert np.all(held[:, 1:] < n_kind[1:]), held
    caps = np.array(plan["caps"])          # [rank, kind]: each rank's blocks from its own zone
    assert np.all(caps >= held) and np.all(caps <= n_kind)
    assert np.all(caps <= np.ceil(rank.HEADROOM * held) + rank.SLACK)
    assert rank.start_plan(case, g, 1)["caps"] == [[int(n) for n in n_kind]]


# -- runs under mpirun ----------------------------------------------------------------------------------------------
@needs_mpi
def test_two_ranks_give_one_process_probes_still_water(tmp_path):
    """2-D still water (1,250 fluid particles, two slabs of 25 l0 with a halo of 17 l0): 2 ranks against one process,
    every probe within BOUND, the CG iterations within 2 (the issue's CI goal).  The 2-rank run writes one run folder
    from rank 0: summary ``"ranks": 2``, the probes, and snapshots written by both ranks in parallel (a part each,
    indexed as one scene), which read back whole."""
    out = tmp_path / "run"
    res = agree(tmp_path, 2, "hydrostatic", "--dim", "2", "--l0", "0.02", "--t-end", "0.05", "--run-dir", out,
                "--snapshots", "0.025")
    check_agreement(res, 1250)
    assert res["probes"]["P_bottom"]["scale"] > 0.9 * 1000 * 9.81 * 0.5
    par = res["parallel"]     # a rank holds its zone's walls and ghosts only, not the scene's
    for held in par["held"]:
        assert held[1] < par["wall_total"] and held[2] < par["ghost_total"], par
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["ranks"] == 2 and s["parallel"]["ranks"] == 2
    assert s["particles"]["fluid"] == 1250 and s["snapshots"] >= 2
    with h5py.File(out / "probes.h5") as f:
        p = np.asarray(f["P_bottom"])
        assert len(p) >= 2 and np.all(p[1:] > 0.9 * 1000 * 9.81 * 0.5)
    # snapshots in parallel: each rank writes the particles it owns, one part per rank and frame, indexed together
    from taichi_mps.output import list_snapshots, read_snapshot
    frames = list_snapshots(out)
    assert len(frames) >= 2 and len(list((out / "snapshots").glob("*.p0001.h5"))) == len(frames)
    counts = []
    for r in range(2):
        with h5py.File(out / "snapshots" / f"000001.p{r:04d}.h5") as f:
            counts.append(len(f["x"]))
            assert f.attrs["parts"] == 2 and np.all(np.diff(np.asarray(f["id"])) > 0)
    assert min(counts) > 0 and sum(counts) == 1250, counts      # a real split: both ranks wrote particles
    d = read_snapshot(frames[-1][1])     # the default snapshot kinds: every fluid particle once, in global order
    x = d["x"]
    assert len(x) == 1250 and np.all(np.isfinite(x)) and x[:, 0].min() < 0.2 and x[:, 0].max() > 0.8
    assert set(d) >= {"x", "v", "p", "n", "kind", "surface", "time"} and np.all(d["kind"] == 0)
    import xml.etree.ElementTree as ET
    grids = ET.parse(out / "snapshots.xdmf").getroot().find("Domain/Grid")
    spatial = grids.findall("Grid")
    assert len(spatial) == len(frames) and all(g.get("CollectionType") == "Spatial" for g in spatial)
    assert sum(int(g.find("Topology").get("NumberOfElements")) for g in spatial[1].findall("Grid")) == 1250

@needs_mpi
def test_bad_input_on_two_ranks_is_one_line():
    """Bad input under mpirun: rank 0 alone prints the one-line error, every rank exits non-zero."""
    r = subprocess.run([_mpirun(), "-n", "2", sys.executable, "-m", "taichi_mps", "hydrostatic", "--l0", "-1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300, env=_env())
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, r.stderr


@needs_mpi
@pytest.mark.slow
def test_four_ranks_still_water(tmp_path):
    """2-D still water at l0 = 0.01 (5,000 fluid particles) on 4 ranks: slabs narrower than the halo, so a rank's
    halo reaches past its neighbour's slab."""
    check_agreement(agree(tmp_path, 4, "hydrostatic", "--dim", "2", "--l0", "0.01", "--t-end", "0.05"), 5000)


@needs_mpi
@pytest.mark.slow
@pytest.mark.parametrize("case,n,t_end", [("martin_moyce", 2, "0.05"), ("dambreak", 2, "0.1"), ("dambreak", 4, "0.1")])
def test_ranks_violent_flow_first_steps(tmp_path, case, n, t_end):
    """The column collapse's first 0.05 s and the 2-D dam break's first 0.1 s: the water runs across the cuts and
    particles migrate, and no threshold has flipped yet, so N ranks give the one process's probes and particles within
    BOUND.  (The column collapse at l0 = 5 mm crosses thresholds earlier: by 0.1 s the one process itself, unsorted
    against renumbered every step, differs by 3.6e-3 in kinetic energy and 21 CG iterations, and 2 ranks by 4e-7 and
    18; at 0.05 s 2 ranks agree within 9e-12 in the probes and 1.1e-8 l0 in the particles, 2026-12-21.)"""
    res = agree(tmp_path, n, case, "--dim", "2", "--t-end", t_end, "--balance-every", "10")
    check_agreement(res, res["parallel"]["fluid_total"])


@needs_mpi
@pytest.mark.slow
def test_ranks_take_steps_again_as_one_process(tmp_path):
    """The 2-D dam break's first 0.1 s without the step's cap (numerics.dt = 1): the column's release makes the
    first free step break the Courant condition (1.34 after it; without steps taken again the run stops at step 3),
    so it is taken again, shorter.  On 2 ranks every rank must take the one process's decision: the same steps
    rejected, the same step count, the probes and particles within BOUND.  Catches a rank deciding on its own
    largest speed (the ranks' dt would split: a hang in the CG's reductions or a wrong step), or a restore that
    leaves a rank's halo at the rejected step's positions."""
    res = agree(tmp_path, 2, "dambreak", "--dim", "2", "--t-end", "0.1", "--balance-every", "10",
                "--set", "numerics.dt=1")
    check_agreement(res, res["parallel"]["fluid_total"])
    assert res["steps_rejected"][0] == res["steps_rejected"][1] >= 1, res["steps_rejected"]


@needs_mpi
@pytest.mark.slow
def test_ranks_moving_tank_carry_their_walls(tmp_path):
    """2-D sloshing (surge of 57.5 mm, 1,106 fluid particles) on 2 ranks over 0.2 s: the walls and ghosts move with
    the tank across the cut and change rank, each taking its reference position in the tank's frame (by global id)
    and its wall normal with it.  Within BOUND of one process: a wall given another's reference position, or a
    normal left stale after the held walls changed, moves the wall pressure by far more."""
    res = agree(tmp_path, 2, "sloshing", "--dim", "2", "--l0", "0.01", "--t-end", "0.2", "--balance-every", "10")
    check_agreement(res, 1106)
    assert res["probes"]["P1"]["scale"] > 300.0
    par = res["parallel"]
    assert all(held[1] < par["wall_total"] for held in par["held"]), par


@needs_mpi
@pytest.mark.slow
def test_ranks_regrow_their_slots(tmp_path):
    """The 2-D dam break's first 0.1 s on 2 ranks with slots for exactly the zones' first counts (no head room):
    the water crossing the cut overfills a zone, every rank rebuilds its local solver with larger blocks, and the run
    goes on as one process's (within BOUND).  Catches a regrowth that loses the clock, the particles' state or the
    probes' fields (the probes read the new solver's)."""
    res = agree(tmp_path, 2, "dambreak", "--dim", "2", "--t-end", "0.1", "--balance-every", "10", "--headroom", "1.0")
    check_agreement(res, res["parallel"]["fluid_total"])
    assert sum(res["parallel"]["regrowths"]) >= 1, res["parallel"]


@needs_mpi
@pytest.mark.long
@pytest.mark.parametrize("n", [2, 4])
def test_ranks_dambreak_to_impact(tmp_path, n):
    """The 2-D dam break (Buchner's tank) to t = 0.7 s, past the water's arrival at the far wall (t* = 2.7), with
    the load balance moving the cuts: the arrival time within two probe samples, the energies and the volume within
    3x the spread that renumbering the one process alone gives (measured: 2 ranks 8.7e-5 of the kinetic energy's
    peak, 4 ranks 3.3e-3, renumbering 1.0e-2)."""
    res = agree(tmp_path, n, "dambreak", "--dim", "2", "--t-end", "0.7", "--balance-every", "20", "--reorder",
                timeout=3000)
    assert res["status"] == ["ok", "ok"] and res["reorder"]["status"] == "ok"
    for k in ("kinetic_energy", "potential_energy", "fluid_volume"):
        spread = res["reorder"]["probes"][k]["rel"]
        assert res["probes"][k]["rel"] <= 3 * spread + BOUND, (k, res["probes"][k], spread)
    assert abs(res["arrival_samples"][0] - res["arrival_samples"][1]) <= 2, res["arrival_samples"]
    assert res["probes"]["P1"]["scale"] > 1000.0
    mean_many, mean_one = res["cg_iterations_mean"]
    assert abs(mean_many - mean_one) <= 0.05 * mean_one


@needs_mpi
@pytest.mark.slow
def test_block_multigrid_across_ranks(tmp_path):
    """The default preconditioner across ranks: the V-cycle acts on each rank's own rows (a block preconditioner),
    so the CG takes other iterations than on one process but solves the same system to the same tolerance: still
    water on 2 ranks gives the one process's pressures within 10 cg_tol of rho g H (the solves' own accuracy), and
    a few times fewer iterations than Jacobi.  Catches a block that leaks halo rows into the cycle (a preconditioner
    that is not symmetric breaks the CG: no convergence, or a wrong pressure)."""
    res = agree(tmp_path, 2, "hydrostatic", "--dim", "2", "--l0", "0.02", "--t-end", "0.05",
                "--preconditioner", "multigrid")
    assert res["status"] == ["ok", "ok"] and res["steps"][0] == res["steps"][1]
    rho_g_h = 1000 * 9.81 * 0.5
    for k in ("P_bottom", "P_side_low", "P_side_mid"):
        assert res["probes"][k]["max_abs_diff"] <= 10 * 1e-6 * rho_g_h, (k, res["probes"][k])
    jac = agree(tmp_path, 2, "hydrostatic", "--dim", "2", "--l0", "0.02", "--t-end", "0.05")
    mg_many, mg_one = res["cg_iterations_mean"]
    assert mg_many < 0.5 * jac["cg_iterations_mean"][0], (res["cg_iterations_mean"], jac["cg_iterations_mean"])
    assert mg_many < 2.0 * mg_one + 2


@needs_mpi
@pytest.mark.slow
def test_checkpoint_on_two_ranks_resumes_on_one_and_four(tmp_path):
    """A checkpoint written on 2 ranks is one whole-scene file: resumed on 1 and on 4 ranks, both continue as the
    uninterrupted one-process run (within BOUND), and their snapshots (in parts while on several ranks) read back as
    its frames."""
    base = ["-m", "taichi_mps", "hydrostatic", "--dim", "2", "--l0", "0.02", "--precision", "f64",
            "--set", 'numerics.preconditioner="jacobi"', "--quiet", "--snapshots", "0.01"]
    full = tmp_path / "full"
    mpi(1, *base, "--t-end", "0.04", "--out", full)
    ref = _series(full / "probes.h5")
    for n in (1, 4):
        part = tmp_path / f"part{n}"      # the same t_end (it sets the last steps' dt), stopped after 10 steps
        mpi(2, *base, "--t-end", "0.04", "--max-steps", "10", "--checkpoint-every", "10steps", "--out", part)
        mpi(n, "-m", "taichi_mps", "--resume", part, "--t-end", "0.04", "--quiet")
        got = _series(part / "probes.h5")
        assert len(got["time"]) == len(ref["time"])
        for k in ref:
            scale = max(np.max(np.abs(ref[k])), 1e-300)
            assert np.max(np.abs(got[k] - ref[k])) <= BOUND * scale, k
        s = json.loads((part / "summary.json").read_text())
        assert s["ranks"] == n and s["status"] == "ok"
        # the snapshots: written in parts on 2 ranks up to the checkpoint, then whole (1) or in 4 parts, read back
        # as the one process's frames (a frame in parts missing or doubling a particle, or kept past the checkpoint
        # on resume, changes the count or the times)
        from taichi_mps.output import list_snapshots, read_snapshot
        want, got = list_snapshots(full), list_snapshots(part)
        assert [t for t, _ in got] == pytest.approx([t for t, _ in want]), (got, want)
        for (_, a), (_, b) in zip(want, got):   # the same particles at the same places (one process renumbers
            xa, xb = read_snapshot(a)["x"], read_snapshot(b)["x"]    # its fluid in cell order: match by place)
            assert xa.shape == xb.shape
            near = np.min(np.linalg.norm(xa[:, None, :] - xb[None, :, :], axis=2), axis=1)
            assert np.max(near) <= 1e-6, np.max(near)


def _series(path):
    with h5py.File(path) as f:
        return {k: np.asarray(f[k]) for k in f.keys()}


def test_halo_rows_gather_scatter_and_plan_guard(ti32):
    """The CG's halo-row refresh on one rank (the stand-in's all-to-all hands each part back): the rows a plan sends
    land in the rows it receives; a plan naming a row outside the field is refused on the host (the kernels index
    the field with it unchecked)."""
    import taichi as ti
    from taichi_mps.parallel.comm import SerialComm
    from taichi_mps.parallel.rank import HaloSlots
    f = ti.field(ti.f32, shape=10)
    f.from_numpy(np.arange(10, dtype=np.float32))
    h = HaloSlots(SerialComm(), 10)
    h.set_plan([np.array([1, 2, 3])], [np.array([7, 8, 9])])
    h.exchange(f, 1, np.float32)
    assert list(f.to_numpy()) == [0, 1, 2, 3, 4, 5, 6, 1, 2, 3]
    with pytest.raises(IndexError):
        h.set_plan([np.array([1, 10])], [np.array([0, 1])])
    with pytest.raises(IndexError):
        h.set_plan([np.array([1])], [np.array([-1])])


def test_halo_slots_move_every_kind_of_field_and_guard_their_plan(ti32):
    """The mid-step halo exchange on one rank (the stand-in's all-to-all hands each part back): a vector field, a
    real and an integer one land, component by component, in the slots the plan receives (a component swapped or
    dropped would show); a plan naming a slot outside the fields is refused on the host (the kernels index with it
    unchecked)."""
    import taichi as ti
    from taichi_mps.parallel.comm import SerialComm
    from taichi_mps.parallel.rank import HaloSlots
    x = ti.Vector.field(3, ti.f32, shape=8)
    x.from_numpy(np.arange(24, dtype=np.float32).reshape(8, 3))
    p = ti.field(ti.f32, shape=8)
    p.from_numpy(np.arange(8, dtype=np.float32) * 10)
    k = ti.field(ti.i32, shape=8)
    k.from_numpy(np.arange(8, dtype=np.int32) + 100)
    h = HaloSlots(SerialComm(), 8)
    h.set_plan([np.array([0, 2])], [np.array([6, 7])])
    h.exchange(x, 3, np.float32)
    h.exchange(p, 1, np.float32)
    h.exchange(k, 1, np.int32)
    xs = x.to_numpy()
    assert xs[6].tolist() == [0, 1, 2] and xs[7].tolist() == [6, 7, 8] and xs[5].tolist() == [15, 16, 17]
    assert p.to_numpy()[[6, 7]].tolist() == [0, 20] and k.to_numpy()[[5, 6, 7]].tolist() == [105, 100, 102]
    with pytest.raises(IndexError):
        h.set_plan([np.array([1, 8])], [np.array([0, 1])])
    with pytest.raises(IndexError):
        h.set_plan([np.array([1])], [np.array([-1])])


def test_grid_rebucket_follows_a_renumbering_and_guards_its_cells(ti32):
    """A rank renumbers its particles at every layout and carries each one's cell of the step's last build with it
    (grid.rebucket), so that the probes read the grid the step left: the cells' particle sets are the built ones
    under the new ids (a stale grid names the old ids: the front and the fraction gauges then count the wrong
    neighbours).  Cells outside the grid are refused on the host (the kernels index with them)."""
    from taichi_mps.grid import NeighbourGrid
    rng = np.random.default_rng(3)
    N = 500
    x = rng.uniform(0.0, 1.0, (N, 2)).astype(np.float32)
    import taichi as ti
    xf = ti.Vector.field(2, ti.f32, shape=N)
    act = ti.field(ti.i32, shape=N)
    xf.from_numpy(x)
    act.fill(1)
    g = NeighbourGrid(2, N, [0.0, 0.0], [1.0, 1.0], 0.1)
    g.build(xf, act)

    def sets(grid, ids=None):
        start, parts = grid.cell_start.to_numpy(), grid.cell_particles.to_numpy()
        ids = np.arange(N) if ids is None else ids
        return [sorted(ids[parts[start[c]:start[c + 1]]]) for c in range(grid.ncell)]

    built = sets(g)
    perm = rng.permutation(N)                  # new id k holds old particle perm[k]
    cells = g.particle_cell.to_numpy()[perm]
    g.rebucket(cells)
    assert sets(g, perm) == built
    for bad in (np.full(N, g.ncell), np.full(N, -2), np.zeros(N - 1)):
        with pytest.raises(IndexError):
            g.rebucket(bad)


@needs_mpi
@pytest.mark.slow
def test_memory_report_prices_the_ranks_as_they_run(tmp_path, ti32):
    """``scaling --memory`` (each rank's field bytes as the layout starts, without running) against what the ranks
    of a real run allocate: the 3-D dam break at l0 = 0.04 m on 2 ranks, one step, every rank's field bytes within
    5 % of the report's (the multigrid's coarse levels round per box).  Catches a report that prices a layout the
    ranks do not run (every wall on every rank, the grid over the whole tank: 1.3x and more here)."""
    from taichi_mps.config import load_case
    from taichi_mps.parallel import scaling
    from taichi_mps.parallel.rank import start_plan
    from taichi_mps.geometry import build_particles
    case = load_case("dambreak", overrides=["numerics.l0=0.04"])
    out = tmp_path / "run"
    mpi(2, "-m", "taichi_mps", "dambreak", "--l0", "0.04", "--max-steps", "1", "--quiet", "--out", out)
    par = json.loads((out / "summary.json").read_text())["parallel"]
    assert sum(par["regrowths"]) == 0 and sum(par["rebuilds"]) == 0, par
    plan = start_plan(case, build_particles(case), 2)
    assert [list(c) for c in plan["caps"]] == par["slots"]
    row = scaling.memory_table(case, [2])[0]
    got = max(par["field_bytes"])
    assert abs(got - row["rank_bytes_max"]) <= 0.05 * got, (par["field_bytes"], row)


def test_fieldtree_frees_what_a_rebuild_drops(tmp_path):
    """A rank that rebuilds its solver frees the old one's fields first (taichi_mps/fieldtree.py): ten builds of
    a 50 MB field, each freed before the next, keep the process within a few builds' memory (held, they would add
    500 MB), and the fields placed before and after stay usable (a tree destroyed with a live field in it, or a
    field of the old build used again, fails here)."""
    script = """
import os, sys, numpy as np, taichi as ti
ti.init(arch=ti.cpu, log_level=ti.ERROR)
from taichi_mps import fieldtree
rss = lambda: int(open('/proc/self/statm').read().split()[1]) * os.sysconf('SC_PAGE_SIZE') / 1e6
@ti.kernel
def fill(a: ti.template(), v: ti.f32):
    for i in a:
        a[i] = v
keep = ti.field(ti.f32, shape=10)
fill(keep, 3.0)
trees, base = [], None
for k in range(10):
    fieldtree.free(trees)
    def build():
        a = ti.field(ti.f32, shape=12_500_000)
        fill(a, k)
        return a, ti.field(ti.f32, shape=10)
    (a, b), trees = fieldtree.allocate(build)
    assert trees and all(not t.destroyed for t in trees)
    fill(b, 1.0)
    assert a.to_numpy()[-1] == k and b.to_numpy()[0] == 1.0 and keep.to_numpy()[0] == 3.0
    if k == 1:
        base = rss()
print(rss() - base)
"""
    path = tmp_path / "trees.py"           # a file: Taichi reads a kernel's source from it
    path.write_text(script)
    r = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env=_env())
    assert r.returncode == 0, r.stderr[-2000:]
    growth = float(r.stdout.strip().splitlines()[-1])
    assert growth < 250.0, growth
