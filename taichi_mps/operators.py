"""MPS particle-interaction models as Taichi functions (seed paper section II.B-E).

Each model is a *task* ``task(i, j, x_ij, r)`` summed over the neighbours j of particle i by
:meth:`NeighbourGrid.for_each_neighbour`; the caller applies the constant prefactor:

* kernel, eq. (3):       W(r) = re / (0.85 r + 0.15 re) - 1  for r < re, else 0
* PND, eq. (9):          n_i = sum_j W(r_ij)
* gradient, eq. (4):     <grad phi>_i = D/n0 sum_j (phi_j + phi_i) / r_ij^2 * x_ij * W(r_ij)
* divergence, eq. (5):   <div u>_i   = D/n0 sum_j (u_j - u_i) . x_ij / r_ij^2 * W(r_ij)
* Laplacian, eq. (6):    <lap phi>_i = 2D/(n0 lambda) sum_j (phi_j - phi_i) W(r_ij)
* asymmetry, eq. (10):   F_i = D/n0 sum_j (x_i - x_j) / r_ij * W(r_ij)

with x_ij = x_j - x_i.  Lattice constants n0 and lambda come from :mod:`taichi_mps.lattice`.
"""

import taichi as ti


@ti.func
def weight(r, re):
    """Modified kernel of Zhang & Wan (2012), eq. (3); zero at and beyond re, finite at r = 0."""
    w = 0.0
    if r < re:
        w = re / (0.85 * r + 0.15 * re) - 1.0
    return w


@ti.data_oriented
class Operators:
    """The models of eq. (4)-(10) bound to a particle state; radii ``re_pnd`` and ``re_lap`` in metres.

    Tasks return the per-neighbour term; the sums and prefactors are applied by the phase kernels in
    :mod:`taichi_mps.solver` and :mod:`taichi_mps.pressure`.
    """

    def __init__(self, state, re_pnd: float, re_lap: float, n0: float, n0_lap: float, lambda0: float,
                 clamp_negative_pressure: bool = True, gradient: str = "pmin"):
        self.s = state
        self.gradient = gradient
        self.clamp = bool(clamp_negative_pressure)
        self.r_min = 1e-6 * re_pnd  # coincident particles contribute nothing to the direction-dependent models
        self.dim = state.dim
        self.re_pnd = re_pnd
        self.re_lap = re_lap
        self.n0 = n0               # n0 at re_pnd: PND, gradient, divergence, surface detection
        self.n0_lap = n0_lap       # n0 at re_lap: Laplacian
        self.lambda0 = lambda0     # lambda at re_lap, eq. (7)
        self.c_grad = self.dim / n0                          # D / n0, eq. (4), (5), (10)
        self.c_lap = 2.0 * self.dim / (n0_lap * lambda0)     # 2D / (n0 lambda), eq. (6)
        # gradient = "sum": the lowest acting pressure of the step, subtracted from both pair pressures.  Only
        # pressure differences drive an incompressible flow; with a free surface it is 0 (the surface's p = 0),
        # and in a tank full to its lid it removes the level that only the quasi-compressibility fixes.
        self.p_floor = ti.field(state.real, shape=()) if gradient == "sum" else None
        self.p_floor_bits = ti.field(ti.i32, shape=()) if gradient == "sum" else None

    @ti.func
    def pnd_term(self, i, j, xij, r):
        """eq. (9)."""
        return weight(r, self.re_pnd)

    @ti.func
    def lap_v_term(self, i, j, xij, r):
        """Viscous Laplacian of velocity, eq. (6) without its prefactor."""
        return (self.s.v[j] - self.s.v[i]) * weight(r, self.re_lap)

    @ti.func
    def div_v_term(self, i, j, xij, r):
        """Velocity divergence, eq. (5) without its prefactor."""
        w = weight(r, self.re_pnd)
        out = 0.0
        if w > 0 and r > self.r_min:
            out = (self.s.v[j] - self.s.v[i]).dot(xij) / (r * r) * w
        return out

    @ti.func
    def acting_pressure(self, j):
        """The pressure particle j acts with: max(p, 0) when negative pressures are clamped (numerics.clamp)."""
        p = self.s.p[j]
        if ti.static(self.clamp):
            p = ti.max(p, 0.0)
        return p

    @ti.func
    def grad_p_term(self, i, j, xij, r):
        """The pair term of the ``gradient = "sum"`` form without its prefactor D/n0: (p_j + p_i - 2 p_floor)
        x_ij / r^2 W, the paper's eq. (4) (momentum conserving; p_floor is the lowest acting pressure, 0 with a
        free surface).  Pressures are clamped at 0 when ``clamp_negative_pressure``."""
        w = weight(r, self.re_pnd)
        out = ti.Vector.zero(self.s.real, self.dim)
        if w > 0 and r > self.r_min:
            pf = self.p_floor[None]
            out = (self.acting_pressure(j) + self.acting_pressure(i) - 2.0 * pf) / (r * r) * xij * w
        return out

    @ti.func
    def grad_pmin_fold(self, i, j, xij, r, acc):
        """One neighbour's share of the ``gradient = "pmin"`` form, folded into acc = (A, B, m): A = sum_j p_j v_ij,
        B = sum_j v_ij with v_ij = x_ij / r^2 W, and m = min of p_i and the p_j within re_pnd."""
        D = ti.static(self.dim)
        w = weight(r, self.re_pnd)
        if w > 0 and r > self.r_min:
            v = xij * (w / (r * r))
            pj = self.acting_pressure(j)
            for a in ti.static(range(D)):
                acc[a] += pj * v[a]
                acc[D + a] += v[a]
        if r < self.re_pnd:
            acc[2 * D] = ti.min(acc[2 * D], self.acting_pressure(j))
        return acc

    @ti.func
    def grad_p(self, i, grid: ti.template()):
        """grad p at particle i without its prefactor D/n0, over the neighbours ``grid`` finds.

        ``gradient = "sum"``: the sum of ``grad_p_term``, eq. (4).
        ``gradient = "pmin"``: sum_j (p_j - p^_i) x_ij / r^2 W with p^_i the minimum pressure around i (Koshizuka
        et al. 1998, the paper's ref. [7]): always repulsive, and its forces scale with pressure differences rather
        than absolute pressure, which keeps a deep still-water lattice stable (see docs/method.md).  One traversal:
        the sum is A - p^_i B (``grad_pmin_fold``), so p^_i needs no pass (and no field) of its own.
        ``gradient = "sum_pmin"``: eq. 4's pair sum measured from p^_i instead of the step's lowest pressure,
        sum_j (p_i + p_j - 2 p^_i) x_ij / r^2 W = the p^ form plus (p_i - p^_i) B.  Where p^_i = 0 (at the free
        surface) it is eq. 4 itself; in deep water its extra push scales with the pressure differences around i
        (about rho g re), not with the absolute pressure rho g depth, whose lattice stiffness made eq. 4 unstable in
        3-D at 2.1 l0 (docs/study.md, "Eq. 4 in 3-D at the paper's size").  Same traversal as the p^ form.
        Pressures are clamped at 0 when ``clamp_negative_pressure``."""
        D = ti.static(self.dim)
        out = ti.Vector.zero(self.s.real, D)
        if ti.static(self.gradient == "sum"):
            out = grid.for_each_neighbour(i, self.s.x, self.grad_p_term, out)
        else:
            init = ti.Vector.zero(self.s.real, 2 * D + 1)
            init[2 * D] = self.acting_pressure(i)
            acc = grid.fold_neighbours(i, self.s.x, self.grad_pmin_fold, init)
            c = acc[2 * D]                             # pmin: sum_j (p_j - p^_i) v_ij = A - p^_i B
            if ti.static(self.gradient == "sum_pmin"):  # sum_j (p_i + p_j - 2 p^_i) v_ij = A - (2 p^_i - p_i) B
                c = 2.0 * acc[2 * D] - self.acting_pressure(i)
            for a in ti.static(range(D)):
                out[a] = acc[a] - c * acc[D + a]
        return out

    @ti.func
    def note_floor(self, i):
        """p_floor <- min(p_floor, acting pressure of i) (inside a loop over the particles; reset_floor first)."""
        if ti.static(self.clamp):          # acting pressures are >= 0: an integer min over their f32 bits
            ti.atomic_min(self.p_floor_bits[None], ti.bit_cast(ti.cast(self.acting_pressure(i), ti.f32), ti.i32))
        else:
            ti.atomic_min(self.p_floor[None], self.acting_pressure(i))

    @ti.func
    def asym_term(self, i, j, xij, r):
        """Neighbour-asymmetry vector, eq. (10) without its prefactor: (x_i - x_j) / r W."""
        w = weight(r, self.re_pnd)
        out = ti.Vector.zero(self.s.real, self.dim)
        if w > 0 and r > self.r_min:
            out = -xij / r * w
        return out


