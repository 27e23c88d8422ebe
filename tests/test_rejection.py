"""Steps taken again (numerics.reject_courant, taichi_mps/rejection.py): a step whose Courant number after the update
is too large is restored and taken again shorter, and the retry is the same step as one taken at that dt at once."""
import numpy as np
import pytest

from taichi_mps.config import CaseError, resolve
from taichi_mps.solver import MPSSolver

G = 9.81


def _falling_block(**numerics):
    """A 2-D block of water (0.2 x 0.2 m, l0 = 0.05 m) in free fall in the middle of a tank."""
    return {"geometry": {"tank": [1.0, 0.2, 1.2], "headroom": 0.1,
                         "fluid": [{"min": [0.4, 0.0, 0.5], "max": [0.6, 0.2, 0.7]}]},
            "numerics": {"l0": 0.05, "precision": "f64", **numerics}}


def test_a_rejected_step_is_the_shorter_step_taken_at_once(ti64):
    """dt = 0.2 s from rest: the block falls g dt^2 = 8 l0 in the step (Courant 7.8 after it), far past the auto
    threshold 2 x 0.3.  The step is rejected and taken again at dt x courant / 7.8; the result must equal, bit for
    bit, a fresh solver's step of that dt (the first step also renumbers the fluid, which the retry must not do
    again).  Catches a backup taken before the renumbering, a retry that keeps the rejected step's positions,
    velocities or pressures, a clock or step count advanced by the rejected attempt, or a threshold that never
    fires."""
    a = MPSSolver(resolve(_falling_block(), 2))
    assert a.rejection is not None and a.rejection.threshold == pytest.approx(0.6)
    info = a.step(0.2)
    assert info.rejected >= 1 and a.rejection.rejected == info.rejected
    assert info.dt < 0.2 * 0.3 / 7.0 and info.courant <= 0.6
    assert a.t == info.dt and a.step_count == 1
    b = MPSSolver(resolve(_falling_block(reject_courant=0.0), 2))
    assert b.rejection is None
    info_b = b.step(info.dt)
    assert info_b.rejected == 0
    for name in ("x", "v", "p"):
        np.testing.assert_array_equal(getattr(a.state, name).to_numpy(), getattr(b.state, name).to_numpy(), name)
    # and the fall is gravity's: v = -g dt for the block's particles (no pressure in free fall, to round-off)
    f = a.particles.kind == 0
    vz = a.state.v.to_numpy()[f, -1]
    np.testing.assert_allclose(vz, -G * info.dt, rtol=1e-6)


def test_steps_within_the_threshold_are_untouched(ti64):
    """Still water at the Courant step: no step is rejected, and the run is bit-identical to one with rejection off
    (the backup only copies).  Catches a restore or a dt change where nothing was rejected."""
    raw = {"geometry": {"tank": [0.4, 0.2, 0.3], "headroom": 0.1, "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.2, 0.2]}]},
           "numerics": {"l0": 0.04, "precision": "f64"}}
    on = MPSSolver(resolve(raw, 2))
    off = MPSSolver(resolve({**raw, "numerics": {**raw["numerics"], "reject_courant": 0.0}}, 2))
    for _ in range(15):
        dt = on.choose_dt(on.last_vmax)
        assert on.step(dt).rejected == 0
        off.step(dt)
    assert on.rejection.rejected == 0
    for name in ("x", "v", "p"):
        np.testing.assert_array_equal(getattr(on.state, name).to_numpy(), getattr(off.state, name).to_numpy(), name)


def test_retries_are_bounded_then_the_courant_stop_holds(ti64):
    """A threshold that every retry still breaks (just above the courant number, with a step far too long): after
    MAX_RETRIES the step stands and the hard Courant stop names it, instead of looping."""
    from taichi_mps.rejection import MAX_RETRIES
    from taichi_mps.solver import SimulationError
    s = MPSSolver(resolve(_falling_block(reject_courant=0.31, max_courant=0.32), 2))
    s.rejection.retry_dt = lambda dt, c: dt * 0.99        # a retry that hardly shortens the step
    with pytest.raises(SimulationError, match="Courant number"):
        s.step(0.2)
    assert s.rejection.rejected == MAX_RETRIES


@pytest.mark.parametrize("value,message", [(0.2, "above numerics.courant"), (-0.5, "above numerics.courant")])
def test_bad_thresholds_are_refused(value, message):
    with pytest.raises(CaseError, match=message):
        resolve(_falling_block(reject_courant=value), 2)
    with pytest.raises(CaseError, match="fixed step"):
        resolve(_falling_block(reject_courant=0.9, adaptive_dt=False, dt=1e-3), 2)
    assert resolve(_falling_block(adaptive_dt=False, dt=1e-3), 2).reject_courant == 0.0     # auto: never
