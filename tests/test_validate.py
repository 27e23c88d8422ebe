"""``python -m taichi_mps validate`` runs checks, writes the report and exits non-zero on a miss."""
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_mps import validate

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "taichi_mps", "validate", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


@pytest.mark.slow
def test_validate_runs_a_check_and_writes_the_report(tmp_path):
    """The column collapse's quick form (a/20): its two front goals pass (measured 8.2 % raw, 1.6 % after the
    shift), and the report names the date, the commit and the machine."""
    r = _cli("--only", "martin-moyce-2d", "--arch", "cpu", "--out", str(tmp_path / "v"), cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    md = (tmp_path / "v" / "validation.md").read_text()
    assert "commit" in md and "martin-moyce-2d: front Z(T)" in md and "| pass |" in md
    assert (tmp_path / "v" / "validation.html").exists()
    assert (tmp_path / "v" / "martin-moyce-2d" / "metrics.json").exists()


@pytest.mark.slow
def test_a_missed_goal_fails_the_command(tmp_path, monkeypatch):
    """A goal that the run cannot meet makes the exit status 1 and the report say miss.  (Slow tier: it runs the
    column collapse's quick check, 30 s on the 2-core CI machine.)"""
    from taichi_mps import commands
    c = validate.GOALS["martin-moyce-2d"]
    monkeypatch.setattr(c, "goals", lambda m, p: [("impossible", "1", "0", False)])
    code = commands.validate(["--only", "martin-moyce-2d", "--arch", "cpu", "--out", str(tmp_path / "v")])
    assert code == 1
    assert "**miss**" in (tmp_path / "v" / "validation.md").read_text()


def test_unknown_check_is_a_one_line_error(tmp_path):
    r = _cli("--only", "nope", "--out", str(tmp_path / "v"), cwd=ROOT)
    assert r.returncode == 2 and "unknown check 'nope'" in r.stderr and r.stderr.count("\n") == 1
