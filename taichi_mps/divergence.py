"""The velocity divergence of the PPE's source, eq. (5), at a wall (``numerics.wall_divergence``), a strategy each.

* ``lattice`` (the paper's): every pair as eq. (5), <div u>_i = D/n0 sum_j (u_j - u_i) . x_ij / r^2 W(r).
* ``normal``: a pair of a fluid particle and a solid one (wall or ghost) counts only the relative velocity along
  the solid particle's wall normal n, ((u_j - u_i) . n)(n . x_ij) / r^2 W(r).  The wall is impermeable but the
  fluid slides along it: for a flat wall the tangential part of the pair sums cancels in the continuum, and what is
  left on a lattice of wall particles is the lattice's corrugation, a divergence that oscillates as the fluid passes
  the wall particles (at u / l0) and that eq. (8) turns into wall-pressure noise of order rho u u_ref (measured in
  docs/method.md, "Pressure noise at the wall").  The normal part, the flow into or out of the wall, is kept whole.
  Pairs of two fluid particles or of two solid ones are as eq. (5).

The normal of a solid particle comes from the lattice itself, so a box, an obstacle and a mesh wall get it the same
way.  Each ghost is paired with its nearest wall particle(s) (ties all count); a ghost's normal points to its wall
particles, a wall particle's away from the ghosts paired with it.  Behind a flat face that is the face's normal
exactly, up to its edges (a ghost of one face is never paired with the other face's wall particles); at an edge or
a corner it is the diagonal.  0 where a wall particle has no ghost, as in an obstacle too thin for ghosts (its
pairs are then as eq. (5)).  Computed once, and again every step for a turning tank.

On an inclined (or curved) mesh face the lattice's normal is a staircase's, not the wall's: fluid sliding along the
true wall has a velocity along that normal, and projecting on it biases the source.  Solid particles within the
wall and ghost band of an inclined mesh triangle (its bounding box, solver._staircase) get no normal: their pairs
are as eq. (5).  Measured on the spinning cylinder (3-D, l0 = 10 mm, docs/validation/): with the staircase normals
P_mid and P_wall read +1.3 / +2.4 % of rho g H high against +0.8 / +1.6 % with eq. (5) everywhere, and +1.1 / +1.6 %
with this mask.
"""
import numpy as np
import taichi as ti

from .geometry import FLUID, GHOST, WALL
from .operators import weight_over_r2


@ti.data_oriented
class LatticeDivergence:
    """``lattice``: eq. (5) for every pair."""

    def __init__(self, state, grid, ops, n_fluid: int, rotates: bool = False, staircase=None):
        self.s, self.grid, self.ops = state, grid, ops

    def update(self):
        """Before an assembly (the grid is built at the positions the divergence is taken at)."""

    def invalidate(self):
        """The solid particles changed (a rank's layout): nothing to recompute here."""

    def set_staircase(self, flags):
        """Nothing: eq. (5) everywhere."""

    @ti.func
    def term(self, i, j, xij, r):
        return self.ops.div_v_term(i, j, xij, r)


@ti.data_oriented
class NormalDivergence(LatticeDivergence):
    """``normal``: see the module's doc.  Owns the solid particles' normals (ids n_fluid .. N-1).  ``staircase``:
    a bool per solid particle (or None: none), those on an inclined mesh face, which get no normal (eq. 5)."""

    def __init__(self, state, grid, ops, n_fluid: int, rotates: bool = False, staircase=None):
        super().__init__(state, grid, ops, n_fluid, rotates)
        self.nf = int(n_fluid)
        self.n_solid = state.N - self.nf
        self.nrm = ti.Vector.field(state.dim, state.real, shape=max(self.n_solid, 1))
        self._dmin = ti.field(state.real, shape=max(self.n_solid, 1))   # a ghost's distance to its nearest wall
        self.h = grid.reach                  # the reach of one neighbour traversal
        self.rotates = bool(rotates)
        self.ready = False
        self.has_staircase = staircase is not None and bool(np.any(staircase))
        self._staircase = None
        if self.has_staircase:
            if len(staircase) != self.n_solid:
                raise ValueError(f"staircase: {len(staircase)} flags for {self.n_solid} solid particles")
            self._staircase = ti.field(ti.u8, shape=self.n_solid)
            self._staircase.from_numpy(np.asarray(staircase, np.uint8))

    def invalidate(self):
        """The solid particles changed (a rank's layout took in or let go of some): the next update recomputes the
        normals."""
        self.ready = False

    def set_staircase(self, flags):
        """The staircase flags of the solid particles now (a rank's layout: they move with their particles)."""
        if self.has_staircase:
            self._staircase.from_numpy(np.asarray(flags, np.uint8))

    def update(self):
        if not self.ready or self.rotates:
            self._normals()
            self.ready = True

    @ti.func
    def _wall_distance(self, i, j, xij, r):
        out = ti.cast(3.0e38, self.s.real)
        if self.s.kind[j] == WALL and r < self.h:
            out = r
        return out

    @ti.func
    def _pair(self, i, j, xij, r):
        """A wall particle and a ghost paired when the wall particle is (one of) the ghost's nearest: the offset
        from the ghost to the wall particle."""
        out = ti.Vector.zero(self.s.real, self.s.dim)
        if self.s.kind[i] == WALL and self.s.kind[j] == GHOST:
            if self._paired(self._dmin[j - self.nf], r):
                out = -xij
        elif self.s.kind[i] == GHOST and self.s.kind[j] == WALL:
            if self._paired(self._dmin[i - self.nf], r):
                out = xij
        return out

    @ti.func
    def _paired(self, dmin, r):
        """r is the ghost's nearest-wall distance (a ghost with no wall particle within h is paired with none)."""
        return dmin < self.h and r <= dmin * (1.0 + 1e-6)

    @ti.kernel
    def _normals(self):
        for k in range(self.n_solid):             # each ghost's distance to its nearest wall particle
            i = self.nf + k
            d = ti.cast(3.0e38, self.s.real)
            if self.s.kind[i] == GHOST:
                d = self.grid.min_over_neighbours(i, self.s.x, self._wall_distance, d)
            self._dmin[k] = d
        for k in range(self.n_solid):
            i = self.nf + k
            s = self.grid.for_each_neighbour(i, self.s.x, self._pair, ti.Vector.zero(self.s.real, self.s.dim))
            m = s.norm()
            n = ti.Vector.zero(self.s.real, self.s.dim)
            if m > 1e-6 * self.h:
                n = s / m
            if ti.static(self.has_staircase):
                if self._staircase[k] != 0:          # on an inclined mesh face: the lattice's normal is not the wall's
                    n = ti.Vector.zero(self.s.real, self.s.dim)
            self.nrm[k] = n

    @ti.func
    def normal_of(self, i):
        n = ti.Vector.zero(self.s.real, self.s.dim)
        k = i - self.nf
        if 0 <= k < self.n_solid:                # a solid particle (ids after the fluid)
            n = self.nrm[k]
        return n

    @ti.func
    def term(self, i, j, xij, r):
        vr = self.s.v[j] - self.s.v[i]
        if self.s.kind[i] == FLUID and self.s.kind[j] != FLUID:   # a fluid row's solid neighbour
            n = self.normal_of(j)
            if n.norm_sqr() > 0:
                vr = vr.dot(n) * n
        return vr.dot(xij) * weight_over_r2(r, self.ops.re_pnd, self.ops.r_min)   # no branch on r: operators.weight


DIVERGENCES = {"lattice": LatticeDivergence, "normal": NormalDivergence}
