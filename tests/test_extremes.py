"""Numerical stability at the extremes: each ends in a stable run or a clear stop, never silent garbage.  Expected
behaviours are documented in docs/extremes.md.  Scenes are small so the tier stays fast."""
import math
import re

import numpy as np
import pytest

from taichi_mps.config import CaseError, load_case, resolve
from taichi_mps.geometry import FLUID
from taichi_mps.simulation import run_case
from taichi_mps.solver import MPSSolver, SimulationError

G = 9.81


def _box(tank, fluid, l0, **numerics):
    return {"geometry": {"tank": tank, "headroom": 0.1, "fluid": [{"min": f[0], "max": f[1]} for f in fluid]},
            "numerics": {"l0": l0, **numerics}}


def _stable(res):
    s = res.summary
    assert res.status == "ok", s["message"]
    for k, v in res.probes.items():
        assert np.all(np.isfinite(v)), k
    return s


@pytest.mark.parametrize("gamma", [0.0, 1.0])
def test_gamma_at_both_ends(ti32, gamma):
    """gamma = 0: pure divergence source; gamma = 1: pure PND source (eq. 8).  Both stay stable in a dam break."""
    case = load_case("dambreak", dim=2, overrides=["numerics.l0=0.04", f"numerics.gamma={gamma}",
                                                   "dim2.numerics.l0=0.04", "numerics.t_end=0.15"])
    s = _stable(run_case(case, None))
    assert s["excluded_particles"] == 0 and s["cg_unconverged"] == 0


@pytest.mark.slow
def test_viscosity_zero_and_huge(ti32):
    """nu = 0 compiles no viscous term; nu = 0.1 m^2/s (10^5 x water) is stable because dt obeys the explicit
    viscous limit lambda / (4 D nu), and it takes a good part of the collapse's kinetic energy (measured: 53 % of
    the inviscid kinetic energy left at t = 0.06 s)."""
    ke = {}
    for nu in (0.0, 0.1):
        case = load_case("martin_moyce", overrides=["numerics.l0=0.02", f"physics.viscosity={nu}",
                                                    "numerics.t_end=0.06"])
        res = run_case(case, None)
        s = _stable(res)
        ke[nu] = res.probes["kinetic_energy"][-1]
        if nu > 0:
            assert s["dt_max"] <= s["lambda0"] / (4 * 2 * nu) * (1 + 1e-9)
    assert ke[0.1] < 0.7 * ke[0.0], ke


def test_cg_tolerance_unreachable(ti32):
    """A tolerance f32 cannot reach (1e-7: the rounding of p leaves about 1e-6).  With numerics.cg_floor = 0 every
    solve is counted unconverged on its true residual, which stays above the tolerance and near the estimated
    reachable level, one warning names that level, and the run continues -- or stops at once with on_cg_failure =
    "stop".  Guards against a CG that reports its recursive f32 residual, which falls below any tolerance.  With the
    default floor the solves stop at cg_floor x the reachable level instead, are counted converged "at the floor",
    and their true residuals are within that bound (guards against a floor stop that stops early or reports the
    recursive residual)."""
    over = ["numerics.l0=0.04", "dim2.numerics.l0=0.04", "numerics.cg_tol=1e-7", "numerics.cg_max_iter=200"]
    case = load_case("dambreak", dim=2, overrides=over + ["numerics.cg_floor=0"])
    lines = []
    res = run_case(case, None, max_steps=10, log=lines.append)
    s = _stable(res)
    assert s["cg_unconverged"] == 10 and s["cg_residual_max"] > 1e-7 and s["cg_at_floor"] == 0
    assert 3e-7 < s["cg_reachable_max"] < 1e-5
    warn = [m for m in lines if m.startswith("warning: numerics.cg_tol")]
    assert len(warn) == 1 and "f64" in warn[0]
    its_plain = s["cg_iterations_mean"]
    case = load_case("dambreak", dim=2, overrides=over + ["numerics.cg_floor=0", 'numerics.on_cg_failure="stop"'])
    res = run_case(case, None, max_steps=10)
    assert res.status == "failed" and "did not converge" in res.summary["message"] and res.summary["steps"] == 1
    case = load_case("dambreak", dim=2, overrides=over)
    assert case.cg_floor == 2.0
    lines = []
    res = run_case(case, None, max_steps=10, log=lines.append)
    s = _stable(res)
    assert s["cg_unconverged"] == 0 and s["cg_at_floor"] >= 9, s     # the first solve has no floor estimate yet
    assert 1e-7 < s["cg_residual_max"] <= 2.0 * s["cg_reachable_max"] * 1.5, s
    assert s["cg_iterations_mean"] < its_plain, (s["cg_iterations_mean"], its_plain)
    note = [m for m in lines if m.startswith("note: numerics.cg_tol")]
    assert len(note) == 1 and "numerics.cg_floor" in note[0]


def test_very_coarse_column(ti32):
    """Five particles across the column (a/5): coarse, but stable, and the front still advances."""
    case = load_case("martin_moyce", overrides=["numerics.l0=0.04", "numerics.t_end=0.3"])
    res = run_case(case, None)
    s = _stable(res)
    assert s["particles"]["fluid"] == 5 * 10 and s["excluded_particles"] == 0
    assert res.probes["front"][-1] > 0.3


@pytest.mark.slow
def test_f32_at_fine_spacing(ti32):
    """f32 at l0 = 2.5 mm (32,000 fluid particles): the f64-accumulated CG still reaches the default tolerance."""
    raw = _box([0.4, 0.2, 0.25], [([0, 0, 0], [0.4, 0.2, 0.2])], 0.0025)
    res = run_case(resolve(raw, 2), None, max_steps=3)
    s = _stable(res)
    assert s["cg_unconverged"] == 0 and s["particles"]["fluid"] == 160 * 80


@pytest.mark.slow
def test_time_step_far_above_courant(ti32):
    """dt = 100 x the Courant step: adaptive dt keeps the run stable; without it the run stops at once and names
    the Courant number."""
    raw = _box([0.4, 0.2, 0.3], [([0, 0, 0], [0.2, 0.2, 0.15])], 0.02, dt=0.1, t_end=0.2)
    case = resolve(raw, 2)
    s = _stable(run_case(case, None))
    assert s["max_courant"] <= case.max_courant and s["dt_max"] < 0.1 / 5     # the 0.1 s step was never taken
    raw["numerics"]["adaptive_dt"] = False
    res = run_case(resolve(raw, 2), None)
    assert res.status == "failed" and "Courant number" in res.summary["message"] and res.summary["steps"] <= 2


def test_single_fluid_particle_falls_freely(ti64):
    """One fluid particle: no neighbours, p = 0, free fall z = z0 - g t^2 / 2 (to the symplectic-Euler error), then
    it lands on the floor and stays in the tank."""
    l0 = 0.02
    raw = _box([0.2, 0.2, 0.4], [([0.1, 0.1, 0.3], [0.1 + l0, 0.1 + l0, 0.3 + l0])], l0,
               precision="f64", dt=1e-3, adaptive_dt=False, max_courant=5.0)
    case = resolve(raw, 3)
    s = MPSSolver(case)
    assert s.counts()["fluid"] == 1
    i = int(np.nonzero(s.particles.kind == FLUID)[0][0])
    z0 = s.particles.x[i, -1]
    for _ in range(100):
        s.step(1e-3)
    z = s.state.x.to_numpy()[i, -1]
    t = s.t
    # x_{n+1} = x_n + dt u_{n+1}: z_n = z0 - g dt^2 n (n + 1) / 2
    assert z == pytest.approx(z0 - G * 1e-3 ** 2 * 100 * 101 / 2, abs=1e-9)
    assert z == pytest.approx(z0 - 0.5 * G * t * t, abs=G * 1e-3 * t)
    for _ in range(400):
        s.step(1e-3)
    x = s.state.x.to_numpy()[i]
    assert 0 < x[-1] < 0.1 and s.excluded == 0


def test_no_fluid_is_a_clear_error():
    raw = _box([0.4, 0.2, 0.3], [], 0.02)
    with pytest.raises(CaseError, match="no fluid block"):
        resolve(raw, 2)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_fluid_touching_the_lid(ti32, dim):
    """A closed tank filled to its lid: no free surface at all, so the quasi-compressibility term alone keeps the
    PPE definite; the run stays at rest (pressure finite, nothing moves far)."""
    l0 = 0.02 if dim == 2 else 0.04
    raw = _box([0.2, 0.2, 0.16], [([0, 0, 0], [0.2, 0.2, 0.16])], l0, t_end=0.05)
    raw["geometry"]["lid"] = True
    res = run_case(resolve(raw, dim), None)
    s = _stable(res)
    assert s["excluded_particles"] == 0
    # the start from rest stirs it a little (measured at Courant 0.3: 1.1e-3 of the potential-energy scale in 3-D,
    # 2.3e-4 in 2-D); a blow-up reaches that scale in a few steps
    assert res.probes["kinetic_energy"].max() < 3e-3 * 1000 * G * 0.16 * 0.2 ** (dim - 1) * 0.16


def _poison(field: str, k: int, comp: int, value: float):
    """A coarse 2-D dam break after one step, with fluid particle k's ``field`` component set to ``value``."""
    case = load_case("dambreak", dim=2, overrides=["numerics.l0=0.04", "dim2.numerics.l0=0.04"])
    s = MPSSolver(case)
    s.step(s.choose_dt(0.0))
    f = getattr(s.state, field)
    a = f.to_numpy()
    i = int(np.nonzero(s.particles.kind == FLUID)[0][k])
    a[i, comp] = value
    f.from_numpy(a)
    return case, s, i


def test_nan_stops_with_phase_and_particle(ti32):
    """A non-finite value is never taken for an escaping particle: the step stops within one step, naming the phase
    and a particle where it appeared (to within one neighbourhood: a NaN spreads to every neighbour in the step it
    appears, and the lowest id of the non-finite set is named)."""
    case, s, i = _poison("v", 17, 0, math.nan)
    with pytest.raises(SimulationError) as e:
        for _ in range(3):
            s.step(s.choose_dt(0.0))
    msg = str(e.value)
    named = int(re.search(r"particle (\d+)", msg).group(1))
    x = s.particles.x
    assert np.linalg.norm(x[named] - x[i]) <= case.re_lap * case.l0 * 1.5, (named, i)
    assert "steps 2-3" in msg and "non-finite" in msg
    assert s.step_count == 1


def test_inf_position_stops(ti32):
    case, s, i = _poison("x", 5, 1, math.inf)
    with pytest.raises(SimulationError, match=f"particle {i} after the update"):
        s.step(s.choose_dt(0.0))


@pytest.mark.long
def test_long_still_water(ti32):
    """>= 20,000 steps of still water: bottom pressure and fluid volume drift < 1 %, no explosion.  About 6 min on
    one core; run with ``pytest -m long`` (measured result in docs/extremes.md)."""
    raw = _box([0.3, 0.2, 0.15], [([0, 0, 0], [0.3, 0.2, 0.1])], 0.01, t_end=100.0)
    raw["output"] = {"probe_interval": 0.05}
    raw["probes"] = [{"name": "P", "kind": "pressure", "position": [0.15, 0.1, 0.0], "expected": 981.0}]
    res = run_case(resolve(raw, 2), None, max_steps=20000)
    s = _stable(res)
    assert s["steps"] == 20000 and s["excluded_particles"] == 0
    t, p, vol = res.probes["time"], res.probes["P"], res.probes["fluid_volume"]
    early = (t > 3.0) & (t < 4.0)      # after the first seconds of lattice settling (p falls ~2 % from t = 1 to 3 s)
    late = t > t[-1] - 1.0
    drift_p = p[late].mean() / p[early].mean() - 1
    drift_v = vol[late].mean() / vol[early].mean() - 1
    p13 = p[(t > 1.0) & (t < 2.0)].mean() / p[early].mean() - 1
    print(f"\nlong still water: {s['steps']} steps to t = {s['t']:.2f} s; bottom pressure {p[late].mean():.1f} Pa "
          f"(rho g h = 981.0), drift {100 * drift_p:+.3f} %; volume drift {100 * drift_v:+.3f} %; "
          f"{s['loop_time_s']:.0f} s; settling from t = 1-2 s to 3-4 s: {100 * p13:+.2f} %")
    assert abs(drift_p) < 0.01 and abs(drift_v) < 0.01
    # only 10 layers deep: the level itself is coarse (measured +3.1 %), the still-water accuracy tests are elsewhere
    assert abs(p[late].mean() / 981.0 - 1) < 0.05
