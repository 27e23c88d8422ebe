"""Prescribed tank motion: analytic kinematics, walls that follow it exactly, and nothing of it in a fixed tank."""
import numpy as np
import pytest

from taichi_mps.config import CaseError, load_case, resolve
from taichi_mps.geometry import FLUID
from taichi_mps.motion import Motion
from taichi_mps.solver import MPSSolver


def test_sinusoid_kinematics():
    m = Motion("sinusoid", 3, axis=0, amplitude=0.0575, omega=4.49, start=0.2)
    assert np.all(m.displacement(0.1) == 0) and np.all(m.velocity(0.1) == 0)
    t = 0.2 + np.linspace(0.01, 2, 7)
    for ti_ in t:
        th = 4.49 * (ti_ - 0.2)
        assert m.displacement(ti_)[0] == pytest.approx(0.0575 * np.sin(th))
        assert m.velocity(ti_)[0] == pytest.approx(0.0575 * 4.49 * np.cos(th))
        assert m.acceleration(ti_)[0] == pytest.approx(-0.0575 * 4.49**2 * np.sin(th))
        h = 1e-6
        fd = (m.displacement(ti_ + h) - m.displacement(ti_ - h)) / (2 * h)
        np.testing.assert_allclose(fd, m.velocity(ti_), atol=1e-6)
    assert m.displacement(1.0)[1] == 0 and m.displacement(1.0)[2] == 0


def test_table_motion():
    m = Motion("table", 2, times=(0.0, 1.0, 2.0), table=((0.0, 0.0), (0.1, 0.0), (0.1, 0.05)))
    np.testing.assert_allclose(m.displacement(0.5), [0.05, 0.0])
    np.testing.assert_allclose(m.velocity(0.5), [0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(m.displacement(1.5), [0.1, 0.025])


def test_fixed_tank_has_no_motion_state(ti32):
    s = MPSSolver(load_case("dambreak", dim=2))
    assert s.motion is None and s.x0 is None


@pytest.mark.parametrize("dim", [2, 3])
def test_walls_follow_the_tank(ti32, dim):
    over = ["dim3.numerics.l0=0.04"] if dim == 3 else ["numerics.l0=0.02"]
    s = MPSSolver(load_case("sloshing", dim=dim, overrides=over))
    x0 = s.particles.x.copy()
    solid = s.particles.kind != FLUID
    vmax = 0.0
    for _ in range(5):
        vmax = s.step(s.choose_dt(vmax)).max_speed
    d, u = s.motion.displacement(s.t), s.motion.velocity(s.t)
    assert d[0] != 0
    x, v = s.state.x.to_numpy(), s.state.v.to_numpy()
    np.testing.assert_allclose(x[solid], x0[solid] + d, atol=1e-6)
    np.testing.assert_allclose(v[solid], np.broadcast_to(u, v[solid].shape), atol=1e-6)
    assert s.excluded == 0


@pytest.mark.parametrize("motion,needle", [
    ({"type": "spin"}, "motion.type"),
    ({"type": "sinusoid", "omega": 1.0}, "missing required key 'amplitude'"),
    ({"type": "sinusoid", "amplitude": 0.1, "omega": -1.0}, "motion.omega: must be > 0"),
    ({"type": "sinusoid", "amplitude": 0.1, "omega": 1.0, "axis": "y"}, "needs the 3-D form"),
    ({"type": "table", "times": [0.0, 0.0], "displacement": [[0, 0, 0], [1, 0, 0]]}, "increase strictly"),
])
def test_bad_motion(motion, needle):
    raw = {"geometry": {"tank": [1, 1, 1], "fluid": [{"min": [0, 0, 0], "max": [0.5, 1, 0.5]}]},
           "numerics": {"l0": 0.05}, "motion": motion}
    with pytest.raises(CaseError) as e:
        resolve(raw, 2)
    assert needle in str(e.value)
