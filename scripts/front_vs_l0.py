"""Overlay the column-collapse front Z(T) of several martin_moyce runs (e.g. three resolutions) on Martin & Moyce's
experiment and Koshizuka & Oka's MPS result, the figure docs/img/martin_moyce-front-l0.png of the README.

    python scripts/front_vs_l0.py RUN_DIR [RUN_DIR ...] --out PNG     (after pip install -e ., and `plot RUN_DIR` for each)
"""
import argparse
import json
import math
from pathlib import Path

import h5py

from taichi_mps import analysis as an
from taichi_mps.config import tomllib      # tomllib, or tomli before Python 3.11
from taichi_mps.plotting import _plt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    Tr, Zr = an.martin_moyce()
    ax.plot(Tr, Zr, "ko", ms=5, label="Martin & Moyce 1952 (re-plotted by Koshizuka & Oka)")
    for (lab, (Ts, Zs)), mk in zip(an.martin_moyce_by_size().items(), ("^", "v")):
        ax.plot(Ts, Zs, mk, color="0.45", ms=5, label=f"Martin & Moyce, {lab.replace('a_', 'a = ')}")
    Tk, Zk = an.koshizuka_oka_mps()
    ax.plot(Tk, Zk, "k--", lw=1, label="Koshizuka & Oka 1996, MPS")
    for run in args.runs:
        summary = json.loads((run / "summary.json").read_text())
        metrics = json.loads((run / "metrics.json").read_text())["front_vs_martin_moyce"]   # from `plot RUN_DIR`
        resolved = tomllib.loads((run / "case.toml").read_text())
        block, g = resolved["geometry"]["fluid"][0], resolved["physics"]["gravity"]
        a = block["max"][0] - block["min"][0]                    # the column's width
        with h5py.File(run / "probes.h5") as f:
            t, x = f["time"][:], f["front"][:]
        l0 = float(summary["l0"])
        ax.plot(t * math.sqrt(2 * g / a), x / a, lw=1.4,
                label=f"this code, l0 = a/{round(a / l0)}: {100 * metrics['front_mean_rel_error_vs_experiment']:.1f} %"
                      f" vs exp., {100 * metrics['front_mean_rel_error_vs_koshizuka_oka_mps']:.1f} % vs K&O MPS")
    ax.axvspan(*an.FRONT_WINDOW, color="0.93", zorder=0)
    ax.set_xlim(0, 3.0)
    ax.set_ylim(1, 4)
    ax.set_xlabel("T = t sqrt(2g/a)")
    ax.set_ylabel("Z = x_front / a")
    ax.set_title("column collapse, n² = 2: water front (shaded: the window of the error)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
