"""Prescribed rigid motion of the tank (seed paper eq. 13 and its generalisations), evaluated on the host.

* ``sinusoid``: translation d(t) = A sin(omega (t - start) + phase) along ``axis`` (surge x, sway y, heave z),
  d = 0 before ``start``, so a run can settle first.  The paper's sloshing is surge with A = 0.0575 m,
  omega = 4.49 rad/s.
* ``table``: displacement given at ``times`` (rows ``[dx, dy, dz]``), linearly interpolated; velocity and acceleration
  by finite differences of the table.

Rotations (roll/pitch about a point) are not implemented yet.  The solver moves the wall and ghost particles to
x0 + d(t) with velocity d'(t); only a case with a ``[motion]`` table allocates or runs any of this.
"""
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Motion:
    kind: str
    dim: int
    axis: int = 0
    amplitude: float = 0.0
    omega: float = 0.0
    phase: float = 0.0
    start: float = 0.0
    times: tuple = ()
    table: tuple = ()          # rows of displacement, each of length dim

    def _sin(self, t, deriv):
        v = np.zeros(self.dim)
        if t >= self.start:
            th = self.omega * (t - self.start) + self.phase
            A, w = self.amplitude, self.omega
            v[self.axis] = [A * math.sin(th), A * w * math.cos(th), -A * w * w * math.sin(th)][deriv]
            if deriv == 0:
                v[self.axis] -= A * math.sin(self.phase)  # d(start) = 0: no jump when the motion begins
        return v

    def _tab(self, t, deriv):
        ts = np.asarray(self.times)
        d = np.asarray(self.table)
        if deriv == 0:
            return np.array([np.interp(t, ts, d[:, a]) for a in range(self.dim)])
        h = 1e-4 * max(ts[-1] - ts[0], 1e-9)
        if deriv == 1:
            return (self._tab(t + h, 0) - self._tab(t - h, 0)) / (2 * h)
        return (self._tab(t + h, 0) - 2 * self._tab(t, 0) + self._tab(t - h, 0)) / (h * h)

    def displacement(self, t):
        return self._sin(t, 0) if self.kind == "sinusoid" else self._tab(t, 0)

    def velocity(self, t):
        return self._sin(t, 1) if self.kind == "sinusoid" else self._tab(t, 1)

    def acceleration(self, t):
        return self._sin(t, 2) if self.kind == "sinusoid" else self._tab(t, 2)

    def extent(self):
        """Largest |displacement| per axis (for sizing the domain)."""
        if self.kind == "sinusoid":
            e = np.zeros(self.dim)
            e[self.axis] = 2 * abs(self.amplitude)
            return e
        return np.max(np.abs(np.asarray(self.table)), axis=0)
