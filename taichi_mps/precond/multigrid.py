"""Aggregation multigrid on the neighbour grid's cells: the PPE preconditioner for large systems.

Aggregates.  The first coarse level has one unknown per cell of the neighbour grid: the PPE rows (fluid and wall
particles) that the cell holds, about (re/l0)^D: 9 in 3-D (re = 2.1 l0), 9.6 in 2-D (re = 3.1 l0).  The prolongation P is
piecewise constant (a particle takes its cell's value), so the Galerkin operator A_1 = P^T A P is a sum of A's
entries: A_1[I, J] = sum of A_ij over i in cell I, j in cell J.  The cell size is the largest effective radius, so a
cell couples only to the 3^D cells around it: A_1 is a 3^D-point stencil on the dense cell grid, stored slot-major
(``S[o, I]``, the coefficient of cell I towards the cell at offset o).  Each further level merges 2^D cells into
one the same way (A_{l+1} = P^T A_l P, again a 3^D stencil) until a level has at most ``coarsest`` cells.  Setup is
one kernel per step: a pass over the cells, which gather their rows of A, and one pass per level.

Cycle.  A symmetric V-cycle, z = M r, with one damped-Jacobi sweep (weight omega) before and after each coarse
correction, the first from zero, and one Jacobi sweep from zero on the coarsest level:

    y = omega D^-1 r;  e = V_{l+1}(P^T (r - A y));  y += alpha P e;  z = y + omega D^-1 (r - A y)

``additive`` (numerics.preconditioner = "additive") instead adds the two parts, with no fine-level smoothing sweep
(no product with A inside the preconditioner):

    z = D^-1 r + P V_1(P^T r)

where V_1 is the same V-cycle over the cell levels.  A sum of two symmetric positive definite operators is one; it
takes about 1.5x the multiplicative cycle's iterations at a bit over half the cost of each (docs/study.md).

The pre- and post-smoothers are the same Jacobi sweep, so M is symmetric; it is positive definite while the
smoothing converges (omega < 2 / lambda_max(D^-1 A), and D^-1 A <= 2 for the diagonally dominant PPE matrix, so
omega <= 1 is safe) and the scaled coarse correction does (alpha < 2).  alpha > 1 is the over-correction of
unsmoothed aggregation (Blaheta 1986, Vanek 1995, Braess 1995): a piecewise constant P represents a smooth error with
about twice its energy, so the Galerkin coarse problem under-corrects it by about half.  The measured iterations
for other omega and alpha are in docs/method.md ("PPE preconditioners"), the times in docs/study.md.

A coarse level stores its stencil, right-hand side, pre-smoothed value and answer; the corrected value (pre-smoothed
plus alpha times the parent's answer) is recomputed where the post-smoothing reads it.  The whole cycle is one ti.func
of top-level loops: one kernel launch per application on the parallel path, and the body of the one-kernel serial
CG as is (cg_serial.py).
"""
import math

import taichi as ti


@ti.data_oriented
class CellMultigrid:
    name = "multigrid"
    inline = False

    def __init__(self, ppe, omega: float = 0.8, correction: float = 1.8, coarsest: int = 64, additive: bool = False):
        if not 0.0 < omega <= 1.0:
            raise ValueError(f"multigrid omega must be in (0, 1], got {omega}")
        if not 0.0 < correction < 2.0:
            raise ValueError(f"multigrid correction must be in (0, 2), got {correction}")
        self.ppe = ppe
        s, grid = self.ppe.s, self.ppe.grid
        self.D = D = s.dim
        self.real = s.real
        self.M = 3 ** D                    # stencil slots; slot o <-> offset ((o // 3^a) % 3 - 1)_a
        self.center = (self.M - 1) // 2
        self.additive = bool(additive)
        if self.additive:
            self.name = "additive"
        self.omega = float(omega)
        self.alpha = float(correction)
        R = max(self.ppe.rows, 1)
        self.y = None if self.additive else ti.field(s.real, shape=R)  # the fine level's smoothed value
        self.z = ti.field(s.real, shape=R)  # M r
        shapes = [tuple(int(n) for n in grid.shape)]
        while math.prod(shapes[-1]) > coarsest and any(n > 1 for n in shapes[-1]):
            shapes.append(tuple((n + 1) // 2 for n in shapes[-1]))
        self.shapes = shapes               # level 0 = the neighbour grid's cells
        self.L = len(shapes)
        self.sizes = [math.prod(sh) for sh in shapes]
        self.S = [ti.field(s.real, shape=(self.M, n)) for n in self.sizes]   # stencils
        self.bc = [ti.field(s.real, shape=n) for n in self.sizes]            # right-hand sides
        self.ec = [ti.field(s.real, shape=n) for n in self.sizes]            # answers
        self.yc = [ti.field(s.real, shape=n) for n in self.sizes[:-1]]       # pre-smoothed values
        # where level l's down-loop puts level l + 1's pre-smoothed value: on the coarsest level, that is its answer
        self.ynext = [self.yc[l + 1] if l + 2 < self.L else self.ec[l + 1] for l in range(self.L - 1)]
        # flat index of cell c on level l = c . strides[l] (row-major, as the neighbour grid numbers its cells)
        self.strides = [tuple(math.prod(sh[a + 1:]) for a in range(D)) for sh in shapes]

    def memory_bytes(self) -> int:
        w = 8 if self.real == ti.f64 else 4
        return w * ((1 if self.additive else 2) * max(self.ppe.rows, 1) + sum((self.M + 3) * n for n in self.sizes))

    # -- cell arithmetic (level shapes are compile-time constants) -------------------------------------------------
    @ti.func
    def _coord(self, l: ti.template(), I):
        """Cell coordinates of flat index I on level l."""
        sh = ti.static(self.shapes[l])
        c = ti.Vector.zero(ti.i32, self.D)
        rem = I
        for a in ti.static(range(self.D - 1, -1, -1)):
            c[a] = rem % sh[a]
            rem = rem // sh[a]
        return c

    @ti.func
    def _flat(self, l: ti.template(), c):
        st = ti.static(self.strides[l])
        f = 0
        for a in ti.static(range(self.D)):
            f += c[a] * st[a]
        return f

    @ti.func
    def _inside(self, l: ti.template(), c) -> ti.i32:
        sh = ti.static(self.shapes[l])
        ok = 1
        for a in ti.static(range(self.D)):
            if c[a] < 0 or c[a] >= sh[a]:
                ok = 0
        return ok

    @ti.func
    def _child(self, cK, ch):
        """Coordinates of child ch (0 .. 2^D - 1, one bit per axis) of coarse cell cK."""
        cI = 2 * cK
        for a in ti.static(range(self.D)):
            cI[a] += (ch >> a) & 1
        return cI

    @ti.func
    def _on(self, i):
        """Row i takes part in the cycle: an unknown, and (across ranks) this rank's own row.  Across ranks the
        cycle is then a block preconditioner, one block per rank: the halo rows are left out of the aggregates,
        of the couplings and of every sweep (their y stays 0), so M = diag(M_rank) stays symmetric positive
        definite; the CG refreshes the halo rows of its direction from their owners as with Jacobi."""
        on = self.ppe.unknown[i]
        if ti.static(self.ppe.s.has_owned):
            on = on * self.ppe.s.owned[i]
        return on

    @ti.func
    def _sweep_from_zero(self, l: ti.template(), I, b):
        """One damped-Jacobi sweep from zero on cell I of level l for right-hand side b: omega b / D_I (0 for an
        empty cell)."""
        d = self.S[l][self.center, I]
        v = ti.cast(0.0, self.real)
        if d > 0:
            v = self.omega * b / d
        return v

    @ti.func
    def _slot(self, off):
        """Stencil slot of offset off in {-1, 0, 1}^D."""
        o = 0
        for a in ti.static(range(self.D)):
            o += (off[a] + 1) * ti.static(3 ** a)
        return o

    # -- setup: the Galerkin stencils of every level ------------------------------------------------------------
    def setup(self):
        self._setup()

    @ti.kernel
    def _setup(self):
        """Each cell gathers its stencil from its own rows (A_1 = P^T A P) and each coarser cell from its 2^D
        children (A_{l+1} = P^T A_l P), in a local array: no atomics, and every entry written."""
        start, members = ti.static(self.ppe.grid.cell_start, self.ppe.grid.cell_particles)
        cell = ti.static(self.ppe.grid.particle_cell)
        S0 = ti.static(self.S[0])
        for I in range(self.sizes[0]):
            v = ti.Vector.zero(self.real, self.M)
            ci = self._coord(0, I)
            for k in range(start[I], start[I + 1]):
                i = members[k]
                on = 0
                if i < self.ppe.rows:          # (Taichi evaluates both sides of an "and": test the index first)
                    on = self._on(i)
                if on:
                    v[self.center] += self.ppe.diag[i]
                    for m in range(self.ppe.cnt[i]):
                        j = self.ppe.col[m, i]
                        J = cell[j]
                        if ti.static(self.ppe.s.has_owned):      # a halo column: another rank's block
                            if not self.ppe.s.owned[j]:
                                J = -1
                        if J >= 0:
                            off = self._coord(0, J) - ci
                            if ti.max(off.max(), -off.min()) <= 1:    # always, for a column found on this grid
                                v[self._slot(off)] += ti.cast(self.ppe.val[m, i], self.real)
            for o in ti.static(range(self.M)):
                S0[o, I] = v[o]
        for l in ti.static(range(self.L - 1)):   # A_{l+1} = P^T A_l P over blocks of 2^D cells
            Sf, Sc = ti.static(self.S[l], self.S[l + 1])
            for K in range(self.sizes[l + 1]):
                cK = self._coord(l + 1, K)
                v = ti.Vector.zero(self.real, self.M)
                for ch in range(2 ** self.D):
                    cI = self._child(cK, ch)
                    if self._inside(l, cI):
                        I = self._flat(l, cI)
                        if Sf[self.center, I] != 0:
                            for off in ti.grouped(ti.ndrange(*([(-1, 2)] * self.D))):
                                s = Sf[self._slot(off), I]
                                if s != 0:                    # then cell I + off exists
                                    v[self._slot((cI + off) // 2 - cK)] += s
                for o in ti.static(range(self.M)):
                    Sc[o, K] = v[o]

    # -- the V-cycle -------------------------------------------------------------------------------------------
    @ti.func
    def apply_rows(self):
        """z = M r (``ppe.r`` -> ``self.z``) and ppe.rz_new += r.z, as top-level loops: call it at a kernel's top
        level (one launch), or inside the serial CG's single-thread loop."""
        cell = ti.static(self.ppe.grid.particle_cell)
        b0 = ti.static(self.bc[0])              # all zero here: the last cycle's level-0 up-loop cleared it
        if ti.static(self.additive):
            for i in range(self.ppe.rows):      # the residual itself restricted: sum over each cell
                I = cell[i]
                if self._on(i) and I >= 0:
                    b0[I] += self.ppe.r[i]
        else:
            for i in range(self.ppe.rows):      # pre-smoothing from zero
                yi = ti.cast(0.0, self.real)
                if self._on(i) and self.ppe.diag[i] > 0:
                    yi = self.omega * self.ppe.r[i] / self.ppe.diag[i]
                self.y[i] = yi
            for i in range(self.ppe.rows):      # restriction of its residual: sum over each cell
                I = cell[i]
                if self._on(i) and I >= 0:
                    b0[I] += self.ppe.r[i] - self.ppe._apply(i, self.y)
        if ti.static(self.L > 1):
            for I in range(self.sizes[0]):          # the cells pre-smoothed (coarser levels: in the loop above them)
                self.yc[0][I] = self._sweep_from_zero(0, I, b0[I])
        for l in ti.static(range(self.L - 1)):   # down: level l's residual restricted to l + 1, and pre-smoothed
            Sl, bl, yl, bn = ti.static(self.S[l], self.bc[l], self.yc[l], self.bc[l + 1])
            yn = ti.static(self.ynext[l])
            for K in range(self.sizes[l + 1]):
                cK = self._coord(l + 1, K)
                acc = ti.cast(0.0, self.real)
                for ch in range(2 ** self.D):
                    cI = self._child(cK, ch)
                    if self._inside(l, cI):
                        I = self._flat(l, cI)
                        if Sl[self.center, I] > 0:
                            t = bl[I]
                            for off in ti.grouped(ti.ndrange(*([(-1, 2)] * self.D))):
                                s = Sl[self._slot(off), I]
                                if s != 0:
                                    t -= s * yl[self._flat(l, cI + off)]
                            acc += t
                bn[K] = acc
                yn[K] = self._sweep_from_zero(l + 1, K, acc)   # on the coarsest level, its solve
        if ti.static(self.L == 1):
            for I in range(self.sizes[0]):     # one level only: a Jacobi sweep from zero is its solve
                self.ec[0][I] = self._sweep_from_zero(0, I, b0[I])
                b0[I] = 0.0
        for l in ti.static(range(self.L - 2, -1, -1)):   # up: correction, then the post-smoothing sweep
            Sl, bl, yl, el, en = ti.static(self.S[l], self.bc[l], self.yc[l], self.ec[l], self.ec[l + 1])
            for I in range(self.sizes[l]):
                d = Sl[self.center, I]
                out = ti.cast(0.0, self.real)
                if d > 0:
                    cI = self._coord(l, I)
                    t = bl[I]
                    for off in ti.grouped(ti.ndrange(*([(-1, 2)] * self.D))):
                        s = Sl[self._slot(off), I]
                        if s != 0:
                            cJ = cI + off     # y_J corrected by alpha e of J's parent
                            t -= s * (yl[self._flat(l, cJ)] + self.alpha * en[self._flat(l + 1, cJ // 2)])
                    out = yl[I] + self.alpha * en[self._flat(l + 1, cI // 2)] + self.omega * t / d
                el[I] = out
                if ti.static(l == 0):
                    bl[I] = 0.0                  # cleared for the next cycle's restriction (only I reads it)
        e0 = ti.static(self.ec[0])
        if ti.static(self.additive):
            for i in range(self.ppe.rows):      # Jacobi plus the cells' correction, and r.z
                zi = ti.cast(0.0, self.real)
                I = cell[i]
                if self._on(i) and self.ppe.diag[i] > 0:
                    ri = self.ppe.r[i]
                    zi = ri / self.ppe.diag[i]
                    if I >= 0:
                        zi += e0[I]
                    self.ppe._add(self.ppe.rz_new, 0, i, ti.cast(ri, ti.f64) * zi)
                self.z[i] = zi
        else:
            for i in range(self.ppe.rows):      # prolongation of the cells' correction
                I = cell[i]
                if self._on(i) and I >= 0:
                    self.y[i] += self.alpha * e0[I]
            for i in range(self.ppe.rows):      # post-smoothing, and r.z
                zi = ti.cast(0.0, self.real)
                if self._on(i) and self.ppe.diag[i] > 0:
                    ri = self.ppe.r[i]
                    zi = self.y[i] + self.omega * (ri - self.ppe._apply(i, self.y)) / self.ppe.diag[i]
                    self.ppe._add(self.ppe.rz_new, 0, i, ti.cast(ri, ti.f64) * zi)
                self.z[i] = zi
        self.ppe._fold(self.ppe.rz_new, 0)

    @ti.kernel
    def apply(self):
        """z = M r and rz_new = r.z, one launch."""
        self.ppe.rz_new[None] = 0.0
        self.apply_rows()
