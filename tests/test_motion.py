"""Prescribed tank motion: analytic kinematics, walls that follow it exactly, and nothing of it in a fixed tank."""
import math

import numpy as np
import pytest

from taichi_mps.config import CaseError, load_case, resolve
from taichi_mps.geometry import FLUID
from taichi_mps.motion import Ramp, Rotation, Sinusoid, Table, embed, project
from taichi_mps.probes import ProbeSet
from taichi_mps.simulation import run_case
from taichi_mps.solver import MPSSolver


def test_sinusoid_kinematics():
    m = Sinusoid(3, axis=0, amplitude=0.0575, omega=4.49, start=0.2)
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


def _derivatives_consistent(m, times, h=1e-5):
    """velocity = d displacement/dt and acceleration = d velocity/dt (central differences)."""
    for t in times:
        fd_v = (m.displacement(t + h) - m.displacement(t - h)) / (2 * h)
        fd_a = (m.velocity(t + h) - m.velocity(t - h)) / (2 * h)
        np.testing.assert_allclose(fd_v, m.velocity(t), atol=1e-7)
        np.testing.assert_allclose(fd_a, m.acceleration(t), atol=1e-5)


def test_table_motion_is_a_smooth_path_through_its_rows():
    """The table is followed through every row, starting and ending at rest, with velocity and acceleration the
    derivatives of the displacement: no zero acceleration between rows and no spike at them (the linear table
    had both).  Guards against inconsistent kinematics, which the ghost pressures (rho a_tank) would feel."""
    m = Table(2, times=(0.0, 1.0, 2.0), table=((0.0, 0.0), (0.1, 0.0), (0.1, 0.05)))
    for t, row in zip((0.0, 1.0, 2.0), ((0.0, 0.0), (0.1, 0.0), (0.1, 0.05))):
        np.testing.assert_allclose(m.displacement(t), row, atol=1e-12)
    np.testing.assert_allclose(m.velocity(0.0), 0.0)
    np.testing.assert_allclose(m.velocity(2.0), 0.0)
    np.testing.assert_allclose(m.displacement(3.0), (0.1, 0.05))
    _derivatives_consistent(m, (0.3, 0.7, 0.999, 1.001, 1.5))
    acc = np.array([m.acceleration(t)[0] for t in np.linspace(0.01, 1.99, 199)])
    assert np.abs(acc).max() < 1.0 and np.count_nonzero(np.abs(acc) > 1e-3) > 150


def test_ramp_reaches_a_constant_acceleration():
    m = Ramp(2, axis=0, acceleration_=0.981, ramp=2.0, start=0.5)
    assert np.all(m.displacement(0.4) == 0) and np.all(m.acceleration(0.4) == 0)
    _derivatives_consistent(m, (0.6, 1.5, 2.49, 2.51, 4.0))
    for t in (2.6, 5.0):
        assert m.acceleration(t)[0] == pytest.approx(0.981)
    # after the ramp: d = a0 (t - t1)^2 / 2 + v1 (t - t1) + d1, with the ramp's exact end values
    t1 = 2.5
    d1, v1 = m.displacement(t1)[0], m.velocity(t1)[0]
    assert v1 == pytest.approx(0.981 * 2.0 / 2) and d1 == pytest.approx(0.981 * 4.0 * 0.15)
    assert m.displacement(4.0)[0] == pytest.approx(d1 + v1 * 1.5 + 0.981 * 1.5 ** 2 / 2)
    assert m.extent(4.0)[0] == pytest.approx(m.displacement(4.0)[0])


@pytest.mark.slow
def test_accelerating_tank_tilts_the_water(ti32):
    """A tank accelerating at a = g/10 along +x (ramped on over 2 s, 2.5 sloshing periods) holds its water at the
    tilted free surface z = h - (a/g)(x - L/2) with p = rho [g (h - z) + a (L/2 - x)] (time means over 2.5-3.5 s,
    2-D, l0 = 0.01 m).  Measured with the default models: wall pressures +3.4 / -2.1 %, floor 0.0 %, levels
    -1.0 / -1.1 %; on 2026-12-21 the left wall gave +3.5 to +4.3 % in runs that differ only in the order of their
    sums (2 threads): this check sits at the README's 4 % goal and fails in some of them.  Guards against a tank
    that moves the wrong way, or whose acceleration the water does not feel
    (no wall velocity in the PPE source): the tilt would reverse or vanish; and against shifting that is not
    Galilean (scaled by the tank's own speed, it put the wall pressures off by +20 / -29 %)."""
    L, h, H, a0, rho, g = 0.4, 0.15, 0.3, 0.981, 1000.0, 9.81
    raw = {"geometry": {"tank": [L, 0.2, H], "fluid": [{"min": [0, 0, 0], "max": [L, 0.2, h]}]},
           "numerics": {"l0": 0.01, "t_end": 3.5}, "output": {"probe_interval": 0.01},
           "motion": {"type": "ramp", "axis": "x", "acceleration": a0, "ramp": 2.0},
           "probes": [{"name": "PL", "kind": "pressure", "position": [0.0, 0.1, 0.05]},
                      {"name": "PR", "kind": "pressure", "position": [L, 0.1, 0.05]},
                      {"name": "PF", "kind": "pressure", "position": [L / 2, 0.1, 0.0]},
                      {"name": "GL", "kind": "wave_gauge", "position": [0.05, 0.1, 0.0]},
                      {"name": "GR", "kind": "wave_gauge", "position": [L - 0.05, 0.1, 0.0]}]}
    res = run_case(resolve(raw, 2), None, log=lambda m: None)
    assert res.status == "ok"
    p = res.probes
    w = (p["time"] > 2.5) & (p["time"] < 3.5)
    mean = {k: p[k][w].mean() for k in ("PL", "PR", "PF", "GL", "GR")}
    assert mean["PL"] == pytest.approx(rho * (g * (h - 0.05) + a0 * L / 2), rel=0.04)
    assert mean["PR"] == pytest.approx(rho * (g * (h - 0.05) - a0 * L / 2), rel=0.04)
    assert mean["PF"] == pytest.approx(rho * g * h, rel=0.03)
    # the difference of two readings each allowed 4 %: 0.04 (PL + PR) / (rho a L) = 20 % of it (measured +13 % on
    # 2026-12-21, +15.7 % on 2026-12-24's build machine, bit-identical since at least b972170); its sign and size
    # catch a tilt that reverses or vanishes
    pl, pr = rho * (g * (h - 0.05) + a0 * L / 2), rho * (g * (h - 0.05) - a0 * L / 2)
    assert mean["PL"] - mean["PR"] == pytest.approx(rho * a0 * L, rel=0.04 * (pl + pr) / (rho * a0 * L))
    assert mean["GL"] == pytest.approx(h + (a0 / g) * (L / 2 - 0.05), abs=0.003)
    assert mean["GR"] == pytest.approx(h - (a0 / g) * (L / 2 - 0.05), abs=0.003)


def test_fixed_tank_has_no_motion_state(ti32):
    s = MPSSolver(load_case("dambreak", dim=2))
    assert s.motion is None and s.x0 is None


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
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


def test_rotation_kinematics():
    """theta(t) = rate tau + A [sin(omega tau + phase) - sin(phase)], and the pose's velocity and acceleration of a
    tank point are the time derivatives of where the pose carries it (central differences), in 2-D and 3-D: guards
    against a wrong sign or missing term of omega x r, alpha x r or the centripetal omega x (omega x r)."""
    for dim, axis in ((2, 1), (3, 0), (3, 2)):
        m = Rotation(dim, axis=axis, center=(0.3, 0.2, 0.1), amplitude=np.radians(8), omega=2.0, phase=0.4,
                     start=0.1, rate=np.radians(20))
        assert m.angle(0.05) == 0 and m.pose(0.05).R.tolist() == np.eye(3).tolist()
        X = np.array([0.9, 0.4, 0.7])[: dim] if dim == 3 else np.array([0.9, 0.7])
        for t in (0.3, 1.1, 2.7):
            ps = m.pose(t)
            tau = t - 0.1
            assert m.angle(t) == pytest.approx(np.radians(20) * tau + np.radians(8) * (np.sin(2 * tau + 0.4) - np.sin(0.4)))
            h = 1e-5
            x = lambda tt: m.transform(X, tt)
            r = embed(x(t), dim) - ps.center - ps.d
            v = ps.u + np.cross(ps.omega, r)
            a = ps.a + np.cross(ps.alpha, r) + np.cross(ps.omega, np.cross(ps.omega, r))
            np.testing.assert_allclose((x(t + h) - x(t - h)) / (2 * h), project(v, dim), atol=1e-7)
            np.testing.assert_allclose((x(t + h) - 2 * x(t) + x(t - h)) / h ** 2, project(a, dim), atol=2e-4)
            assert np.linalg.norm(x(t) - project(ps.center, dim)) == pytest.approx(
                np.linalg.norm(X - project(ps.center, dim)))                 # rigid


def test_six_dof_table_kinematics():
    """A table with displacement and [roll, pitch, yaw] rows all moving: R = Rz(yaw) Ry(pitch) Rx(roll), and a
    tank point's velocity and acceleration from the pose (u + omega x r; a + alpha x r + omega x (omega x r)) are
    the time derivatives of where the pose carries it.  Guards against a wrong composition order, a missing term of
    omega (the pitch axis turned by the yaw, the roll axis by both) or of alpha (the axes' own turning)."""
    times = [0.0, 0.4, 0.9, 1.5, 2.0]
    att = [(0, 0, 0), (5, -3, 10), (-8, 6, 25), (4, 9, -15), (0, 2, 5)]
    m = Table(3, times=tuple(times), table=((0, 0, 0), (0.01, -0.02, 0.005), (0.03, 0.01, -0.01),
                                            (-0.02, 0.0, 0.02), (0, 0, 0)),
              orientation=tuple(tuple(np.radians(a)) for a in att), center=(0.3, 0.2, 0.1))
    assert m.rotates
    roll, pitch, yaw = np.radians(att[2])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    Ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    np.testing.assert_allclose(m.pose(0.9).R, Rz @ Ry @ Rx, atol=1e-12)        # the rows are passed exactly
    X = np.array([0.9, 0.4, 0.7])
    x = lambda tt: m.transform(X, tt)
    h = 1e-5
    for t in (0.2, 0.7, 1.2, 1.8):
        ps = m.pose(t)
        r = x(t) - ps.center - ps.d
        v = ps.u + np.cross(ps.omega, r)
        a = ps.a + np.cross(ps.alpha, r) + np.cross(ps.omega, np.cross(ps.omega, r))
        np.testing.assert_allclose((x(t + h) - x(t - h)) / (2 * h), v, atol=1e-7)
        np.testing.assert_allclose((x(t + h) - 2 * x(t) + x(t - h)) / h ** 2, a, atol=3e-4)
        np.testing.assert_allclose(ps.R @ ps.R.T, np.eye(3), atol=1e-12)


def test_six_dof_table_from_a_file_and_its_errors(tmp_path):
    """roll, pitch and yaw columns of a motion file give the inline orientation rows; a table with both rotation
    and orientation, a 2-D tank that would roll, and a file with rotation and roll columns are refused."""
    f = tmp_path / "m.csv"
    f.write_text("time,dx,pitch,roll,yaw\n0,0,0,0,0\n1,0.01,2,-3,4\n2,0,0,0,0\n")
    base = {"geometry": {"tank": [1, 1, 1], "fluid": [{"min": [0, 0, 0], "max": [0.5, 1, 0.5]}]},
            "numerics": {"l0": 0.05}}
    a = resolve({**base, "motion": {"type": "table", "file": str(f), "center": [0.5, 0.5, 0]}}, 3).motion
    b = resolve({**base, "motion": {"type": "table", "times": [0, 1, 2], "center": [0.5, 0.5, 0],
                                    "displacement": [[0, 0, 0], [0.01, 0, 0], [0, 0, 0]],
                                    "orientation": [[0, 0, 0], [-3, 2, 4], [0, 0, 0]]}}, 3).motion
    for t in (0.5, 1.0, 1.7):
        np.testing.assert_allclose(a.pose(t).R, b.pose(t).R, atol=1e-12)
        np.testing.assert_allclose(a.pose(t).omega, b.pose(t).omega, atol=1e-12)
    for motion, dim, needle in (
            ({"type": "table", "times": [0, 1], "rotation": [0, 1], "orientation": [[0, 0, 0], [1, 0, 0]]}, 3,
             "not both"),
            ({"type": "table", "times": [0, 1], "orientation": [[0, 0, 0], [1, 0, 0]]}, 2, "turns about y only"),
            ({"type": "table", "times": [0, 1], "orientation": [[0, 0, 0]]}, 3, "same length")):
        with pytest.raises(CaseError, match=needle):
            resolve({**base, "motion": motion}, dim)
    f.write_text("time,rotation,roll\n0,0,0\n1,1,1\n")
    with pytest.raises(CaseError, match="not both"):
        resolve({**base, "motion": {"type": "table", "file": str(f)}}, 3)


def test_turning_tank_domain_holds_the_walls(ti32):
    """The domain of a rolling tank holds its walls at every angle it reaches (none is excluded), and walls and
    ghosts sit at c + R (x0 - c) with the tank's velocity omega x r."""
    raw = {"geometry": {"tank": [0.6, 0.2, 0.4], "fluid": [{"min": [0, 0, 0], "max": [0.6, 0.2, 0.1]}]},
           "numerics": {"l0": 0.02, "t_end": 0.5},
           "motion": {"type": "rotation", "axis": "y", "center": [0.3, 0.1, 0.0], "amplitude": 30.0, "omega": 6.0,
                      "phase": -90.0 * np.pi / 180}}
    s = MPSSolver(resolve(raw, 2))
    x0 = s.particles.x.copy()
    solid = s.particles.kind != FLUID
    vmax = 0.0
    while s.t < 0.5:
        vmax = s.step(s.choose_dt(vmax)).max_speed
    assert s.excluded == 0
    th = s.motion.angle(s.t)
    assert abs(np.degrees(th)) > 20
    x, v = s.state.x.to_numpy(), s.state.v.to_numpy()
    np.testing.assert_allclose(x[solid], s.motion.transform(x0[solid], s.t), atol=1e-5)
    c = np.array([0.3, 0.0])
    w = s.motion.angle(s.t, 1)
    r = x[solid] - c
    np.testing.assert_allclose(v[solid], w * np.stack([r[:, 1], -r[:, 0]], axis=1), atol=1e-5)


@pytest.mark.slow
def test_turning_tank_holds_solid_body_rotation(ti32):
    """A closed 2-D tank full of water turning at a constant omega = 4 rad/s about its centre, gravity off, the water
    started in rigid rotation: the water keeps turning with the tank and its pressure is p_c + rho omega^2 r^2 / 2
    (p_c fitted).  Measured after 1 s (0.64 turns, l0 = 0.01 m): pressure RMS error 2.1 % of rho omega^2 (L/2)^2 / 2,
    fitted rho omega^2 / 2 within 2.7 %, velocity RMS error 2.5 % of omega L / 2.  Guards against walls that turn
    without the velocity omega x r (the run blows up), a tank that does not turn under the spinning water (29 % /
    16 % / 36 %), or a wrong sign of the rotation."""
    om, L, l0 = 4.0, 0.4, 0.01
    c = [L / 2, 0.05, L / 2]
    raw = {"geometry": {"tank": [L, 0.1, L], "lid": True,
                        "fluid": [{"min": [0, 0, 0], "max": [L, 0.1, L], "angular_velocity": [0, om, 0], "center": c}]},
           "physics": {"gravity": 0.0}, "numerics": {"l0": l0},
           "motion": {"type": "rotation", "axis": "y", "center": c, "rate": float(np.degrees(om))}}
    s = MPSSolver(resolve(raw, 2))
    vmax = 0.0
    while s.t < 1.0:
        vmax = s.step(s.choose_dt(vmax)).max_speed
    f = s.particles.kind == FLUID
    x, p, u = s.state.x.to_numpy()[f], s.state.p.to_numpy()[f], s.state.v.to_numpy()[f]
    r = x - np.array([L / 2, L / 2])
    r2 = (r ** 2).sum(axis=1)
    scale = 0.5 * 1000.0 * om ** 2 * (L / 2) ** 2
    res = p - 0.5 * 1000.0 * om ** 2 * r2
    res -= res.mean()
    assert np.sqrt(np.mean(res ** 2)) < 0.06 * scale
    slope = np.linalg.lstsq(np.stack([r2, np.ones_like(r2)], axis=1), p, rcond=None)[0][0]
    assert slope == pytest.approx(0.5 * 1000.0 * om ** 2, rel=0.08)
    rigid = om * np.stack([r[:, 1], -r[:, 0]], axis=1)             # omega y x r in the x-z plane
    assert np.sqrt(np.mean(((u - rigid) ** 2).sum(axis=1))) < 0.08 * om * L / 2
    assert s.excluded == 0


@pytest.mark.slow
def test_slowly_tilted_tank_keeps_a_level_surface(ti32):
    """A 2-D tank tilted by 10 degrees about its floor's centre over 1.5 s (an orientation table) and held: the water
    surface stays level in the lab frame and the pressure is hydrostatic below it; two wall probes, which turn with
    the tank, read the difference rho g (z_left - z_right) of their turned points (time means over 2.3-3 s,
    l0 = 0.01 m).  Measured: surface slope +0.003 (the floor's is 0.176), pressure RMS 3.2 % of rho g h,
    P_right - P_left +1 % of its hydrostatic value.  Guards against probes that do not turn with the tank (the
    difference is then about 0), a wrong sense of rotation (the difference changes sign), or water that follows
    the walls instead of gravity."""
    L, H, h, l0 = 0.4, 0.3, 0.15, 0.01
    raw = {"geometry": {"tank": [L, 0.2, H], "fluid": [{"min": [0, 0, 0], "max": [L, 0.2, h]}]},
           "numerics": {"l0": l0, "t_end": 3.0},
           "motion": {"type": "table", "times": [0.0, 0.5, 2.0], "rotation": [0.0, 0.0, 10.0], "center": [L / 2, 0.1, 0.0]},
           "probes": [{"name": "PL", "kind": "pressure", "position": [0.0, 0.1, 0.05]},
                      {"name": "PR", "kind": "pressure", "position": [L, 0.1, 0.05]},
                      {"name": "G_mid", "kind": "wave_gauge", "position": [L / 2, 0.1, 0.0]},
                      {"name": "G_left", "kind": "wave_gauge", "position": [0.1, 0.1, 0.0]},
                      {"name": "G_left_highest", "kind": "wave_gauge", "position": [0.1, 0.1, 0.0],
                       "method": "highest"}]}
    case = resolve(raw, 2)
    s = MPSSolver(case)
    probes = ProbeSet(s, case.probes)
    vmax, slopes, rms, samples, levels_mid = 0.0, [], [], [], []
    f = s.particles.kind == FLUID
    while s.t < 3.0:
        vmax = s.step(s.choose_dt(vmax)).max_speed
        if s.t > 2.3 and s.step_count % 5 == 0:
            x, p, sf = s.state.x.to_numpy(), s.state.p.to_numpy(), s.state.surface.to_numpy() == 1
            cols = [(x0, x[f & (np.abs(x[:, 0] - x0) < l0), 1].max()) for x0 in np.arange(0.1, 0.3, 0.02)]
            k, z0 = np.polyfit(*zip(*cols), 1)                      # the top of the water across the middle
            slopes.append(k)
            level = z0 + k * x[:, 0] + 0.5 * l0
            levels_mid.append(z0 + k * L / 2 + 0.5 * l0)
            inner = f & ~sf
            rms.append(np.sqrt(np.mean((p[inner] - 1000 * 9.81 * (level[inner] - x[inner, 1])) ** 2)))
            samples.append(probes.sample())
    assert s.excluded == 0
    assert np.degrees(s.motion.angle(s.t)) == pytest.approx(10.0)
    assert abs(np.mean(slopes)) < 0.02
    assert np.mean(rms) < 0.05 * 1000 * 9.81 * h
    pl, pr = np.mean(samples, axis=0)[:2]
    zl, zr = s.motion.transform(np.array([[0.0, 0.05], [L, 0.05]]), s.t)[:, 1]
    assert zl - zr > 0.06                                          # +10 degrees about y lowers the +x side
    assert pr - pl == pytest.approx(1000 * 9.81 * (zl - zr), rel=0.1)
    # wave gauges turn with the tank: each reads, along the tank's tilted up from its foot on the floor, the
    # distance to the level surface (the top of the water measured above, 0.144 m).  Measured: +2.0 / +2.9 mm
    # (fraction gauge, centre / left foot), +1.6 mm (highest particle, left).  A gauge left vertical in the lab
    # would read the level itself at the left foot, which the tilt raises by 17 mm: 15 mm off.
    names = [p.name for p in case.probes]
    means = dict(zip(names, np.mean(samples, axis=0)))
    th = s.motion.angle(s.t)
    for name, x0 in (("G_mid", L / 2), ("G_left", 0.1), ("G_left_highest", 0.1)):
        foot_z = s.motion.transform(np.array([x0, 0.0]), s.t)[1]
        want = (np.mean(levels_mid) - foot_z) / math.cos(th)
        assert means[name] == pytest.approx(want, abs=0.4 * l0), name


@pytest.mark.slow
def test_tank_tilted_about_two_axes_keeps_a_level_surface(ti32):
    """A 3-D tank rolled by 6 degrees and pitched by 8 degrees together (an orientation table, over 1.5 s) and held:
    the water's surface stays level in the lab frame and the pressure is hydrostatic below it; probes on opposite
    walls (x and y), which turn with the tank, differ by rho g times the height between their turned points (time
    means over 2.3-3 s, l0 = 12.5 mm; the pitch puts the x pair 42 mm apart, the roll the y pair 31 mm).  Guards
    against a roll or pitch of the wrong sense (that pair's difference changes sign) or lost in the composition (it
    falls to about 0), probes that do not turn with the tank, and water that follows the walls instead of gravity
    (the floor slopes 0.14 and 0.105).  The order of composition, which at these angles moves the probes by 0.2 mm,
    is test_six_dof_table_kinematics's."""
    L, W, H, h, l0 = 0.3, 0.3, 0.25, 0.1, 0.0125
    walls = [[0.0, W / 2, 0.04], [L, W / 2, 0.04], [L / 2, 0.0, 0.04], [L / 2, W, 0.04]]
    raw = {"geometry": {"tank": [L, W, H], "fluid": [{"min": [0, 0, 0], "max": [L, W, h]}], "lid": True},
           "numerics": {"l0": l0, "t_end": 3.0},
           "motion": {"type": "table", "times": [0.0, 0.5, 2.0], "center": [L / 2, W / 2, 0.0],
                      "orientation": [[0, 0, 0], [0, 0, 0], [6.0, 8.0, 0.0]]},
           "probes": [{"name": n, "kind": "pressure", "position": x} for n, x in zip(("XM", "XP", "YM", "YP"), walls)]}
    case = resolve(raw, 3)
    s = MPSSolver(case)
    probes = ProbeSet(s, case.probes)
    vmax, slopes, rms, samples = 0.0, [], [], []
    f = s.particles.kind == FLUID
    while s.t < 3.0:
        vmax = s.step(s.choose_dt(vmax)).max_speed
        if s.t > 2.3 and s.step_count % 5 == 0:
            x, p, sf = s.state.x.to_numpy(), s.state.p.to_numpy(), s.state.surface.to_numpy() == 1
            cols = []
            for x0 in np.arange(0.08, 0.23, 0.03):
                for y0 in np.arange(0.08, 0.23, 0.03):
                    c = f & (np.abs(x[:, 0] - x0) < l0) & (np.abs(x[:, 1] - y0) < l0)
                    if c.any():
                        cols.append((x0, y0, x[c, 2].max()))
            A = np.array([[1.0, a, b] for a, b, _ in cols])
            z0, kx, ky = np.linalg.lstsq(A, np.array([c[2] for c in cols]), rcond=None)[0]
            slopes.append((kx, ky))
            level = z0 + kx * x[:, 0] + ky * x[:, 1] + 0.5 * l0
            inner = f & ~sf
            rms.append(np.sqrt(np.mean((p[inner] - 1000 * 9.81 * (level[inner] - x[inner, 2])) ** 2)))
            samples.append(probes.sample())
    assert s.excluded == 0
    assert np.all(np.abs(np.mean(slopes, axis=0)) < 0.02), np.mean(slopes, axis=0)
    assert np.mean(rms) < 0.05 * 1000 * 9.81 * h
    z = s.motion.transform(np.array(walls), s.t)[:, 2]
    xm, xp, ym, yp = np.mean(samples, axis=0)
    assert z[1] - z[0] < -0.03 and z[3] - z[2] > 0.02        # +pitch lowers the +x wall, +roll lifts the +y wall
    assert xp - xm == pytest.approx(1000 * 9.81 * (z[0] - z[1]), rel=0.1)
    assert yp - ym == pytest.approx(1000 * 9.81 * (z[2] - z[3]), rel=0.1)


@pytest.mark.parametrize("motion,needle", [
    ({"type": "spin"}, "motion.type"),
    ({"type": "table", "times": [0.0, 1.0]}, "needs displacement rows, rotation or orientation rows"),
    ({"type": "table", "times": [0.0, 1.0], "rotation": [0.0]}, "same length"),
    ({"type": "rotation", "center": [0.5, 0.5, 0.5]}, "needs an amplitude"),
    ({"type": "rotation", "center": [0.5, 0.5, 0.5], "amplitude": 5.0}, "needs omega > 0"),
    ({"type": "rotation", "axis": "x", "center": [0.5, 0.5, 0.5], "rate": 5.0}, "turns about y"),
    ({"type": "rotation", "rate": 5.0}, "missing required key 'center'"),
    ({"type": "sinusoid", "omega": 1.0}, "missing required key 'amplitude'"),
    ({"type": "sinusoid", "amplitude": 0.1, "omega": -1.0}, "motion.omega: must be > 0"),
    ({"type": "sinusoid", "amplitude": 0.1, "omega": 1.0, "axis": "y"}, "needs the 3-D form"),
    ({"type": "table", "times": [0.0, 0.0], "displacement": [[0, 0, 0], [1, 0, 0]]}, "increase strictly"),
    ({"type": "ramp", "ramp": 1.0}, "missing required key 'acceleration'"),
    ({"type": "ramp", "acceleration": 1.0, "ramp": 0.0}, "motion.ramp: must be > 0"),
])
def test_bad_motion(motion, needle):
    raw = {"geometry": {"tank": [1, 1, 1], "fluid": [{"min": [0, 0, 0], "max": [0.5, 1, 0.5]}]},
           "numerics": {"l0": 0.05}, "motion": motion}
    with pytest.raises(CaseError) as e:
        resolve(raw, 2)
    assert needle in str(e.value)


@pytest.mark.parametrize("dim", [2, 3])
def test_sensor_faces_and_the_front_turn_with_the_tank(ti64, dim):
    """In a tank turned by 30 degrees, with the water and a pressure field carried rigidly with it, a sensor face
    (diameter) and the front read what they read in the unturned tank, to round-off.  The field varies along the
    face as (s / l0)^2 (s: the distance along the tank's wall from the sensor's centre), so a face left in the
    lab's orientation, or a front measured along the lab's x, reads differently (checked: 5 % and more)."""
    l0 = 0.02 if dim == 2 else 0.05
    raw = {"geometry": {"tank": [1.0, 0.5, 0.6], "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.4]}]},
           "numerics": {"l0": l0, "precision": "f64", "t_end": 1.0},
           "probes": [{"name": "face", "kind": "pressure", "position": [0.0, 0.25, 0.2], "diameter": 8 * l0},
                      {"name": "front", "kind": "front"}],
           "motion": {"type": "rotation", "axis": "y", "center": [0.5, 0.25, 0.3], "rate": 30.0}}
    case = resolve(raw, dim)
    s = MPSSolver(case)
    X = s.state.x.to_numpy().copy()
    zc = 0.2

    def field(Xref):
        return 1000.0 + 500.0 * ((Xref[:, -1] - zc) / l0) ** 2

    def read(t):
        s.t = t
        x = s.motion.transform(X, t)
        s.state.x.from_numpy(x.astype(X.dtype))
        s.state.p.from_numpy(field(X).astype(X.dtype))
        s.grid.build(s.state.x, s.state.active)
        return ProbeSet(s, case.probes).sample()[-2:]
    face0, front0 = read(0.0)
    face1, front1 = read(1.0)                          # turned by 30 degrees about y
    assert front0 == pytest.approx(0.4, abs=0.5 * l0)
    assert face1 == pytest.approx(face0, rel=1e-9) and front1 == pytest.approx(front0, abs=1e-6)
    # what a lab-frame face would have read: the same disc, its normal along the lab's x
    lab = ProbeSet(s, case.probes)
    c = s.motion.transform(np.array(case.probes[0].position), 1.0)
    got = lab.reader("pressure")._pressure(lab._pad(c), (1.0, 0.0, 0.0), 4 * l0, case.probes[0].radius * l0, 0)
    assert abs(got / face0 - 1) > 0.05
    # and a front along the lab's x, from the turned upstream wall's foot
    pr = case.probes[1]
    wall = s.motion.transform(np.zeros(dim), 1.0)
    x_lab = lab.reader("front")._front(1.0, 0.0, 0.0, pr.min_neighbours, float(s.origin[0]), -1e30) - wall[0] + 0.5 * l0
    assert abs(x_lab / front0 - 1) > 0.05


@pytest.mark.parametrize("fluid,needle", [
    ({"min": [0, 0, 0], "max": [0.5, 1, 0.5], "velocity": [0, 1.0, 0]}, "x and z"),
    ({"min": [0, 0, 0], "max": [0.5, 1, 0.5], "angular_velocity": [1.0, 0, 0]}, "turns about y"),
    ({"min": [0, 0, 0], "max": [0.5, 1, 0.5], "spin": 1.0}, "unknown key 'spin'"),
])
def test_bad_fluid_velocity(fluid, needle):
    raw = {"geometry": {"tank": [1, 1, 1], "fluid": [fluid]}, "numerics": {"l0": 0.05}}
    with pytest.raises(CaseError) as e:
        resolve(raw, 2)
    assert needle in str(e.value)


def test_fluid_block_starts_with_its_velocity(ti32):
    """velocity + angular_velocity x (x - center), per block, in the particle order the solver uses."""
    raw = {"geometry": {"tank": [1, 1, 1], "fluid": [
        {"min": [0, 0, 0], "max": [0.4, 1, 0.4], "velocity": [0.5, 0, -0.2]},
        {"min": [0.6, 0, 0], "max": [1.0, 1, 0.4], "angular_velocity": [0, 2.0, 0], "center": [0.8, 0, 0.2]}]},
        "numerics": {"l0": 0.05}}
    s = MPSSolver(resolve(raw, 2))
    x, v, k = s.state.x.to_numpy(), s.state.v.to_numpy(), s.particles.kind
    a = (k == FLUID) & (x[:, 0] < 0.5)
    b = (k == FLUID) & (x[:, 0] > 0.5)
    np.testing.assert_allclose(v[a], np.broadcast_to([0.5, -0.2], v[a].shape), atol=1e-6)
    r = x[b] - [0.8, 0.2]
    np.testing.assert_allclose(v[b], 2.0 * np.stack([r[:, 1], -r[:, 0]], axis=1), atol=1e-6)
    assert np.all(v[k != FLUID] == 0)


_FILE_CASE = """
[geometry]
tank = [1.0, 0.1, 0.6]
[[geometry.fluid]]
min = [0.0, 0.0, 0.0]
max = [1.0, 0.1, 0.1]
[numerics]
l0 = 0.05
t_end = 0.01
[motion]
type = "table"
file = "{file}"
axis = "y"
center = [0.5, 0.05, 0.0]
"""


def _file_case(tmp_path, text, name="roll.csv", file=None):
    (tmp_path / "motions").mkdir(exist_ok=True)
    (tmp_path / "motions" / name).write_text(text)
    case = tmp_path / "case.toml"
    case.write_text(_FILE_CASE.format(file=file or f"motions/{name}"))
    return case


def test_motion_file_gives_the_inline_table(tmp_path):
    """A [motion] table read from a CSV file (path relative to the case file) is the table its rows give inline:
    same times, displacement and angles, so the same kinematics.  Guards the column mapping (dx/dz in 2-D, degrees
    to radians) of the measured roll history the rolling tank follows."""
    rows = [(0.0, 0.0, 0.0, 0.0), (0.5, 0.01, -0.002, 2.0), (1.0, 0.0, 0.003, -3.0), (1.5, 0.0, 0.0, 0.0)]
    path = _file_case(tmp_path, "time,dx,dz,rotation\n" + "".join(f"{t},{x},{z},{a}\n" for t, x, z, a in rows))
    m = load_case(str(path)).motion
    inline = Table(2, times=tuple(r[0] for r in rows), table=tuple((r[1], r[2]) for r in rows),
                   angles=tuple(math.radians(r[3]) for r in rows), axis=1, center=(0.5, 0.05, 0.0))
    for t in (0.2, 0.5, 0.77, 1.3):
        np.testing.assert_allclose(m.displacement(t), inline.displacement(t), atol=1e-15)
        assert m.angle(t, 2) == pytest.approx(inline.angle(t, 2), abs=1e-12)
    assert math.degrees(m.angle(0.5)) == pytest.approx(2.0)


def test_long_measured_table_is_a_clamped_spline():
    """The spline's tridiagonal solve (O(n), for a measured history of thousands of rows) passes through every row
    and is clamped at both ends, with acceleration the second derivative; a dense solve would take n^2 memory."""
    t = np.linspace(0.0, 8.0, 4001)
    a = np.radians(4.0) * np.sin(3.84 * t) * (1 - np.exp(-t))
    m = Table(2, times=tuple(t), table=tuple((0.0, 0.0) for _ in t), angles=tuple(a), axis=1)
    for k in (1, 1000, 2500, 3999):
        assert m.angle(t[k]) == pytest.approx(a[k], abs=1e-12)
    assert m.angle(0.0, 1) == 0.0
    tm = 4.00123
    exact = np.radians(4.0) * (-(3.84 ** 2) * np.sin(3.84 * tm) * (1 - np.exp(-tm))
                               + 2 * 3.84 * np.cos(3.84 * tm) * np.exp(-tm) - np.sin(3.84 * tm) * np.exp(-tm))
    assert m.angle(tm, 2) == pytest.approx(exact, rel=1e-3)


@pytest.mark.parametrize("text,needle", [
    ("t,rotation\n0,0\n1,1\n", "header must name a 'time' column"),
    ("time,rotation,rotation\n0,0,0\n1,1,1\n", "each once"),
    ("time,rotation\n0,0\n1\n", "line 3: 1 values, expected 2"),
    ("time,rotation\n0,0\n1,x\n", "not a number"),
    ("time,rotation\n0,0\n1,nan\n", "not finite"),
    ("time,rotation\n", "has no rows"),
    ("time,rotation\n0,0\n0,1\n", "increase strictly"),
])
def test_bad_motion_file(tmp_path, text, needle):
    with pytest.raises(CaseError) as e:
        load_case(str(_file_case(tmp_path, text)))
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_motion_file_missing_or_doubled(tmp_path):
    with pytest.raises(CaseError, match="does not exist"):
        load_case(str(_file_case(tmp_path, "time,rotation\n0,0\n1,1\n", file="motions/none.csv")))
    path = _file_case(tmp_path, "time,rotation\n0,0\n1,1\n")
    path.write_text(path.read_text().replace('axis = "y"', 'axis = "y"\ntimes = [0.0, 1.0]'))
    with pytest.raises(CaseError, match="either in file or as times"):
        load_case(str(path))


def test_run_folder_keeps_its_motion_file(tmp_path, ti32):
    """The run folder holds a copy of the motion file and a case.toml that names it there: it reruns alone."""
    src = tmp_path / "src"
    src.mkdir()
    path = _file_case(src, "time,rotation\n0,0\n0.5,1\n1,0\n")
    run = tmp_path / "run"
    res = run_case(load_case(str(path)), run, max_steps=2)
    assert res.status == "ok"
    assert (run / "motions" / "roll.csv").is_file()
    assert 'file = "motions/roll.csv"' in (run / "case.toml").read_text()
    (src / "motions" / "roll.csv").unlink()
    again = load_case(str(run / "case.toml"))
    assert again.motion.angle(0.5) == pytest.approx(math.radians(1.0))


def test_rolling_tank_follows_the_measured_roll_with_its_sign():
    """The rolling tank's roll history (SPHERIC 10, converted from DualSPHysics' sign: positive there lifts the +x
    side) turns the tank the experiment's way: its first extreme, at 0.57 s, lifts the right wall by 3.9 degrees;
    at the first impact on the left wall (2.375 s) the left wall is the low one, where the water piles up."""
    case = load_case("rolling_tank")
    m = case.motion
    L = case.tank[0]
    for t, deg in ((0.572, 3.92), (2.3749, 3.22)):
        zl, zr = m.transform(np.array([[0.0, 0.0], [L, 0.0]]), t)[:, 1]
        assert zr - zl == pytest.approx(L * math.sin(math.radians(deg)), rel=0.01)
