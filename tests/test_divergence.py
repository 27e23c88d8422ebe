"""The PPE source's divergence at a wall (numerics.wall_divergence, taichi_mps/divergence.py): the solid particles'
normals, and a uniform flow sliding along a wall has no divergence whatever its offset from the wall's lattice."""
import numpy as np
import pytest
import taichi as ti

from taichi_mps.config import resolve
from taichi_mps.geometry import FLUID, WALL
from taichi_mps.solver import MPSSolver
from test_operators import Probe


def _case(dim, **num):
    raw = {"geometry": {"tank": [2.0, 2.0, 2.0], "fluid": [{"min": [0, 0, 0], "max": [2.0, 2.0, 0.6]}],
                        "obstacles": [{"min": [0.4, 0.4, 1.0], "max": [1.6, 1.6, 1.6]}]},
           "numerics": {"l0": 0.1, "precision": "f64", "wall_divergence": "normal", **num}}
    return resolve(raw, dim)


@ti.data_oriented
class DivProbe:
    def __init__(self, s):
        self.s = s
        self.out = ti.field(ti.f64, shape=s.N)

    @ti.kernel
    def run(self):
        for i in self.s.state.x:
            self.out[i] = self.s.ops.c_grad * self.s.grid.for_each_neighbour(i, self.s.state.x, self.s.ppe.div.term, 0.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_wall_normals_point_into_the_fluid(ti64, dim):
    """Every wall and ghost particle behind one face of the tank or of the obstacle has that face's unit normal,
    pointing to the fluid side.  Catches a normal of the wrong sign (the projection would then still work, but a
    ghost-based sign error shows as -n) or one that mixes two faces away from the edges."""
    s = MPSSolver(_case(dim))
    s.grid.build(s.state.x, s.state.active)
    s.ppe.div.update()
    nf, x, kind = s.n_fluid, s.particles.x, s.particles.kind
    nrm = s.ppe.div.nrm.to_numpy()
    L, l0 = 2.0, 0.1
    solid = np.arange(nf, s.N)
    checked = 0
    for k, i in enumerate(solid):
        p = x[i]
        out_lo, out_hi = p < 0, p > L
        in_tank = np.all((p > 0) & (p < L))
        if in_tank:                                    # the obstacle: which face is this particle under?
            lo = np.array([0.4, 1.0] if dim == 2 else [0.4, 0.4, 1.0])
            hi = np.array([1.6, 1.6] if dim == 2 else [1.6, 1.6, 1.6])
            dl, dh = p - lo, hi - p
            d = np.minimum(dl, dh)
            a = int(np.argmin(d))
            if np.sum(d < d[a] + 1e-9) > 1:            # on an edge or its bisector: two faces as near
                continue
            want = np.zeros(dim)
            want[a] = -1.0 if dl[a] < dh[a] else 1.0  # outward from the obstacle
        else:
            if out_lo.sum() + out_hi.sum() != 1:       # a tank edge or corner
                continue
            a = int(np.argmax(out_lo | out_hi))
            want = np.zeros(dim)
            want[a] = 1.0 if out_lo[a] else -1.0       # inward, to the fluid
        np.testing.assert_allclose(nrm[k], want, atol=1e-9, err_msg=f"particle {i} at {p}, kind {kind[i]}")
        checked += 1
    assert checked > (40 if dim == 2 else 400)


@pytest.mark.parametrize("dim", [2, 3])
def test_sliding_flow_has_no_wall_divergence(ti64, dim):
    """A uniform flow along the floor, its lattice shifted by a fraction of l0 along the floor: its divergence is 0.
    Eq. (5) summed over the wall particles is not (the wall lattice's corrugation: the bug this strategy fixes,
    docs/method.md), and a flow into the floor keeps its whole divergence in both (a projection onto the wrong axis
    would lose it)."""
    for shift in (0.0, 0.25, 0.5):
        s = MPSSolver(_case(dim))
        x = s.particles.x.copy()
        fl = s.particles.kind == FLUID
        x[fl, 0] += shift * 0.1
        s.state.x.from_numpy(x)
        s.grid.build(s.state.x, s.state.active)
        s.ppe.div.update()
        v = np.zeros_like(x)
        v[fl, 0] = 1.0                                  # sliding along the floor at 1 m/s
        s.state.v.from_numpy(v)
        pr = DivProbe(s)
        pr.run()
        div = pr.out.to_numpy()
        re = s.re_pnd
        floor = fl & (x[:, -1] < re)
        for a in range(dim - 1):                        # away from the side walls, which the flow runs into
            floor &= (x[:, a] > re + 0.1) & (x[:, a] < 2.0 - re - 0.1)
        assert floor.sum() > 0
        np.testing.assert_allclose(div[floor], 0.0, atol=1e-9)
        # the paper's eq. (5) on the same particles: the corrugation, once the lattices are offset
        eq5 = Probe(s)
        eq5.divergence_v()
        lat = eq5.sca.to_numpy()
        if shift == 0.25:
            assert np.abs(lat[floor]).max() > 1e-3
        # into the floor: the normal part is kept whole (fluid rows; wall rows are eq. (5) in both)
        v[:] = 0.0
        v[fl, -1] = -1.0
        s.state.v.from_numpy(v)
        pr.run()
        eq5.divergence_v()
        lat = eq5.sca.to_numpy()
        np.testing.assert_allclose(pr.out.to_numpy()[floor], lat[floor], rtol=1e-12, atol=1e-12)
        assert np.abs(pr.out.to_numpy()[floor]).max() > 0.1
        walls = s.particles.kind == WALL
        np.testing.assert_allclose(pr.out.to_numpy()[walls], lat[walls], atol=1e-12)



def test_rigid_rotation_in_a_mesh_cylinder_has_no_divergence(ti64, monkeypatch):
    """Water turning with a cylindrical mesh tank (u = omega x r for every particle) has no divergence: eq. (5) is 0
    pair by pair, ((omega x x_ij) . x_ij = 0).  Projected on the lattice's staircase normals of the curved wall it is
    not ((omega x x_ij) . n != 0): that biased the spinning cylinder's wall pressure (+2.4 % against +1.6 % of rho g H,
    docs/validation/).  Catches staircase normals on an inclined mesh face, and a mask that misses the flat floor."""
    from taichi_mps.config import load_case

    def rotating(solver_cls):
        case = load_case("spinning_cylinder", overrides=['numerics.precision="f64"',
                                                          'numerics.wall_divergence="normal"'])
        s = solver_cls(case)
        s.grid.build(s.state.x, s.state.active)
        s.ppe.div.update()
        x = s.particles.x
        w = np.array([0.0, 0.0, 8.0])
        s.state.v.from_numpy(np.cross(w, x - np.array([0.1, 0.1, 0.0])))
        pr = DivProbe(s)
        pr.run()
        return s, pr.out.to_numpy()

    s, div = rotating(MPSSolver)
    fl = s.particles.kind == FLUID
    assert fl.sum() > 500
    np.testing.assert_allclose(div[fl], 0.0, atol=1e-9)
    nrm, x = s.ppe.div.nrm.to_numpy(), s.particles.x[s.n_fluid:]
    r = np.hypot(x[:, 0] - 0.1, x[:, 1] - 0.1)
    side = (x[:, 2] > 0.1) & (x[:, 2] < 0.3)                     # the curved wall, away from the floor
    assert side.sum() > 100 and np.abs(nrm[side]).max() == 0.0   # no staircase normal there
    floor = (x[:, 2] < 0) & (r < 0.04)                           # the flat floor, away from the curved wall
    assert floor.sum() > 5
    fn = nrm[floor & (np.abs(nrm).sum(axis=1) > 0)]
    np.testing.assert_allclose(fn, np.broadcast_to([0.0, 0.0, 1.0], fn.shape), atol=1e-9)
    assert (np.abs(nrm[floor]).sum(axis=1) > 0).sum() >= floor.sum() // 2   # the floor keeps its normals
    # with the staircase normals (the bug): a divergence where the fluid slides along the curved wall
    import taichi_mps.solver as solver_module
    monkeypatch.setattr(solver_module, "solid_staircase", lambda case, x_solid: None)
    _, bad = rotating(MPSSolver)
    assert np.abs(bad[fl]).max() > 1e-2
