"""CUDA path: the same code on ti.cuda gives the CPU's answer (skips cleanly without a GPU)."""
import numpy as np
import pytest
import taichi as ti

from conftest import has_cuda
from taichi_mps.config import load_case
from taichi_mps.simulation import run_case

pytestmark = pytest.mark.skipif(not has_cuda(), reason="no CUDA GPU")


def _run(arch):
    ti.init(arch=arch, default_fp=ti.f64, enable_fallback=False, log_level=ti.ERROR)
    try:
        case = load_case("dambreak", dim=2, overrides=['numerics.precision="f64"', "numerics.cg_tol=1e-10"])
        return run_case(case, None, arch="cuda" if arch == ti.cuda else "cpu", max_steps=40)
    finally:
        ti.reset()


def test_cuda_matches_cpu():
    a, b = _run(ti.cpu), _run(ti.cuda)
    assert a.status == b.status == "ok"
    for k in ("front", "H1"):
        np.testing.assert_allclose(a.probes[k], b.probes[k], rtol=1e-6, atol=1e-6)
