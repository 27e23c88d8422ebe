"""The pressure-gradient models of step 7 (``numerics.gradient``), a strategy each, chosen from the case.

Each returns ``grad(i, grid)``: the sum over the neighbours j of particle i without the prefactor D/n0, with
v_ij = x_ij / r^2 W(r; re_pnd) and x_ij = x_j - x_i; pressures are the acting ones (clamped at 0 when
``clamp_negative_pressure``, :meth:`Operators.acting_pressure`).

* ``sum``: the paper's eq. (4), sum_j (p_i + p_j - 2 p_floor) v_ij, momentum-conserving; p_floor is the step's
  lowest acting fluid pressure (0 with a free surface: only pressure differences drive an incompressible flow, and
  in a tank full to its lid it removes the level that only the quasi-compressibility fixes).  The model owns the
  floor and the loop that finds it (``has_floor``); across ranks the solver reduces it between the two.
* ``pmin``: Koshizuka et al. (1998, the paper's ref. [7]), sum_j (p_j - p^_i) v_ij with p^_i the lowest pressure
  within re_pnd of i (itself included): always repulsive, and its forces scale with pressure differences rather
  than absolute pressure, which keeps a deep still-water lattice stable (docs/method.md).  One traversal: the sum
  is A - p^_i B with A = sum_j p_j v_ij and B = sum_j v_ij, so p^_i needs no pass (and no field) of its own.
* ``sum_pmin``: eq. (4)'s pair sum measured from p^_i instead of the step's floor, sum_j (p_i + p_j - 2 p^_i) v_ij
  = A - (2 p^_i - p_i) B, the p^ form plus (p_i - p^_i) B.  Where p^_i = 0 (at the free surface) it is eq. (4)
  itself; in deep water its extra push scales with the pressure differences around i (about rho g re), not with
  the absolute pressure rho g depth, whose lattice of repulsive pairs buckles in 3-D at 2.1 l0 (docs/study.md,
  "Eq. 4 in 3-D at the paper's size"; scripts/eq4_lattice_modes.py).  The p^ form's traversal, at its cost.
"""
import numpy as np
import taichi as ti

from .operators import weight_over_r2


@ti.data_oriented
class PairSum:
    """``sum``: see the module's doc."""
    has_floor = True

    def __init__(self, ops):
        self.ops, self.s = ops, ops.s
        self.p_floor = ti.field(ops.s.real, shape=())
        self.p_floor_bits = ti.field(ti.i32, shape=())   # the floor as f32 bits (an integer min: pressures >= 0)

    @ti.func
    def _term(self, i, j, xij, r):
        g = weight_over_r2(r, self.ops.re_pnd, self.ops.r_min)
        pf = self.p_floor[None]
        return (self.ops.acting_pressure(j) + self.ops.acting_pressure(i) - 2.0 * pf) * g * xij

    @ti.func
    def grad(self, i, grid: ti.template()):
        return grid.for_each_neighbour(i, self.s.x, self._term, ti.Vector.zero(self.s.real, self.s.dim))

    @ti.func
    def reset_floor(self):
        """Before the note loop (a serial top-level loop)."""
        for _ in range(1):
            self.p_floor_bits[None] = 2147483647
            self.p_floor[None] = 3.0e38

    @ti.func
    def note_floor(self, i):
        """p_floor <- min(p_floor, acting pressure of i) (inside a loop over the particles; reset_floor first)."""
        if ti.static(self.ops.clamp):          # acting pressures are >= 0: an integer min over their f32 bits
            ti.atomic_min(self.p_floor_bits[None], ti.bit_cast(ti.cast(self.ops.acting_pressure(i), ti.f32), ti.i32))
        else:
            ti.atomic_min(self.p_floor[None], self.ops.acting_pressure(i))

    @ti.func
    def finish_floor(self):
        """The floor from its bits (a serial top-level loop: call it between the note loop and the gradient's)."""
        if ti.static(self.ops.clamp):
            for _ in range(1):
                self.p_floor[None] = ti.cast(ti.bit_cast(self.p_floor_bits[None], ti.f32), self.s.real)

    def reduce_floor(self, comm):
        """Across ranks: the lowest of the ranks' floors (between the note loop and the gradient's)."""
        if self.ops.clamp:
            self.p_floor_bits[None] = int(comm.allreduce(int(self.p_floor_bits[None]), "min"))
        else:
            self.p_floor[None] = float(comm.allreduce(float(self.p_floor[None]), "min"))

    def set_floor(self, value: float):
        """Fix the floor (tests: the gradient of a given field without the step's reduction)."""
        self.p_floor[None] = value
        self.p_floor_bits[None] = int(np.float32(value).view(np.int32))


@ti.data_oriented
class PminForm:
    """``pmin``: see the module's doc."""
    has_floor = False
    own = 0.0              # the weight of p_i in the pair: c = (1 + own) p^_i - own p_i in A - c B

    def __init__(self, ops):
        self.ops, self.s = ops, ops.s

    @ti.func
    def _fold(self, i, j, xij, r, acc):
        """One neighbour's share, folded into acc = (A, B, m): m = min of p_i and the p_j within re_pnd."""
        D = ti.static(self.s.dim)
        v = xij * weight_over_r2(r, self.ops.re_pnd, self.ops.r_min)     # no branch: see operators.weight
        pj = self.ops.acting_pressure(j)
        for a in ti.static(range(D)):
            acc[a] += pj * v[a]
            acc[D + a] += v[a]
        acc[2 * D] = ti.min(acc[2 * D], ti.select(r < self.ops.re_pnd, pj, acc[2 * D]))
        return acc

    @ti.func
    def grad(self, i, grid: ti.template()):
        D = ti.static(self.s.dim)
        init = ti.Vector.zero(self.s.real, 2 * D + 1)
        init[2 * D] = self.ops.acting_pressure(i)
        acc = grid.fold_neighbours(i, self.s.x, self._fold, init)
        c = acc[2 * D]
        if ti.static(self.own != 0.0):
            c = (1.0 + self.own) * acc[2 * D] - self.own * self.ops.acting_pressure(i)
        out = ti.Vector.zero(self.s.real, D)
        for a in ti.static(range(D)):
            out[a] = acc[a] - c * acc[D + a]
        return out


@ti.data_oriented
class PairSumFromPmin(PminForm):
    """``sum_pmin``: see the module's doc."""
    own = 1.0


GRADIENTS = {"sum": PairSum, "pmin": PminForm, "sum_pmin": PairSumFromPmin}
