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
from .arch import PIN_NOTE, PINNED, check_running, provenance
from .config import Case
from .memory import solver_bytes
from .output import PartSnapshotWriter, ProbeWriter, SnapshotWriter, pad3, write_case, write_json_atomic
from .errors import RenderUnavailable, SimulationError
from .probes import ProbeSet
from .solver import MPSSolver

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
    reachable_max: float = 0.0         # the largest relative PPE residual the precision allowed (SolveStats.reachable)
    warned_reachable: bool = False
    at_floor: int = 0                  # solves that stopped at numerics.cg_floor x reachable, above cg_tol
    wall_ms: list = field(default_factory=list)   # each step's wall time with its outputs (this session's steps)

    def add(self, dt, info):
        self.reachable_max = max(self.reachable_max, info.cg.reachable)
        self.at_floor += int(info.cg.at_floor)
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


@dataclass
class TimeInterval:
    """A schedule in simulated time (as Oceananigans' ``TimeInterval``): due at ``next``, then every ``interval``.
    An interval of 0 is never due."""
    interval: float
    next: float = 0.0

    def due(self, t: float, eps: float) -> bool:
        return self.interval > 0 and t >= self.next - eps

    def advance(self, t: float, eps: float):
        """Move ``next`` past ``t`` (whole intervals, so a long step does not shift the grid of times)."""
        while self.next <= t + eps:
            self.next += self.interval


@dataclass
class StepInterval:
    """A schedule in steps: due every ``every`` steps."""
    every: int
    next: float = 0.0           # unused; kept so that every schedule checkpoints the same way

    def due(self, step: int) -> bool:
        return step % self.every == 0


class Simulation:
    """One run of a case: the solver, its probes, the schedules (probe samples, snapshots, frames, checkpoints)
    and the run folder's writers.  ``run_dir=None`` keeps everything in memory.

    Step it yourself (``step()``, ``advance_to(t)``) or run it to the end (``run()``); ``probes`` gives the samples
    so far as numpy arrays, ``summary()`` the summary as a dict, and ``close()`` (or leaving a ``with`` block)
    writes the final summary.  Taichi must already run with the case's precision (``taichi_mps.init``)."""

    def __init__(self, case: Case, run_dir: Path | None = None, arch: str | None = None, t_end: float | None = None,
                 render: bool = False, checkpoint_every=None, resume: bool = False, log=print,
                 profile: bool = False, comm=None):
        from .parallel import world
        self.comm = comm = comm if comm is not None else world()
        self.root = comm.rank == 0          # a multi-rank run writes its one run folder from rank 0
        self.case = case
        self.run_dir = run_dir
        self.log = log
        self.t_end = case.t_end if t_end is None else t_end
        self.steplog = StepLog(wall0=time.perf_counter())
        self.arch = check_running(case.precision, arch)
        if comm.size > 1:
            from .parallel.rank import RankSolver
            self.solver = solver = RankSolver(case, comm)
        else:
            self.solver = solver = MPSSolver(case)
        solver.timer.enabled = bool(profile)      # phase timing syncs the device 8 times a step: only when asked
        self._make_probes()
        self.names = self.probe_set.names + list(ProbeSet.DIAGNOSTICS)
        self.eps = 1e-9 * max(self.t_end, 1.0)
        self.sample = TimeInterval(case.probe_interval)
        self.snapshot = TimeInterval(case.snapshot_interval)
        self.frame = TimeInterval(case.render["interval"] or case.snapshot_interval or self.t_end / 50)
        self.checkpoint = None
        if checkpoint_every is not None and run_dir is not None:
            kind, every = checkpoint_every
            self.checkpoint = StepInterval(int(every)) if kind == "steps" else TimeInterval(every)
        self.vmax = 0.0
        self.frames = 0
        self.ppe_row_max = 0
        self.status, self.message = "running", "run in progress, or killed before it finished"
        self._closed = False
        t_ck = None
        if resume:
            arrays, meta = ckpt.load(run_dir)
            ckpt.restore(solver, arrays, meta)
            for key, sched in self._schedules().items():
                if key in meta:
                    sched.next = float(meta[key])
            self.vmax = float(meta.get("vmax", 0.0))
            self.frames = int(meta.get("frames", 0))
            t_ck = solver.t
        self.writer = self.steps_writer = self.snaps = None
        self.want_snapshots = run_dir is not None and case.snapshot_interval > 0
        if run_dir is not None and self.root:
            run_dir.mkdir(parents=True, exist_ok=True)
            if not resume:
                write_case(run_dir, case.resolved_raw())
            units = {p.name: UNITS[p.kind] for p in case.probes}
            units.update(ProbeSet.DIAGNOSTIC_UNITS)
            self.writer = ProbeWriter(run_dir / "probes.h5", self.names, units, resume_until=t_ck)
            # every step: the PPE solve's iterations and true relative residual, dt, max speed, Courant number
            self.steps_writer = ProbeWriter(run_dir / "steps.h5", STEP_FIELDS, STEP_UNITS, flush_every=500,
                                            resume_until=t_ck)
            if case.snapshot_interval > 0 and not self._parallel_snapshots():
                self.snaps = SnapshotWriter(run_dir, solver.particles.kind.astype(np.int32), case.snapshot_fields,
                                            case.snapshot_kinds,
                                            case.snapshot_format, case.snapshot_precision, keep_until=t_ck)
        if self.want_snapshots and self._parallel_snapshots():   # every rank writes its part of each frame
            self.snaps = PartSnapshotWriter(run_dir, solver.particles.kind.astype(np.int32), case.snapshot_fields,
                                            case.snapshot_kinds, comm, case.snapshot_precision, keep_until=t_ck)
        self.series = {n: [] for n in ["time"] + self.names}
        self.renderer = None
        self.render_note = ""
        if render and run_dir is not None and self.root:
            from .render import FrameRenderer
            try:
                self.renderer = FrameRenderer(case, solver.N)
                (run_dir / "frames").mkdir(exist_ok=True)
                for p in (run_dir / "frames").glob("*.png"):   # resume: frames after the checkpoint go
                    if int(p.stem) >= self.frames:
                        p.unlink()
            except RenderUnavailable as e:
                self.render_note = str(e)
                log(self.render_note)
        self.rendering = bool(comm.bcast(self.renderer is not None))   # every rank gathers the frames' arrays
        self.steplog.setup_s = time.perf_counter() - self.steplog.wall0
        if resume and run_dir is not None and self.root:      # the summary covers the whole run, the steps before the kill included
            self.steps_writer.flush()
            st = {k: list(self.steps_writer.f[k][...]) for k in STEP_FIELDS}
            sl = self.steplog
            sl.cg_its, sl.cg_res, sl.dts = st["cg_iterations"], st["cg_residual"], st["dt"]
            sl.cg_conv, sl.courants = st["cg_converged"], st["courant"]
        self.steplog.loop0 = time.perf_counter()
        self.write_summary()
        solver.build_grid()
        if not resume:
            self._outputs(force=True)

    def _schedules(self) -> dict:
        """The schedules by the name their next time has in a checkpoint."""
        out = {"next_sample": self.sample, "next_snapshot": self.snapshot, "next_frame": self.frame}
        if self.checkpoint is not None:
            out["next_checkpoint"] = self.checkpoint
        return out

    # -- what the run records ----------------------------------------------------------------------------------
    @property
    def probes(self) -> dict:
        """Every probe and diagnostic sampled so far (and ``time``), as numpy arrays."""
        return {k: np.asarray(v) for k, v in self.series.items()}

    @property
    def t(self) -> float:
        return self.solver.t

    def _arrays_now(self) -> dict | None:
        """The whole scene's particle arrays (gathered on rank 0 across ranks: None on the others)."""
        if hasattr(self.solver, "output_arrays"):
            return self.solver.output_arrays()
        s = self.solver.state
        return {"x": s.x.to_numpy(), "v": s.v.to_numpy(), "p": s.p.to_numpy(), "n": s.n.to_numpy(),
                "kind": s.kind_np, "surface": s.surface.to_numpy(), "active": s.active.to_numpy()}

    def _record(self):
        vals = np.concatenate([self.probe_set.sample(), self.probe_set.diagnostics()])
        self.series["time"].append(self.solver.t)
        for n, v in zip(self.names, vals):
            self.series[n].append(float(v))
        if self.writer:
            self.writer.append(self.solver.t, vals)

    def _outputs(self, force=False):
        """Probe sample, snapshot and frame when their schedule falls due."""
        t, eps = self.solver.t, self.eps
        if force or self.sample.due(t, eps):
            self._record()
            self.sample.advance(t, eps)
        want_snap = self.want_snapshots and self.snapshot.due(t, eps)
        want_frame = self.rendering and self.frame.due(t, eps)
        if want_snap or want_frame:
            parts = want_snap and isinstance(self.snaps, PartSnapshotWriter)
            # the whole scene on rank 0 (a gather across ranks) only for a frame or a snapshot not in parts
            a = self._arrays_now() if want_frame or (want_snap and not parts) else None
            if want_snap:
                if parts:
                    self.snaps.write_part(t, self.solver.step_count, self.solver.owned_arrays())
                elif self.snaps is not None:
                    self.snaps.write(t, self.solver.step_count, a)
                self.snapshot.advance(t, eps)
            if want_frame:
                if self.renderer is not None:
                    self.renderer.frame(self.run_dir / "frames" / f"{self.frames:06d}.png", t, pad3(a["x"]),
                                        a["kind"], p=a["p"], v=a["v"], active=a["active"])
                self.frames += 1
                self.frame.advance(t, eps)

    def _checkpoint(self):
        ck = self.checkpoint
        if ck is None:
            return
        if isinstance(ck, StepInterval):
            if not ck.due(self.solver.step_count):
                return
        else:
            if not ck.due(self.solver.t, self.eps):
                return
            ck.advance(self.solver.t, self.eps)
        if self.root:
            self.writer.flush()
            self.steps_writer.flush()
        meta = {k: s.next for k, s in self._schedules().items()}
        meta.update(vmax=self.vmax, frames=self.frames)
        ckpt.save(self.run_dir, self.solver, meta)

    # -- stepping ----------------------------------------------------------------------------------------------
    def next_dt(self, t_end: float | None = None) -> float:
        """The next step: the solver's choice, split so that the run lands on ``t_end`` without a sliver (the PPE
        source scales as 1/dt and 1/dt^2, eq. 8, so a tiny last step would distort the final pressure)."""
        t_end = self.t_end if t_end is None else t_end
        dt = self.solver.choose_dt(self.vmax)
        left = t_end - self.solver.t
        if left > self.eps:
            dt = left / max(1, math.ceil(left / dt - 1e-9))
        if dt < 1e-12:
            raise SimulationError(f"time step collapsed to {dt:.3g} s at t = {self.solver.t:.6g} s")
        return dt

    def _parallel_snapshots(self) -> bool:
        """Snapshots in parts, one per rank (output.PartSnapshotWriter): a multi-rank run writing xdmf."""
        return self.comm.size > 1 and self.case.snapshot_format == "xdmf"

    def _make_probes(self):
        """The probes over the solver's particles (a rank's local solver: again after it regrew its slots)."""
        solver = self.solver
        self.probe_set = ProbeSet(getattr(solver, "local", solver), self.case.probes, comm=self.comm,
                                  excluded=lambda: solver.excluded)
        self._probe_generation = getattr(solver, "generation", 0)

    def step(self, dt: float | None = None):
        """One time step (``dt`` or the scheduled one), then the outputs that fall due; returns the StepInfo.
        Raises SimulationError when the run cannot go on."""
        dt = self.next_dt() if dt is None else dt
        ts = time.perf_counter()
        info = self.solver.step(dt)
        if getattr(self.solver, "generation", 0) != self._probe_generation:
            self._make_probes()
        sl = self.steplog
        sl.steps += 1
        if sl.steps == 1:
            sl.first_step_s = time.perf_counter() - ts
            self.solver.timer.reset()     # phase_time_s, as time_per_step_ms_after_first, leaves the JIT step out
        self.vmax = info.max_speed
        self.ppe_row_max = max(self.ppe_row_max, info.cg.max_row)
        sl.add(info.dt, info)          # the step taken: shorter than dt where it was taken again
        if info.cg.reachable > self.case.cg_tol and not sl.warned_reachable and (
                info.cg.at_floor or not info.cg.converged):
            sl.warned_reachable = True
            how = (f"its solves stop at {self.case.cg_floor:g} x that (numerics.cg_floor)" if self.case.cg_floor > 0
                   else "its solves count as unconverged: raise cg_tol")
            self.log(f"{'note' if self.case.cg_floor > 0 else 'warning'}: numerics.cg_tol = {self.case.cg_tol:g} is below what {self.case.precision} can "
                     f"reach on this system (about {info.cg.reachable:.1g}); {how}"
                     + ("; precision = f64 reaches further" if self.case.precision == "f32" else ""))
        if self.steps_writer:
            self.steps_writer.append(self.solver.t, [info.dt, info.cg.iterations, info.cg.residual,
                                                     float(info.cg.converged), info.max_speed, info.courant])
        self._outputs()
        self._checkpoint()
        sl.wall_ms.append(1e3 * (time.perf_counter() - ts))
        return info

    def advance_to(self, t: float, progress=None):
        """Step until simulated time ``t`` (landing on it)."""
        while self.solver.t < t - self.eps:
            info = self.step(self.next_dt(t))
            if progress:
                progress(self.solver.t, self.t_end, info)

    def run(self, t_end: float | None = None, max_steps: int | None = None, progress=None) -> RunResult:
        """Run to ``t_end`` (the case's) or ``max_steps`` steps, catching the failures that end a run, then close
        it.  ``progress(t, t_end, info)`` is called after each step."""
        if t_end is not None:
            self.t_end = t_end
        status, message = "ok", ""
        try:
            while self.solver.t < self.t_end - self.eps:
                if max_steps is not None and self.steplog.steps >= max_steps:
                    break
                info = self.step()
                if progress:
                    progress(self.solver.t, self.t_end, info)
        except SimulationError as e:
            status, message = "failed", str(e)
        except KeyboardInterrupt:
            status, message = "interrupted", "interrupted by the user"
        return self.close(status, message)

    # -- the end ---------------------------------------------------------------------------------------------------
    def summary(self) -> dict:
        """summary.json's content as it stands (status "running" until the run is closed)."""
        return make_summary(self.case, self.solver, self.arch, self.status, self.message, self.t_end, self.steplog,
                            {"ppe_row_max": self.ppe_row_max, "frames": self.frames}, self.renderer,
                            self.render_note, self.snaps)

    def write_summary(self) -> dict:
        s = self.summary()
        if self.run_dir is not None and self.root:
            write_json_atomic(self.run_dir / "summary.json", s)
        return s

    def close(self, status: str = "ok", message: str = "") -> RunResult:
        """Flush and close the writers and write the final summary (once; later calls return the same result)."""
        if not self._closed:
            self._closed = True
            for w in (self.writer, self.steps_writer):
                if w:
                    w.close()
            self.status, self.message = status, message
            self._result = RunResult(status=status, summary=self.write_summary(), run_dir=self.run_dir,
                                     probes=self.probes)
        return self._result

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, SimulationError):
            self.close("failed", str(exc))
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("interrupted", "interrupted by the user")
        else:
            self.close("failed", f"{exc_type.__name__}: {exc}")
        return False


def run_case(case: Case, run_dir: Path | None, arch: str | None = None, progress=None, t_end: float | None = None,
             max_steps: int | None = None, render: bool = False, checkpoint_every=None, resume: bool = False,
             log=print, profile: bool = False) -> RunResult:
    """Build the solver for ``case``, run it to ``t_end`` and write the run folder (see README "Outputs").

    The arch and precision are those Taichi was started with (``taichi_mps.init``); ``arch``, when given, must be
    that arch (ArchError otherwise).  ``run_dir=None`` keeps everything in memory (tests).  ``progress(t, t_end,
    info)`` is called after each step.  ``render``: PNG frames in ``frames/``.  ``checkpoint_every``: ("time", s) or
    ("steps", n).  ``resume``: continue from ``run_dir/checkpoint.npz``, truncating every output after the
    checkpoint's time first.
    """
    sim = Simulation(case, run_dir, arch=arch, t_end=t_end, render=render, checkpoint_every=checkpoint_every,
                     resume=resume, log=log, profile=profile)
    return sim.run(max_steps=max_steps, progress=progress)


SLOW_STEP = 5.0     # a step (after the first) over this many times the median: a compilation, a sort, a regrowth


def step_time_stats(wall_ms: list) -> dict:
    """The spread of this session's step wall times (outputs included): median, 90th percentile and maximum after
    the first step, and the steps over SLOW_STEP x the median (JIT compilations after the first step, sorts,
    regrowths, checkpoints): how many, their total seconds, and the five slowest as [step of this session, ms]."""
    w = np.asarray(wall_ms[1:], dtype=np.float64)
    if w.size == 0:
        return {"median": 0.0, "p90": 0.0, "max": 0.0, "slow_steps": 0, "slow_steps_s": 0.0, "slowest": []}
    med = float(np.median(w))
    slow = np.nonzero(w > SLOW_STEP * med)[0]
    top = slow[np.argsort(w[slow])[::-1][:5]]
    return {"median": med, "p90": float(np.percentile(w, 90)), "max": float(w.max()),
            "slow_steps": int(slow.size), "slow_steps_s": float(w[slow].sum() / 1e3),
            "slowest": [[int(k) + 2, round(float(w[k]), 3)] for k in top]}


def make_summary(case, solver, arch, status, message, t_end, steplog: StepLog, drv, renderer, render_note,
                 snaps) -> dict:
    """summary.json's content (README "Outputs"): the run's counts, clock, CG and time-step statistics."""
    now = time.perf_counter()
    loop = now - steplog.loop0
    steps_here, first_step_s = steplog.steps, steplog.first_step_s
    cg_its, cg_res, cg_conv = steplog.cg_its, steplog.cg_res, steplog.cg_conv
    dts, courants = steplog.dts, steplog.courants
    counts = solver.counts()
    nbytes = solver_bytes(getattr(solver, "local", solver))     # one rank's fields across ranks
    s = {
        "case": case.name, "dim": case.dim, "l0": case.l0, "precision": case.precision, "arch": arch,
        "host": platform.node(), "processor": platform.processor() or platform.machine(), "code": provenance(),
        "pinned_threads": len(PINNED) if arch == "cpu" else 0,
        "pinning": PIN_NOTE[0] if arch == "cpu" else "",
        "status": status, "message": message,
        "t": solver.t, "t_end": t_end, "steps": solver.step_count, "steps_this_session": steps_here,
        "particles": counts, "excluded_particles": solver.excluded,
        "wall_time_s": now - steplog.wall0, "setup_time_s": steplog.setup_s, "loop_time_s": loop,
        "first_step_s": first_step_s,
        "time_per_step_ms": 1e3 * loop / max(steps_here, 1),
        "time_per_step_ms_after_first": 1e3 * (loop - first_step_s) / max(steps_here - 1, 1),
        "step_time_ms": step_time_stats(steplog.wall_ms),
        "phase_time_s": dict(solver.timer.totals) if solver.timer.enabled else None,
        "ppe_part_time_s": dict(solver.timer.parts) if solver.timer.enabled else None,
        "cg_iterations_mean": float(np.mean(cg_its)) if cg_its else 0.0,
        "cg_iterations_max": int(np.max(cg_its)) if cg_its else 0,
        "cg_residual_max": float(np.nanmax(cg_res)) if cg_res else 0.0,
        "cg_unconverged": int(len(cg_conv) - np.sum(cg_conv)) if cg_conv else 0, "cg_tol": case.cg_tol,
        "preconditioner": solver.ppe.pc.name, "cg_serial": solver.ppe.serial is not None,
        "matrix_precision": solver.matrix_precision,
        # times the multigrid's aggregate slots were too few and regrown (this process's, or rank 0's solver's)
        "preconditioner_regrowths": int(getattr(solver.ppe.pc, "regrowths", 0)),
        "cg_reachable_max": steplog.reachable_max,
        "cg_floor": case.cg_floor, "cg_at_floor": steplog.at_floor,
        "dt_min": float(np.min(dts)) if dts else 0.0, "dt_max": float(np.max(dts)) if dts else 0.0,
        "max_courant": float(np.max(courants)) if courants else 0.0,
        # steps taken again with a shorter dt (numerics.reject_courant, taichi_mps/rejection.py)
        "steps_rejected": int(solver.steps_rejected),
        "n0": solver.n0, "lambda0": solver.lat_lap.lambda0,
        # the fullest PPE row of the run against the slots allocated per row (numerics.neighbour_capacity)
        "ppe_row_max": int(drv.get("ppe_row_max", 0)), "ppe_row_slots": solver.ppe.K,
        # times an assembly found a row fuller than the slots and regrew them (pressure.PressureSolver.regrow_matrix)
        "ppe_row_regrowths": int(solver.ppe.regrowths),
        "field_bytes": nbytes, "field_bytes_per_particle": nbytes / max(getattr(solver, "local", solver).N, 1),
        "ranks": getattr(solver, "size", 1),
        "snapshots": len(snaps.frames) if snaps is not None else 0,
        "frames": drv["frames"],
    }
    if hasattr(solver, "summary_extra"):       # a multi-rank run: halo, cuts, load imbalance
        s["parallel"] = solver.summary_extra()
    if renderer is not None and renderer.frame_times:
        s["render_ms_per_frame"] = 1e3 * float(np.mean(renderer.frame_times[1:] or renderer.frame_times))
    if render_note:
        s["render_note"] = render_note
    return s
