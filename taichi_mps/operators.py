"""MPS particle-interaction models as Taichi functions (seed paper section II.B-E).

Each model is a *task* ``task(i, j, x_ij, r)`` summed over the neighbours j of particle i by
:meth:`NeighbourGrid.for_each_neighbour`; the caller applies the constant prefactor:

* kernel, eq. (3):       W(r) = re / (0.85 r + 0.15 re) - 1  for r < re, else 0
* PND, eq. (9):          n_i = sum_j W(r_ij)
* gradient, eq. (4):     <grad phi>_i = D/n0 sum_j (phi_j + phi_i) / r_ij^2 * x_ij * W(r_ij)   (and its p^ forms:
                         the strategies of :mod:`taichi_mps.gradient`)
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
                 clamp_negative_pressure: bool = True):
        self.s = state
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
    def asym_term(self, i, j, xij, r):
        """Neighbour-asymmetry vector, eq. (10) without its prefactor: (x_i - x_j) / r W."""
        w = weight(r, self.re_pnd)
        out = ti.Vector.zero(self.s.real, self.dim)
        if w > 0 and r > self.r_min:
            out = -xij / r * w
        return out


