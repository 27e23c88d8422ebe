"""The Python API (``import taichi_mps as tm``) does what the CLI does, with one source of arch and precision, one
exception family, and no growth of memory over many runs in one process."""
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import taichi as ti

import taichi_mps as tm
from taichi_mps import errors

ROOT = Path(__file__).resolve().parent.parent


def test_import_does_not_start_taichi():
    out = subprocess.run([sys.executable, "-c", "import sys, taichi_mps as tm; tm.load_case('dambreak'); "
                          "print('taichi' in sys.modules)"], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_top_level_override_wins_over_the_dim_table():
    """hydrostatic's [dim3.numerics] sets l0 = 0.025; a top-level numerics.l0 must win in load_case itself."""
    assert tm.load_case("hydrostatic", dim=3).l0 == 0.025
    assert tm.load_case("hydrostatic", dim=3, overrides=["numerics.l0=0.05"]).l0 == 0.05
    assert tm.load_case("hydrostatic", dim=3, overrides={"numerics.l0": 0.04}).l0 == 0.04
    assert tm.load_case("hydrostatic", dim=3, overrides=["dim3.numerics.l0=0.03"]).l0 == 0.03


def test_every_failure_is_a_taichi_mps_error():
    for cls in (errors.CaseError, errors.ArchError, errors.SimulationError, errors.NeighbourOverflow,
                errors.RenderUnavailable):
        assert issubclass(cls, tm.TaichiMPSError)
    assert issubclass(errors.NeighbourOverflow, errors.SimulationError)
    from taichi_mps.config import CaseError
    from taichi_mps.pressure import NeighbourOverflow
    from taichi_mps.solver import SimulationError
    assert CaseError is tm.CaseError and NeighbourOverflow is tm.NeighbourOverflow
    assert SimulationError is tm.SimulationError
    with pytest.raises(tm.TaichiMPSError):
        tm.load_case("no_such_case")


def test_solver_refuses_a_precision_or_arch_taichi_was_not_started_with():
    """An f64 case under an f32 ti.init would run in mixed precision; a CPU-started Taichi asked for CUDA would take
    the CPU settings silently.  Both are refused."""
    from taichi_mps.simulation import run_case
    from taichi_mps.solver import MPSSolver
    ti.init(arch=ti.cpu, default_fp=ti.f32, log_level=ti.ERROR)
    try:
        with pytest.raises(tm.ArchError, match="default_fp=f32"):
            MPSSolver(tm.load_case("hydrostatic", overrides={"numerics.precision": "f64", "numerics.l0": 0.05}))
        with pytest.raises(tm.ArchError, match="runs on cpu"):
            run_case(tm.load_case("hydrostatic", overrides={"numerics.l0": 0.05}), None, arch="cuda")
        s = MPSSolver(tm.load_case("hydrostatic", overrides={"numerics.l0": 0.05}))
        assert s.arch == "cpu" and s.ppe.serial is not None and s.ppe.check_every == 1   # the CPU settings
    finally:
        ti.reset()


def test_api_run_writes_the_cli_run_folder(tmp_path):
    """The same case through tm.run and through python -m taichi_mps (both on one CPU thread) gives the same
    files and the same probe values."""
    args = ["dambreak", "--dim", "2", "--l0", "0.04", "--t-end", "0.08"]
    cli = subprocess.run([sys.executable, "-m", "taichi_mps", *args, "--arch", "cpu", "--threads", "1", "--quiet",
                          "--out", str(tmp_path / "cli")], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert cli.returncode == 0, cli.stderr
    tm.init("cpu", "f32", threads=1)
    try:
        res = tm.run("dambreak", out=tmp_path / "api", dim=2,
                     overrides={"numerics.l0": 0.04, "numerics.t_end": 0.08}, log=lambda m: None)
    finally:
        ti.reset()
    assert res.status == "ok" and res.run_dir == tmp_path / "api"
    assert sorted(p.name for p in (tmp_path / "api").iterdir()) == sorted(p.name for p in (tmp_path / "cli").iterdir())
    with h5py.File(tmp_path / "cli" / "probes.h5") as a, h5py.File(tmp_path / "api" / "probes.h5") as b:
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(a[k][()], b[k][()])
            np.testing.assert_array_equal(res.probes[k], b[k][()])
    assert (tmp_path / "cli" / "case.toml").read_text() == (tmp_path / "api" / "case.toml").read_text()


def test_simulation_steps_and_closes():
    with tm.Simulation("hydrostatic", overrides={"numerics.l0": 0.05}, log=lambda m: None) as sim:
        from taichi_mps.simulation import Simulation as Base
        assert isinstance(sim, tm.Simulation) and isinstance(sim, Base)    # what the user made is what they get
        info = sim.step()
        assert info.dt > 0 and sim.t == pytest.approx(info.dt)
        sim.advance_to(0.05)
        assert sim.t == pytest.approx(0.05)
        assert sim.summary()["status"] == "running"
        p = sim.probes
        assert p["time"][0] == 0.0 and len(p["P_bottom"]) == len(p["time"])
    assert sim.close().status == "ok" and sim.summary()["status"] == "ok"
    ti.reset()


@pytest.mark.slow
def test_many_runs_in_one_process_hold_one_runs_memory():
    """Taichi frees fields only on reset, so the API restarts a Taichi it started between runs: 20 small runs
    in one process.  Measured: resident memory grows by about 5 MB over 20 runs this way on one machine, against
    12 MB a run under a Taichi the caller started (and never reset).  On another (2026-12-22, the code of the day
    and of the day before alike) it rose by 47-53 MB over the 18 runs after the second, in steps of 1-20 MB that
    came ever rarer, 18-23 MB of it over the last ten: the allocator's arenas, not runs piling up.  So the growth
    is taken over the last ten runs, where 12 MB a run would add about 120 MB.  Guards against runs that pile up
    fields and kernels."""
    code = ("import os, taichi_mps as tm\n"
            "rss = lambda: int(open('/proc/self/statm').read().split()[1]) * os.sysconf('SC_PAGE_SIZE')\n"
            "m = []\n"
            "for k in range(20):\n"
            "    tm.run('hydrostatic', overrides={'numerics.l0': 0.05, 'numerics.t_end': 0.005}, log=lambda s: None)\n"
            "    m.append(rss())\n"
            "print((m[-1] - m[9]) / 2**20)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    growth_mib = float(out.stdout.strip().splitlines()[-1])
    assert growth_mib < 60, growth_mib     # half of what a 12 MB-a-run pile-up would add


@pytest.mark.slow
def test_example_runs(tmp_path):
    """examples/dambreak_api.py end to end (slow tier: 31 s on the 2-core CI machine; the API it uses is in the
    default tier's other tests)."""
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "dambreak_api.py"), str(tmp_path / "ex")],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path,
                         env={**os.environ, "TI_LOG_LEVEL": "error"})
    assert out.returncode == 0, out.stderr
    assert "status ok" in out.stdout and "still water" in out.stdout
    assert (tmp_path / "ex" / "summary.json").exists()
