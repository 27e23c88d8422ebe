"""The accuracy metrics themselves, on signals with known answers (the experiments' own data, synthetic signals)."""
import math

import numpy as np
import pytest

from taichi_mps import analysis as an


def test_first_crossing_interpolates():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    y = np.array([0.0, 0.0, 1.0, 1.0])
    assert an.first_crossing(t, y, 0.25) == pytest.approx(1.25)
    assert math.isnan(an.first_crossing(t, y, 2.0))


def test_dambreak_metric_of_the_experiment_is_zero():
    te, pe = an.buchner_p1()
    H, g = 0.6, 9.81
    m = an.dambreak_p1_metrics(te / math.sqrt(g / H), pe * 1000 * g * H)
    assert m["arrival_rel_error"] == pytest.approx(0, abs=1e-12)
    assert m["plateau_rel_error"] == pytest.approx(0, abs=1e-12)
    assert m["arrival_tstar_exp"] == pytest.approx(2.48, abs=0.05)      # Buchner's first impact at P1
    assert 0.5 < m["plateau_pstar_exp"] < 0.6
    # a signal 10 % late and 20 % low is measured as such
    m = an.dambreak_p1_metrics(1.1 * te / math.sqrt(g / H), 0.8 * pe * 1000 * g * H)
    assert m["arrival_rel_error"] == pytest.approx(0.1, abs=0.02)
    assert m["plateau_rel_error"] == pytest.approx(-0.2, abs=0.05)


def test_front_metric_of_the_experiment_is_zero():
    T, Z = an.martin_moyce()
    a, g = 0.2, 9.81
    m = an.front_metrics(T / math.sqrt(2 * g / a), Z * a, a, g)
    assert m["front_mean_rel_error_vs_experiment"] == pytest.approx(0, abs=1e-12)
    m = an.front_metrics(T / math.sqrt(2 * g / a), 1.1 * Z * a, a, g)
    assert m["front_mean_rel_error_vs_experiment"] == pytest.approx(0.1, abs=1e-9)
    assert m["front_mean_signed_error_vs_experiment"] == pytest.approx(0.1, abs=1e-9)
    # a run 0.2 behind the experiment in T: found as a lag of 0.2 that removes most of the error
    Tf = np.linspace(0, 3.2, 400)
    Zf = np.interp(Tf - 0.2, T, Z)
    m = an.front_metrics(Tf / math.sqrt(2 * g / a), Zf * a, a, g)
    assert m["front_mean_signed_error_vs_experiment"] < -0.02
    assert m["front_lag_T"] == pytest.approx(0.2, abs=0.011)
    assert m["front_mean_rel_error_after_shift"] < 0.01
    # Martin & Moyce's two column widths lie within a few per cent of the tabulation used above
    for k in ("a_2.25in", "a_1.125in"):
        m = an.front_metrics(T / math.sqrt(2 * g / a), Z * a, a, g)
        assert m[f"front_mean_rel_error_vs_experiment_{k}"] < 0.05


def test_original_mps_front_misses_the_experiment_by_a_start_offset():
    """Koshizuka & Oka's (1996) published MPS front, put through the issue's metric: it leads Martin & Moyce by
    14.7 % over 0.5 <= T <= 2.5 (more than the 10 % goal, and more than our a/40 run's 11.8 %), and the lead is a
    start offset: shifted by dT = -0.275 it lies on the experiment to 1.7 %. A reference, not our output."""
    T, Z = an.koshizuka_oka_mps()
    a, g = 0.2, 9.81
    m = an.front_metrics(T / math.sqrt(2 * g / a), Z * a, a, g)
    assert m["front_mean_rel_error_vs_koshizuka_oka_mps"] == pytest.approx(0, abs=1e-12)
    assert m["front_mean_rel_error_vs_experiment"] == pytest.approx(0.147, abs=0.002)
    assert m["front_mean_signed_error_vs_experiment"] > 0.14          # it leads at every point
    assert m["front_lag_T"] == pytest.approx(-0.275, abs=0.011)
    assert m["front_mean_rel_error_after_shift"] < 0.02


def test_sloshing_metric_on_a_church_roof_signal():
    """Impacts every period T, each a sharp peak followed 0.3 T later by a lower, broader second peak."""
    omega = 4.49
    T = 2 * math.pi / omega
    t = np.arange(0, 6 * T, 0.002)
    p = np.zeros_like(t)
    for k in range(1, 6):
        t0 = k * T
        p += 3000 * np.exp(-((t - t0) / 0.02) ** 2) + 1500 * np.exp(-((t - t0 - 0.3 * T) / 0.06) ** 2)
        p += 800 * ((t > t0) & (t < t0 + 0.4 * T))
    m = an.sloshing_metrics(t, p, omega)
    assert m["impacts"] == 5
    assert m["impact_period_rel_error"] == pytest.approx(0, abs=0.01)
    assert m["double_peak_fraction"] == 1.0
    assert m["second_peak_delay_s"] == pytest.approx(0.3 * T, abs=0.03)
    # a single hump per impact is not a church roof
    q = np.zeros_like(t)
    for k in range(1, 6):
        q += 2000 * np.exp(-((t - k * T) / 0.08) ** 2)
    assert an.sloshing_metrics(t, q, omega)["double_peak_fraction"] == 0.0


def test_pareto_front():
    from taichi_mps.study import pareto
    pts = [(1.0, 0.3), (2.0, 0.2), (3.0, 0.25), (4.0, 0.1), (5.0, 0.1), (float("nan"), 0.0)]
    assert pareto(pts) == [0, 1, 3]


def test_rolling_tank_metric_pairs_each_impact_with_the_experiments():
    """SPHERIC 10's metric: in a window of one period around each of the experiment's impact times, the run's
    largest sample is its impact, unless it stays below the filling's rho g h (water rising past the sensor); its
    time against the experiment's and its peak against the mean +- SD of 100 runs.  Impacts whose window was not
    run are not compared.  Guards the pairing (a late impact must count as late, not as the next one)."""
    ref = an.spheric10_impacts_reference()
    assert [r["impact"] for r in ref] == [1, 2, 3, 4]
    assert (ref[0]["mean_pa"], ref[0]["sd_pa"]) == (3710.0, 732.0)
    T = an.SPHERIC10_PERIOD
    t = np.arange(0.0, 6.6, 0.0005)
    p = 300 * (np.sin(2 * math.pi * t / T) > 0)                         # the water rising and falling past S1
    shifts, peaks = (0.05, -0.30, 0.0), (3200.0, 9000.0, 500.0)
    for r, dt, pk in zip(ref, shifts, peaks):
        p = p + pk * np.exp(-((t - r["exp_time_s"] - dt) / 0.003) ** 2)
    m = an.rolling_tank_metrics(t, p, impact_pa=912.0)
    assert m["compared"] == 3                                            # impact 4's window (to 8.1 s) was not run
    i1, i2, i3 = m["impacts"]
    assert i1["time_error_s"] == pytest.approx(0.05, abs=1e-3) and abs(i1["peak_z"]) < 1
    assert i2["time_error_s"] == pytest.approx(-0.30, abs=1e-3)
    assert i2["time_rel_error"] == pytest.approx(-0.30 / 4.0668, rel=1e-2) and i2["peak_z"] > 2
    assert not i3["impacted"]                                            # 500 + 300 Pa stays a rise, not an impact
    assert m["times_within_5pct"] == 1 and m["peaks_within_2sd"] == 1
    te, pe = an.spheric10_series()
    assert pe[(te > 2.2) & (te < 2.6)].max() == pytest.approx(ref[0]["run_peak_pa"], abs=1.0)
