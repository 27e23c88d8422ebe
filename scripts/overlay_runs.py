"""Overlay several runs of one case (e.g. three resolutions) on the case's references: the README's figures
docs/img/martin_moyce-front-l0.png (``front``: martin_moyce runs against Martin & Moyce and Koshizuka & Oka's MPS) and
docs/img/dambreak2d-P1-l0.png (``P1``: 2-D dambreak runs against Buchner and Marrone et al.'s delta-SPH).

    python scripts/overlay_runs.py {front,P1} RUN_DIR [RUN_DIR ...] --out PNG     (after pip install -e .)
"""
import argparse
from pathlib import Path

from taichi_mps.plotting import overlay_runs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("kind", choices=("front", "P1"))
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    print(f"wrote {overlay_runs(args.runs, args.out, args.kind)}")


if __name__ == "__main__":
    main()
