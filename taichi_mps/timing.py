"""Wall time per phase of a step, and per part of the PPE solve (``--profile``, ``bench``).

Off unless asked for: timing synchronises the device at every mark, which a GPU run should not pay for.  A disabled
``PhaseTimer`` does nothing, so code that times its parts can take one whatever the caller wants."""
import time
from dataclasses import dataclass, field

import taichi as ti

PHASES = ("neighbour_search", "explicit_forces", "temporary_velocity", "pnd", "surface_detection",
          "ppe_solve", "pressure_gradient", "update")
# the parts of ppe_solve (PressureSolver.solve): eq. 8's rows, the preconditioner's setup, the CG (its iterations,
# residual checks and restarts) and the ghost pressures
PPE_PARTS = ("ppe_assemble", "ppe_setup", "ppe_cg", "ppe_ghosts")


class _Laps:
    """Seconds between consecutive marks, summed per name."""

    def __init__(self, names):
        self.totals = {n: 0.0 for n in names}
        self._t = 0.0

    def start(self):
        ti.sync()
        self._t = time.perf_counter()

    def lap(self, name: str):
        ti.sync()
        now = time.perf_counter()
        self.totals[name] += now - self._t
        self._t = now


@dataclass
class PhaseTimer:
    """The 8 phases of a step (``start``, ``lap``) and, inside ppe_solve, its parts (``part_start``, ``part``: they do
    not move the phases' clock)."""
    enabled: bool = False
    _phases: _Laps = field(default_factory=lambda: _Laps(PHASES), repr=False)
    _parts: _Laps = field(default_factory=lambda: _Laps(PPE_PARTS), repr=False)

    @property
    def totals(self) -> dict:
        return self._phases.totals

    @property
    def parts(self) -> dict:
        return self._parts.totals

    def reset(self):
        self._phases, self._parts = _Laps(PHASES), _Laps(PPE_PARTS)

    def start(self):
        if self.enabled:
            self._phases.start()

    def lap(self, phase: str):
        if self.enabled:
            self._phases.lap(phase)

    def part_start(self):
        if self.enabled:
            self._parts.start()

    def part(self, name: str):
        if self.enabled:
            self._parts.lap(name)
