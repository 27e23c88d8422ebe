"""Strong and weak scaling of a multi-rank run: ``python -m taichi_mps.parallel.scaling CASE --ranks 1,2,4 ...``

Each point is a separate ``mpirun -n R python -m taichi_mps CASE --max-steps N`` run, read back from its
``summary.json``: ms per step after the first (compilation) step, wall seconds per simulated second at that rate, CG
iterations, the ranks' load imbalance and their time in the exchanges.

* strong: the same case (``--l0``) on every rank count; speed-up = t(1) / t(R), efficiency = speed-up / R.
* weak (``--weak``): the particle count grows with R: l0(R) = l0 / R^(1/D), efficiency = t(1) / t(R).

Writes a JSON list to ``--out`` and prints a table.  ``--arch cuda`` puts one GPU per rank (local rank).
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def run_point(case, ranks, l0, steps, arch, dim, sets, mpirun, workdir):
    out = Path(workdir) / f"r{ranks}-l0_{l0:g}"
    cmd = [mpirun, "-n", str(ranks), sys.executable, "-m", "taichi_mps", case, "--arch", arch, "--l0", str(l0),
           "--quiet", "--out", str(out), "--overwrite"]
    if dim:
        cmd += ["--dim", str(dim)]
    for s in sets:
        cmd += ["--set", s]
    r = subprocess.run(cmd + ["--max-steps", str(steps)], capture_output=True, text=True)
    if r.returncode != 0 and not (out / "summary.json").exists():
        raise SystemExit(f"scaling: {' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    s = json.loads((out / "summary.json").read_text())
    sim_s = s["t"]
    return {"ranks": ranks, "l0": l0, "particles": s["particles"]["total"], "fluid": s["particles"]["fluid"],
            "steps": s["steps"], "ms_per_step": s["time_per_step_ms_after_first"],
            # the steps after the first (its JIT compilation left out), per simulated second
            "wall_s_per_sim_s": (s["time_per_step_ms_after_first"] * 1e-3 * s["steps"] / sim_s) if sim_s > 0 else None,
            "t": sim_s,
            "cg_iterations_mean": s["cg_iterations_mean"],
            "imbalance_max": s.get("parallel", {}).get("imbalance_max", 1.0),
            "exchange_s": s.get("parallel", {}).get("exchange_s"), "loop_s": s["loop_time_s"],
            "field_bytes_per_rank": s["field_bytes"], "status": s["status"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_mps.parallel.scaling")
    ap.add_argument("case")
    ap.add_argument("--ranks", default="1,2")
    ap.add_argument("--l0", type=float, required=True)
    ap.add_argument("--dim", type=int)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--weak", action="store_true")
    ap.add_argument("--set", action="append", default=[])
    here = Path(sys.executable).parent / "mpirun"       # the launcher of the venv's mpich, else the PATH's
    ap.add_argument("--mpirun", default=str(here) if here.exists() else "mpirun")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    ranks = [int(r) for r in args.ranks.split(",")]
    from ..config import load_case
    dim = args.dim or load_case(args.case).dim
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for r in ranks:
            l0 = args.l0 / r ** (1.0 / dim) if args.weak else args.l0
            rows.append(run_point(args.case, r, l0, args.steps, args.arch, args.dim, args.set, args.mpirun, work))
    t1 = rows[0]["ms_per_step"]
    for row in rows:
        sp = t1 / row["ms_per_step"] if row["ms_per_step"] > 0 else 0.0
        row["speedup"] = sp
        row["efficiency"] = sp if args.weak else sp / row["ranks"] * rows[0]["ranks"]
    Path(args.out).write_text(json.dumps(rows, indent=1))
    kind = "weak" if args.weak else "strong"
    print(f"{kind} scaling, {args.case}, {args.arch}:")
    print(" ranks   particles   ms/step   wall s/sim s   CG it   imbalance   efficiency")
    for row in rows:
        print(f" {row['ranks']:5d} {row['particles']:11d} {row['ms_per_step']:9.1f} {row['wall_s_per_sim_s'] or 0:14.1f} "
              f"{row['cg_iterations_mean']:7.1f} {row['imbalance_max']:11.3f} {row['efficiency']:12.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
