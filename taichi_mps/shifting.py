"""Particle shifting (``numerics.shifting``), a strategy of its own: it owns its scratch field and kernels, and only a
case that asks for it allocates or compiles any of it.

* ``xu``: Xu, Stansby & Laurence (2009), J. Comput. Phys. 228: each interior fluid particle moves by
  dr_i = C alpha rbar_i^2 sum_j (x_i - x_j) / r_ij^3 over its neighbours within re_pnd, with alpha = max|u| dt
  (the largest distance a particle moved in the step), rbar_i the mean neighbour distance and C the case's
  ``shifting_coefficient``.  It pushes particles away from their closest neighbours, evening out the spacing that a
  violent flow disorders.  Surface particles (whose neighbourhoods are one-sided) are not shifted, and particles near
  the surface (n* < beta n0) only along it: the component along eq. (10)'s asymmetry vector (the outward normal)
  is removed (Lind et al. 2012), which would otherwise carry water out of the surface.  The shift is capped at
  ``SHIFT_CAP`` l0 per step.
"""
import taichi as ti

from .geometry import FLUID
from .operators import weight

SHIFT_CAP = 0.2


@ti.data_oriented
class XuShifting:
    def __init__(self, state, grid, re: float, l0: float, coefficient: float, n_fluid: int, n0: float = 0.0,
                 beta: float = 0.97):
        self.s, self.grid = state, grid
        self.n_near = float(beta * n0)     # below this PND a particle is near the surface: no normal shift
        self.re, self.l0, self.C = float(re), float(l0), float(coefficient)
        self.nf = max(int(n_fluid), 1)
        self.dx = ti.Vector.field(state.dim, state.real, shape=self.nf)
        self.r_min = 1e-6 * self.re

    @ti.func
    def _term(self, i, j, xij, r):
        """(x_i - x_j) / r^3, r, 1 and the asymmetry term (x_i - x_j) / r W for a neighbour within re (the sums of
        the shift, of rbar, and of eq. (10)'s F, the outward normal of a particle near the surface)."""
        D = ti.static(self.s.dim)
        out = ti.Vector.zero(self.s.real, 2 * D + 2)
        near = ti.select(r < self.re and r > self.r_min, 1.0, 0.0)   # no branch: see operators.weight
        rs = ti.max(r, self.r_min)
        v = -xij * (near / (rs * rs * rs))
        wr = weight(r, self.re) / rs * near
        for a in ti.static(range(D)):
            out[a] = v[a]
            out[D + 2 + a] = -xij[a] * wr
        out[D] = r * near
        out[D + 1] = near
        return out

    @ti.kernel
    def _shift(self, alpha: float):
        """Every shift from the positions before any moves, then the moves: two top-level loops, one launch."""
        self._compute_rows(alpha)
        for i in range(self.nf):
            self.s.x[i] += self.dx[i]

    @ti.func
    def _compute_rows(self, alpha):
        for i in range(self.nf):
            d = ti.Vector.zero(self.s.real, self.s.dim)
            if self.s.kind[i] == FLUID and self.s.active[i] and self.s.surface[i] == 0:
                D = ti.static(self.s.dim)
                acc = self.grid.for_each_neighbour(i, self.s.x, self._term, ti.Vector.zero(self.s.real, 2 * D + 2))
                if acc[D + 1] > 0:
                    rbar = acc[D] / acc[D + 1]
                    for a in ti.static(range(D)):
                        d[a] = self.C * alpha * rbar * rbar * acc[a]
                    if self.s.n[i] < self.n_near:
                        # near the free surface only along it (Lind et al. 2012): a normal shift would carry the
                        # particle out of the water and grow the volume
                        F = ti.Vector([acc[D + 2 + a] for a in ti.static(range(D))])
                        fn = F.norm()
                        if fn > 0:
                            nrm = F / fn
                            d -= d.dot(nrm) * nrm
                    n = d.norm()
                    cap = SHIFT_CAP * self.l0
                    if n > cap:
                        d *= cap / n
            self.dx[i] = d

    def shift(self, alpha: float):
        """Shift the fluid by the distance scale ``alpha`` = max|u| dt; the grid must be that of the current x."""
        if alpha > 0:
            self._shift(alpha)


SHIFTINGS = {"xu": XuShifting}
