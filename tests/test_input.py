"""Bad input gives a one-line error naming the problem, a non-zero exit, no traceback, and leaves output untouched."""
import subprocess
import sys

import pytest

from taichi_mps.config import CaseError, load_case, resolve

BASE = {"geometry": {"tank": [1.0, 0.5, 0.6], "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.3]}]},
        "numerics": {"l0": 0.05}}


def with_(path, value):
    import copy
    raw = copy.deepcopy(BASE)
    node = raw
    for p in path[:-1]:
        node = node.setdefault(p, {}) if not isinstance(p, int) else node[p]
    node[path[-1]] = value
    return raw


BAD = [
    (with_(["geometry", "colour"], 1), "unknown key 'colour'"),
    (with_(["numerics", "l0"], "fine"), "numerics.l0: expected a number"),
    (with_(["numerics", "l0"], -0.1), "numerics.l0: must be > 0"),
    (with_(["numerics", "l0"], 0.0), "numerics.l0: must be > 0"),
    (with_(["geometry", "tank"], [1.0, -0.5, 0.6]), "geometry.tank: must be > 0"),
    (with_(["geometry", "tank"], [1.0, 0.5]), "expected 3 numbers"),
    (with_(["geometry", "fluid"], [{"min": [0, 0, 0], "max": [1.4, 0.5, 0.3]}]), "outside the tank"),
    (with_(["geometry", "fluid"], []), "no fluid block"),
    (with_(["geometry", "fluid"], [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.3]},
                                   {"min": [0.2, 0, 0], "max": [0.6, 0.5, 0.3]}]), "overlaps"),
    (with_(["geometry", "fluid"], [{"min": [0.3, 0, 0], "max": [0.2, 0.5, 0.3]}]), "max must exceed min"),
    (with_(["numerics", "re_lap"], 0.5), "effective radii"),
    (with_(["numerics", "re_lap"], 20.0), "impossibly large"),
    (with_(["numerics", "gamma"], 1.5), "numerics.gamma: must be between 0 and 1"),
    (with_(["numerics", "precision"], "f16"), "numerics.precision: 'f16' is not one of"),
    (with_(["numerics", "cg_max_iter"], 10.5), "expected an integer"),
    (with_(["probes"], [{"name": "P", "kind": "pressure", "position": [3.0, 0.2, 0.1]}]), "outside the tank"),
    (with_(["probes"], [{"name": "P", "kind": "laser"}]), "probes[0].kind"),
    (with_(["probes"], [{"name": "P", "kind": "front"}, {"name": "P", "kind": "front"}]), "used twice"),
    (with_(["dim3"], {"numerics": {"bogus": 1}}), "unknown key 'bogus'"),
    (with_(["geometry", "lid"], "yes"), "expected true or false"),
    (with_(["numerics", "l0"], 0.4), "below 2 l0"),
    (with_(["numerics", "cg_tol"], 1e-9), "numerics.cg_tol: 1e-09 cannot be reached in f32"),
    (with_(["numerics", "cg_tol"], -1e-6), "numerics.cg_tol: must be >= 0"),
    (with_(["numerics", "grid_subdivision"], 5), "numerics.grid_subdivision: 5 cells per effective radius"),
    (with_(["numerics", "grid_subdivision"], -1), "numerics.grid_subdivision: must be >= 0"),
]


def test_cg_tol_auto_follows_precision():
    """numerics.cg_tol = 0 (the default) is 1e-5 in f32 and 1e-6 in f64; f64 accepts what f32 refuses."""
    assert resolve(BASE, 3).cg_tol == 1e-5
    assert resolve(with_(["numerics", "precision"], "f64"), 3).cg_tol == 1e-6
    raw = with_(["numerics", "precision"], "f64")
    raw["numerics"]["cg_tol"] = 1e-9
    assert resolve(raw, 3).cg_tol == 1e-9


@pytest.mark.parametrize("raw,needle", BAD)
def test_bad_case_values(raw, needle):
    with pytest.raises(CaseError) as e:
        resolve(raw, 3)
    msg = str(e.value)
    assert needle in msg
    assert "\n" not in msg


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "taichi_mps", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


CLI_BAD = [
    (["nosuchcase"], "unknown case 'nosuchcase'"),
    (["hydrostatic", "--set", "numerics.gamma"], "expected section.key=value"),
    (["hydrostatic", "--set", "numerics.gamma=2"], "numerics.gamma: must be between 0 and 1"),
    (["hydrostatic", "--set", "nosection.x=1"], "unknown section"),
    (["hydrostatic", "--arch", "tpu"], "invalid choice"),
    (["hydrostatic", "--precision", "f16"], "invalid choice"),
    (["hydrostatic", "--l0", "-1"], "--l0: must be > 0"),
    (["hydrostatic", "--dim", "4"], "invalid choice"),
    (["hydrostatic", "--l0", "1e-6"], "coarsen l0"),
]


@pytest.mark.parametrize("args,needle", CLI_BAD)
def test_bad_cli(args, needle):
    r = run_cli(*args, "--arch", "cpu") if "--arch" not in args else run_cli(*args)
    assert r.returncode == 2, r.stderr
    err_lines = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(err_lines) == 1 and needle in err_lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_cuda_without_gpu_is_one_line_error(tmp_path):
    """The run folder is prepared before Taichi starts (an exit with its runtime just started once crashed), so a
    refused arch must take back what it made: the automatic run folder and its new parents, a new nested --out;
    a --out folder that was already there stays."""
    from conftest import has_cuda
    if has_cuda():
        pytest.skip("a CUDA GPU is present")
    r = run_cli("hydrostatic", "--arch", "cuda", "--t-end", "0.001", cwd=tmp_path)
    assert r.returncode == 2
    assert any(l.startswith("error: --arch cuda: no usable CUDA GPU") for l in r.stderr.splitlines())
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "output").exists()
    r = run_cli("hydrostatic", "--arch", "cuda", "--out", str(tmp_path / "a" / "b" / "run"))
    assert r.returncode == 2 and not (tmp_path / "a").exists()
    (tmp_path / "mine").mkdir()
    r = run_cli("hydrostatic", "--arch", "cuda", "--out", str(tmp_path / "mine"))
    assert r.returncode == 2 and (tmp_path / "mine").is_dir()


def test_existing_output_untouched(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    r = run_cli("hydrostatic", "--arch", "cpu", "--t-end", "0.001", "--out", str(out))
    assert r.returncode == 2 and "--overwrite" in r.stderr
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    # a bad case never creates the folder
    new = tmp_path / "new"
    r = run_cli("hydrostatic", "--arch", "cpu", "--set", "numerics.l0=-1", "--out", str(new))
    assert r.returncode == 2 and not new.exists()


def test_unwritable_output(tmp_path):
    import os
    if os.geteuid() == 0:
        target = "/proc/taichi_mps_run"  # not writable even for root
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        target = str(ro / "run")
    r = run_cli("hydrostatic", "--arch", "cpu", "--t-end", "0.001", "--out", target)
    assert r.returncode == 2 and "cannot write there" in r.stderr, r.stderr


def test_dim_form_switch():
    c2, c3 = load_case("dambreak", dim=2), load_case("dambreak", dim=3)
    assert c2.dim == 2 and len(c2.tank) == 2 and c3.dim == 3 and len(c3.tank) == 3
    assert c3.re_lap == 2.1 and c2.re_lap == 3.1  # auto radii by dimension


SUB_BAD = [
    (["bench", "hydrostatic", "--archs", "tpu"], "unknown arch 'tpu'"),
    (["bench", "hydrostatic", "--steps", "-1"], "--steps: must be >= 0"),
    (["bench", "nosuchcase"], "unknown case 'nosuchcase'"),
    (["study", "hydrostatic", "--vary", "colour=red"], "--vary 'colour': unknown key"),
    (["study", "hydrostatic", "--vary", "l0=-0.01,0.02"], "values must be > 0"),
    (["study", "hydrostatic", "--vary", "precision=f16"], "choose from f32, f64"),
    (["study", "hydrostatic"], "give at least one --vary"),
    (["plot", "/nonexistent/run"], "no case.toml here"),
    (["render", "/nonexistent/run"], "no case.toml"),
    (["hydrostatic", "--checkpoint-every", "soon", "--arch", "cpu"], "--checkpoint-every 'soon'"),
    (["hydrostatic", "--snapshots", "-1", "--arch", "cpu"], "--snapshots: must be > 0"),
    (["hydrostatic", "--resume", "/nonexistent/run", "--arch", "cpu"], "needs case.toml and checkpoint.npz"),
    (["hydrostatic", "--set", "render.resolution=[640]", "--arch", "cpu"], "expected 2 integers"),
    (["hydrostatic", "--set", 'output.snapshot_fields=["p", "colour"]', "--arch", "cpu"], "snapshot_fields"),
    (["hydrostatic", "--set", 'render.field="temperature"', "--arch", "cpu"], "render.field"),
]


@pytest.mark.parametrize("args,needle", SUB_BAD)
def test_bad_subcommand_input(args, needle):
    r = run_cli(*args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    err_lines = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(err_lines) == 1 and needle in err_lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_render_without_snapshots_is_one_line(tmp_path):
    out = tmp_path / "run"
    r = run_cli("hydrostatic", "--arch", "cpu", "--set", "numerics.l0=0.05", "--t-end", "0.01", "--out", str(out),
                "--quiet")
    assert r.returncode == 0, r.stderr
    before = sorted(p.name for p in out.iterdir())
    r = run_cli("render", str(out))
    assert r.returncode == 2 and "no snapshots" in r.stderr and "Traceback" not in r.stderr
    assert sorted(p.name for p in out.iterdir()) == before     # nothing written
