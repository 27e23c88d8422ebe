"""PPE preconditioners (taichi_mps/precond/): the multigrid's coarse operators are the Galerkin products of the
assembled matrix, its cycle is a symmetric positive definite operator that conditions the system far better than
Jacobi, and its iterations do not grow with the resolution (issue #16's CPU goal)."""
import numpy as np
import pytest

from taichi_mps.config import resolve
from taichi_mps.solver import MPSSolver

from test_operators import _dense_system, ppe_system

RAW = {"geometry": {"tank": [0.8, 0.3, 0.5], "fluid": [{"min": [0, 0, 0], "max": [0.5, 0.3, 0.35]}]},
       "numerics": {"precision": "f64", "cg_tol": 1e-10, "preconditioner": "multigrid"}}


def _solver(dim, l0, **num):
    raw = {**RAW, "numerics": {**RAW["numerics"], "l0": l0, **num}}
    return MPSSolver(resolve(raw, dim))


def _cells(s, idx):
    """Cell of each unknown (the multigrid's first aggregates), from the grid the PPE was assembled on."""
    return s.grid.particle_cell.to_numpy()[idx]


def _galerkin(A, agg, n):
    P = np.zeros((A.shape[0], n))
    P[np.arange(A.shape[0]), agg] = 1.0
    return P.T @ A @ P


def _stencil_as_matrix(mg, level):
    """Level ``level``'s stored 3^D stencil as a dense matrix over its cells."""
    S = mg.S[level].to_numpy()
    shape, n, D = mg.shapes[level], mg.sizes[level], mg.D
    out = np.zeros((n, n))
    coords = np.array(np.unravel_index(np.arange(n), shape)).T
    for o in range(mg.M):
        off = np.array([(o // 3 ** a) % 3 - 1 for a in range(D)])
        cj = coords + off
        ok = np.all((cj >= 0) & (cj < np.array(shape)), axis=1) & (S[o] != 0)
        out[np.arange(n)[ok], np.ravel_multi_index(tuple(cj[ok].T), shape)] += S[o][ok]
    return out


@pytest.mark.parametrize("dim", [2, 3])
def test_coarse_levels_are_galerkin_products(ti64, dim):
    """Each level's stencil is P^T A P of the level below, with P the piecewise constant prolongation (particle ->
    its cell, cell -> its 2^D block), computed here from the dense assembled matrix.  Catches a wrong stencil slot
    or offset, a missing diagonal, a row summed into the wrong cell or a block merged wrongly."""
    s = _solver(dim, 0.025 if dim == 2 else 0.05)
    mg = s.ppe.pc
    assert mg.L >= 3
    A, b, idx = ppe_system(s, 1e-3)
    Ac = _galerkin(A, _cells(s, idx), mg.sizes[0])
    np.testing.assert_allclose(_stencil_as_matrix(mg, 0), Ac, rtol=1e-12, atol=1e-12 * np.abs(Ac).max())
    for level in range(1, mg.L):
        shape_f, shape_c = mg.shapes[level - 1], mg.shapes[level]
        coords = np.array(np.unravel_index(np.arange(mg.sizes[level - 1]), shape_f)).T
        parent = np.ravel_multi_index(tuple((coords // 2).T), shape_c)
        Ac = _galerkin(Ac, parent, mg.sizes[level])
        np.testing.assert_allclose(_stencil_as_matrix(mg, level), Ac, rtol=1e-12, atol=1e-12 * np.abs(Ac).max())


def _preconditioner_matrix(s, idx):
    """M as a dense matrix over the unknowns: the cycle applied to each unit residual."""
    n = len(idx)
    M = np.zeros((n, n))
    r = np.zeros(s.ppe.rows)
    for k in range(n):
        r[:] = 0.0
        r[idx[k]] = 1.0
        s.ppe.r.from_numpy(r)
        s.ppe.pc.apply()
        M[:, k] = s.ppe.pc.z.to_numpy()[idx]
    return M


@pytest.mark.parametrize("pc", ["multigrid", "additive"])
@pytest.mark.parametrize("dim", [2, 3])
def test_multigrid_cycle_is_symmetric_definite_and_conditions_the_ppe(ti64, dim, pc):
    """The V-cycle M (Jacobi sweeps of the same weight before and after each scaled coarse correction) is symmetric
    and positive definite, as CG needs, and M A has a far smaller condition number than D^-1 A.  Catches pre- and
    post-smoothers that differ, a restriction that is not the prolongation's transpose, a sign error in a coarse
    residual (indefinite M) and a coarse correction that does nothing (kappa no better than Jacobi's).  The
    additive form (Jacobi plus the coarse cycle's correction) must be the same kind of operator."""
    s = _solver(dim, 0.025 if dim == 2 else 0.05, preconditioner=pc)
    assert s.ppe.pc.name == pc
    A, b, idx = ppe_system(s, 1e-3)
    M = _preconditioner_matrix(s, idx)
    np.testing.assert_allclose(M, M.T, rtol=1e-10, atol=1e-12 * np.abs(M).max())
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0
    lam = np.sort(np.real(np.linalg.eigvals(M @ A)))
    kappa_mg = lam[-1] / lam[0]
    d = np.diag(A)
    lam_j = np.linalg.eigvalsh(A / np.sqrt(np.outer(d, d)))
    kappa_j = lam_j[-1] / lam_j[0]
    assert lam[0] > 0
    assert kappa_mg < kappa_j / 5, (kappa_mg, kappa_j)
    # z = M r is what the CG receives, and r.z is summed alongside
    rng = np.random.default_rng(1)
    r = np.zeros(s.ppe.rows)
    r[idx] = rng.normal(size=len(idx))
    s.ppe.r.from_numpy(r)
    s.ppe.pc.apply()
    assert s.ppe.rz_new[None] == pytest.approx(r[idx] @ (M @ r[idx]), rel=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_both_preconditioners_solve_the_dense_system(ti64, dim):
    """Each preconditioner's CG (the serial one-kernel path and the parallel one) gives the dense solve's answer
    (to 1e-10); the multigrid in under half of Jacobi's iterations on this small system, the additive form in fewer."""
    res = {}
    for pc, below in [(pc, below) for pc in ("jacobi", "multigrid", "additive") for below in (20000, 0)]:
        s = _solver(dim, 0.025 if dim == 2 else 0.05, preconditioner=pc, cg_serial_below=below)
        assert s.ppe.pc.name == pc and (s.ppe.serial is not None) == (below > 0)
        A, b, idx = ppe_system(s, 1e-3)
        s.state.p.fill(0.0)
        st = s.ppe.cg()
        assert st.converged
        p = s.state.p.to_numpy()[idx]
        ref = np.linalg.solve(A, b)
        np.testing.assert_allclose(p, ref, rtol=1e-7, atol=1e-7 * np.abs(ref).max())
        res[pc, below] = st.iterations
    for pc in ("jacobi", "multigrid", "additive"):
        assert abs(res[pc, 20000] - res[pc, 0]) <= 1, res
    assert res["multigrid", 0] < res["jacobi", 0] / 2, res
    assert res["additive", 0] < 0.9 * res["jacobi", 0], res     # a dead coarse correction would be Jacobi


@pytest.mark.slow
def test_multigrid_iterations_do_not_grow_with_resolution(ti32):
    """Issue #16's CPU goal: on the 3-D dam break at l0 = 0.06 and 0.04 m (f32, the default tolerance, the first
    step's system from p = 0) the multigrid CG takes <= 15 iterations and the finer no more than 1.3x the coarser,
    while Jacobi's grow with the resolution (so the test would catch a multigrid that decays into Jacobi)."""
    from taichi_mps.config import load_case
    its = {}
    for pc in ("multigrid", "additive", "jacobi"):
        for l0 in (0.06, 0.04):
            s = MPSSolver(load_case("dambreak", dim=3, overrides={"numerics.l0": l0, "numerics.preconditioner": pc}))
            ppe_system(s, s.choose_dt(0.0))
            s.state.p.fill(0.0)
            st = s.ppe.cg()
            assert st.converged
            its[pc, l0] = st.iterations
    assert its["multigrid", 0.06] <= 15 and its["multigrid", 0.04] <= 15, its
    assert its["multigrid", 0.04] <= 1.3 * its["multigrid", 0.06], its
    # the additive form: more iterations, as cheaply bounded (the GPU goal is <= 25 at the paper's size)
    assert its["additive", 0.06] <= 25 and its["additive", 0.04] <= 1.3 * its["additive", 0.06], its
    assert its["jacobi", 0.04] >= 1.3 * its["jacobi", 0.06], its
    assert its["jacobi", 0.04] > 2 * its["multigrid", 0.04], its


@pytest.mark.parametrize("bad", [{"mg_omega": 1.5}, {"mg_correction": 2.0}])
def test_unsafe_multigrid_weights_are_refused(bad):
    """A smoother weight above 1 or a coarse correction of 2 or more may make M indefinite (CG breaks down): the
    case is refused with the range."""
    from taichi_mps.errors import CaseError
    with pytest.raises(CaseError, match="mg_"):
        resolve({**RAW, "numerics": {**RAW["numerics"], "l0": 0.05, **bad}}, 2)


@pytest.mark.parametrize("pc", ["multigrid", "additive"])
def test_a_grid_of_one_level_still_solves(ti64, pc):
    """A scene whose whole cell grid is already at most the coarsest size has one level: the cycle is then Jacobi
    around an (approximate) solve on the cells, and the CG still gives the dense answer.  Catches the
    single-level path (no coarse fields at all) reading a field it does not have."""
    raw = {"geometry": {"tank": [0.3, 0.3, 0.3], "headroom": 0.1,
                        "fluid": [{"min": [0, 0, 0], "max": [0.3, 0.3, 0.2]}]},
           "numerics": {"l0": 0.05, "precision": "f64", "cg_tol": 1e-10, "preconditioner": pc}}
    s = MPSSolver(resolve(raw, 2))
    assert s.ppe.pc.L == 1
    A, b, idx = ppe_system(s, 1e-3)
    s.state.p.fill(0.0)
    assert s.ppe.cg().converged
    ref = np.linalg.solve(A, b)
    np.testing.assert_allclose(s.state.p.to_numpy()[idx], ref, rtol=1e-7, atol=1e-7 * np.abs(ref).max())


def test_auto_picks_by_the_cg_path(ti64):
    """numerics.preconditioner = "auto" (the default): the additive form where the CG runs as one serial kernel
    (small CPU scenes), the V-cycle on the parallel path (large scenes, CUDA), as measured fastest in
    docs/study.md; a named preconditioner is taken as named."""
    raw = {"geometry": RAW["geometry"], "numerics": {"l0": 0.05, "precision": "f64"}}
    assert resolve(raw, 2).preconditioner == "auto"
    assert MPSSolver(resolve(raw, 2)).ppe.pc.name == "additive"
    raw["numerics"]["cg_serial_below"] = 0
    assert MPSSolver(resolve(raw, 2)).ppe.pc.name == "multigrid"
    assert MPSSolver(resolve(raw, 2), gpu_path=True).ppe.pc.name == "multigrid"
    raw["numerics"]["preconditioner"] = "jacobi"
    assert MPSSolver(resolve(raw, 2)).ppe.pc.name == "jacobi"
