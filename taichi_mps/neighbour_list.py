"""Per-particle neighbour lists for the passes of one position (the CPU's, ``numerics.neighbour_list``).

Between the temporary positions x* (step 3) and the update (step 8) nothing moves, and five neighbour passes run
on the same positions: the PND (4), the surface detection's asymmetry (5), the PPE rows and the ghost pressures
(6), the pressure gradient (7).  The grid's traversal (grid.py) visits every particle of the cells that meet the
box [x - reach, x + reach]: in 3-D about a quarter of them lie within the reach, in 2-D about three fifths.  The
list holds, for each particle, the ids of those within the reach, in the order of the grid's traversal; it is
built once at x* (one traversal that appends, without a branch on r: the id goes into the next slot and the count
moves when r < reach), and the five passes read it.  A task returns exactly 0 beyond its radius (operators.weight),
so a sum over the list adds the same terms in the same order as one over the cells: in IEEE arithmetic the step
is bit-identical (tests/test_neighbour_list.py; with Taichi's default fast math the compiler may associate the two
loops' sums differently, a rounding-level difference).

Memory: K slots a particle (4 B each, K = 1.6 x the lattice's neighbours within the reach: 52 in 3-D, 45 in 2-D),
regrown when a particle has more.  Only the CPU uses it by default (``auto``): on a card the slots would cost about
200 B a particle of issue #16's 400, and a warp runs the cut's both sides anyway.  Not on several ranks: there
the halo is refreshed after the surface detection, so the list of x* would not hold the halo's new positions.
"""
import math

import numpy as np
import taichi as ti

from . import fieldtree
from .grid import NeighbourReductions, combine


@ti.data_oriented
class NeighbourList(NeighbourReductions):
    REGROW = 1.15          # a regrowth gives every particle 1.15 x the fullest list's neighbours

    def __init__(self, grid, x, active, N: int, reach: float, lattice_count: int, capacity: float = 1.6):
        self.grid, self.x, self.active = grid, x, active
        self.built = -1            # the grid build the lists were made from
        self.N = max(int(N), 1)
        self.reach = float(reach)
        self.cnt = ti.field(ti.i32, shape=self.N)
        self.trees = []
        self.regrowths = 0
        self._place(int(math.ceil(capacity * max(lattice_count, 1))))

    def _place(self, K: int):
        """(Re)allocate the slots, a particle's K ids adjacent, in SNode trees of their own (the old ones freed)."""
        old = bool(self.trees)
        if old:
            fieldtree.free(self.trees)           # Taichi compiles every kernel again: K is a constant in them
        self.K = int(K)

        def alloc():
            self.nbr = ti.field(ti.i32, shape=(self.N, self.K))
        _, self.trees = fieldtree.allocate(alloc)
        if old and not self.trees:
            from taichi.lang import impl
            impl.get_runtime().clear_compiled_functions()

    # -- build -----------------------------------------------------------------------------------------------------
    @ti.func
    def _append(self, i, j, xij, r, k):
        """Fold task of the build: j into slot k of i (whatever r: no branch), k moves on when j is within reach;
        a slot past K is not written (the caller regrows)."""
        if k < self.K:
            self.nbr[i, k] = j
        return k + ti.select(r < self.reach, 1, 0)

    @ti.kernel
    def _build(self, x: ti.template(), active: ti.template()) -> ti.i32:
        fullest = 0
        for i in range(self.N):
            n = 0
            if active[i]:
                n = self.grid.fold_neighbours(i, x, self._append, 0)
            self.cnt[i] = ti.min(n, self.K)
            ti.atomic_max(fullest, n)
        return fullest

    def build(self) -> int:
        """The lists at the particles' positions (on the grid built at them); regrows and builds again when a
        particle had more neighbours than slots.  Returns the fullest list's count."""
        fullest = int(self._build(self.x, self.active))
        if fullest > self.K:
            self._place(int(math.ceil(self.REGROW * fullest)))
            self.regrowths += 1
            fullest = int(self._build(self.x, self.active))
        self.built = self.grid.builds
        return fullest

    def ensure(self):
        """Build the lists unless they were made from the grid's last build (every pass that reads them calls it:
        positions move only with a grid build after them)."""
        if self.built != self.grid.builds:
            self.build()

    # -- traversal: the grid's interface (grid.NeighbourReductions), over the list --------------------------------
    @ti.func
    def reduce_neighbours(self, i, x: ti.template(), task: ti.template(), init, op: ti.template()):
        """As NeighbourGrid.reduce_neighbours (grid.combine of each neighbour), over i's list (the ids within the
        reach at the build's positions, in the grid's order; i itself is not in it)."""
        acc = init
        xi = x[i]
        for k in range(self.cnt[i]):
            j = self.nbr[i, k]
            xij = x[j] - xi
            acc = combine(acc, task, i, j, xij, xij.norm(), op)
        return acc


def lattice_count(dim: int, reach_over_l0: float) -> int:
    """Lattice neighbours within ``reach_over_l0`` spacings (the list's slots are sized from it)."""
    m = int(math.ceil(reach_over_l0))
    ax = np.arange(-m, m + 1)
    g = np.stack(np.meshgrid(*([ax] * dim), indexing="ij"), -1).reshape(-1, dim)
    r = np.sqrt((g ** 2).sum(1))
    return int(((r > 0) & (r < reach_over_l0)).sum())
