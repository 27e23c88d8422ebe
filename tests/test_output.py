"""Run-folder outputs end to end through the CLI: snapshots (XDMF/HDF5 and VTU/PVD) read back, off-screen frames,
the render/plot/bench subcommands, checkpoint + SIGKILL + resume (bit-identical), crash-safe files."""
import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, "-m", "taichi_mps"]
COARSE = ["dambreak", "--dim", "2", "--l0", "0.04"]
REQUIRE_RENDER = os.environ.get("TAICHI_MPS_REQUIRE_RENDER") == "1"   # CI has a software Vulkan driver


def cli(*args, check=True, timeout=300):
    r = subprocess.run(RUN + [str(a) for a in args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    if check and r.returncode != 0:
        raise AssertionError(f"exit {r.returncode}\n{r.stdout}\n{r.stderr}")
    return r


@pytest.fixture(scope="module")
def snap_run(tmp_path_factory):
    """A short 2-D dam break with fluid + wall snapshots every 0.025 s and frames."""
    out = tmp_path_factory.mktemp("snap") / "run"
    r = cli(*COARSE, "--t-end", 0.1, "--snapshots", 0.025, "--set", 'output.snapshot_kinds=["fluid", "wall"]',
            "--render", "--out", out, "--quiet")
    return out, r


def test_xdmf_snapshots_read_back(snap_run):
    out, _ = snap_run
    from taichi_mps.config import load_case
    from taichi_mps.geometry import FLUID, WALL, build_particles
    case = load_case(str(out / "case.toml"))
    parts = build_particles(case)
    sel = np.isin(parts.kind, [FLUID, WALL])
    frames = sorted((out / "snapshots").glob("*.h5"))
    assert len(frames) == 5                                   # t = 0, 0.025, ..., 0.1
    times = []
    for k, f in enumerate(frames):
        with h5py.File(f, "r") as h:
            times.append(h.attrs["time"])
            x = h["x"][...]
            assert x.dtype == np.float32 and x.shape == (sel.sum(), 3)
            assert set(h.keys()) == {"x", "v", "p", "n", "kind", "surface"}
            assert np.all(np.isfinite(h["p"][...]))
            np.testing.assert_array_equal(h["kind"][...], parts.kind[sel])
            if k == 0:  # the initial lattice, 2-D (x, z) written as (x, 0, z)
                np.testing.assert_allclose(x[:, [0, 2]], parts.x[sel], atol=1e-6)
                assert np.all(x[:, 1] == 0)
            else:       # walls never move in a fixed tank; fluid does
                w = h["kind"][...] == WALL
                np.testing.assert_allclose(x[w][:, [0, 2]], parts.x[sel][w], atol=1e-6)
    # snapshot times land on the schedule (within one step of each multiple of the interval)
    dt_max = json.loads((out / "summary.json").read_text())["dt_max"]
    for k, t in enumerate(times):
        assert 0 <= t - 0.025 * k <= dt_max + 1e-9
    # the XDMF index: one grid per frame, its time, and data items that exist in the frame files with those sizes
    root = ET.parse(out / "snapshots.xdmf").getroot()
    grids = root.findall(".//Grid[@GridType='Uniform']")
    assert len(grids) == 5
    for g, t in zip(grids, times):
        assert float(g.find("Time").get("Value")) == pytest.approx(t)
        for item in g.iter("DataItem"):
            fname, ds = item.text.split(":")
            with h5py.File(out / fname, "r") as h:
                dims = tuple(int(d) for d in item.get("Dimensions").split())
                assert h[ds].shape == dims


def test_vtu_series_reads_with_meshio(tmp_path):
    import meshio
    out = tmp_path / "vtu"
    cli(*COARSE, "--t-end", 0.05, "--snapshots", 0.025, "--set", 'output.snapshot_format="vtu"',
        "--set", 'output.snapshot_fields=["p", "v"]', "--out", out, "--quiet")
    root = ET.parse(out / "snapshots.pvd").getroot()
    sets = root.findall(".//DataSet")
    assert len(sets) == 3
    for ds in sets:
        m = meshio.read(out / ds.get("file"))
        assert m.points.shape == (450, 3)                   # fluid only (the default), 15 x 30 particles
        assert set(m.point_data) == {"p", "v"}
        from taichi_mps.output import read_snapshot
        assert read_snapshot(out / ds.get("file"))["time"] == pytest.approx(float(ds.get("timestep")))


def test_every_snapshot_format_the_case_takes_is_written():
    """The case key's choices and the writers' registry are the same set (catches a format the schema accepts that
    no writer handles, or one written but refused by the schema), and a frame's suffix finds its reader."""
    from taichi_mps.config import SCHEMA
    from taichi_mps.output import SNAPSHOT_FORMATS, _format_of
    assert set(SCHEMA["output"]["snapshot_format"][0]) == set(SNAPSHOT_FORMATS)
    for f in SNAPSHOT_FORMATS.values():
        assert _format_of(Path("000001" + f.ext)) is f
    with pytest.raises(ValueError, match="not a snapshot frame"):
        _format_of(Path("000001.png"))


def _not_blank(png: Path):
    import matplotlib.pyplot as plt
    img = plt.imread(png)[..., :3]
    non_white = np.any(img < 0.9, axis=2).mean()
    # saturated colours (the fluid's colour map, not the grey walls): channel spread > 0.3
    coloured = (img.max(axis=2) - img.min(axis=2) > 0.3).mean()
    return non_white, coloured


def test_run_renders_frames(snap_run):
    out, r = snap_run
    s = json.loads((out / "summary.json").read_text())
    if s["frames"] == 0:
        assert "Vulkan" in s.get("render_note", "") and "mesa-vulkan-drivers" in r.stdout + r.stderr
        if REQUIRE_RENDER:
            pytest.fail("no frame rendered on a machine that must render (TAICHI_MPS_REQUIRE_RENDER=1)")
        pytest.skip("no Vulkan device here: the run finished and said so in one line")
    frames = sorted((out / "frames").glob("*.png"))
    assert len(frames) == s["frames"] >= 5
    non_white, coloured = _not_blank(frames[-1])
    assert non_white > 0.02 and coloured > 0.01, (non_white, coloured)
    _caption_and_bar_drawn_cleanly(frames[-1])


def _caption_and_bar_drawn_cleanly(png: Path):
    """The caption (top left) is plain dark text on the white background, with no GUI window chrome (an ImGui
    panel is a solid band: most pixels of its rows dark), and the horizontal colour bar (bottom right) shows the
    colour map's full range."""
    import matplotlib.pyplot as plt
    img = plt.imread(png)[..., :3]
    h, w = img.shape[:2]
    top = img[: int(0.06 * h), : int(0.45 * w)]
    ink = np.any(top < 0.5, axis=2)
    assert 0.005 < ink.mean() < 0.3, ink.mean()                 # text strokes, not an empty or filled box
    assert np.any(top < 0.5, axis=2).mean(axis=1).max() < 0.6    # no solid title bar
    bar = img[int(0.88 * h): int(0.91 * h), int(0.65 * w): int(0.96 * w)]
    spread = bar.max(axis=2) - bar.min(axis=2)
    assert (spread > 0.3).mean() > 0.5                          # the colour map, saturated, across the bar
    # the map's two ends are there: dark blue-violet at the left, red at the right
    row = bar[bar.shape[0] // 2]
    assert row[: len(row) // 10, 2].mean() > row[: len(row) // 10, 0].mean()
    assert row[-len(row) // 10:, 0].mean() > row[-len(row) // 10:, 2].mean()


def test_render_subcommand_from_snapshots(snap_run, tmp_path):
    out, _ = snap_run
    r = cli("render", out, "--out", tmp_path / "fr", "--set", "render.field=speed", check=False)
    if r.returncode != 0 and "Vulkan" in r.stderr and not REQUIRE_RENDER:
        pytest.skip("no Vulkan device here")
    assert r.returncode == 0, r.stderr
    frames = sorted((tmp_path / "fr").glob("*.png"))
    assert len(frames) == 5
    assert _not_blank(frames[-1])[0] > 0.02
    _caption_and_bar_drawn_cleanly(frames[-1])
    _tank_outline_drawn(frames[-1])


def _tank_outline_drawn(png: Path):
    """Snapshots hold only the fluid by default: the tank is still there, as its outline (a long dark grey
    horizontal line, the floor, across most of the frame's width)."""
    import matplotlib.pyplot as plt
    img = plt.imread(png)[..., :3]
    grey = np.all((img > 0.2) & (img < 0.5), axis=2) & ((img.max(axis=2) - img.min(axis=2)) < 0.1)
    assert grey.mean(axis=1).max() > 0.5


def test_plot_subcommand(snap_run):
    out, _ = snap_run
    r = cli("plot", out)
    m = json.loads((out / "metrics.json").read_text())
    assert "P1_vs_buchner2002" in m and "arrival_tstar_exp" in m["P1_vs_buchner2002"]
    assert m["P1_vs_buchner2002"]["arrival_tstar_exp"] == pytest.approx(2.48, abs=0.05)  # Buchner's first impact
    for png in ("probes.png", "P1_vs_buchner2002.png", "diagnostics.png"):
        assert (out / "plots" / png).stat().st_size > 10_000
    assert "arrival_tstar" in r.stdout


@pytest.mark.slow
def test_bench_smoke(tmp_path):
    r = cli("bench", "hydrostatic", "--archs", "cpu", "--cpu-threads", "1", "--steps", 1, "--warmup", 1,
            "--cg-iters", 2, "--out", tmp_path / "b")
    res = json.loads((tmp_path / "b" / "bench.json").read_text())["results"]
    assert len(res) == 1 and "error" not in res[0]
    r0 = res[0]
    assert r0["step_ms"] > 0 and r0["cg_floor_ms"] > 0 and r0["copy_bandwidth_GBs"] > 0
    assert set(r0["phase_ms"]) == {"neighbour_search", "explicit_forces", "temporary_velocity", "pnd",
                                   "surface_detection", "ppe_solve", "pressure_gradient", "update"}
    assert r0["field_bytes_per_particle"] > 100
    assert (tmp_path / "b" / "bench.png").exists() and "ms/step" in r.stdout
    assert r0["code"]["taichi"] and "code: taichi_mps" in r.stdout      # the figures name their code


def _series(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][...] for k in f.keys()}


@pytest.mark.slow
def test_checkpoint_sigkill_resume_is_bit_identical(tmp_path):
    """CPU, f64, one thread: a run killed (SIGKILL) after a checkpoint and resumed gives the uninterrupted run's
    probe and step series bit for bit.  The fluid is renumbered every 10 steps, before and after the checkpoint."""
    args = COARSE + ["--t-end", "0.5", "--precision", "f64", "--threads", "1", "--checkpoint-every", "25steps",
                     "--set", "numerics.sort_every=10", "--quiet"]
    full = tmp_path / "full"
    cli(*args, "--out", full)
    part = tmp_path / "part"
    p = subprocess.Popen(RUN + args + ["--out", str(part)], cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    t0 = time.time()
    while not (part / "checkpoint.npz").exists() and p.poll() is None and time.time() - t0 < 200:
        time.sleep(0.02)
    # killed as soon as the first checkpoint is there (it is written whole, then renamed): with 0.3 s to spare and
    # t_end 0.3 s, a run made faster (2026-12-22) had finished its summary by the time of the kill
    assert p.poll() is None, "the run finished before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait()
    # a killed run: its summary says so, and its probe file is readable up to the last flush
    s = json.loads((part / "summary.json").read_text())
    assert s["status"] == "running"
    killed = _series(part / "probes.h5")
    assert len(killed["time"]) >= 1
    cli("--resume", part, "--threads", "1", "--quiet")
    a, b = _series(full / "probes.h5"), _series(part / "probes.h5")
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    a, b = _series(full / "steps.h5"), _series(part / "steps.h5")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    s = json.loads((part / "summary.json").read_text())
    assert s["status"] == "ok" and s["steps"] == json.loads((full / "summary.json").read_text())["steps"]


def test_resume_needs_a_checkpoint(tmp_path, snap_run):
    out, _ = snap_run
    r = cli("--resume", out, check=False)
    assert r.returncode == 2 and "checkpoint.npz" in r.stderr and "Traceback" not in r.stderr


def test_failed_run_keeps_its_snapshots(tmp_path):
    """A run that blows its Courant limit stops with status failed and exit 1; the snapshots before it stay."""
    out = tmp_path / "fail"
    r = cli(*COARSE, "--t-end", 1.0, "--snapshots", 0.05, "--set", "numerics.adaptive_dt=false",
            "--set", "numerics.dt=0.004", "--set", "numerics.max_courant=0.2", "--out", out, "--quiet", check=False)
    assert r.returncode == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "Courant" in s["message"]
    frames = sorted((out / "snapshots").glob("*.h5"))
    assert frames and s["snapshots"] == len(frames)
    with h5py.File(frames[-1], "r") as h:
        assert np.all(np.isfinite(h["x"][...])) and h.attrs["time"] <= s["t"]


def test_step_time_stats_finds_the_slow_steps():
    """summary.json's step_time_ms: the first step (compilation) is left out, a step over 5x the median is counted
    with its step number (1-based, this session) and time.  Catches an off-by-one in the step numbers, the first
    step counted as slow, or the median taken over the slow steps' inflated mean."""
    from taichi_mps.simulation import step_time_stats
    w = [9000.0] + [20.0] * 98 + [1500.0] + [21.0] * 50 + [400.0]      # steps 1..151; 100 and 151 are slow
    st = step_time_stats(w)
    assert st["median"] == pytest.approx(20.0)
    assert st["max"] == 1500.0
    assert st["slow_steps"] == 2 and st["slow_steps_s"] == pytest.approx(1.9)
    assert st["slowest"] == [[100, 1500.0], [151, 400.0]]
    assert step_time_stats([5.0])["slow_steps"] == 0 and step_time_stats([])["median"] == 0.0
