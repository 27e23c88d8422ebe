"""Eq. 4's pair force in deep 3-D water (issue #15; docs/study.md, "Eq. 4 in 3-D at the paper's size").

A dam break at the paper's depth in particles (column 0.6 m at l0 = 0.01 m, H/l0 = 60) in a tank 6 particles wide:
with eq. 4's gradient at 2.1 l0 the deep water's pressure starts to alternate from step to step by t = 0.07 s (the
blow-up the paper's 3-D case had on a card), while eq. 4's pair measured from p^_i (``sum_pmin``) keeps it smooth.
The measure: the median, over steps 60 on, of |p_max(n) - p_max(n - 1)| in rho g H.  Measured here (2026-12-24, CPU,
110 steps, about 45 s a run): eq. 4 0.59 (p_max up to 2.9 rho g H), sum_pmin 0.010 (p_max 0.99); in the study's
tank, 10 particles wide: eq. 4 1.70, sum_pmin 0.020, the p^ form 0.000."""
import numpy as np
import pytest

from taichi_mps.config import resolve
from taichi_mps.geometry import FLUID
from taichi_mps.solver import MPSSolver

H = 0.6


def _narrow(gradient):
    raw = {"dim": 3, "geometry": {"tank": [3.22, 0.06, 1.2], "lid": False, "headroom": 1.0,
                                  "fluid": [{"min": [0, 0, 0], "max": [1.2, 0.06, H]}]},
           "numerics": {"l0": 0.01, "gradient": gradient, "shifting": "xu", "surface_pressure": "zero"}}
    return resolve(raw, 3)


def _flicker(gradient, steps=110):
    s = MPSSolver(_narrow(gradient))
    fluid = s.particles.kind == FLUID
    rgh = 1000.0 * 9.81 * H
    vmax, pmax = 0.0, []
    for _ in range(steps):
        info = s.step(s.choose_dt(vmax))
        vmax = info.max_speed
        pmax.append(float(s.state.p.to_numpy()[fluid].max()) / rgh)
    d = np.abs(np.diff(pmax))[59:]
    return float(np.median(d)), max(pmax)


@pytest.mark.slow
def test_sum_pmin_keeps_deep_water_pressure_smooth(ti32):
    """Catches eq. 4's absolute-pressure term coming back into sum_pmin (its own p_i weighted by more than the
    pressure difference p_i - p^_i around it: the lattice buckles at the paper's depth) and, through the eq. 4 run
    beside it, a measure that cannot tell an oscillating run from a smooth one."""
    flick_sum, top_sum = _flicker("sum")
    flick_sp, top_sp = _flicker("sum_pmin")
    assert flick_sum > 0.3, (flick_sum, top_sum)       # eq. 4 at 2.1 l0: the deep water's pressure alternates
    assert flick_sp < 0.1, (flick_sp, top_sp)
    assert top_sp < 1.3, top_sp                        # no pressure well above rho g H in the collapse
