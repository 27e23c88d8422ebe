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
    """Modified kernel of Zhang & Wan (2012), eq. (3); zero at and beyond re, finite at r = 0.

    Written without a branch: re / (0.85 r + 0.15 re) - 1 is >= 0 exactly for r <= re, so its maximum with 0 is
    the cut.  A neighbour loop visits every particle of the cells around i and about a third of them lie beyond
    re; once the flow has mixed the lattice, an ``if r < re`` there is a branch the CPU cannot predict, which made
    the 2-D PND sum 2.4x slower late in a column collapse than on the initial lattice (docs/performance.md,
    "Branches in the neighbour loops")."""
    return ti.max(re / (0.85 * r + 0.15 * re) - 1.0, 0.0)


@ti.func
def weight_over_r2(r, re, r_min):
    """W(r; re) / r^2 for r_min < r < re, else 0, without a branch (the factor of eq. (4), (5) and the shift's
    sums; coincident particles, r <= r_min, contribute nothing)."""
    # W = re / (0.85 r + 0.15 re) - 1 = 0.85 (re - r) / (0.85 r + 0.15 re): one division for W / r^2
    g = ti.max(0.85 * (re - r), 0.0) / ((0.85 * r + 0.15 * re) * ti.max(r * r, r_min * r_min))
    return ti.select(r > r_min, g, 0.0)


@ti.func
def weight_over_r(r, re, r_min):
    """W(r; re) / r for r_min < r < re, else 0, without a branch (eq. (10)'s factor)."""
    g = ti.max(0.85 * (re - r), 0.0) / ((0.85 * r + 0.15 * re) * ti.max(r, r_min))
    return ti.select(r > r_min, g, 0.0)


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
        return (self.s.v[j] - self.s.v[i]).dot(xij) * weight_over_r2(r, self.re_pnd, self.r_min)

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
        return -xij * weight_over_r(r, self.re_pnd, self.r_min)


