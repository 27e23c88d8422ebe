"""Overlay the wall pressure P1 of several 2-D dam-break runs (e.g. several resolutions) on Buchner's experiment and
Marrone et al.'s delta-SPH, the figure docs/img/dambreak2d-P1-l0.png of the README. A run cut off before the
plateau window ends is drawn but its plateau is marked as partial.

    python scripts/p1_vs_l0.py RUN_DIR [RUN_DIR ...] --out PNG     (after pip install -e .)
"""
import argparse
import math
from pathlib import Path

from taichi_mps import analysis as an
from taichi_mps.config import load_case
from taichi_mps.plotting import _plt, draw_p1_references


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    H = an.H_BUCHNER
    for run in args.runs:
        case = load_case(str(run / "case.toml"))
        probes = an.read_probes(run)
        m = an.metrics_for(case, probes)["P1_vs_buchner2002"]
        ts = probes["time"] * math.sqrt(case.gravity / H)
        partial = "" if ts[-1] >= an.PLATEAU_WINDOW[1] else f" (to t* {ts[-1]:.1f})"
        ax.plot(ts, probes["P1"] / (case.density * case.gravity * H), lw=0.9,
                label=f"this code, l0 = {case.l0:g} m: arrival {100 * m['arrival_rel_error']:+.0f} %, "
                      f"plateau {100 * m['plateau_rel_error']:+.0f} %{partial}")
    draw_p1_references(ax)
    ax.set_xlim(0, 7.0)
    ax.set_title("2-D dam break, P1 (x = 3.22 m, z = 0.16 m) against Buchner 2002", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
