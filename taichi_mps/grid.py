"""Neighbour search: a dense uniform grid over the scene's domain, filled by counting sort (step 1 of the paper).

Cell size is the largest effective radius, so every neighbour of a particle lies in the 3^D cells around its own.
The grid is sized to the scene's box.  A particle whose cell would fall outside the grid (it left the domain) or
whose position is not finite is flagged inactive and counted, never written out of range.

Build (``build``) = count particles per cell, exclusive prefix sum -> ``cell_start``, scatter particle ids into
``cell_particles``.  Traversal (``for_each_neighbour``) loops over the 3^D cells, bounds-checked per axis.
"""

import math

import numpy as np
import taichi as ti

SCAN_CHUNK = 1024


@ti.data_oriented
class NeighbourGrid:
    def __init__(self, dim: int, N: int, domain_lo, domain_hi, cell_size: float, real=ti.f32):
        self.dim = dim
        self.N = N
        self.h = float(cell_size)
        self.lo = np.asarray(domain_lo, dtype=float)
        extent = np.asarray(domain_hi, dtype=float) - self.lo
        self.shape = tuple(max(1, int(math.ceil(e / self.h))) for e in extent)
        self.ncell = int(np.prod(self.shape))
        if self.ncell > 2**31 - 2:
            raise MemoryError(f"grid of {self.shape} cells is too large; coarsen l0 or shrink the domain")
        self.nchunk = (self.ncell + SCAN_CHUNK - 1) // SCAN_CHUNK
        self.lo_v = ti.Vector(list(self.lo), dt=real)
        self.shape_v = ti.Vector(list(self.shape), dt=ti.i32)
        self.cell_count = ti.field(ti.i32, shape=self.ncell)
        self.cell_start = ti.field(ti.i32, shape=self.ncell + 1)
        self.chunk_sum = ti.field(ti.i32, shape=self.nchunk + 1)
        self.cell_particles = ti.field(ti.i32, shape=max(N, 1))
        self.particle_cell = ti.field(ti.i32, shape=max(N, 1))
        self.n_excluded = ti.field(ti.i32, shape=())
        self.n_newly_excluded = ti.field(ti.i32, shape=())
        self.first_nonfinite = ti.field(ti.i32, shape=())   # lowest id of a particle with a non-finite position

    # -- cell arithmetic ---------------------------------------------------------------------------------------
    @ti.func
    def cell_coord(self, xi):
        return ti.floor((xi - self.lo_v) / self.h, ti.i32)

    @ti.func
    def in_grid(self, c) -> ti.i32:
        ok = 1
        for a in ti.static(range(self.dim)):
            if c[a] < 0 or c[a] >= self.shape_v[a]:
                ok = 0
        return ok

    @ti.func
    def cell_id(self, c) -> ti.i32:
        cid = 0
        for a in ti.static(range(self.dim)):
            cid = cid * self.shape_v[a] + c[a]
        return cid

    # -- build ---------------------------------------------------------------------------------------------------
    @ti.kernel
    def _count(self, x: ti.template(), active: ti.template()):
        for c in self.cell_count:
            self.cell_count[c] = 0
        self.n_newly_excluded[None] = 0
        self.first_nonfinite[None] = 2147483647
        for i in x:
            cid = -1
            if active[i]:
                xi = x[i]
                finite = 1
                for a in ti.static(range(self.dim)):
                    if not (ti.abs(xi[a]) < 1e30):  # also false for NaN
                        finite = 0
                if finite:
                    c = self.cell_coord(xi)
                    if self.in_grid(c):
                        cid = self.cell_id(c)
                else:
                    ti.atomic_min(self.first_nonfinite[None], i)
                if cid < 0:
                    active[i] = 0
                    ti.atomic_add(self.n_newly_excluded[None], 1)
                    ti.atomic_add(self.n_excluded[None], 1)
                else:
                    ti.atomic_add(self.cell_count[cid], 1)
            self.particle_cell[i] = cid

    @ti.kernel
    def _scan_chunks(self):
        # exclusive scan inside each chunk (one thread per chunk), chunk totals to chunk_sum
        for k in range(self.nchunk):
            s = 0
            for c in range(k * SCAN_CHUNK, ti.min((k + 1) * SCAN_CHUNK, self.ncell)):
                self.cell_start[c] = s
                s += self.cell_count[c]
            self.chunk_sum[k] = s

    @ti.kernel
    def _scan_totals(self):
        ti.loop_config(serialize=True)
        for k in range(1):
            s = 0
            for m in range(self.nchunk):
                t = self.chunk_sum[m]
                self.chunk_sum[m] = s
                s += t
            self.chunk_sum[self.nchunk] = s

    @ti.kernel
    def _scatter(self):
        for c in range(self.ncell):
            self.cell_start[c] += self.chunk_sum[c // SCAN_CHUNK]
            self.cell_count[c] = 0  # reused as the fill cursor
        self.cell_start[self.ncell] = self.chunk_sum[self.nchunk]
        for i in self.particle_cell:
            cid = self.particle_cell[i]
            if cid >= 0:
                slot = ti.atomic_add(self.cell_count[cid], 1)
                self.cell_particles[self.cell_start[cid] + slot] = i

    def build(self, x, active) -> int:
        """Bucket every active particle; returns the number newly excluded (left the domain, or non-finite: then
        ``first_nonfinite`` holds the lowest such id, else 2**31 - 1) by this build."""
        self._count(x, active)
        self._scan_chunks()
        self._scan_totals()
        self._scatter()
        return self.n_newly_excluded[None]

    # -- traversal -------------------------------------------------------------------------------------------
    @ti.func
    def for_each_neighbour(self, i, x: ti.template(), task: ti.template(), init):
        return self.reduce_neighbours(i, x, task, init, 0)

    @ti.func
    def min_over_neighbours(self, i, x: ti.template(), task: ti.template(), init):
        """Minimum of ``task(i, j, x_ij, r)`` over the neighbours (same traversal as ``for_each_neighbour``)."""
        return self.reduce_neighbours(i, x, task, init, 1)

    @ti.func
    def reduce_neighbours(self, i, x: ti.template(), task: ti.template(), init, op: ti.template()):
        """Sum ``task(i, j, x_ij, r)`` over every j != i in the 3^D cells around i, where x_ij = x_j - x_i.

        The task is responsible for the radius cut (its kernel is 0 beyond its effective radius).
        """
        acc = init
        xi = x[i]
        ci = self.cell_coord(xi)
        for off in ti.grouped(ti.ndrange(*([(-1, 2)] * self.dim))):
            c = ci + off
            if self.in_grid(c):
                cid = self.cell_id(c)
                for k in range(self.cell_start[cid], self.cell_start[cid + 1]):
                    j = self.cell_particles[k]
                    if j != i:
                        xij = x[j] - xi
                        r = xij.norm()
                        if ti.static(op == 0):
                            acc += task(i, j, xij, r)
                        else:
                            acc = ti.min(acc, task(i, j, xij, r))
        return acc
