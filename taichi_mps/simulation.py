"""The simulation driver: clock, stop criteria, schedules (probes, snapshots, frames, checkpoints), resume, summary.
Owns the output writers and the renderer; the solver knows nothing of them.

Crash safety: ``summary.json`` says ``"status": "running"`` from the first step until the run ends, so a killed run
is recognisable; probes are flushed every 50 samples, steps every 500, snapshots and checkpoints are whole files
renamed into place.  A run that fails numerically stops with ``"status": "failed"`` and its message, keeping every
snapshot and checkpoint written before the failure (the last good state).
"""
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import checkpoint as ckpt
from .arch import provenance
from .config import Case
from .memory import solver_bytes
from .output import ProbeWriter, SnapshotWriter, pad3, write_case, write_json_atomic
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


@dataclass
class StepLog:
    """What the run records of every step (also in ``steps.h5``), and the clock the summary reports."""
    wall0: float = 0.0                 # perf_counter at the start of run_case
    setup_s: float = 0.0               # building the solver and the outputs
    loop0: float = 0.0                 # perf_counter when the time loop began
    first_step_s: float = 0.0          # the first step (JIT compilation included)
    steps: int = 0                     # steps of this session (a resumed run counts from the checkpoint)
    cg_its: list = field(default_factory=list)
    cg_res: list = field(default_factory=list)
    cg_conv: list = field(default_factory=list)
    dts: list = field(default_factory=list)
    courants: list = field(default_factory=list)

    def add(self, dt, info):
        self.cg_its.append(info.cg.iterations)
        self.cg_res.append(info.cg.residual)
        self.cg_conv.append(float(info.cg.converged))
        self.courants.append(info.courant)
        self.dts.append(dt)


def parse_every(text) -> tuple[str, float]:
    """``--checkpoint-every``: ``0.1`` (simulated seconds) or ``200steps`` -> ("time", 0.1) / ("steps", 200)."""
    from .config import CaseError
    s = str(text).strip().lower()
    try:
        if s.endswith("steps"):
            n = int(s[:-5])
            if n >= 1:
                return "steps", n
        else:
            v = float(s)
            if v > 0 and math.isfinite(v):
                return "time", v
    except ValueError:
        pass
    raise CaseError(f"--checkpoint-every {text!r}: give simulated seconds (e.g. 0.1) or a step count (e.g. 200steps)")


def run_case(case: Case, run_dir: Path | None, arch: str = "cpu", progress=None, t_end: float | None = None,
             max_steps: int | None = None, render: bool = False, checkpoint_every=None, resume: bool = False,
             log=print) -> RunResult:
    """Build the solver for ``case``, run it to ``t_end`` and write the run folder (see README "Outputs").

    ``run_dir=None`` keeps everything in memory (tests).  ``progress(t, t_end, info)`` is called after each step.
    ``render``: PNG frames in ``frames/``.  ``checkpoint_every``: ("time", s) or ("steps", n).  ``resume``: continue
    from ``run_dir/checkpoint.npz``, truncating every output after the checkpoint's time first.
    """
    t_end = case.t_end if t_end is None else t_end
    steplog = StepLog(wall0=time.perf_counter())
    solver = MPSSolver(case, arch_is_gpu=(arch == "cuda"))
    probes = ProbeSet(solver, case.probes)
    names = probes.names + list(ProbeSet.DIAGNOSTICS)
    drv = {"next_sample": 0.0, "next_snapshot": 0.0, "next_frame": 0.0, "next_checkpoint": 0.0, "vmax": 0.0,
           "frames": 0}
    t_ck = None
    if resume:
        arrays, meta = ckpt.load(run_dir)
        ckpt.restore(solver, arrays, meta)
        for k in drv:
            if k in meta:
                drv[k] = type(drv[k])(meta[k])
        t_ck = solver.t
    writer = steps_writer = snaps = None
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not resume:
            write_case(run_dir, case.resolved_raw())
        units = {p.name: UNITS[p.kind] for p in case.probes}
        units.update(ProbeSet.DIAGNOSTIC_UNITS)
        writer = ProbeWriter(run_dir / "probes.h5", names, units, resume_until=t_ck)
        # every step: the PPE solve's iterations and relative residual, dt, max speed, Courant number
        steps_writer = ProbeWriter(run_dir / "steps.h5", STEP_FIELDS, STEP_UNITS, flush_every=500, resume_until=t_ck)
        if case.snapshot_interval > 0:
            snaps = SnapshotWriter(run_dir, solver.state.kind_np, case.snapshot_fields, case.snapshot_kinds,
                                   case.snapshot_format, case.snapshot_precision, keep_until=t_ck)
    series = {n: [] for n in ["time"] + names}
    frame_interval = case.render["interval"] or case.snapshot_interval or t_end / 50
    renderer = None
    render_note = ""
    if render and run_dir is not None:
        from .render import FrameRenderer, RenderUnavailable
        try:
            renderer = FrameRenderer(case, solver.N)
            (run_dir / "frames").mkdir(exist_ok=True)
            for p in (run_dir / "frames").glob("*.png"):   # resume: frames after the checkpoint go
                if int(p.stem) >= drv["frames"]:
                    p.unlink()
        except RenderUnavailable as e:
            render_note = str(e)
            log(render_note)

    def arrays_now():
        s = solver.state
        out = {"x": s.x.to_numpy(), "v": s.v.to_numpy(), "p": s.p.to_numpy(), "n": s.n.to_numpy(),
               "kind": solver.state.kind_np, "surface": s.surface.to_numpy(), "active": s.active.to_numpy()}
        return out

    def record():
        vals = np.concatenate([probes.sample(), probes.diagnostics()])
        series["time"].append(solver.t)
        for n, v in zip(names, vals):
            series[n].append(float(v))
        if writer:
            writer.append(solver.t, vals)

    def outputs(eps, force=False):
        """Probe sample, snapshot and frame when their schedule falls due."""
        if solver.t >= drv["next_sample"] - eps or force:
            record()
            while drv["next_sample"] <= solver.t + eps:
                drv["next_sample"] += case.probe_interval
        want_snap = snaps is not None and solver.t >= drv["next_snapshot"] - eps
        want_frame = renderer is not None and solver.t >= drv["next_frame"] - eps
        if want_snap or want_frame:
            a = arrays_now()
            if want_snap:
                snaps.write(solver.t, solver.step_count, a)
                while drv["next_snapshot"] <= solver.t + eps:
                    drv["next_snapshot"] += case.snapshot_interval
            if want_frame:
                renderer.frame(run_dir / "frames" / f"{drv['frames']:06d}.png", solver.t, pad3(a["x"]), a["kind"],
                               p=a["p"], v=a["v"], active=a["active"])
                drv["frames"] += 1
                while drv["next_frame"] <= solver.t + eps:
                    drv["next_frame"] += frame_interval

    steplog.setup_s = time.perf_counter() - steplog.wall0
    status, message = "ok", ""
    if resume and run_dir is not None:      # the summary covers the whole run, the steps before the kill included
        steps_writer.flush()
        st = {k: list(steps_writer.f[k][...]) for k in STEP_FIELDS}
        steplog.cg_its, steplog.cg_res, steplog.dts = st["cg_iterations"], st["cg_residual"], st["dt"]
        steplog.cg_conv, steplog.courants = st["cg_converged"], st["courant"]
    steplog.loop0 = time.perf_counter()
    eps = 1e-9 * max(t_end, 1.0)

    def write_summary(status_, message_):
        """The summary as it stands; written to summary.json when there is a run folder."""
        s = make_summary(case, solver, arch, status_, message_, t_end, steplog, drv, renderer, render_note, snaps)
        if run_dir is not None:
            write_json_atomic(run_dir / "summary.json", s)
        return s

    write_summary("running", "run in progress, or killed before it finished")
    try:
        solver.grid.build(solver.state.x, solver.state.active)
        if not resume:
            outputs(eps, force=True)
        while solver.t < t_end - eps:
            if max_steps is not None and steplog.steps >= max_steps:
                break
            dt = solver.choose_dt(drv["vmax"])
            # land on t_end without a sliver step: the PPE source scales as 1/dt and 1/dt^2 (eq. 8), so a tiny
            # last step would distort the final pressure; split what is left into equal steps instead
            left = t_end - solver.t
            dt = left / max(1, math.ceil(left / dt - 1e-9))
            if dt < 1e-12:
                raise SimulationError(f"time step collapsed to {dt:.3g} s at t = {solver.t:.6g} s")
            ts = time.perf_counter()
            info = solver.step(dt)
            steplog.steps += 1
            if steplog.steps == 1:
                steplog.first_step_s = time.perf_counter() - ts
            drv["vmax"] = info.max_speed
            drv["ppe_row_max"] = max(drv.get("ppe_row_max", 0), info.cg.max_row)
            steplog.add(dt, info)
            if steps_writer:
                steps_writer.append(solver.t, [dt, info.cg.iterations, info.cg.residual, float(info.cg.converged),
                                               info.max_speed, info.courant])
            outputs(eps)
            if checkpoint_every is not None and run_dir is not None:
                kind, every = checkpoint_every
                due = (solver.step_count % every == 0) if kind == "steps" else solver.t >= drv["next_checkpoint"] - eps
                if due:
                    if kind == "time":
                        while drv["next_checkpoint"] <= solver.t + eps:
                            drv["next_checkpoint"] += every
                    writer.flush()
                    steps_writer.flush()
                    ckpt.save(run_dir, solver, drv)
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
    summary = write_summary(status, message)
    return RunResult(status=status, summary=summary, run_dir=run_dir,
                     probes={k: np.asarray(v) for k, v in series.items()})


def make_summary(case, solver, arch, status, message, t_end, steplog: StepLog, drv, renderer, render_note,
                 snaps) -> dict:
    """summary.json's content (README "Outputs"): the run's counts, clock, CG and time-step statistics."""
    now = time.perf_counter()
    loop = now - steplog.loop0
    steps_here, first_step_s = steplog.steps, steplog.first_step_s
    cg_its, cg_res, cg_conv = steplog.cg_its, steplog.cg_res, steplog.cg_conv
    dts, courants = steplog.dts, steplog.courants
    counts = solver.counts()
    nbytes = solver_bytes(solver)
    s = {
        "case": case.name, "dim": case.dim, "l0": case.l0, "precision": case.precision, "arch": arch,
        "host": platform.node(), "processor": platform.processor() or platform.machine(), "code": provenance(),
        "status": status, "message": message,
        "t": solver.t, "t_end": t_end, "steps": solver.step_count, "steps_this_session": steps_here,
        "particles": counts, "excluded_particles": solver.excluded,
        "wall_time_s": now - steplog.wall0, "setup_time_s": steplog.setup_s, "loop_time_s": loop,
        "first_step_s": first_step_s,
        "time_per_step_ms": 1e3 * loop / max(steps_here, 1),
        "time_per_step_ms_after_first": 1e3 * (loop - first_step_s) / max(steps_here - 1, 1),
        "phase_time_s": dict(solver.timer.totals),
        "cg_iterations_mean": float(np.mean(cg_its)) if cg_its else 0.0,
        "cg_iterations_max": int(np.max(cg_its)) if cg_its else 0,
        "cg_residual_max": float(np.nanmax(cg_res)) if cg_res else 0.0,
        "cg_unconverged": int(len(cg_conv) - np.sum(cg_conv)) if cg_conv else 0, "cg_tol": case.cg_tol,
        "dt_min": float(np.min(dts)) if dts else 0.0, "dt_max": float(np.max(dts)) if dts else 0.0,
        "max_courant": float(np.max(courants)) if courants else 0.0,
        "n0": solver.n0, "lambda0": solver.lat_lap.lambda0,
        # the fullest PPE row of the run against the slots allocated per row (numerics.neighbour_capacity)
        "ppe_row_max": int(drv.get("ppe_row_max", 0)), "ppe_row_slots": solver.ppe.K,
        "field_bytes": nbytes, "field_bytes_per_particle": nbytes / max(solver.N, 1),
        "snapshots": len(snaps.frames) if snaps is not None else 0,
        "frames": drv["frames"],
    }
    if renderer is not None and renderer.frame_times:
        s["render_ms_per_frame"] = 1e3 * float(np.mean(renderer.frame_times[1:] or renderer.frame_times))
    if render_note:
        s["render_note"] = render_note
    return s
