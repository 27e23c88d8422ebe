"""Taichi start-up for entry points (CLI, benchmarks, tests).  Library modules never call ``ti.init``."""
import functools

import taichi as ti


class ArchError(RuntimeError):
    pass


def init_taichi(arch: str = "cpu", precision: str = "f32", debug: bool = False, cpu_threads: int | None = None,
                quiet: bool = True) -> str:
    """Initialise Taichi on ``cpu``, ``cuda`` or ``auto`` (CUDA when a CUDA GPU is present, else CPU).

    Returns the arch actually used.  ``cuda`` without a usable GPU raises :class:`ArchError` (Taichi would otherwise
    fall back to the CPU silently).
    """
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
    return "cpu"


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
