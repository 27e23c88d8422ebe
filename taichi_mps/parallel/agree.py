"""Do N ranks give the answers of one process?  ``mpirun -n N python -m taichi_mps.parallel.agree CASE [options]``

Runs the case on the N ranks (in memory), then once more on rank 0 alone as a plain one-process run, both in f64 with
the Jacobi preconditioner (the one preconditioner that is the same on N ranks as on one; ``--preconditioner``
picks another), and writes to ``--out`` (JSON): per probe the largest
difference between the two histories, absolute and relative to the probe's largest magnitude, the CG iterations'
largest difference per step, and the step counts.

The two runs differ only in the order of their sums (a rank sums its own rows; the halo copies' values are recomputed
from the same numbers in another order), so in f64 they agree to round-off times the flow's amplification of it.
The one process keeps the scene's particle order (``numerics.sort_every = 0``; the ranks never renumber), so the
end states are compared particle by particle too (``state``: positions in l0, velocities and pressures relative to
their largest magnitudes): a probe averages over many particles, a halo a reach too thin shows in a few of them.
"""
import argparse
import json
import sys

import numpy as np


def compare(ref: dict, other: dict, what: str) -> dict:
    """Per probe: the largest difference of two runs' histories (sampled at the same times), absolute and relative
    to the reference's largest magnitude, and the first sample time where it exceeds 1e-9 of that magnitude."""
    out = {}
    for k, a in ref.items():
        b = other.get(k)
        if b is None or len(b) != len(a):
            out[k] = {"error": f"{len(a)} samples on one process, {None if b is None else len(b)} on {what}"}
            continue
        scale = float(np.max(np.abs(a))) if len(a) else 0.0
        dif = np.abs(a - b)
        d = float(np.max(dif)) if len(a) else 0.0
        big = np.nonzero(dif > 1e-9 * scale)[0]
        out[k] = {"max_abs_diff": d, "scale": scale, "rel": d / scale if scale > 0 else d,
                  "first_sample_above_1e-9": int(big[0]) if len(big) else None}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_mps.parallel.agree")
    ap.add_argument("case")
    ap.add_argument("--dim", type=int)
    ap.add_argument("--l0", type=float)
    ap.add_argument("--t-end", type=float, required=True)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", required=True)
    ap.add_argument("--balance-every", type=int, default=50)
    ap.add_argument("--headroom", type=float,
                    help="slots per kind = the largest zone's count x this (and no slack): 1.0 makes the ranks regrow "
                         "their slots as soon as a zone gains a particle")
    ap.add_argument("--preconditioner", default="jacobi", choices=["jacobi", "multigrid", "additive"],
                    help="on both sides (jacobi: the same iteration on N ranks as on one; the multigrids act per "
                         "rank block across ranks)")
    ap.add_argument("--run-dir", help="the N-rank run writes its run folder here (summary, probes, snapshots)")
    ap.add_argument("--snapshots", type=float, help="with --run-dir: snapshot interval (s)")
    ap.add_argument("--reorder", action="store_true",
                    help="also run the one process with its fluid renumbered every step (numerics.sort_every = 1): "
                         "a pure change of summation order, the solver's own sensitivity to round-off")
    args = ap.parse_args(argv)

    from ..config import load_case
    from .comm import SerialComm, world
    comm = world()
    sets = list(args.set) + ['numerics.precision="f64"', f'numerics.preconditioner="{args.preconditioner}"',
                             f"numerics.t_end={args.t_end!r}", "numerics.sort_every=0"]
    if args.l0:
        sets.append(f"numerics.l0={args.l0!r}")
    if args.snapshots:
        sets.append(f"output.snapshot_interval={args.snapshots!r}")
    case = load_case(args.case, dim=args.dim, overrides=sets)
    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.ERROR, cpu_max_num_threads=1)
    from ..simulation import Simulation
    from pathlib import Path
    from . import rank as rank_mod
    rank_mod.BALANCE_EVERY = args.balance_every
    if args.headroom:
        rank_mod.HEADROOM, rank_mod.SLACK = args.headroom, 0
    run_dir = Path(args.run_dir) if args.run_dir else None
    sim = Simulation(case, run_dir, log=lambda *a: None, comm=comm)
    many = sim.run()
    extra = sim.solver.summary_extra() if comm.size > 1 else {}
    rejected_many = int(sim.solver.steps_rejected)
    its_many = np.asarray(sim.steplog.cg_its)
    names = ("x", "v", "p", "active")
    end_many = sim.solver.gather_arrays(names) if comm.size > 1 else None
    if comm.rank != 0:
        return 0
    one_sim = Simulation(case, None, log=lambda *a: None, comm=SerialComm())
    one = one_sim.run()
    if end_many is None:                 # one rank: its solver is a plain one
        end_many = {n: sim.solver.state.field(n).to_numpy() for n in names}
    end_one = {n: one_sim.solver.state.field(n).to_numpy() for n in names}
    its_one = np.asarray(one_sim.steplog.cg_its)
    out = {"ranks": comm.size, "case": case.name, "dim": case.dim, "l0": case.l0, "t_end": case.t_end,
           "status": [many.status, one.status], "steps": [int(len(its_many)), int(len(its_one))],
           "parallel": extra, "probes": {},
           # steps taken again (numerics.reject_courant): every rank must take the one process's decisions
           "steps_rejected": [rejected_many, int(one_sim.solver.steps_rejected)]}
    n = min(len(its_many), len(its_one))
    out["cg_iterations_max_diff"] = int(np.max(np.abs(its_many[:n] - its_one[:n]))) if n else 0
    out["cg_iterations_mean"] = [float(np.mean(its_many)) if len(its_many) else 0.0,
                                 float(np.mean(its_one)) if len(its_one) else 0.0]
    out["probes"] = compare(one.probes, many.probes, f"{comm.size} ranks")
    both = (end_one["active"] == 1) & (end_many["active"] == 1)
    out["state"] = {"excluded_differ": int(np.count_nonzero(end_one["active"] != end_many["active"])),
                    "x_max_diff_l0": float(np.max(np.abs(end_one["x"][both] - end_many["x"][both])) / case.l0)}
    for n in ("v", "p"):
        a, b = end_one[n][both], end_many[n][both]
        scale = float(np.max(np.abs(a))) or 1.0
        out["state"][f"{n}_max_diff_rel"] = float(np.max(np.abs(a - b))) / scale
    if "front" in one.probes and case.probes:        # the sample at which the front reaches the far wall
        L = case.tank[0] - case.l0
        out["arrival_samples"] = [int(np.argmax(np.asarray(r.probes["front"]) >= L)) for r in (many, one)]
    if args.reorder:
        from dataclasses import replace
        re_sim = Simulation(replace(case, sort_every=1), None, log=lambda *a: None, comm=SerialComm())
        re_run = re_sim.run()
        its_re = np.asarray(re_sim.steplog.cg_its)
        out["reorder"] = {"status": re_run.status, "steps": int(len(its_re)),
                          "probes": compare(one.probes, re_run.probes, "the renumbered run")}
        m = min(len(its_re), len(its_one))
        out["reorder"]["cg_iterations_max_diff"] = int(np.max(np.abs(its_re[:m] - its_one[:m]))) if m else 0
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
