"""The simulation driver: clock, stop criteria, probe schedule, summary.  Owns the output writers; the solver knows
nothing of them."""
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import Case
from .output import ProbeWriter, write_case, write_json_atomic
from .pressure import NeighbourOverflow
from .probes import ProbeSet
from .solver import MPSSolver, SimulationError

UNITS = {"pressure": "Pa", "wave_gauge": "m", "front": "m"}
STEP_FIELDS = ["dt", "cg_iterations", "cg_residual", "cg_converged", "max_speed", "courant"]
STEP_UNITS = {"dt": "s", "cg_residual": "relative", "max_speed": "m/s"}


@dataclass
class RunResult:
    status: str
    summary: dict
    run_dir: Path | None
    probes: dict = field(default_factory=dict)


def run_case(case: Case, run_dir: Path | None, arch: str = "cpu", progress=None, t_end: float | None = None,
             max_steps: int | None = None) -> RunResult:
    """Build the solver for ``case``, run it to ``t_end`` and write ``case.toml``, ``probes.h5``, ``summary.json``.

    ``run_dir=None`` keeps everything in memory (tests).  ``progress(t, t_end, info)`` is called after each step.
    """
    t_end = case.t_end if t_end is None else t_end
    wall0 = time.perf_counter()
    solver = MPSSolver(case, arch_is_gpu=(arch == "cuda"))
    probes = ProbeSet(solver, case.probes)
    writer = steps_writer = None
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_case(run_dir, case.resolved_raw())
        units = {p.name: UNITS[p.kind] for p in case.probes}
        units.update(ProbeSet.DIAGNOSTIC_UNITS)
        writer = ProbeWriter(run_dir / "probes.h5", probes.names + list(ProbeSet.DIAGNOSTICS), units)
        # every step: the PPE solve's iterations and relative residual, dt, max speed, Courant number
        steps_writer = ProbeWriter(run_dir / "steps.h5", STEP_FIELDS, STEP_UNITS, flush_every=500)
    names = probes.names + list(ProbeSet.DIAGNOSTICS)
    series = {n: [] for n in ["time"] + names}

    def record():
        vals = np.concatenate([probes.sample(), probes.diagnostics()])
        series["time"].append(solver.t)
        for n, v in zip(names, vals):
            series[n].append(float(v))
        if writer:
            writer.append(solver.t, vals)

    setup_s = time.perf_counter() - wall0
    status, message = "ok", ""
    cg_its, cg_res, dts = [], [], []
    cg_failed = 0
    max_courant = 0.0
    vmax = 0.0
    next_sample = 0.0
    loop0 = time.perf_counter()
    first_step_s = 0.0
    try:
        solver.grid.build(solver.state.x, solver.state.active)
        record()
        next_sample += case.probe_interval
        eps = 1e-9 * max(t_end, 1.0)
        while solver.t < t_end - eps:
            if max_steps is not None and solver.step_count >= max_steps:
                break
            dt = solver.choose_dt(vmax)
            # land on t_end without a sliver step: the PPE source scales as 1/dt and 1/dt^2 (eq. 8), so a tiny
            # last step would distort the final pressure; split what is left into equal steps instead
            left = t_end - solver.t
            dt = left / max(1, math.ceil(left / dt - 1e-9))
            if dt < 1e-12:
                raise SimulationError(f"time step collapsed to {dt:.3g} s at t = {solver.t:.6g} s")
            ts = time.perf_counter()
            info = solver.step(dt)
            if solver.step_count == 1:
                first_step_s = time.perf_counter() - ts
            vmax = info.max_speed
            max_courant = max(max_courant, info.courant)
            cg_its.append(info.cg.iterations)
            cg_res.append(info.cg.residual)
            dts.append(dt)
            cg_failed += 0 if info.cg.converged else 1
            if steps_writer:
                steps_writer.append(solver.t, [dt, info.cg.iterations, info.cg.residual, float(info.cg.converged),
                                               info.max_speed, info.courant])
            if solver.t >= next_sample - eps:
                record()
                while next_sample <= solver.t + eps:
                    next_sample += case.probe_interval
            if progress:
                progress(solver.t, t_end, info)
    except (SimulationError, NeighbourOverflow) as e:
        status, message = "failed", str(e)
    except KeyboardInterrupt:
        status, message = "interrupted", "interrupted by the user"
    finally:
        for w in (writer, steps_writer):
            if w:
                w.close()
    wall = time.perf_counter() - wall0
    loop = time.perf_counter() - loop0
    counts = solver.counts()
    summary = {
        "case": case.name, "dim": case.dim, "l0": case.l0, "precision": case.precision, "arch": arch,
        "host": platform.node(), "processor": platform.processor() or platform.machine(),
        "status": status, "message": message,
        "t": solver.t, "t_end": t_end, "steps": solver.step_count,
        "particles": counts, "excluded_particles": solver.excluded,
        "wall_time_s": wall, "setup_time_s": setup_s, "loop_time_s": loop, "first_step_s": first_step_s,
        "time_per_step_ms": 1e3 * loop / max(solver.step_count, 1),
        "time_per_step_ms_after_first": 1e3 * (loop - first_step_s) / max(solver.step_count - 1, 1),
        "phase_time_s": dict(solver.timer.totals),
        "cg_iterations_mean": float(np.mean(cg_its)) if cg_its else 0.0,
        "cg_iterations_max": int(np.max(cg_its)) if cg_its else 0,
        "cg_residual_max": float(np.nanmax(cg_res)) if cg_res else 0.0,
        "cg_unconverged": cg_failed, "cg_tol": case.cg_tol,
        "dt_min": float(np.min(dts)) if dts else 0.0, "dt_max": float(np.max(dts)) if dts else 0.0,
        "max_courant": max_courant,
        "n0": solver.n0, "lambda0": solver.lat_lap.lambda0,
    }
    if run_dir is not None:
        write_json_atomic(run_dir / "summary.json", summary)
    return RunResult(status=status, summary=summary, run_dir=run_dir,
                     probes={k: np.asarray(v) for k, v in series.items()})
