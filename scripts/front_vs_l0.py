"""Overlay the column-collapse front Z(T) of several martin_moyce runs (e.g. three resolutions) on Martin & Moyce's
experiment and Koshizuka & Oka's MPS result, the figure docs/img/martin_moyce-front-l0.png of the README.

    python scripts/front_vs_l0.py RUN_DIR [RUN_DIR ...] --out PNG     (after pip install -e .)
"""
import argparse
import math
from pathlib import Path

from taichi_mps import analysis as an
from taichi_mps.config import load_case
from taichi_mps.plotting import _plt, draw_front_references


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for run in args.runs:
        case = load_case(str(run / "case.toml"))
        probes = an.read_probes(run)
        m = an.metrics_for(case, probes)["front_vs_martin_moyce"]
        a = an.column_width(case)
        ax.plot(probes["time"] * math.sqrt(2 * case.gravity / a), probes["front"] / a, lw=1.4,
                label=f"this code, l0 = a/{round(a / case.l0)}: {100 * m['front_mean_rel_error_vs_experiment']:.1f} %"
                      f" vs exp., {100 * m['front_mean_rel_error_vs_koshizuka_oka_mps']:.1f} % vs K&O MPS")
    draw_front_references(ax)
    ax.set_title("column collapse, n² = 2: water front", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
