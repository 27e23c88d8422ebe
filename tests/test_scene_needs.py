"""Model only what a scene requires: no motion code without motion, no probe kernels without probes, no rendering
without rendering, 2-D fields for 2-D scenes, a grid and memory that grow with the scene, no layers on open sides."""
import subprocess
import sys

import numpy as np
import pytest

from taichi_mps.config import PROBE_SCHEMA, load_case
from taichi_mps.geometry import GHOST, WALL
from taichi_mps.memory import solver_bytes
from taichi_mps.probes import PROBE_KINDS, PressureProbes, ProbeSet
from taichi_mps.simulation import run_case
from taichi_mps.solver import MPSSolver


def _compiled(kernel) -> int:
    return len(kernel._primal.compiled_kernels)


def test_fixed_tank_compiles_no_motion_kernel(ti32):
    before = _compiled(MPSSolver.move_tank)
    res = run_case(load_case("dambreak", dim=2, overrides=["numerics.l0=0.04", "dim2.numerics.l0=0.04"]), None,
                   max_steps=3)
    assert res.status == "ok"
    assert _compiled(MPSSolver.move_tank) == before          # never compiled for a fixed tank
    # the positive control: a moving tank does compile it
    run_case(load_case("sloshing", dim=2, overrides=["dim2.numerics.l0=0.02"]), None, max_steps=2)
    assert _compiled(MPSSolver.move_tank) == before + 1


def test_translating_tank_has_no_rotation_state(ti32):
    """A surging tank's frame carries no angular velocity, acceleration or centre, and compiles no cross product
    (TankFrame.rotates is a compile-time switch); a rolling tank's does."""
    s = MPSSolver(load_case("sloshing", dim=2, overrides=["dim2.numerics.l0=0.02"]))
    assert s.frame is not None and not s.frame.rotates and s.frame.omega is None
    r = MPSSolver(load_case("sloshing", dim=2, overrides=[
        "dim2.numerics.l0=0.02", "motion.type=rotation", "motion.axis=y", "motion.center=[0.395, 0.24, 0.0]"]))
    assert r.frame.rotates and r.frame.omega is not None


@pytest.mark.slow
def test_no_pressure_probe_no_pressure_kernel(ti32):
    before = _compiled(PressureProbes._pressure_sums)
    run_case(load_case("martin_moyce", overrides=["numerics.l0=0.04"]), None, max_steps=2)   # front only
    assert _compiled(PressureProbes._pressure_sums) == before
    run_case(load_case("hydrostatic", overrides=["numerics.l0=0.05"]), None, max_steps=2)    # P_bottom
    assert _compiled(PressureProbes._pressure_sums) == before + 1


def test_probe_readers_only_for_the_kinds_a_case_has(ti32):
    """A case's probes make the readers (and fields) of their kinds only (probes.PROBE_KINDS); catches a reader
    built for every kind, or a probe whose kind has no reader."""
    case = load_case("martin_moyce", overrides=["numerics.l0=0.04"])         # one front probe
    ps = ProbeSet(MPSSolver(case), case.probes)
    assert set(ps.readers) == {"front"} and ps.reader("pressure") is None and ps.reader("wave_gauge") is None
    assert set(PROBE_KINDS) == set(PROBE_SCHEMA)                               # every kind the schema takes is read


def test_memory_grows_with_the_scene(ti32):
    """Field memory is proportional to the particle count (no fixed maximum); the PPE's matrix and CG vectors cover
    the fluid and wall particles only, never the ghosts."""
    sizes = {}
    for l0 in (0.04, 0.02):
        s = MPSSolver(load_case("hydrostatic", dim=2, overrides=[f"numerics.l0={l0}"]))
        sizes[l0] = (s.N, solver_bytes(s), s.grid.ncell)
        assert s.state.x.n == 2                                    # 2-D vectors for a 2-D scene
    (n1, b1, c1), (n2, b2, c2) = sizes[0.04], sizes[0.02]
    assert n2 > 3 * n1
    assert 0.8 < (b2 / n2) / (b1 / n1) < 1.25
    assert 2.5 < c2 / c1 < 5                                        # the grid follows the scene's box (h = re)
    s3 = MPSSolver(load_case("hydrostatic", dim=3, overrides=["dim3.numerics.l0=0.05"]))
    assert s3.state.x.n == 3
    for s in (s3, MPSSolver(load_case("dambreak", dim=2))):
        c = s.counts()
        assert s.ppe.rows == c["fluid"] + c["wall"] and c["ghost"] > 0
        for f in (s.ppe.b, s.ppe.r, s.ppe.d, s.ppe.q, s.ppe.diag, s.ppe.cnt, s.ppe.unknown):
            assert f.shape == (s.ppe.rows,)
        assert s.ppe.col.shape == s.ppe.val.shape == (s.ppe.K, s.ppe.rows)
        kind = s.particles.kind                                     # fluid, then wall, then ghost
        assert np.all(np.diff(kind) >= 0)


def test_open_top_has_no_lid_layers(ti32):
    case = load_case("dambreak", dim=2)
    s = MPSSolver(case)
    solid = np.isin(s.particles.kind, [WALL, GHOST])
    top = case.tank[-1]
    assert not np.any(s.particles.x[solid, -1] > top)
    closed = load_case("sloshing", dim=2)                           # lid = true: wall + ghosts above
    sc = MPSSolver(closed)
    assert np.any(sc.particles.x[np.isin(sc.particles.kind, [WALL, GHOST]), -1] > closed.tank[-1])


def test_plain_run_imports_no_rendering_or_motion():
    code = ("import sys, taichi as ti; ti.init(arch=ti.cpu, log_level=ti.ERROR)\n"
            "from taichi_mps.config import PROBE_SCHEMA, load_case\nfrom taichi_mps.simulation import run_case\n"
            "run_case(load_case('hydrostatic', overrides=['numerics.l0=0.05']), None, max_steps=2)\n"
            "print([m for m in ('taichi_mps.render', 'taichi_mps.motion', 'taichi_mps.tank', 'taichi_mps.mesh', 'taichi_mps.plotting', "
            "'matplotlib') "
            "if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
