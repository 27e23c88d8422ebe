"""Taichi start-up for entry points (CLI, benchmarks, tests).  Library modules never call ``ti.init``."""
import functools

import taichi as ti


from .errors import ArchError  # noqa: F401  (re-exported: taichi_mps.arch.ArchError)


def init_taichi(arch: str = "cpu", precision: str = "f32", debug: bool = False, cpu_threads: int | None = None,
                quiet: bool = True, pin_threads: bool | None = None, first_cpu: int = 0) -> str:
    """Initialise Taichi on ``cpu``, ``cuda`` or ``auto`` (CUDA when a CUDA GPU is present, else CPU).

    Returns the arch actually used.  ``cuda`` without a usable GPU raises :class:`ArchError` (Taichi would otherwise
    fall back to the CPU silently).  ``pin_threads`` (None: the environment variable ``TAICHI_MPS_PIN_THREADS=1``):
    on the CPU with more than one thread, pin the thread pool's workers one to a CPU from the ``first_cpu``-th on
    (``pin_cpu_workers``), for a run that has its cores to itself.
    """
    PINNED.clear()
    fp = ti.f64 if precision == "f64" else ti.f32
    kw = dict(default_fp=fp, debug=debug, log_level=ti.WARN if quiet else ti.INFO)
    if arch == "auto" and not _has_cuda_driver():
        arch = "cpu"  # no NVIDIA driver: skip the CUDA probe (and Taichi's warning about libcuda)
    if arch in ("cuda", "auto"):
        try:
            ti.init(arch=ti.cuda, enable_fallback=False, **kw)
            return "cuda"
        except Exception as e:  # taichi raises RuntimeError (no driver / no device)
            if arch == "cuda":
                raise ArchError(f"--arch cuda: no usable CUDA GPU ({str(e).splitlines()[0][:120]}); "
                                "use --arch cpu or --arch auto") from None
    if arch not in ("cpu", "auto", "cuda"):
        raise ArchError(f"--arch {arch!r}: choose auto, cpu or cuda")
    if cpu_threads:
        kw["cpu_max_num_threads"] = int(cpu_threads)
    ti.init(arch=ti.cpu, **kw)
    if pin_threads is None:
        import os
        pin_threads = os.environ.get("TAICHI_MPS_PIN_THREADS", "0") == "1"
    if pin_threads:
        PINNED.extend(pin_cpu_workers(first_cpu))
    return "cpu"


PINNED = []    # (thread id, cpu) of the workers the last init_taichi pinned (summary.json: "pinned_threads")


def _thread_cpu_ns() -> dict:
    """CPU time (ns) of each thread of this process, from /proc (schedstat; else stat's clock ticks)."""
    import os
    out = {}
    for t in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{t}/schedstat") as f:
                out[int(t)] = int(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            try:
                with open(f"/proc/self/task/{t}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                out[int(t)] = (int(fields[11]) + int(fields[12])) * 10_000_000
            except (OSError, ValueError, IndexError):
                pass
    return out


def pin_cpu_workers(first_cpu: int = 0) -> list:
    """Pin each worker of Taichi's CPU thread pool to its own CPU (of those this process may use, from the
    ``first_cpu``-th on, round robin); returns the (thread id, cpu) pairs, [] where there is nothing to do.

    Why: a parallel loop wakes the pool's workers, and Linux wakes them onto the CPU of the thread that woke them;
    the idle CPU takes them over only at the next load balancing, a few ms later.  Every kernel of a small scene
    is shorter than that, so unpinned its loops ran on one core at a time: measured on this project's 2-core build
    machine, a 2.5 ms loop took the same time on 2 threads as on 1 (each worker busy half the time, in turn), and a
    25 ms one half (docs/performance.md, "Threads that take turns").  Only for a run that has its cores to itself:
    two pinned processes on the same cores wait for each other's workers (the test suite under two pytest workers
    took 154 s pinned against 83 s), so it is asked for, never the default.  The workers are found as the threads
    that run a parallel loop of about 20 ms; Linux only (elsewhere nothing is pinned)."""
    import os
    import threading
    import time
    from taichi.lang import impl
    if not (hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task")):
        return []
    cpus = sorted(os.sched_getaffinity(0))
    n = int(impl.current_cfg().cpu_max_num_threads)
    if n < 2 or len(cpus) < 2:
        return []
    main = threading.get_native_id()
    probe = ti.field(ti.f32, shape=())

    @ti.kernel
    def spin(reps: ti.i32):
        for k in range(64 * n):
            s = 0.0
            for j in range(reps):
                s += ti.sqrt(ti.cast(k + j, ti.f32))
            ti.atomic_add(probe[None], s * 1e-30)

    spin(1)
    reps, t0 = 20_000, time.perf_counter()
    spin(reps)
    dt = time.perf_counter() - t0                   # about 20 ms of the loop in all, whatever the CPU
    reps = int(reps * min(50.0, 0.02 / max(dt, 1e-5)))
    before = _thread_cpu_ns()
    spin(max(reps, 1))
    after = _thread_cpu_ns()
    busy = sorted(t for t in after if t != main and after[t] - before.get(t, after[t]) > 0)
    pairs = []
    for k, tid in enumerate(busy[:n]):
        cpu = cpus[(first_cpu + k) % len(cpus)]
        try:
            os.sched_setaffinity(tid, {cpu})
        except OSError:
            return pairs
        pairs.append((tid, cpu))
    return pairs


def running() -> tuple[str, str]:
    """The arch (``"cpu"`` or ``"cuda"``) and default precision (``"f32"`` or ``"f64"``) Taichi runs with now: the
    one place the solver learns them from.  :class:`ArchError` when Taichi has not been started (a field made
    before ``ti.init`` would start it silently with defaults) or runs on another backend."""
    from taichi.lang import impl
    if impl.get_runtime().prog is None:
        raise ArchError("Taichi is not started: call taichi_mps.init(arch, precision) (or ti.init) before building "
                        "a solver")
    cfg = impl.current_cfg()
    if cfg.arch == ti.cuda:
        arch = "cuda"
    elif cfg.arch in (ti.x64, ti.arm64):
        arch = "cpu"
    else:
        raise ArchError(f"Taichi runs on {cfg.arch}; taichi_mps supports cpu and cuda: call taichi_mps.init")
    return arch, ("f64" if cfg.default_fp == ti.f64 else "f32")


def check_running(precision: str, arch: str | None = None) -> str:
    """Raise :class:`ArchError` unless Taichi runs with ``precision`` as its default float (and on ``arch`` when
    given); returns the arch.  An f64 case under an f32 ``ti.init`` would otherwise run in mixed precision."""
    have_arch, have_fp = running()
    if have_fp != precision:
        raise ArchError(f"the case is {precision} but Taichi was started with default_fp={have_fp}: start it with "
                        f"taichi_mps.init(arch, \"{precision}\") (or ti.init(default_fp=ti.{precision}))")
    if arch not in (None, "auto") and arch != have_arch:
        raise ArchError(f"arch={arch!r} was asked for, but Taichi runs on {have_arch}: start it with "
                        f"taichi_mps.init(\"{arch}\", ...)")
    return have_arch


def _has_cuda_driver() -> bool:
    import ctypes.util
    return ctypes.util.find_library("cuda") is not None or _can_load("libcuda.so.1")


def _can_load(name: str) -> bool:
    import ctypes
    try:
        ctypes.CDLL(name)
        return True
    except OSError:
        return False


def provenance() -> dict:
    """What produced a result: taichi_mps's version and git commit (when run from a git checkout, else None), and
    Taichi's version.  Recorded in summary.json and bench.json so that a figure names its code.  Looked up once per
    process (summary.json is rewritten at every flush); a copy, so a caller may change it."""
    return dict(_find_provenance())


@functools.lru_cache(maxsize=1)
def _find_provenance() -> dict:
    import pathlib
    import subprocess

    from . import __version__
    commit = None
    root = pathlib.Path(__file__).resolve().parent.parent
    if (root / ".git").exists():
        try:
            out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                 text=True, timeout=5)
            commit = out.stdout.strip() or None
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            if commit and dirty:
                commit += "+modified"
        except (OSError, subprocess.SubprocessError):
            commit = None
    return {"taichi_mps": __version__, "git_commit": commit, "taichi": ".".join(map(str, ti.__version__))}
