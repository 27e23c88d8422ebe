"""Strong and weak scaling of a multi-rank run: ``python -m taichi_mps.parallel.scaling CASE --ranks 1,2,4 ...``

Each point is a separate ``mpirun -n R python -m taichi_mps CASE --max-steps N`` run, read back from its
``summary.json``: ms per step after the first (compilation) step, wall seconds per simulated second at that rate, CG
iterations, the ranks' load imbalance and their time in the exchanges.

* strong: the same case (``--l0``) on every rank count; speed-up = t(1) / t(R), efficiency = speed-up / R.
* weak (``--weak``): the particle count grows with R: l0(R) = l0 / R^(1/D), efficiency = t(1) / t(R).

Writes a JSON list to ``--out`` and prints a table.  ``--arch cuda`` puts one GPU per rank (local rank).

``--memory`` runs nothing: it lays the scene out on each rank count as a run would start (``rank.start_plan``) and
prices each rank's slots with the bytes per particle of each kind that the solver's fields take (``kind_bytes``,
measured on small solvers of this case), against one process holding the whole scene: field bytes per rank and
per owned particle, and their ratio to the one process's bytes per particle.
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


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


def kind_bytes(case) -> tuple:
    """(bytes per fluid, wall and ghost particle, bytes that do not grow with the particles) of the solver's Taichi
    fields for ``case``: four small solvers of the case's scene whose particle counts differ in one kind each
    (every field is sized by a count of particles of some kinds, or by the domain's grid: the last figure, which
    a rank pays for its grid's box only).  Taichi must be on."""
    from dataclasses import replace

    from ..geometry import FLUID, GHOST, WALL, build_particles, ParticleSet
    from ..memory import solver_bytes
    from ..solver import MPSSolver
    # the bytes per particle do not depend on l0 (the rows' slots do not), the grid's do: the first measured at a
    # coarse l0 (small grids), the grid's on one small solver at the case's l0
    coarse = replace(case, l0=max(case.l0, 0.02 if case.dim == 3 else 0.005))
    g = build_particles(coarse)
    lo, hi = np.asarray(g.domain_lo, float), np.asarray(g.domain_hi, float)
    base = np.array([4000, 2000, 2000])

    def size(c, counts):
        kind = np.concatenate([np.full(n, k, np.int32) for k, n in zip((FLUID, WALL, GHOST), counts)])
        xs = np.tile(0.5 * (lo + hi), (len(kind), 1))
        return solver_bytes(MPSSolver(c, particles=ParticleSet(x=xs, kind=kind, domain_lo=g.domain_lo,
                                                               domain_hi=g.domain_hi), dist=_NoRanks(lo)))
    b0 = size(coarse, base)
    per = []
    for k in range(3):
        c = base.copy()
        c[k] *= 2
        per.append((size(coarse, c) - b0) / base[k])
    if coarse.l0 != case.l0:
        b0 = size(case, base)
    return per[0], per[1], per[2], b0 - float(np.dot(per, base))


class _NoRanks:
    """A stand-in ``dist`` for ``kind_bytes``: the fields a rank's local solver allocates (its owned mask),
    nothing run."""
    comm = None

    def __init__(self, origin):
        self.origin = origin

    def local_staircase(self):
        return None


def memory_table(case, ranks) -> list:
    """The field bytes of each rank of a run of ``case`` on each count in ``ranks`` as it starts (see the module's
    doc): per rank count the largest rank's bytes, its bytes per owned particle and that over the one process's."""
    from ..geometry import build_particles
    from .rank import start_plan
    bf, bw, bg, b0 = kind_bytes(case)
    per = np.array([bf, bw, bg])
    g = build_particles(case)
    n_kind = np.bincount(g.kind, minlength=3)[:3]
    # one process has no owned mask (the small solvers, built as a rank's, have one: an i32 per particle)
    one = float(np.dot(per, n_kind) + b0) / len(g.kind) - 4.0
    rows = []
    for r in ranks:
        plan = start_plan(case, g, r)
        caps = np.array(plan["caps"], np.float64)
        owned = plan["owned"].sum(axis=1)
        cols = np.array([c1 - c0 for c0, c1 in plan["boxes"]], np.float64)
        # the grid's bytes go with its columns (to the rounding of the multigrid's coarse levels)
        bytes_r = caps @ per + b0 * cols / plan["dec"].ncell
        per_owned = bytes_r / np.maximum(owned, 1)
        rows.append({"ranks": r, "particles": int(len(g.kind)), "bytes_per_particle_one_process": one,
                     "rank_bytes_max": float(bytes_r.max()), "held_max": [int(v) for v in plan["held"].max(axis=0)],
                     "bytes_per_owned_max": float(per_owned.max()),
                     # the most slots a rank holds, over its share of the scene N / ranks
                     "slots_over_share_max": float(caps.sum(axis=1).max() / (len(g.kind) / r)),
                     "ratio_to_one_process": float(per_owned.max() / one),
                     "halo_width_l0": plan["halo"] / case.l0})
    return rows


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
    ap.add_argument("--memory", action="store_true",
                    help="run nothing: each rank's field bytes as the layout starts, against one process")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    ranks = [int(r) for r in args.ranks.split(",")]
    from ..config import load_case
    dim = args.dim or load_case(args.case).dim
    if args.memory:
        import taichi as ti
        ti.init(arch=ti.cpu, log_level=ti.ERROR)
        sets = list(args.set) + [f"numerics.l0={args.l0!r}"]
        case = load_case(args.case, dim=args.dim, overrides=sets)
        rows = memory_table(case, ranks)
        Path(args.out).write_text(json.dumps(rows, indent=1))
        print(f"memory per rank as the layout starts, {args.case} {dim}-D, l0 = {args.l0:g} "
              f"({rows[0]['particles']} particles, halo {rows[0]['halo_width_l0']:.1f} l0):")
        print(" ranks   largest rank MB   bytes/owned particle   x one process   slots / (N/ranks)")
        for row in rows:
            print(f" {row['ranks']:5d} {row['rank_bytes_max'] / 1e6:17.1f} {row['bytes_per_owned_max']:22.0f} "
                  f"{row['ratio_to_one_process']:15.2f} {row['slots_over_share_max']:19.2f}")
        return 0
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
