"""Fast tier: every case, in both forms, builds and runs a few steps stably; the CLI writes its outputs."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from taichi_mps.config import CaseError, list_cases, load_case
from taichi_mps.simulation import run_case


# the 3-D forms of these run in the slow tier: their 3-D paths (boxes, turning walls, meshes) are in the default tier
# through the 3-D dambreak, hydrostatic and spinning_cylinder forms and tests/test_mesh.py, test_motion.py
_SLOW_3D = {"dambreak_cylinder", "martin_moyce", "obstacle", "rolling_tank", "sloshing"}


@pytest.mark.parametrize("dim,name", [pytest.param(d, n, marks=[pytest.mark.slow] if d == 3 and n in _SLOW_3D else [])
                                      for d in (2, 3) for n in sorted(list_cases())])
def test_case_runs_a_few_steps(ti32, name, dim):
    from taichi_mps.config import load_raw
    forms = load_raw(name).get("forms", [2, 3])
    if dim not in forms:
        with pytest.raises(CaseError, match=f"has no {dim}-D form"):      # a clear refusal, not a crash
            load_case(name, dim=dim)
        return
    over = ["numerics.l0=0.05"] if dim == 3 else []
    if name in ("rolling_tank", "lng_tank") and dim == 3:
        over = ["numerics.l0=0.02"]            # tanks 60-62 mm thick: at least two spacings across
    over += [f"dim{dim}.{o}" for o in over]
    case = load_case(name, dim=dim, overrides=over)
    res = run_case(case, None, max_steps=8)
    s = res.summary
    assert s["status"] == "ok", s["message"]
    assert s["steps"] == 8
    assert s["excluded_particles"] == 0
    assert s["cg_unconverged"] == 0
    for k, v in res.probes.items():
        assert np.all(np.isfinite(v)), k


def test_cli_dambreak_writes_outputs(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "taichi_mps", "dambreak", "--arch", "cpu", "--dim", "2", "--t-end",
                        "0.05", "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    summ = json.loads((out / "summary.json").read_text())
    assert summ["status"] == "ok" and summ["steps"] > 5
    assert set(summ["particles"]) == {"fluid", "wall", "ghost", "total"}
    import taichi_mps
    assert summ["code"]["taichi_mps"] == taichi_mps.__version__ and summ["code"]["taichi"].count(".") == 2
    assert (out / "case.toml").exists()
    with h5py.File(out / "probes.h5") as f:
        assert set(f.keys()) == {"time", "P1", "H1", "front", "kinetic_energy", "potential_energy", "fluid_volume",
                                 "surface_particles", "excluded_particles"}
        t = f["time"][()]
        assert t[0] == 0 and t[-1] == pytest.approx(0.05, abs=1e-6)
        assert f["P1"].attrs["units"] == "Pa"
        assert f["front"][0] == pytest.approx(1.2, abs=1e-6)   # column front at t = 0 (f32 positions)
    with h5py.File(out / "steps.h5") as f:
        assert len(f["cg_iterations"]) == summ["steps"]
        assert np.all(f["cg_residual"][()] <= summ["cg_tol"]) and np.all(f["cg_converged"][()] == 1)
    assert "status: ok" in r.stdout
    # the resolved case holds every key and re-loads to the same case
    from taichi_mps.config import load_case as _load
    c1 = _load("dambreak", dim=2, overrides=["numerics.t_end=0.05"])
    c2 = _load(str(out / "case.toml"))
    assert c2.to_dict() == {**c1.to_dict(), "name": c2.name}
    text = (out / "case.toml").read_text()
    for key in ("re_pnd = 3.1", "ghost_layers = 3", "surface_pressure", "cg_tol"):
        assert key in text
    # and re-runs as a case file
    r2 = subprocess.run([sys.executable, "-m", "taichi_mps", str(out / "case.toml"), "--arch", "cpu", "--t-end",
                         "0.01", "--out", str(tmp_path / "again"), "--quiet"], capture_output=True, text=True,
                        timeout=300)
    assert r2.returncode == 0, r2.stderr


def test_list():
    r = subprocess.run([sys.executable, "-m", "taichi_mps", "--list"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0
    for name in ("hydrostatic", "martin_moyce", "dambreak"):
        assert name in r.stdout


def test_auto_surface_pressure_follows_the_gradient():
    """``surface_pressure = "auto"``: p = 0 in 2-D, extrapolated with the p^ gradient in 3-D, and p = 0 with eq. 4's
    gradient in 3-D (its pair sum pushes a surface particle of p > 0 outward: the 3-D dam break at l0 = 0.04 m grew by
    4.6 % with the extrapolation, 0.8 % with p = 0, docs/study.md).  Catches the auto value resolved before the
    gradient (then "sum" in 3-D would keep the extrapolation) or a key the user set being overridden."""
    from taichi_mps.config import load_case as _load
    assert _load("dambreak", dim=2).surface_pressure == "zero"
    assert _load("dambreak", dim=3).gradient == "pmin"
    assert _load("dambreak", dim=3).surface_pressure == "extrapolated"
    assert _load("dambreak", dim=3, overrides=["numerics.gradient=sum"]).surface_pressure == "zero"
    assert _load("dambreak", dim=3, overrides=["numerics.gradient=sum",
                                               "numerics.surface_pressure=extrapolated"]).surface_pressure == "extrapolated"
    assert _load("dambreak", dim=2, overrides=["numerics.gradient=pmin"]).surface_pressure == "zero"
