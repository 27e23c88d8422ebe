"""MPS models on the ideal lattice: exact gradient of a linear field, divergence of a linear velocity field and
Laplacian of a quadratic field at interior particles; PPE operator symmetric, CG equal to a dense solve."""
import numpy as np
import pytest
import taichi as ti

from taichi_mps.config import resolve
from taichi_mps.geometry import FLUID
from taichi_mps.solver import MPSSolver


def block_case(dim, l0=0.1, gradient="pmin", **num):
    raw = {"geometry": {"tank": [1.2, 1.2, 1.2], "fluid": [{"min": [0, 0, 0], "max": [1.2, 1.2, 1.0]}]},
           "numerics": {"l0": l0, "precision": "f64", "gradient": gradient, **num}}
    return resolve(raw, dim)


@ti.data_oriented
class Probe:
    def __init__(self, s):
        self.s = s
        n = s.N
        self.vec = ti.Vector.field(s.dim, ti.f64, shape=n)
        self.sca = ti.field(ti.f64, shape=n)

    @ti.kernel
    def gradient(self):
        """The solver's own gradient model (taichi_mps/gradient.py, what step 7 calls) at every particle."""
        for i in self.s.state.x:
            self.vec[i] = self.s.ops.c_grad * self.s.gradient.grad(i, self.s.grid)

    @ti.kernel
    def laplacian_v(self):
        for i in self.s.state.x:
            self.vec[i] = self.s.ops.c_lap * self.s.grid.for_each_neighbour(
                i, self.s.state.x, self.s.ops.lap_v_term, ti.Vector.zero(ti.f64, self.s.dim))

    @ti.kernel
    def divergence_v(self):
        for i in self.s.state.x:
            self.sca[i] = self.s.ops.c_grad * self.s.grid.for_each_neighbour(i, self.s.state.x, self.s.ops.div_v_term, 0.0)

    @ti.kernel
    def pnd(self):
        for i in self.s.state.x:
            self.sca[i] = self.s.grid.for_each_neighbour(i, self.s.state.x, self.s.ops.pnd_term, 0.0)


def interior(s, margin):
    x = s.particles.x
    ok = s.particles.kind == FLUID
    for a in range(s.dim):
        ok &= (x[:, a] > margin) & (x[:, a] < s.case.tank[a] - margin)
    ok &= x[:, -1] < 1.0 - margin
    return ok


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("gradient", ["pmin", "sum", "sum_pmin"])
def test_gradient_of_linear_field_exact(ti64, dim, gradient):
    s = MPSSolver(block_case(dim, gradient=gradient, clamp_negative_pressure=False, re_lap=2.1))
    s.grid.build(s.state.x, s.state.active)
    x = s.particles.x
    a = np.array([3.0, -2.0, 5.0][:dim])
    s.state.p.from_numpy(100.0 + x @ a)
    pr = Probe(s)
    if s.gradient.has_floor:
        s.gradient.set_floor(0.0)
    pr.gradient()
    g = pr.vec.to_numpy()[interior(s, s.re_pnd + 1e-9)]
    assert len(g) > 0
    np.testing.assert_allclose(g, np.broadcast_to(a, g.shape), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("gradient", ["pmin", "sum", "sum_pmin"])
def test_gradient_on_a_jittered_lattice_equals_the_pair_sum(ti64, dim, gradient):
    """The gradient of step 7 against its definition summed pair by pair in numpy, on a jittered lattice (so
    sum_j x_ij W / r^2 is not 0 and p^_i matters) with pressures of both signs (so the clamp matters), a few
    particles pushed onto a neighbour (r below the cut r_min) and the top rows a free surface (one-sided sums).
    The p^ forms are summed in one pass as A - c B: a wrong minimum (its set, its start at p_i, the clamp), the
    pair cut at r_min or the sign of either part would show here; on a perfect lattice interior B = 0 and the
    exact-gradient test above cannot see p^_i at all."""
    s = MPSSolver(block_case(dim, l0=0.1, gradient=gradient))
    rng = np.random.default_rng(7)
    x = s.particles.x.copy()
    fl = np.flatnonzero(s.particles.kind == FLUID)
    x[fl] += rng.uniform(-0.2, 0.2, (len(fl), dim)) * s.case.l0
    x[fl[:5]] = x[fl[5:10]] + 1e-9 * s.re_pnd      # within r_min of another particle
    p = rng.normal(2000.0, 1500.0, len(x))
    s.state.x.from_numpy(x)
    s.state.p.from_numpy(p)
    s.grid.build(s.state.x, s.state.active)
    pr = Probe(s)
    if s.gradient.has_floor:
        s.gradient.set_floor(0.0)
    pr.gradient()
    got = pr.vec.to_numpy()
    pa = np.maximum(p, 0.0)                        # clamp_negative_pressure (the default)
    re, rmin = s.re_pnd, s.ops.r_min
    worst = 0.0
    for i in fl[::7]:
        d = x - x[i]
        r = np.linalg.norm(d, axis=1)
        near = (r < re) & (np.arange(len(x)) != i)
        w = np.where(near, re / (0.85 * r + 0.15 * re) - 1.0, 0.0)     # eq. (3)
        pair = near & (w > 0) & (r > rmin)
        v = d[pair] * (w[pair] / r[pair] ** 2)[:, None]
        phat = min(pa[i], pa[near].min()) if near.any() else pa[i]
        if gradient == "pmin":
            want = ((pa[pair] - phat)[:, None] * v).sum(axis=0)
        elif gradient == "sum_pmin":
            want = ((pa[pair] + pa[i] - 2.0 * phat)[:, None] * v).sum(axis=0)
        else:
            want = ((pa[pair] + pa[i])[:, None] * v).sum(axis=0)
        want *= s.ops.c_grad
        scale = s.ops.c_grad * np.abs(pa[pair][:, None] * v).sum() + 1e-30
        worst = max(worst, np.abs(got[i] - want).max() / scale)
    assert worst < 1e-9, worst


@pytest.mark.parametrize("dim", [2, 3])
def test_laplacian_of_quadratic_and_divergence_of_linear(ti64, dim):
    s = MPSSolver(block_case(dim, re_lap=3.1 if dim == 2 else 2.1))
    s.grid.build(s.state.x, s.state.active)
    x = s.particles.x
    v = np.zeros_like(x)
    v[:, 0] = x[:, 0] ** 2 + 2 * x[:, -1] ** 2      # lap = 2 + 4 = 6
    v[:, -1] = 0.5 * x[:, 0] - x[:, -1]            # div contribution -1; lap = 0
    s.state.v.from_numpy(v)
    pr = Probe(s)
    pr.laplacian_v()
    lap = pr.vec.to_numpy()[interior(s, s.re_lap + 1e-9)]
    np.testing.assert_allclose(lap[:, 0], 6.0, rtol=1e-9)
    np.testing.assert_allclose(lap[:, -1], 0.0, atol=1e-9)
    # divergence of a linear field u = (x, 0, -z): D/n0 model of eq. (5) is exact = 0; of (2x, 0, 0) = 2
    v = np.zeros_like(x)
    v[:, 0] = 2 * x[:, 0]
    s.state.v.from_numpy(v)
    pr.divergence_v()
    div = pr.sca.to_numpy()[interior(s, s.re_pnd + 1e-9)]
    np.testing.assert_allclose(div, 2.0, rtol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_pnd_equals_lattice_n0_inside_and_near_walls(ti64, dim):
    """With the wall and two ghost layers the lattice is complete: n = n0 also next to the walls."""
    s = MPSSolver(block_case(dim))
    s.grid.build(s.state.x, s.state.active)
    pr = Probe(s)
    pr.pnd()
    n = pr.sca.to_numpy()
    fluid_low = (s.particles.kind == FLUID) & (s.particles.x[:, -1] < 1.0 - s.re_pnd)
    np.testing.assert_allclose(n[fluid_low], s.n0, rtol=1e-9)


def ppe_system(s, dt):
    """Run steps 1-5 and assemble the PPE; return dense A, b, unknown mask."""
    s.grid.build(s.state.x, s.state.active)
    s.explicit_forces()
    s.temporary_velocity(dt)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    c = s.case
    s.detect_surface(c.beta_low, c.beta_surface, c.alpha_surface * s.f0)
    s.ppe.assemble(dt)
    return _dense_system(s)


@pytest.mark.parametrize("gpu_path", [False, True])
@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_ppe_symmetric_positive_definite_and_cg_matches_dense(ti64, dim, gpu_path, monkeypatch):
    """gpu_path: the solver as built for a GPU (parallel CG with per-block partial dot products, residual checked
    every 8 iterations), run here on the CPU."""
    raw = {"geometry": {"tank": [0.5, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.5, 0.3, 0.3]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64", "cg_tol": 1e-12, "re_lap": 2.1, "re_pnd": 2.1}}
    monkeypatch.setattr("taichi_mps.reduce.PARTIAL_SHIFT", 4)       # 16 rows per partial: many partials here
    s = MPSSolver(resolve(raw, dim), gpu_path=gpu_path)
    assert (s.ppe.serial is None) == gpu_path and s.ppe.block_partials == gpu_path
    if gpu_path:
        assert s.ppe.partials.n > 5                                # several partial sums per dot product
    dt = 1e-3
    A, b, idx = ppe_system(s, dt)
    assert len(idx) > 10
    np.testing.assert_allclose(A, A.T, atol=1e-12)                # <Ax, y> = <x, Ay>
    assert np.linalg.eigvalsh(A).min() > 0                         # surface unknowns eliminated -> definite
    rng = np.random.default_rng(3)
    xv, yv = rng.normal(size=len(idx)), rng.normal(size=len(idx))
    assert xv @ (A @ yv) == pytest.approx((A @ xv) @ yv, rel=1e-12)
    s.state.p.fill(0.0)
    stats = s.ppe.cg()
    assert stats.converged and stats.iterations > 0
    p = s.state.p.to_numpy()[idx]
    np.testing.assert_allclose(p, np.linalg.solve(A, b), rtol=1e-8, atol=1e-8 * np.abs(p).max())
    # the reported residual is the true one, |b - A p| / |b| of the dense system
    assert stats.residual == pytest.approx(np.linalg.norm(b - A @ p) / np.linalg.norm(b), rel=1e-3, abs=1e-15)
    # the first PPE of still water already gives a pressure increasing with depth
    assert p.max() > 0
    # a second solve of the same system (b is kept) gives the same answer, from any start
    again = s.ppe.cg()
    assert again.converged and again.iterations <= 1
    np.testing.assert_allclose(s.state.p.to_numpy()[idx], p, rtol=1e-10, atol=1e-10 * np.abs(p).max())
    s.state.p.fill(0.0)
    assert s.ppe.cg().converged
    np.testing.assert_allclose(s.state.p.to_numpy()[idx], p, rtol=1e-9, atol=1e-9 * np.abs(p).max())


@pytest.mark.parametrize("gpu_path", [False, True])
def test_a_row_fuller_than_the_slots_regrows_them_and_the_step_is_the_same(ti64, gpu_path):
    """The 2-D dam break with its PPE rows given 20 slots (the lattice has 28 neighbours within 3.1 l0): the first
    assembly finds rows fuller than that, regrows the slots (on the serial CPU path before the CG, on the GPU path
    when the CG's first read finds it) and assembles again.  The run is then the same, to round-off, as one with
    slots to spare (capacity 3: the same rows in the same slot order).  Catches a step that goes on with truncated
    rows (an unsymmetric A), kernels left compiled for the old slot count, or a regrowth loop."""
    def run(cap, slots=None):
        case = resolve({"geometry": {"tank": [1.6, 0.5, 0.8], "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.4]}]},
                        "numerics": {"l0": 0.02, "neighbour_capacity": cap, "precision": "f64",
                                     "sort_every": 0}}, 2)
        s = MPSSolver(case, gpu_path=gpu_path)
        if slots:
            s.ppe._place_matrix(slots)              # fewer slots than the config allows (capacity >= 1.1)
        s.build_grid()
        k0, fullest = s.ppe.K, 0
        for _ in range(40):
            info = s.step(1e-3)
            fullest = max(fullest, info.cg.max_row)
            assert info.cg.converged
        return s, k0, fullest

    tight, k0, fullest = run(1.1, slots=20)
    roomy, _, fullest_roomy = run(3.0)
    assert fullest == fullest_roomy > k0                # rows did outgrow the first slots
    assert tight.ppe.regrowths >= 1 and tight.ppe.K >= fullest and roomy.ppe.regrowths == 0
    x1, x2 = tight.state.x.to_numpy(), roomy.state.x.to_numpy()
    assert np.max(np.abs(x1 - x2)) < 1e-9
    np.testing.assert_allclose(tight.state.p.to_numpy(), roomy.state.p.to_numpy(), rtol=1e-7, atol=1e-7 * 1000 * 9.81)


@pytest.mark.parametrize("gpu_path", [False, True])
def test_the_matrix_layout_changes_no_number(ti64, gpu_path):
    """The PPE's weights stored slot-major (the GPU's layout) or row-major (the CPU's): the same matrix indexed the
    same way, so 30 steps of the 2-D dam break give the same particles to round-off (with fast math the compiler
    may add a row's contiguous entries in another order: 6e-12 Pa apart on the serial path, which repeats itself
    exactly; the GPU's path adds its dot products in the threads' order as well).  Catches a
    layout whose fields are placed with their axes swapped (entries of one row read from another's slots) or a
    regrowth that reallocates in the other layout."""
    def run(layout):
        case = resolve({"geometry": {"tank": [1.6, 0.5, 0.8], "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.4]}]},
                        "numerics": {"l0": 0.02, "precision": "f64", "matrix_layout": layout}}, 2)
        s = MPSSolver(case, gpu_path=gpu_path)
        assert s.ppe.row_major == (layout == "row")
        s.build_grid()
        its = [s.step(1e-3).cg.iterations for _ in range(30)]
        return s.state.x.to_numpy(), s.state.p.to_numpy(), its

    x1, p1, i1 = run("slot")
    x2, p2, i2 = run("row")
    if gpu_path:
        assert max(abs(a - b) for a, b in zip(i1, i2)) <= 1
        assert np.max(np.abs(x1 - x2)) < 1e-9
        np.testing.assert_allclose(p1, p2, rtol=1e-6, atol=1e-6 * 1000 * 9.81 * 0.4)
    else:
        assert i1 == i2
        assert np.max(np.abs(x1 - x2)) < 1e-12
        np.testing.assert_allclose(p1, p2, rtol=1e-9, atol=1e-9 * 1000 * 9.81 * 0.4)


def test_adaptive_residual_checks_stop_at_most_two_iterations_late(ti32):
    """The GPU's residual checks (cg_check_every = 0): batches predicted from the last batch's convergence.  Every
    solve of a 2-D dam break's first 60 steps (the GPU path, run on the CPU) is solved three ways from the same warm
    start: checking every iteration (the fewest iterations that meet the tolerance), every 8, and adaptively.  The
    CG's iterates do not depend on when the host looks, so the adaptive count must be the fewest or at most two
    more, with about as few device reads as fixed batches of 8.  Catches a rate estimate that overshoots (batches
    past the tolerance, the cost the scheme removes), one that stops short (an unconverged solve), and a scheme
    that falls back to a read per iteration."""
    case = resolve({"geometry": {"tank": [1.6, 0.5, 0.8], "fluid": [{"min": [0, 0, 0], "max": [0.4, 0.5, 0.4]}]},
                    "numerics": {"l0": 0.02}}, 2)
    s = MPSSolver(case, gpu_path=True)
    ppe = s.ppe
    assert ppe.adaptive_checks and ppe.serial is None
    solve, log = ppe.cg, []

    def three_ways():
        p0 = s.state.p.to_numpy()
        out = {}
        for every in (1, 8, 0):
            ppe.adaptive_checks, ppe.check_every = every == 0, every or 8
            s.state.p.from_numpy(p0)
            st = solve()
            out[every] = (st.iterations, ppe.checks, st.converged)
        log.append(out)
        return st

    ppe.cg = three_ways
    for _ in range(60):
        s.step(2e-3)
    assert all(r[m][2] for r in log for m in r)
    fewest = np.array([r[1][0] for r in log])
    adaptive = np.array([r[0][0] for r in log])
    assert fewest.mean() > 4                                   # solves that need some iterations
    assert np.all(np.array([r[8][0] for r in log]) % 8 == 0)   # the fixed batches as before
    assert np.all(adaptive >= fewest) and np.all(adaptive <= fewest + 2)
    assert np.mean([r[0][1] for r in log]) <= max(2.0, np.mean([r[8][1] for r in log]) + 0.5)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_ppe_f16_matrix_is_symmetric_definite_and_close(ti64, dim):
    """numerics.matrix_precision = "f16": the stored weights are rounded to half precision, and the diagonal sums
    the rounded weights, so A stays symmetric and definite; it differs from the full-precision A by the rounding
    (relative 2^-11) only, and the CG solves the stored system."""
    raw = {"geometry": {"tank": [0.5, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.5, 0.3, 0.3]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64", "cg_tol": 1e-12}}
    systems = {}
    for mp in ("real", "f16"):
        raw["numerics"]["matrix_precision"] = mp
        s = MPSSolver(resolve(raw, dim))
        assert s.ppe.val.dtype == (ti.f16 if mp == "f16" else ti.f64)
        A, b, idx = ppe_system(s, 1e-3)
        s.state.p.fill(0.0)
        assert s.ppe.cg().converged
        systems[mp] = (A, b, idx, s.state.p.to_numpy()[idx])
    A, b, idx, p = systems["f16"]
    A64, b64, idx64, p64 = systems["real"]
    np.testing.assert_array_equal(idx, idx64)
    np.testing.assert_allclose(A, A.T, atol=0)
    assert np.linalg.eigvalsh(A).min() > 0
    off = ~np.eye(len(idx), dtype=bool)
    assert 0 < np.abs(A - A64)[off].max() <= 2 ** -11 * np.abs(A64[off]).max()
    np.testing.assert_allclose(p, np.linalg.solve(A, b), rtol=1e-8, atol=1e-8 * np.abs(p).max())
    assert np.abs(p - p64).max() < 2e-3 * np.abs(p64).max()


def test_matrix_precision_auto_is_f16_only_for_an_f32_run_on_the_gpu_path():
    """numerics.matrix_precision = "auto" (the default): f16 weights where memory is short and f32 is asked for
    (the GPU's path, built here on the CPU), the run's own precision on the CPU path and in every f64 run.  Catches
    an auto that halves the weights of an f64 run or of a CPU run, which asked for no such trade."""
    raw = {"geometry": {"tank": [0.5, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.5, 0.3, 0.3]}]},
           "numerics": {"l0": 0.05}}
    for precision, fp in (("f32", ti.f32), ("f64", ti.f64)):
        ti.init(arch=ti.cpu, default_fp=fp, log_level=ti.ERROR)
        try:
            raw["numerics"]["precision"] = precision
            for gpu in (False, True):
                s = MPSSolver(resolve(raw, 2), gpu_path=gpu)
                want = "f16" if gpu and precision == "f32" else "real"
                assert s.matrix_precision == want
                assert s.ppe.val.dtype == (ti.f16 if want == "f16" else fp)
        finally:
            ti.reset()


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_serial_and_parallel_cg_agree(ti64, dim):
    """The one-kernel serial CG (small CPU problems) and the parallel kernels (CUDA, large problems) share their row
    functions: on the same system they take the same iterations and give the same pressure.  The preconditioner is
    named, since "auto" picks a different one for each path (each preconditioner on both: test_precond.py)."""
    raw = {"geometry": {"tank": [0.5, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.5, 0.3, 0.3]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64", "cg_tol": 1e-10,
                        "preconditioner": "multigrid"}}
    out = {}
    for below in (20000, 0):
        raw["numerics"]["cg_serial_below"] = below
        s = MPSSolver(resolve(raw, dim))
        assert (s.ppe.serial is not None) == (below > 0)
        A, b, idx = ppe_system(s, 1e-3)
        s.state.p.fill(0.0)
        stats = s.ppe.cg()
        assert stats.converged and stats.iterations > 5
        out[below] = (stats.iterations, s.state.p.to_numpy()[idx], np.linalg.solve(A, b))
    (it_s, p_s, ref), (it_p, p_p, _) = out[20000], out[0]
    assert abs(it_s - it_p) <= 1
    np.testing.assert_allclose(p_s, p_p, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    np.testing.assert_allclose(p_p, ref, rtol=1e-7, atol=1e-7 * np.abs(ref).max())


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_pnd_deficit_cap_floors_only_the_suction(ti64, dim):
    """numerics.pnd_deficit_cap: eq. (8)'s PND term acts on max((n* - n0)/n0, -cap).  On a jittered fluid block (some
    neighbourhoods short, some packed) the source is linear in that term, so b(cap) - b(0) = K max(dn, -cap) with
    one K for every row; packed rows (dn > 0) are the same for every cap."""
    raw = {"geometry": {"tank": [1.2, 0.6, 1.0], "fluid": [{"min": [0.3, 0, 0], "max": [0.9, 0.6, 0.5]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64", "re_pnd": 2.1, "re_lap": 2.1,
                        "collision_distance": 0.0, "gamma_scaling": "step"}}
    dt = 1e-3
    out = {}
    for cap in (1.0, 0.01, 0.0):
        s = MPSSolver(resolve({**raw, "numerics": {**raw["numerics"], "pnd_deficit_cap": cap}}, dim))
        x = s.state.x.to_numpy()
        f = s.particles.kind == FLUID
        x[f] += np.random.default_rng(7).normal(0.0, 0.1 * s.case.l0, (f.sum(), dim))  # some short, some packed
        s.state.x.from_numpy(x)
        _, b, idx = ppe_system(s, dt)
        dn = (s.state.n.to_numpy() - s.n0) / s.n0
        out[cap] = (b, idx, dn)
    (b1, idx, dn), (bh, idx_h, _), (b0, idx0, _) = out[1.0], out[0.01], out[0.0]
    assert np.array_equal(idx, idx_h) and np.array_equal(idx, idx0)
    d = dn[idx]
    short, packed = d < -0.02, d > 0.001
    assert short.sum() > 5 and packed.sum() > 0
    np.testing.assert_allclose(b1[packed], b0[packed], rtol=1e-12)           # compression is not capped
    K = (b1[short] - b0[short]) / d[short]
    # one constant for every row: eq. (8)'s gamma rho / dt^2 divided by the Laplacian's c (b = -RHS / c)
    np.testing.assert_allclose(K, s.case.gamma * s.case.density / (s.ops.c_lap * dt * dt), rtol=1e-9)
    assert np.all(b1[short] < b0[short])                                      # uncapped: suction (b < 0 side)
    np.testing.assert_allclose((bh[short] - b0[short]) / K, -0.01, rtol=1e-9)


@pytest.mark.parametrize("wall_rows,wall_divergence,laplacian", [("ppe", "lattice", "eq6"), ("neumann", "lattice", "eq6"),
                                                                  ("ppe", "normal", "eq6"), ("ppe", "normal", "hl"),
                                                                  ("neumann", "lattice", "hl")])
@pytest.mark.parametrize("dim", [2, 3])
def test_ppe_assembly_is_eq8_assembled_independently(ti64, dim, wall_rows, wall_divergence, laplacian):
    """The PPE the solver assembles equals eq. (8) assembled here in numpy from the particle positions and
    velocities alone (brute-force neighbours, the kernel written out, n0 and lambda from an explicit lattice sum):
    matrix, diagonal (with the surface neighbours and the quasi-compressibility), and right-hand side (divergence
    and PND source, the surface particles' Dirichlet values).  On a jittered, moving block, so both source terms act.
    Guards against a wrong sign or factor in the source, a missing surface or wall neighbour in a row, a ghost
    that enters the matrix, or a radius mix-up (PND radius in the Laplacian).  With ``wall_rows = "neumann"`` the
    wall rows are the hydrostatic Neumann condition over the fluid neighbours only (taichi_mps/walls.py): guards
    against a wall-wall pair left in, a wrong sign of the hydrostatic shift, or an asymmetric fluid-wall weight.
    With ``wall_divergence = "normal"`` a fluid row's solid neighbours count only the relative velocity along the
    solid's normal (taichi_mps/divergence.py; the normals are tested in test_divergence.py): guards against the
    projection applied to the wrong particle of the pair or to the wall rows.  With ``laplacian = "hl"`` the rows'
    weights are Khayyer & Gotoh's W'' - (3 - D) W'/r, taken here by finite differences of eq. (3)'s kernel, with
    c = 2D / sum K r^2 over the lattice: guards against a wrong derivative, the 2-D term in 3-D (or missing in
    2-D), eq. (6)'s constant left with the new weights, or the wall rows keeping eq. (6)'s weights."""
    raw = {"geometry": {"tank": [0.6, 0.3, 0.5], "fluid": [{"min": [0.1, 0, 0], "max": [0.5, 0.3, 0.3]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64", "re_pnd": 2.1, "re_lap": 3.1,
                        "gamma": 0.2, "gamma_scaling": "step", "compressibility": 1e-7,
                        "collision_distance": 0.0, "wall_rows": wall_rows, "wall_divergence": wall_divergence,
                        "laplacian": laplacian}}
    s = MPSSolver(resolve(raw, dim))
    rng = np.random.default_rng(11)
    f = s.particles.kind == FLUID
    x = s.state.x.to_numpy()
    x[f] += rng.normal(0.0, 0.08 * s.case.l0, (f.sum(), dim))
    v = np.zeros_like(x)
    v[f] = rng.normal(0.0, 0.3, (f.sum(), dim))
    s.state.x.from_numpy(x)
    s.state.v.from_numpy(v)
    dt = 2e-3
    # steps 1-5 with no motion (gravity only, applied to v: x is left where it is for the numpy side)
    s.grid.build(s.state.x, s.state.active)
    s.pnd()
    c = s.case
    s.detect_surface(c.beta_low, c.beta_surface, c.alpha_surface * s.f0)
    p_dirichlet = rng.uniform(0.0, 50.0, s.N)                 # surface values that must move to the right side
    unk = s.ppe.unknown.to_numpy().astype(bool)
    rows = s.ppe.rows
    kind = s.particles.kind
    surf = np.zeros(s.N, bool)
    surf[:rows] = ~unk[:rows]
    p_now = np.where(surf, p_dirichlet, 0.0)
    s.state.p.from_numpy(p_now)
    s.ppe.assemble(dt)
    # --- numpy: lattice constants, kernel, brute-force neighbours
    l0 = c.l0
    re_p, re_l = 2.1 * l0, 3.1 * l0

    def W(r, re):
        return np.where(r < re, re / (0.85 * r + 0.15 * re) - 1.0, 0.0)

    m = 4
    grid = np.stack(np.meshgrid(*[np.arange(-m, m + 1)] * dim, indexing="ij"), -1).reshape(-1, dim) * l0
    rl = np.linalg.norm(grid, axis=1)
    rl = rl[rl > 0]
    n0_p, n0_l = W(rl, re_p).sum(), W(rl, re_l).sum()
    lam = (W(rl, re_l) * rl ** 2).sum() / n0_l
    c_lap = 2 * dim / (n0_l * lam)
    if laplacian == "hl":          # K = (W'' - (3 - D) W'/r) re^2 by central differences of W (inside re only)
        def K(r):
            h = 1e-4 * re_l
            rr = np.where(r < re_l, r, 0.5 * re_l)
            W = lambda q: re_l / (0.85 * q + 0.15 * re_l) - 1.0          # noqa: E731 (no cut: r < re here)
            d1 = (W(rr + h) - W(rr - h)) / (2 * h)
            d2 = (W(rr + h) - 2 * W(rr) + W(rr - h)) / h ** 2
            return np.where(r < re_l, (d2 - (3 - dim) * d1 / rr) * re_l ** 2, 0.0)
        c_lap = 2 * dim / (K(rl) * rl ** 2).sum()
    d = x[None, :, :] - x[:, None, :]                        # d[i, j] = x_j - x_i
    r = np.linalg.norm(d, axis=2)
    np.fill_diagonal(r, np.inf)
    n = W(r, re_p).sum(axis=1)
    dv = v[None, :, :] - v[:, None, :]
    if wall_divergence == "normal":                        # fluid row i, solid j: (dv . n_j) n_j
        nrm = np.zeros_like(x)
        nrm[s.n_fluid:] = s.ppe.div.nrm.to_numpy()[: s.N - s.n_fluid]
        # a unit normal on every solid particle that a fluid particle sees (deep corner ghosts have none)
        seen = (W(np.linalg.norm(x[None, :, :] - x[:, None, :], axis=2), re_p)[kind == FLUID] > 0).any(axis=0)
        assert np.abs(np.linalg.norm(nrm[seen & (kind != FLUID)], axis=1) - 1).max() < 1e-9
        pair = (kind[:, None] == FLUID) & (kind[None, :] != FLUID)
        proj = np.einsum("ijk,jk->ij", dv, nrm)[:, :, None] * nrm[None, :, :]
        dv = np.where(pair[:, :, None], proj, dv)
    with np.errstate(divide="ignore", invalid="ignore"):
        div = dim / n0_p * np.nansum((dv * d).sum(-1) / r ** 2 * W(r, re_p), axis=1)
    rho, gam = c.density, c.gamma
    rhs = (1 - gam) * rho / dt * div - gam * rho / dt ** 2 * (n - n0_p) / n0_p
    idx = np.nonzero(unk[:rows])[0]
    Wl = W(r, re_l) if laplacian == "eq6" else K(r)
    nonghost = np.arange(s.N) < rows
    A = np.zeros((len(idx), len(idx)))
    b = np.zeros(len(idx))
    pos = {g: k for k, g in enumerate(idx)}
    for k, i in enumerate(idx):
        if wall_rows == "neumann" and kind[i] != FLUID:
            # sum_j W_ij (p_i - p_j) = sum_j W_ij rho g (z_j - z_i) over the fluid neighbours j (still water's
            # pressure difference), plus the compressibility on the diagonal
            for j in np.nonzero((Wl[i] > 0) & nonghost & (kind == FLUID))[0]:
                A[k, k] += Wl[i, j]
                if j in pos:
                    A[k, pos[j]] -= Wl[i, j]
                else:
                    b[k] += Wl[i, j] * p_now[j]
                b[k] += Wl[i, j] * rho * c.gravity * (x[j, -1] - x[i, -1])
            A[k, k] += rho * c.compressibility / (c_lap * dt * dt)
            continue
        for j in np.nonzero((Wl[i] > 0) & nonghost)[0]:
            A[k, k] += Wl[i, j]
            if j in pos:
                A[k, pos[j]] -= Wl[i, j]
            else:
                b[k] += Wl[i, j] * p_now[j]
        A[k, k] += rho * c.compressibility / (c_lap * dt * dt)
        b[k] += -rhs[i] / c_lap
    assert len(idx) > 20 and surf.sum() > 5 and np.any(kind[idx] != FLUID)   # wall rows are unknowns too
    A_s, b_s, idx_s = _dense_system(s)
    np.testing.assert_array_equal(idx_s, idx)
    tol = 1e-10 if laplacian == "eq6" else 1e-6      # hl: the finite differences' own error, about 1e-8
    np.testing.assert_allclose(A_s, A, rtol=tol, atol=tol * np.abs(A).max())
    np.testing.assert_allclose(b_s, b, rtol=10 * tol, atol=10 * tol * np.abs(b).max())
    np.testing.assert_allclose(A, A.T, atol=1e-12 * np.abs(A).max())        # symmetric with either wall rows
    assert np.linalg.eigvalsh(A).min() > 0


def _dense_system(s):
    """The assembled PPE of the solver's fields as a dense matrix over its unknowns (A, b, unknown ids)."""
    unk = s.ppe.unknown.to_numpy().astype(bool)
    idx = np.where(unk)[0]
    pos = -np.ones(s.N, int)
    pos[idx] = np.arange(len(idx))
    A = np.zeros((len(idx), len(idx)))
    cnt, col, val, diag = (s.ppe.cnt.to_numpy(), s.ppe.col.to_numpy(), s.ppe.val.to_numpy(), s.ppe.diag.to_numpy())
    for k, i in enumerate(idx):
        A[k, k] = diag[i]
        for q in range(cnt[i]):
            A[k, pos[col[q, i]]] += val[q, i]
    return A, s.ppe.b.to_numpy()[idx], idx


@pytest.mark.parametrize("dim", [2, 3])
def test_ghost_pressure_reads_a_linear_field(ti64, dim):
    """Ghost pressure (W-weighted mean of the fluid/wall neighbours, shifted by rho (g - a_tank) . (x_ghost - x_j))
    reproduces p = rho [g (H - z) + a (L/2 - x)] exactly behind every wall and under the floor, for a tank
    accelerating at a along x.  Guards against a wrong sign or axis of the hydrostatic or acceleration shift, or a
    ghost that averages other ghosts."""
    raw = {"geometry": {"tank": [0.6, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.6, 0.3, 0.4]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64"},
           "motion": {"type": "ramp", "axis": "x", "acceleration": 2.0, "ramp": 1.0}}
    s = MPSSolver(resolve(raw, dim))
    s.grid.build(s.state.x, s.state.active)
    x = s.state.x.to_numpy()
    L, H, a, rho, g = s.case.tank[0], 0.4, 2.0, 1000.0, 9.81
    p = rho * (g * (H - x[:, -1]) + a * (L / 2 - x[:, 0])) + 5000.0     # positive everywhere near the walls
    s.frame.set(s.motion.pose(5.0))          # past the ramp: a along x
    assert s.frame.a[None][0] == pytest.approx(a)
    _assert_ghosts_read(s, x, p)


def _assert_ghosts_read(s, x, p):
    """Interpolate the ghosts from the prescribed field p (every fluid/wall row an unknown) and check that each
    ghost within reach of a fluid or wall particle reads p at its own point exactly."""
    rows = s.ppe.rows
    s.state.p.from_numpy(p)
    s.ppe.unknown.fill(1)
    s.ppe.interpolate_ghosts()
    pg = s.state.p.to_numpy()[rows:]
    near = np.array([np.any(np.linalg.norm(x[:rows] - xi, axis=1) < s.re_pnd) for xi in x[rows:]])
    assert near.sum() > 20
    np.testing.assert_allclose(pg[near], p[rows:][near], rtol=1e-10)


@pytest.mark.parametrize("dim", [2, 3])
def test_ghost_pressure_reads_a_turning_tanks_field(ti64, dim):
    """A tank turning steadily at omega about y through its centre c, gravity on: the wall's acceleration at a point
    is centripetal, -omega^2 r (taichi_mps/tank.py), so still water in solid rotation has
    p = rho [g (H - z) + omega^2 |r|^2 / 2] + C with r the distance from the axis.  The ghost pressure must reproduce
    it exactly: the hydrostatic shift takes the acceleration midway between ghost and neighbour, which is exact for
    this field.  Guards against a missing or wrong-signed centripetal term, the acceleration taken at the centre
    (the translation only) or at one end of the pair (an error of order omega^2 l0^2), or an axis mix-up."""
    omega = 3.0
    raw = {"geometry": {"tank": [0.6, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.6, 0.3, 0.4]}]},
           "numerics": {"l0": 0.05 if dim == 2 else 0.06, "precision": "f64"},
           "motion": {"type": "rotation", "axis": "y", "center": [0.3, 0.15, 0.25], "rate": float(np.degrees(omega))}}
    s = MPSSolver(resolve(raw, dim))
    s.grid.build(s.state.x, s.state.active)
    s.frame.set(s.motion.pose(0.0))          # theta = 0: the reference positions, turning at omega
    assert s.frame.omega[None][1] == pytest.approx(omega)
    x = s.state.x.to_numpy()
    c = np.array([0.3, 0.15, 0.25]) if dim == 3 else np.array([0.3, 0.25])
    r2 = ((x - c) ** 2)[:, [0, -1]].sum(axis=1)                       # distance from the y axis through c
    rho, g, H = 1000.0, 9.81, 0.4
    p = rho * (g * (H - x[:, -1]) + 0.5 * omega ** 2 * r2) + 5000.0
    _assert_ghosts_read(s, x, p)


def test_gamma_scales_with_the_step(ti64):
    """numerics.gamma_scaling = "time" (the default): eq. (8)'s gamma is the case's value at the Courant-0.1 step
    and proportional to dt otherwise (capped at 1), so the PND term relaxes density errors over a fixed physical
    time; "step" keeps the paper's gamma per step."""
    from taichi_mps.solver import GAMMA_REF_COURANT
    s = MPSSolver(block_case(2))
    dt_ref = GAMMA_REF_COURANT * s.case.l0 / s.case.u_ref
    assert s.ppe.gamma_for(dt_ref) == pytest.approx(s.case.gamma)
    assert s.ppe.gamma_for(3 * dt_ref) == pytest.approx(3 * s.case.gamma)
    assert s.ppe.gamma_for(1e6 * dt_ref) == 1.0
    s2 = MPSSolver(block_case(2, gamma_scaling="step"))
    assert s2.ppe.gamma_for(3 * dt_ref) == s2.case.gamma
