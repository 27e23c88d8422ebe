import sys
from pathlib import Path

import pytest
import taichi as ti

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


@pytest.fixture
def ti64():
    """Taichi on the CPU in f64 (fields must be created inside the test)."""
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.ERROR, enable_fallback=False)
    yield
    ti.reset()


@pytest.fixture
def ti32():
    ti.init(arch=ti.cpu, default_fp=ti.f32, log_level=ti.ERROR, enable_fallback=False)
    yield
    ti.reset()


@pytest.fixture
def ti_debug():
    """Taichi on the CPU in f32 with debug=True: every field access is bounds-checked."""
    ti.init(arch=ti.cpu, debug=True, default_fp=ti.f32, log_level=ti.ERROR, enable_fallback=False)
    yield
    ti.reset()


def has_cuda() -> bool:
    try:
        ti.init(arch=ti.cuda, enable_fallback=False, log_level=ti.ERROR)
        ok = True
    except Exception:
        ok = False
    ti.reset()
    return ok


def pytest_collection_modifyitems(config, items):
    """Tests marked ``long`` (many minutes) run only when asked for by name: ``pytest -m long``."""
    if "long" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="long tier: run with pytest -m long")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
