"""The study subcommand end to end: a grid of settings, each a run folder, the tables, the Pareto plot, and resume
(a second call runs nothing)."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def study(*args):
    return subprocess.run([sys.executable, "-m", "taichi_mps", "study", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)


@pytest.mark.slow
def test_study_grid_tables_and_resume(tmp_path):
    out = tmp_path / "st"
    args = ["martin_moyce", "--vary", "l0=0.04,0.02", "--vary", "cg_tol=1e-4,1e-6", "--t-end", "0.1",
            "--threads", "1", "--workers", "2", "--out", out]
    r = study(*args)
    assert r.returncode == 0, r.stdout + r.stderr
    runs = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert runs == ["l0_0.02-cg_tol_0.0001", "l0_0.02-cg_tol_1e-06", "l0_0.04-cg_tol_0.0001", "l0_0.04-cg_tol_1e-06"]
    for d in runs:
        s = json.loads((out / d / "summary.json").read_text())
        assert s["status"] == "ok"
        assert s["l0"] == (0.02 if d.startswith("l0_0.02") else 0.04)
        assert s["cg_tol"] == (1e-4 if "0.0001" in d else 1e-6)
    rows = list(csv.DictReader(open(out / "study.csv")))
    assert len(rows) == 4
    for row in rows:
        assert float(row["s_per_sim_s"]) > 0 and float(row["particles"]) > 0
        assert 0 <= float(row["error"]) < 1                     # the front against Martin & Moyce
    data = json.loads((out / "study.json").read_text())
    fin = [r for r in data["runs"] if r.get("finest")]
    assert len(fin) == 1 and fin[0]["l0"] == 0.02 and fin[0]["cg_tol"] == 1e-6
    assert (out / "pareto.png").stat().st_size > 10_000 and "efficient front" in (out / "study.md").read_text()
    # resume: everything is done, nothing runs again
    before = (out / runs[0] / "summary.json").stat().st_mtime
    r = study(*args)
    assert r.returncode == 0 and "4 already done, running 0" in r.stdout
    assert (out / runs[0] / "summary.json").stat().st_mtime == before
    # batch-scheduler form: one command line per run
    r = study(*args, "--commands")
    lines = [l for l in r.stdout.splitlines() if "taichi_mps martin_moyce" in l]
    assert len(lines) == 4 and all("--out" in l for l in lines)
