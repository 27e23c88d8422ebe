"""Subcommands of the CLI: ``bench``, ``plot``, ``render``, ``study``.  Each takes its own argument list and returns an
exit status; bad input raises :class:`CaseError` (one line, exit 2)."""
import argparse
import datetime
import json
import os
import sys
from pathlib import Path

from .config import CaseError, load_case


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise CaseError(f"{message} (see python -m taichi_mps {self.prog.split()[-1]} --help)")


def _csv(kind, conv):
    def parse(s):
        try:
            return [conv(v) for v in s.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {kind}, got {s!r}") from None
    return parse


def _new_dir(out: Path | None, default: Path, overwrite: bool) -> Path:
    if out is None:
        out = default
    if out.exists() and not out.is_dir():
        raise CaseError(f"--out {out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise CaseError(f"--out {out}: folder exists and is not empty; pass --overwrite or choose another folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / ".write-test").write_text("")
        (out / ".write-test").unlink()
    except OSError as e:
        raise CaseError(f"--out {out}: cannot write there ({e.strerror})") from None
    return out


def _case_overrides(args) -> list[str]:
    sets = list(getattr(args, "set", []) or [])
    if getattr(args, "l0", None) is not None:
        if not args.l0 > 0:
            raise CaseError(f"--l0: must be > 0, got {args.l0}")
        sets.append(f"numerics.l0={args.l0!r}")
    if getattr(args, "precision", None):
        sets.append(f'numerics.precision="{args.precision}"')
    return sets


# ---------------------------------------------------------------------------------------------------------------------
def bench(argv) -> int:
    from .arch import _has_cuda_driver
    from .bench import bar_chart, run_configs, speedups, table
    from .cli import _apply_dim_overrides
    p = _Parser(prog="python -m taichi_mps bench",
                description="Time the same case on each arch and CPU thread count (phases, CG, memory, ceilings).")
    p.add_argument("case")
    p.add_argument("--archs", type=_csv("archs", str), default=None,
                   help="comma-separated, from cpu,cuda (default: cpu, plus cuda when a GPU is present)")
    p.add_argument("--cpu-threads", type=_csv("thread counts", int), default=None,
                   help=f"CPU thread counts, e.g. 1,{os.cpu_count()} (default: 1 and all {os.cpu_count()} cores)")
    p.add_argument("--steps", type=int, default=20, help="timed steps per configuration (default 20)")
    p.add_argument("--cpu-steps", type=int, help="timed steps on the CPU (default: --steps)")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first (JIT compilation; default 5)")
    p.add_argument("--cg-iters", type=int, default=50, help="bare CG iterations timed on the last matrix")
    p.add_argument("--dim", type=int, choices=[2, 3])
    p.add_argument("--l0", type=float)
    p.add_argument("--precision", choices=["f32", "f64"])
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, help="folder for bench.json, bench.md, bench.png")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--timeout", type=float, default=None, help="seconds per configuration before it is abandoned")
    args = p.parse_args(argv)
    for k in ("steps", "warmup", "cg_iters"):
        if getattr(args, k) < (1 if k != "warmup" else 1):
            raise CaseError(f"--{k.replace('_', '-')}: must be >= 1, got {getattr(args, k)}")
    archs = args.archs or (["cpu", "cuda"] if _has_cuda_driver() else ["cpu"])
    for a in archs:
        if a not in ("cpu", "cuda"):
            raise CaseError(f"--archs: unknown arch {a!r}; choose from cpu, cuda")
    if "cuda" in archs and not _has_cuda_driver():
        raise CaseError("--archs cuda: no NVIDIA driver (libcuda) on this machine; use --archs cpu")
    threads = args.cpu_threads or sorted({1, os.cpu_count() or 1})
    if any(t < 1 for t in threads):
        raise CaseError(f"--cpu-threads: counts must be >= 1, got {threads}")
    sets = _apply_dim_overrides(_case_overrides(args), args.case, args.dim)
    case = load_case(args.case, dim=args.dim, overrides=sets)  # validates now, before any worker starts
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = _new_dir(args.out, Path("output") / "bench" / f"{case.name}-{case.dim}d-l0_{case.l0:g}-{case.precision}-"
                   f"{stamp}", args.overwrite)
    base = {"case": args.case, "dim": args.dim, "overrides": sets, "warmup": args.warmup, "cg_iters": args.cg_iters}
    configs = []
    for a in archs:
        if a == "cpu":
            for t in threads:
                configs.append(dict(base, arch="cpu", threads=t, steps=args.cpu_steps or args.steps))
        else:
            configs.append(dict(base, arch="cuda", threads=None, steps=args.steps))
    results = run_configs(configs, timeout_s=args.timeout)
    speedups(results)
    txt = table(results)
    print(txt)
    (out / "bench.json").write_text(json.dumps({"date": stamp, "results": results}, indent=1))
    (out / "bench.md").write_text(txt + "\n")
    try:
        bar_chart(results, out / "bench.png")
        png = ", bench.png"
    except ImportError:
        png = " (no matplotlib here: bench.png skipped; run `python -m taichi_mps plot` on bench.json elsewhere)"
    print(f"outputs: {out}/bench.json, bench.md{png}")
    return 0 if all("error" not in r for r in results) else 1
