"""taichi_mps: a GPU-accelerated MPS (Moving Particle Semi-implicit) solver for violent free-surface flows.

The method follows Chen & Wan, "The simulation of three-dimensional flow by using GPU-based MPS method" (MPSGPU-SJTU):
see docs/method.md.  Importing this package neither imports nor starts Taichi; the API (``taichi_mps.api``) is
loaded on first use:

    import taichi_mps as tm
    res = tm.run("dambreak", dim=2, overrides={"numerics.t_end": 0.5})

Public names: init, load_case, run, Simulation, Case, and the exceptions TaichiMPSError, CaseError, ArchError,
SimulationError, NeighbourOverflow, RenderUnavailable.
"""
__version__ = "0.1.0"

from .errors import (ArchError, CaseError, NeighbourOverflow, RenderUnavailable,  # noqa: F401
                     SimulationError, TaichiMPSError)

_API = {"init", "load_case", "run", "Simulation", "Case"}


def __getattr__(name):
    if name in ("load_case", "Case"):       # the case loader needs no Taichi
        from . import config
        return getattr(config, name)
    if name in _API:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'taichi_mps' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))


__all__ = ["init", "load_case", "run", "Simulation", "Case", "TaichiMPSError", "CaseError", "ArchError",
           "SimulationError", "NeighbourOverflow", "RenderUnavailable"]
