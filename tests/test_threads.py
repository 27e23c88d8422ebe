"""Pinning Taichi's CPU worker threads (``--pin-threads``, taichi_mps.arch.pin_cpu_workers).

Each test runs in a fresh interpreter: Taichi's thread pool is made by ti.init, and the test process's own Taichi
(conftest) must not be touched.
"""
import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                                reason="needs Linux thread affinity and at least 2 usable CPUs")

PROBE = """
import json, os, sys
from taichi_mps import arch
used = arch.init_taichi("cpu", cpu_threads=2, pin_threads={pin}, first_cpu={first})
tids = [int(t) for t in os.listdir("/proc/self/task")]
print(json.dumps({{"pinned": arch.PINNED, "cpus": sorted(os.sched_getaffinity(0)),
                  "affinity": {{str(t): sorted(os.sched_getaffinity(t)) for t in tids}}}}))
"""


def _probe(pin: bool, first: int = 0) -> dict:
    env = dict(os.environ, TAICHI_MPS_PIN_THREADS="0")
    out = subprocess.run([sys.executable, "-c", PROBE.format(pin=pin, first=first)], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_pinned_workers_each_get_their_own_cpu():
    """Catches: the workers not found (nothing pinned, silently), two workers pinned to one CPU (the run then
    slower than unpinned), the offset of a host's later ranks ignored (ranks pinned onto each other's cores), or a
    thread pinned to a CPU the process may not use."""
    r = _probe(True, first=1)
    pinned = r["pinned"]
    assert len(pinned) == 2, pinned
    cpus = [c for _, c in pinned]
    assert len(set(cpus)) == 2 and set(cpus) <= set(r["cpus"])
    assert cpus[0] == r["cpus"][1 % len(r["cpus"])]             # from the first_cpu-th usable CPU on
    for tid, cpu in pinned:
        assert r["affinity"][str(tid)] == [cpu]                # the thread itself is pinned, not the process
    main = [t for t, aff in r["affinity"].items() if int(t) not in {p[0] for p in pinned}]
    assert all(r["affinity"][t] == r["cpus"] for t in main)   # every other thread keeps the process's CPUs


def test_nothing_is_pinned_unless_asked():
    """Catches pinning by default: two pinned runs sharing cores wait for each other's workers (the test suite
    under two pytest workers took 154 s pinned, 83 s not; docs/performance.md)."""
    r = _probe(False)
    assert r["pinned"] == []
    assert all(aff == r["cpus"] for aff in r["affinity"].values())
