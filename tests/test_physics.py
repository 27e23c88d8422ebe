"""Physics: still water against rho g depth, the column collapse against Martin & Moyce (1952), and the dam breaks'
wall impact.  The default command (CI) runs the 2-D still water and the 2-D dam break's impact; the rest are the
slow tier (``pytest -m slow``; ``pytest -m "not long"`` runs both tiers)."""
import numpy as np
import pytest

from physics_util import front_error
from taichi_mps.config import load_case
from taichi_mps.geometry import FLUID
from taichi_mps.probes import ProbeSet
from taichi_mps.simulation import run_case
from taichi_mps.solver import MPSSolver

RHO, G = 1000.0, 9.81


def settle(case, t_end, t_avg):
    """Run still water; from t_avg on, collect per-particle (depth, pressure) pairs and the bottom probe."""
    s = MPSSolver(case)
    probes = ProbeSet(s, case.probes)
    H = max(b.hi[-1] for b in case.fluid)
    fluid = s.particles.kind == FLUID
    n_start = None
    pairs, bottom, vmax = [], [], 0.0
    while s.t < t_end:
        info = s.step(s.choose_dt(vmax))
        vmax = info.max_speed
        if n_start is None:
            n_start = volume_pnd(s, fluid)
        if s.t >= t_avg and s.step_count % 10 == 0:
            x, p = s.state.x.to_numpy(), s.state.p.to_numpy()
            pairs.append((H - x[fluid, -1], p[fluid]))
            bottom.append(probes.sample())
    return s, pairs, np.array(bottom), n_start, volume_pnd(s, fluid), H


def volume_pnd(s, fluid):
    """Mean PND of the fluid particles below the free-surface layers (a volume measure)."""
    n, surf = s.state.n.to_numpy(), s.state.surface.to_numpy()
    m = fluid & (surf == 0)
    return float(n[m].mean() / s.n0)


_HS = {}


def hydrostatic_2d():
    if "r" not in _HS:
        _HS["r"] = settle(load_case("hydrostatic", dim=2), t_end=1.3, t_avg=1.0)
    return _HS["r"]


def test_hydrostatic_2d_bottom_pressure_and_volume(ti32):
    s, pairs, bottom, n_start, n_end, H = hydrostatic_2d()
    pgh = RHO * G * H
    assert s.excluded == 0
    # every wall probe (bottom and two side walls, 1.0-1.3 s) within 3 % of rho g depth
    case = load_case("hydrostatic", dim=2)
    for k, pr in enumerate(case.probes):
        assert abs(bottom[:, k].mean() / pr.expected - 1) < 0.03, (pr.name, bottom[:, k].mean(), pr.expected)
    assert case.probes[0].expected == pgh
    # volume (mean PND below the surface) drift <= 1 %
    assert abs(n_end / n_start - 1) <= 0.01, (n_start, n_end)


@pytest.mark.slow
def test_hydrostatic_2d_neumann_wall_rows(ti32):
    """numerics.wall_rows = "neumann" (taichi_mps/walls.py): still water keeps every wall probe within 4 % of rho g
    depth (measured +3.0 / +1.4 / +1.5 %; the paper's wall rows +0.4 / +2.0 / +1.1 %) and its volume.  Catches a
    hydrostatic shift of the wrong sign on the wall rows (the floor probe then reads 6 % low: measured) or a wall row
    cut off from the fluid (the wall pressure falls to the compressibility's level, tens of percent)."""
    case = load_case("hydrostatic", dim=2, overrides=["numerics.wall_rows=neumann"])
    s, pairs, bottom, n_start, n_end, H = settle(case, t_end=1.0, t_avg=0.67)
    assert s.excluded == 0
    for k, pr in enumerate(case.probes):
        assert abs(bottom[:, k].mean() / pr.expected - 1) < 0.04, (pr.name, bottom[:, k].mean(), pr.expected)
    assert abs(n_end / n_start - 1) <= 0.01, (n_start, n_end)


def pressure_rms(pairs, H):
    d = np.concatenate([a for a, _ in pairs])
    p = np.concatenate([b for _, b in pairs])
    return np.sqrt(np.mean((p - RHO * G * d) ** 2)) / (RHO * G * H)


@pytest.mark.slow
def test_hydrostatic_2d_pressure_profile(ti32):
    s, pairs, bottom, n_start, n_end, H = hydrostatic_2d()
    # fluid pressure against rho g depth: RMS error <= 5 % of rho g H (all fluid particles, 1.0-1.5 s)
    assert pressure_rms(pairs, H) <= 0.05


def hydrostatic_3d():
    if "r3" not in _HS:
        case = load_case("hydrostatic", dim=3, overrides=["dim3.numerics.l0=0.05"])
        _HS["r3"] = (case,) + settle(case, t_end=1.2, t_avg=1.0)
    return _HS["r3"]


@pytest.mark.slow
def test_hydrostatic_3d_coarse(ti32):
    """3-D still water at l0 = 0.05 m (10 layers; the size CI can afford), at the default Courant 0.3.  Measured
    (2026-12-17, the wall-normal divergence): probes -1.9 / +1.3 / +6.6 % of rho g depth, RMS 2.2 %, volume drift
    +0.38 % (eq. 5's divergence: -2.5 / +2.0 / +5.4 %); at the case's default l0 = 0.025 m they read
    +0.2 / +2.0 / +2.7 % (eq. 5: +0.1 / +1.8 / +2.2 %).  Catches a missing hydrostatic ghost shift or wall row
    (tens of percent), a PND source of the wrong sign (the water compresses or swells by more than 1 %)."""
    case, s, pairs, bottom, n_start, n_end, H = hydrostatic_3d()
    assert s.excluded == 0
    assert abs(bottom[:, 0].mean() / (RHO * G * H) - 1) < 0.045, bottom[:, 0].mean()
    for k, pr in enumerate(case.probes):
        assert abs(bottom[:, k].mean() / pr.expected - 1) < 0.075, (pr.name, bottom[:, k].mean())
    assert pressure_rms(pairs, H) <= 0.05
    assert abs(n_end / n_start - 1) <= 0.01, (n_start, n_end)


_MM = {}


def martin_moyce_run():
    if "res" not in _MM:
        # to T = 2.6 (t = 0.262 s): the comparison window ends at T = 2.5
        _MM["res"] = run_case(load_case("martin_moyce", dim=2), None, t_end=0.262)
    return _MM["res"]


@pytest.mark.slow
def test_martin_moyce_front(ti32):
    res = martin_moyce_run()
    assert res.status == "ok" and res.summary["excluded_particles"] == 0
    err, T, Zref, Z = front_error(res.probes["time"], res.probes["front"])
    # measured 12.4 % at l0 = a/40 (see README): the simulated front leads the experiment, as the original MPS of
    # Koshizuka & Oka (1996) did; the 10 % goal is checked separately below and is not yet met.
    assert err < 0.15, err
    # the front accelerates and moves monotonically
    assert np.all(np.diff(Z) > 0)
    # the gap is a start-time offset, not a wrong front speed: shifted in time, the run lies on the experiment
    # (measured: lag -0.22 in T, 1.7 % after the shift); a front of the wrong speed cannot be shifted onto it
    from taichi_mps.analysis import front_metrics
    m = front_metrics(res.probes["time"], res.probes["front"], a=0.2)
    assert -0.35 < m["front_lag_T"] < 0.0, m
    assert m["front_mean_rel_error_after_shift"] < 0.04, m


@pytest.mark.slow
def test_martin_moyce_matches_original_mps(ti32):
    """Koshizuka & Oka's (1996) own MPS front (numerical reference): measured 1.9 % mean deviation."""
    from physics_util import DATA
    res = martin_moyce_run()
    d = np.loadtxt(DATA / "martin_moyce_1952_surge_front" / "pysph_koshizuka_oka1996_MPS_numerical.dat")
    T = res.probes["time"] * np.sqrt(2 * G / 0.2)
    m = (d[:, 0] >= 0.5) & (d[:, 0] <= 2.5)
    Z = np.interp(d[m, 0], T, res.probes["front"] / 0.2)
    assert np.mean(np.abs(Z - d[m, 1]) / d[m, 1]) < 0.04


@pytest.mark.slow
def test_martin_moyce_front_goal(ti32):
    """Issue #15's restated goal, since the experiment's release lags (README): the front Z(T) within 3 % of Martin
    & Moyce after the best start shift, the shift within 0.35 in T, and within 15 % raw (0.5 <= T <= 2.5).
    Measured at a/40 with the default models: 12.4 % raw, 1.5 % after dT = -0.23.  Guards against a front that runs
    at the wrong speed (no shift fixes that) or starts far too early or late."""
    from taichi_mps.analysis import column_width, front_metrics
    res = martin_moyce_run()
    case = load_case("martin_moyce", dim=2)
    f = front_metrics(res.probes["time"], res.probes["front"], column_width(case))
    assert f["front_mean_rel_error_vs_experiment"] < 0.15
    assert f["front_mean_rel_error_after_shift"] < 0.03 and abs(f["front_lag_T"]) <= 0.35


@pytest.mark.slow
def test_dambreak_3d_default_impact(ti32):
    case = load_case("dambreak", dim=3)
    res = run_case(case, None)
    s = res.summary
    assert s["status"] == "ok" and s["excluded_particles"] == 0
    t, P1, front = res.probes["time"], res.probes["P1"], res.probes["front"]
    L = case.tank[0]
    arrive = t[np.argmax(front >= L - case.l0)]
    assert 0.4 < arrive < 0.9                              # the front reaches the far wall
    assert np.all(np.abs(P1[t < arrive - 0.05]) < 1.0)     # dry wall before
    after = (t > arrive) & (t < arrive + 0.3)
    # impact: well above zero, of order rho g H (measured peak 0.49 rho g H with the 3-D defaults of 2026-12-16,
    # 0.64 before; a wall that the PPE does not load stays near 0)
    assert P1[after].max() > 0.3 * RHO * G * 0.6


def test_dambreak_2d_default_impact(ti32):
    """The 2-D form (Buchner 2002 geometry) runs its default to the end; P1 rises after the front reaches the wall.
    Measured with the default models of 2026-12-16: first impact at t* = 2.65-2.69 (experiment 2.48), plateau p*
    0.39-0.41 over t* 3.0-5.5 (README).  Guards against a dry wall that never loads, a load before the water
    arrives, energy created by the scheme, or lost volume."""
    case = load_case("dambreak", dim=2)
    res = run_case(case, None, t_end=1.42)  # t* = 5.75, past the comparison window
    s = res.summary
    assert s["status"] == "ok" and s["excluded_particles"] == 0
    ts = res.probes["time"] * np.sqrt(G / 0.6)
    ps = res.probes["P1"] / (RHO * G * 0.6)
    arrive = ts[np.argmax(res.probes["front"] >= case.tank[0] - case.l0)]
    assert 2.0 < arrive < 3.2
    assert np.all(np.abs(ps[ts < arrive - 0.2]) < 0.01)
    late = (ts > 3.5) & (ts < 5.5)
    assert 0.1 < ps[late].mean() < 1.0
    # energy: MPS is dissipative, so kinetic + potential energy must never grow beyond its initial value
    E = res.probes["kinetic_energy"] + res.probes["potential_energy"]
    assert E.max() <= 1.005 * E[0], (E.max() / E[0])
    assert res.probes["kinetic_energy"].max() > 0.2 * E[0]          # the collapse really converts potential energy
    # fluid volume from the PND (particles x l0^2 / mean n*/n0 inside): measured within +0.7 % over the run
    v = res.probes["fluid_volume"]
    assert np.abs(v / v[0] - 1).max() < 0.02


@pytest.mark.slow
def test_sloshing_2d_static_probes(ti32):
    """Before the motion starts the wall probes read rho g (0.144 - z) within 5 % (issue #3).  Measured with the 2-D
    default p = 0 on the surface and the default models of 2026-12-16: P1 +1.7 %, P2 -0.5 % (before: -4.4 / -2.9 %;
    with the extrapolated surface pressure: +3.8 %, +11.8 %)."""
    case = load_case("sloshing", dim=2, overrides=["motion.start=10.0", "numerics.t_end=0.8"])
    res = run_case(case, None)
    assert res.status == "ok"
    t = res.probes["time"]
    assert case.surface_pressure == "zero"
    for name, z in (("P1", 0.10), ("P2", 0.12)):
        p = res.probes[name][t > 0.4].mean()
        assert abs(p / (RHO * G * (0.144 - z)) - 1) < 0.05, (name, p)
