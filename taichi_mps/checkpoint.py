"""Checkpoint and resume: the full solver state in one ``checkpoint.npz``, written atomically (temporary file, then
rename), so a run killed while writing keeps the previous checkpoint.

Saved: every particle field of the state registry (positions, velocities, explicit acceleration, pressure -- the
CG's warm start --, PND, kind, surface and active flags), the optional fields a case allocated (minimum neighbour
pressure, last pressure acceleration for the extrapolated surface, the tank's reference positions), the excluded
count, the clock (t, step), the driver's schedule (next probe / snapshot / frame / checkpoint times, last max speed,
which sets the next dt) and the number of frames written.  The tank-motion phase is a function of t, so t restores it.
"""
import os
from pathlib import Path

import numpy as np

NAME = "checkpoint.npz"


def state_arrays(solver) -> dict:
    s = solver.state
    out = {name: f.to_numpy() for name, f, _ in s.per_particle_fields()}
    if solver.x0 is not None:
        out["x0"] = solver.x0.to_numpy()
    return out


def save(run_dir: Path, solver, driver: dict) -> Path:
    path = Path(run_dir) / NAME
    tmp = Path(run_dir) / (NAME + ".tmp.npz")
    # a multi-rank run gathers the whole scene on rank 0 (the others write nothing): a checkpoint is the same file
    # whatever the number of ranks, and resumes on any number
    arrays = solver.checkpoint_arrays() if hasattr(solver, "checkpoint_arrays") else state_arrays(solver)
    if arrays is None:
        return None
    meta = dict(driver, t=solver.t, step=solver.step_count, excluded=solver.excluded, N=solver.N,
                dim=solver.dim, precision=solver.case.precision, last_vmax=solver.last_vmax,
                last_amax=solver.last_amax, last_rel_speed=solver.last_rel_speed)
    with open(tmp, "wb") as f:
        np.savez(f, **arrays, **{f"meta_{k}": np.asarray(v) for k, v in meta.items()})
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load(run_dir: Path) -> tuple[dict, dict]:
    """(arrays, meta) of a run folder's checkpoint."""
    path = Path(run_dir) / NAME
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("meta_")}
        meta = {k[5:]: z[k].item() for k in z.files if k.startswith("meta_")}
    return arrays, meta


def restore(solver, arrays: dict, meta: dict):
    """Put a checkpoint back into a solver built from the same case."""
    from .config import CaseError
    if hasattr(solver, "restore"):              # a multi-rank run's ranks (taichi_mps/parallel/rank.py)
        return solver.restore(arrays, meta)
    if meta["N"] != solver.N or meta["dim"] != solver.dim or meta["precision"] != solver.case.precision:
        raise CaseError(f"checkpoint does not match the case: {meta['N']} particles, {meta['dim']}-D, "
                        f"{meta['precision']} vs {solver.N}, {solver.dim}-D, {solver.case.precision}")
    if "kind" in arrays and not np.array_equal(arrays["kind"], solver.state.kind_np):
        raise CaseError("checkpoint does not match the case: its particles are in another order (written by an "
                        "older taichi_mps?); start the run again")
    s = solver.state
    for name, f, _ in s.per_particle_fields():
        f.from_numpy(arrays[name])
    if solver.x0 is not None:
        solver.x0.from_numpy(arrays["x0"])
    solver.t = float(meta["t"])
    solver.step_count = int(meta["step"])
    solver.grid.n_excluded[None] = int(meta["excluded"])
    # what the next step's dt and shifting depend on (checkpoints before these keys resume with 0)
    solver.last_vmax = float(meta.get("last_vmax", 0.0))
    solver.last_amax = float(meta.get("last_amax", 0.0))
    solver.last_rel_speed = float(meta.get("last_rel_speed", 0.0))
