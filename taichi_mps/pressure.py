"""Step 6: the pressure Poisson equation with the mixed source term (seed paper eq. 8), solved by preconditioned CG.

Discretisation.  With the Laplacian model eq. (6), c = 2D / (n0 lambda) and W_ij = W(r_ij; re_lap) (or the
weight and constant of ``numerics.laplacian``, taichi_mps/laplacian.py),

    c * sum_j W_ij (p_j - p_i) = (1 - gamma) rho/dt <div u*>_i - gamma rho/dt^2 (n*_i - n0)/n0        (8)

``numerics.pnd_deficit_cap`` < 1 floors the PND term's (n*_i - n0)/n0 at -cap (0: it only pushes compressed particles
apart, never sucks short neighbourhoods together; the measured trade is in docs/method.md).

Unknowns are the fluid and wall particles that are not on the free surface.  Surface particles carry the Dirichlet
value p = 0 and are *eliminated*: they add W_ij to the diagonal of row i and nothing else.  Ghost particles are left
out of the sums (a zero-flux wall).  Dividing by -c gives the symmetric positive definite system

    A_ii = sum_{j unknown or surface} W_ij + rho alpha / (c dt^2),   A_ij = -W_ij (j unknown),   b_i = -RHS_i / c

where alpha is a small quasi-compressibility (Tanaka & Masunaga 2010, the paper's ref. [13]) that keeps A definite
for a fluid region cut off from every surface particle.  A is stored row-wise in slot-major fields ``(K, R)`` (the
column index and weight of slot k of every row are contiguous in memory), assembled once per step.  Its R rows are
the fluid and wall particles, which ``geometry.build_particles`` puts before the ghosts: the matrix and the CG
vectors are not allocated for ghost particles, which are never unknowns.

CG: the case's preconditioner (``numerics.preconditioner``, taichi_mps/precond/: Jacobi, formed where it is used and
never stored, or the multigrid on the grid's cells, whose z = M r is a kernel of its own), warm start from the last pressure,
relative tolerance |r| <= tol |b|, work fields allocated once, alpha/beta/residual kept in 0-D device fields (dot
products accumulated in f64), residual read by the host only every ``check_every`` iterations.  On a GPU the dot
products go through partial sums of 32 rows, one warp (``block_partials``, reduce.py): an f64 sum that every row
adds to one 0-D field serialises on that one address (28x slower CG iterations, measured on an H100).  Non-unknown entries
of every CG vector stay 0, so the iteration acts on the unknowns' subspace only.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import fieldtree
from .geometry import GHOST, WALL
from .operators import weight
from .reduce import PartialSums, fold_two
from .timing import PhaseTimer


@dataclass
class SolveStats:
    iterations: int
    residual: float       # true relative residual |b - A p| / |b| at exit (f64 products), not the CG's recursive one
    converged: bool       # residual <= tol
    unknowns: int
    max_row: int = 0      # off-diagonal entries of the fullest row (slots it needs)
    reachable: float = 0.0  # the smallest relative residual the storage precision can give on this system (estimate)
    restarts: int = 0     # residual replacements (the recursive residual had met tol, the true one had not)
    at_floor: bool = False  # converged at cg_floor x reachable, above tol: the precision's floor, not the tolerance


from .errors import NeighbourOverflow  # noqa: E402,F401  (re-exported)


class MatrixFull(Exception):
    """The parallel CG's first read found a row with more entries than slots (PressureSolver.solve regrows)."""


def ppe_rows(kind) -> int:
    """Number of PPE rows: the fluid and wall particles, which must all come before the ghosts."""
    rows = int(np.count_nonzero(kind != GHOST))
    if np.any(kind[:rows] == GHOST):
        raise ValueError("particles must be ordered fluid, wall, ghost (geometry.build_particles does this)")
    return rows


@ti.data_oriented
class PressureSolver:
    def __init__(self, state, grid, ops, density: float, gravity: float, gamma: float, compressibility: float,
                 slots: int, lattice_neighbours: int, tol: float, max_iter: int, check_every: int,
                 frame=None, serial: bool = False, matrix_precision: str = "real",
                 deficit_cap: float = 1.0, block_partials: bool = False, release_passes: int = 0,
                 preconditioner: str = "jacobi", preconditioner_options: dict | None = None,
                 wall_rows: str = "ppe", wall_divergence: str = "lattice", *, n_fluid: int, staircase=None,
                 dist=None, floor: float = 0.0, row_major: bool = False, laplacian):
        self.s, self.grid, self.ops = state, grid, ops
        self.lap = laplacian    # the rows' Laplacian (numerics.laplacian, taichi_mps/laplacian.py): K(r) and c
        self.nbrs = grid        # the rows' and ghosts' neighbour traversal (the solver may set its lists)
        # the matrix's layout: slot-major (a slot's entries of consecutive rows adjacent: a GPU's threads, one a
        # row, read them coalesced) or row-major (a row's entries adjacent: one core walks a row in one or two
        # cache lines; the serial CG took 25 % less in the best of two CPU profiles, whole steps no less beyond the
        # 2-core machine's noise: not the default, docs/performance.md)
        self.row_major = bool(row_major)
        # a multi-rank run (taichi_mps/parallel/rank.py): ``dist.comm`` reduces the dot products over the ranks and
        # ``dist.exchange_rows(field)`` refreshes the halo rows of a CG vector from their owners; state.owned masks
        # the halo rows out of every sum.  None on one process.
        self.dist = dist
        if dist is not None and serial:
            raise ValueError("a multi-rank PPE needs the parallel CG")
        N, real = state.N, state.real
        self.N = N
        self.rows = rows = ppe_rows(state.kind_np)
        R = max(rows, 1)
        self.rho = density
        self.g = gravity
        self.gamma = gamma
        self.gamma_dt_ref = 0.0          # > 0: gamma scales with dt (gamma_for)
        self.deficit_cap = float(deficit_cap)
        self.release_passes = int(release_passes)
        # the solver reads max_row and n_unknown with its packed status at the end of the step (solver.step); a
        # bare solve (tests, bench) reads them here
        self.defer_checks = False
        self._aa = 0.0                   # sum (A_ij p_j)^2 of the last true-residual evaluation
        self._bb = 0.0                   # |b|^2 of the last solve
        self.alpha_c = compressibility
        from .walls import WALL_ROWS
        self.walls = WALL_ROWS[wall_rows](self)     # numerics.wall_rows
        from .divergence import DIVERGENCES
        self.div = DIVERGENCES[wall_divergence](state, grid, ops, n_fluid,   # numerics.wall_divergence
                                                rotates=frame is not None and frame.rotates, staircase=staircase)
        self.K = int(slots)
        self.K_lattice = int(lattice_neighbours)
        self.tol = tol
        self.floor = float(floor)        # numerics.cg_floor: stop at floor x reachable where that is above tol
        self.max_iter = max_iter
        # residual checks: every check_every iterations (> 0), or (0, the GPU's default) in batches predicted from
        # the convergence so far (``next_batch``); a check is one read of the device
        self.adaptive_checks = check_every <= 0
        self.check_every = max(1, check_every) if check_every > 0 else self.ADAPTIVE_FIRST
        self._rate = 0.0                 # log of |r|^2's mean reduction per iteration in the last solve's first run
        self.checks = 0                  # residual reads of the last solve
        self.unknown = ti.field(ti.i32, shape=R)
        self.b = ti.field(real, shape=R)                 # right-hand side b (kept: a second solve is the same solve)
        self.r = ti.field(real, shape=R)                 # residual
        self.d = ti.field(real, shape=R)
        self.q = ti.field(real, shape=R)
        self.diag = ti.field(real, shape=R)
        self.cnt = ti.field(ti.i32, shape=R)
        self.vtype = ti.f16 if matrix_precision == "f16" else real
        self.matrix_trees = []           # the SNode trees of col and val (freed when a fuller row regrows them)
        self.regrowths = 0
        self._place_matrix(self.K)
        self.max_row = ti.field(ti.i32, shape=())        # fullest row of the last assembly (needed slots)
        self._fullest = None              # the same, returned by the serial path's assembly (fullest_row)
        self.n_unknown = ti.field(ti.i32, shape=())
        self.frame = frame                # the moving tank's frame (taichi_mps/tank.py), or None
        self.moving_tank = frame is not None
        for name in ("rz", "rz_new", "pq", "rr", "bb", "beta", "rr_true", "aa_p"):
            setattr(self, name, ti.field(ti.f64, shape=()))
        # GPU dot products: up to three sums per kernel through per-warp partial sums (reduce.py)
        self.block_partials = bool(block_partials)
        self.partials = PartialSums(R, slots=3) if self.block_partials else None
        self.serial_path = bool(serial)  # the serial CG: a stored preconditioner's setup runs serially too
        from .precond import PRECONDITIONERS
        self.pc = PRECONDITIONERS[preconditioner](self, **(preconditioner_options or {}))   # owns its fields
        self.serial = None
        if serial:  # the whole solve in one launch (small problems on the CPU), see cg_serial.py
            from .cg_serial import SerialCG
            self.serial = SerialCG(self)

    # -- the matrix's slots -------------------------------------------------------------------------------------
    REGROW = 1.15         # a row fuller than the slots: this many times its entries, for every row

    def _place_matrix(self, K: int):
        """(Re)allocate the column and weight fields for K slots per row, indexed [slot, row] either way, slot-major
        (consecutive rows of one slot adjacent) or ``row_major`` (a row's slots adjacent), in SNode trees of their
        own (fieldtree.py), the old ones freed."""
        old = bool(self.matrix_trees)
        if old:
            fieldtree.free(self.matrix_trees)    # Taichi compiles every kernel again: K is a constant in them
        self.K = int(K)
        R = max(self.rows, 1)

        def alloc():
            if self.row_major:
                self.col = ti.field(ti.i32)
                self.val = ti.field(self.vtype)
                ti.root.dense(ti.j, R).dense(ti.i, self.K).place(self.col)
                ti.root.dense(ti.j, R).dense(ti.i, self.K).place(self.val)
            else:
                self.col = ti.field(ti.i32, shape=(self.K, R))
                self.val = ti.field(self.vtype, shape=(self.K, R))
        _, self.matrix_trees = fieldtree.allocate(alloc)
        if old and not self.matrix_trees:      # fields Taichi could not place apart: recompile for the new ones
            from taichi.lang import impl
            impl.get_runtime().clear_compiled_functions()

    def regrow_matrix(self, fullest: int) -> int:
        """After an assembly whose fullest row needed ``fullest`` > K slots (its extra entries were not stored):
        REGROW x fullest slots for every row.  The caller assembles again.  Returns the new K."""
        self._place_matrix(int(math.ceil(self.REGROW * fullest)))
        self.regrowths += 1
        return self.K

    # ---------------------------------------------------------------------------------------------------------
    @ti.func
    def stored_weight(self, w):
        """W_ij as the matrix stores it (rounded to f16 for matrix_precision = "f16"); a diagonal that sums these
        keeps A symmetric and diagonally dominant whatever the storage precision."""
        wq = w
        if ti.static(self.vtype == ti.f16):   # f16 overflows at 65504: W = re/r - 1 of two clumped particles
            wq = ti.cast(ti.cast(ti.min(w, 3.0e4), ti.f16), self.s.real)
        return wq

    @ti.func
    def _lap_row_term(self, i, j, xij, r):
        """Assembly task: diagonal weight of j (unknown or surface, never ghost); store the off-diagonal if j is an
        unknown, else return W_ij p_j, the known Dirichlet value moved to the right-hand side."""
        w = self.lap.weight(r)
        out = ti.Vector([0.0, 0.0], dt=self.s.real)
        # the entry is stored only for j within re: storing every candidate's (the count moved only for those
        # within) took the card's assembly from 1.0 to 2.0 ms at the paper's size (scattered slot writes,
        # docs/performance.md, "Branches in the neighbour loops"); on the CPU the neighbour lists hold only
        # particles within the reach, so the branch is one the CPU predicts
        if w > 0 and j < self.rows:      # j is fluid or wall (ghosts come after the rows)
            if self.unknown[j]:
                # the diagonal sums the stored (possibly f16-rounded) weights: A stays symmetric and diagonally
                # dominant, hence definite, whatever the storage precision
                wq = self.stored_weight(w)
                out[0] = wq
                k = self.cnt[i]
                if k < self.K:               # a fuller row is reported by max_row > K after the assembly
                    self.col[k, i] = j
                    self.val[k, i] = ti.cast(-wq, self.vtype)
                self.cnt[i] = k + 1
            else:
                out[0] = w
                out[1] = w * self.s.p[j]
        return out

    @ti.func
    def _row_div_term(self, i, j, xij, r):
        """One traversal for both sums of a row: the Laplacian row's (``_lap_row_term``) and eq. (5)'s divergence."""
        lap = self._lap_row_term(i, j, xij, r)
        return ti.Vector([lap[0], lap[1], self.div.term(i, j, xij, r)], dt=self.s.real)

    def gamma_for(self, dt: float) -> float:
        """eq. (8)'s gamma for a step of dt: the case's gamma, or (``gamma_dt_ref`` > 0, numerics.gamma_scaling =
        "time") gamma dt / dt_ref, capped at 1: the PND term then relaxes a density error over a fixed physical
        time dt_ref / gamma instead of a fixed number of steps."""
        if self.gamma_dt_ref > 0:
            return min(1.0, self.gamma * dt / self.gamma_dt_ref)
        return self.gamma

    def assemble(self, dt: float, timer=None):
        tm = timer if timer is not None else PhaseTimer()     # disabled: marks nothing
        self.nbrs.ensure()
        self.div.update()
        if self.serial is not None:
            self._fullest = int(self._assemble_read(dt, self.gamma_for(dt)))
        else:
            self._assemble(dt, self.gamma_for(dt))
            self._fullest = None          # in the field max_row, read when needed
        tm.part("ppe_assemble")
        self.pc.setup()
        tm.part("ppe_setup")

    @ti.kernel
    def _assemble(self, dt: float, gamma: float):
        self._assemble_rows(dt, gamma)

    @ti.kernel
    def _assemble_read(self, dt: float, gamma: float) -> ti.i32:
        """``_assemble``, returning the fullest row (the serial CPU path reads it at once: a return value instead of
        one more launch to read the field; a GPU defers the read to the CG's first, so it does not wait here)."""
        self._assemble_rows(dt, gamma)
        return self.max_row[None]

    @ti.func
    def _assemble_rows(self, dt, gamma):
        """Source term b (eq. 8) and matrix rows of A for every unknown; zero everywhere else.  The Dirichlet values
        of surface particles (0, or the extrapolated surface pressure) must already be in ``state.p``."""
        self.max_row[None] = 0
        self.n_unknown[None] = 0
        for i in self.r:
            self.cnt[i] = 0
            self.b[i] = 0.0
            self.diag[i] = 1.0
            if self.unknown[i]:
                if ti.static(self.s.has_owned):
                    ti.atomic_add(self.n_unknown[None], self.s.owned[i])
                else:
                    ti.atomic_add(self.n_unknown[None], 1)
                own = 0                      # a wall row that the wall strategy assembles itself
                if ti.static(self.walls.own_rows):
                    own = self.s.kind[i] == WALL
                if own:
                    self.walls.assemble_row(i, dt)
                else:
                    acc = self.nbrs.for_each_neighbour(i, self.s.x, self._row_div_term,
                                                       ti.Vector([0.0, 0.0, 0.0], dt=self.s.real))
                    div = self.ops.c_grad * acc[2]
                    dn = (self.s.n[i] - self.ops.n0) / self.ops.n0
                    if ti.static(self.deficit_cap < 1.0):     # numerics.pnd_deficit_cap (1 = the paper's eq. 8)
                        dn = ti.max(dn, -self.deficit_cap)
                    rhs = (1.0 - gamma) * self.rho / dt * div - gamma * self.rho / (dt * dt) * dn
                    self.b[i] = -rhs / self.lap.c + acc[1]      # b_i
                    self.diag[i] = acc[0] + self.rho * self.alpha_c / (self.lap.c * dt * dt)
                n = self.cnt[i]
                ti.atomic_max(self.max_row[None], n)
                self.cnt[i] = ti.min(n, self.K)

    @ti.func
    def precondition(self, i, ri):
        """z_i of an inline preconditioner (Jacobi: r_i / A_ii)."""
        return self.pc.precondition(i, ri)

    @ti.func
    def _apply(self, i, vec: ti.template()):
        """(A vec)_i for an unknown row i."""
        acc = self.diag[i] * vec[i]
        for k in range(self.cnt[i]):
            acc += ti.cast(self.val[k, i], self.s.real) * vec[self.col[k, i]]
        return acc

    @ti.func
    def _residual_row(self, i):
        """(b - A p)_i with the products summed in f64, and sum_j (A_ij p_j)^2.  The pressure is large (rho g H) and
        its Laplacian small, so an f32 sum of A p would lose the residual to cancellation."""
        t0 = ti.cast(self.diag[i], ti.f64) * ti.cast(self.s.p[i], ti.f64)
        acc = ti.cast(self.b[i], ti.f64) - t0
        mag2 = t0 * t0
        for k in range(self.cnt[i]):
            t = ti.cast(self.val[k, i], ti.f64) * ti.cast(self.s.p[self.col[k, i]], ti.f64)
            acc -= t
            mag2 += t * t
        return ti.Vector([acc, mag2], dt=ti.f64)

    # -- PCG, one row at a time (shared by these kernels and the one-kernel serial CG of cg_serial.py) --------------
    @ti.func
    def _init_row(self, i):
        """r_i = b_i - (A p)_i (in f64, rounded once), d_i = z_i (inline preconditioner; else 0 until d = z);
        zeros off the unknowns.  Returns row i's share of (|b|^2, r.z, |r|^2) (r.z = 0 if not inline)."""
        out = ti.Vector([0.0, 0.0, 0.0], dt=ti.f64)
        if self.unknown[i]:
            bi = self.b[i]
            ri = ti.cast(self._residual_row(i)[0], self.s.real)
            zi = ti.cast(0.0, self.s.real)
            if ti.static(self.pc.inline):
                zi = self.precondition(i, ri)
            self.r[i] = ri
            self.d[i] = zi
            out = ti.Vector([ti.cast(bi, ti.f64) ** 2, ti.cast(ri, ti.f64) * zi, ti.cast(ri, ti.f64) ** 2])
        else:
            self.r[i] = 0.0
            self.d[i] = 0.0
            self.q[i] = 0.0
        return out

    @ti.func
    def _matvec_row(self, i):
        """q_i = (A d)_i; returns d_i q_i."""
        out = ti.cast(0.0, ti.f64)
        if self.unknown[i]:
            qi = self._apply(i, self.d)
            self.q[i] = qi
            out = ti.cast(self.d[i], ti.f64) * qi
        return out

    @ti.func
    def _update_row(self, i, al):
        """p_i += alpha d_i, r_i -= alpha q_i; returns row i's share of (r.z, |r|^2) (r.z = 0 if the preconditioner
        is not inline: its ``apply`` sums it)."""
        out = ti.Vector([0.0, 0.0], dt=ti.f64)
        if self.unknown[i]:
            self.s.p[i] += al * self.d[i]
            ri = self.r[i] - al * self.q[i]
            zi = ti.cast(0.0, self.s.real)
            if ti.static(self.pc.inline):
                zi = self.precondition(i, ri)
            self.r[i] = ri
            out = ti.Vector([ti.cast(ri, ti.f64) * zi, ti.cast(ri, ti.f64) ** 2])
        return out

    @ti.func
    def _direction_row(self, i, bt):
        """d_i = z_i + beta d_i."""
        if self.unknown[i]:
            if ti.static(self.pc.inline):
                self.d[i] = self.precondition(i, self.r[i]) + bt * self.d[i]
            else:
                self.d[i] = self.pc.z[i] + bt * self.d[i]

    @ti.func
    def _add(self, target: ti.template(), slot: ti.template(), i, v):
        """target += v for row i: directly into the 0-D field, or (block_partials) into row i's partial sum.  A halo
        row of a multi-rank run adds nothing (its owner adds it)."""
        keep = 1
        if ti.static(self.s.has_owned):
            keep = self.s.owned[i]
        if keep:
            if ti.static(self.block_partials):
                self.partials.add(slot, i, v)
            else:
                target[None] += v

    @ti.func
    def _fold(self, target: ti.template(), slot: ti.template()):
        """target += the partial sums of ``slot`` (block_partials only; a top-level loop after the rows' loop)."""
        if ti.static(self.block_partials):
            self.partials.fold(slot, target)

    @ti.func
    def _fold_rz_rr(self):
        """``_fold(rz_new, 0)`` and ``_fold(rr, 1)`` in one loop (block_partials only)."""
        if ti.static(self.block_partials):
            fold_two(self.partials, 0, self.rz_new, self.partials, 1, self.rr)

    @ti.kernel
    def _cg_init(self) -> ti.types.vector(3, ti.f64):
        """r = b - A p, d = z; returns (|b|^2, |r|^2, the assembly's fullest row) in one read."""
        self.bb[None] = 0.0
        self.rz_new[None] = 0.0
        self.rr[None] = 0.0
        for i in self.r:
            c = self._init_row(i)
            self._add(self.bb, 0, i, c[0])
            self._add(self.rz_new, 1, i, c[1])
            self._add(self.rr, 2, i, c[2])
        self._fold(self.bb, 0)
        self._fold(self.rz_new, 1)
        self._fold(self.rr, 2)
        return ti.Vector([self.bb[None], self.rr[None], ti.cast(self.max_row[None], ti.f64)])

    # An iteration's scalars live in 0-D fields and each kernel's rows read them, so that no kernel of an iteration
    # needs a serial task of its own (each is one more launch, about 7 us on a GPU): the direction's kernel, which
    # has one for beta, also moves r.z to rz and clears pq for the next iteration (``_cg_begin`` before the first),
    # the product's rows clear rz_new and rr (row 0: nothing reads them in that kernel), and every row of the
    # update forms alpha = rz / pq itself.

    @ti.kernel
    def _cg_begin(self):
        """Before a run's first iteration: rz = r.z of the start, pq = 0."""
        self.rz[None] = self.rz_new[None]
        self.pq[None] = 0.0

    # The loops of an iteration, shared by its separate kernels (across ranks, whose dot products are reduced between
    # them) and the one-launch iteration: ``first`` (0, or a run-time 0/1 there) is a solve's first application of a
    # stored preconditioner from d = 0: no product, no update, beta = 0.
    @ti.func
    def _matvec_loop(self, first):
        """q = A d and pq = d.q; clears rz_new and rr, which the update and the preconditioner sum next."""
        for i in self.d:
            if i == 0:
                self.rz_new[None] = 0.0
                self.rr[None] = 0.0
            if not first:
                self._add(self.pq, 0, i, self._matvec_row(i))
        self._fold(self.pq, 0)

    @ti.func
    def _update_loop(self, with_rr, first):
        """p += alpha d, r -= alpha q, and r.z (an inline preconditioner; a stored one's first loop runs here
        instead, ``after_update_row``, and its cycle sums r.z); |r|^2 into the partials only ``with_rr`` (the
        iterations whose residual the host reads).  The folds are the caller's."""
        for i in self.d:
            if not first:
                a = ti.cast(0.0, ti.f64)
                if self.pq[None] != 0.0:
                    a = self.rz[None] / self.pq[None]
                c = self._update_row(i, ti.cast(a, self.s.real))
                if ti.static(self.pc.inline):
                    self._add(self.rz_new, 0, i, c[0])
                if with_rr:
                    self._add(self.rr, 1, i, c[1])
            if ti.static(not self.pc.inline):
                self.pc.after_update_row(i)

    @ti.func
    def _direction_loop(self, first):
        """d = z + beta d; then rz = rz_new and pq = 0 for the next iteration."""
        bt = ti.cast(0.0, ti.f64)
        if not first and self.rz[None] != 0.0:
            bt = self.rz_new[None] / self.rz[None]
        self.beta[None] = bt
        self.rz[None] = self.rz_new[None]
        self.pq[None] = 0.0
        for i in self.d:
            self._direction_row(i, ti.cast(self.beta[None], self.s.real))

    @ti.kernel
    def _cg_matvec(self):
        self._matvec_loop(0)

    @ti.kernel
    def _cg_update(self, with_rr: ti.template()):
        self._update_loop(with_rr, 0)
        if ti.static(self.pc.inline):
            self._fold(self.rz_new, 0)
        if ti.static(with_rr):
            self._fold(self.rr, 1)

    @ti.kernel
    def _cg_direction(self):
        self._direction_loop(0)

    @ti.kernel
    def _cg_iteration(self, with_rr: ti.i32, first: ti.i32):
        """One whole CG iteration in one launch (one process): the product, the update, a stored preconditioner's
        cycle and the direction as the kernels above run them, each a top-level loop (the device runs them one
        after the other), so that the host calls one kernel an iteration instead of four (about 20 us of Python
        each, which a small scene on a GPU waits for).  ``with_rr``: |r|^2 too (the iterations whose residual the
        host reads).  ``first``: a solve's first application of a stored preconditioner from d = 0 (``_cg_init``):
        no product and no update, only z = M r, r.z and d = z, leaving rz and pq as ``_cg_begin`` does; the cycle
        is then compiled once, here."""
        self._matvec_loop(first)
        self._update_loop(with_rr, first)
        if ti.static(not self.pc.inline):
            self.pc.cycle_in_cg()           # its r.z stays in the partials: folded with |r|^2 below
        self._fold_rz_rr()                  # one launch for both (a fold is 0.014 ms at the paper's size, H100)
        self._direction_loop(first)

    @ti.kernel
    def _true_residual(self) -> ti.types.vector(2, ti.f64):
        """(|b - A p|^2, sum_ij (A_ij p_j)^2), summed in f64 over the unknown rows (one read for both)."""
        self.rr_true[None] = 0.0
        self.aa_p[None] = 0.0
        for i in self.r:
            if self.unknown[i]:
                c = self._residual_row(i)
                self._add(self.rr_true, 0, i, c[0] * c[0])
                self._add(self.aa_p, 1, i, c[1])
        self._fold(self.rr_true, 0)
        self._fold(self.aa_p, 1)
        return ti.Vector([self.rr_true[None], self.aa_p[None]])

    @ti.kernel
    def _direction_from_z(self):
        """d = z (the first direction, for a stored preconditioner)."""
        for i in self.d:
            if self.unknown[i]:
                self.d[i] = self.pc.z[i]

    @ti.kernel
    def _zero_unknowns(self):
        for i in self.r:
            if self.unknown[i]:
                self.s.p[i] = 0.0

    def iterate(self, n: int):
        """n parallel CG iterations (one kernel each, ``_cg_iteration``; across ranks four, ``_iterate_ranks``);
        |r|^2 is reduced in the last one only, the one the host reads next."""
        if self.dist is not None:
            return self._iterate_ranks(n)
        for k in range(n):
            self._cg_iteration(1 if k == n - 1 else 0, 0)

    def _iterate_ranks(self, n: int):
        """``iterate`` across ranks: the halo rows of d from their owners before each product, and every dot product
        summed over the ranks before the kernel that uses it (the same arithmetic as one process, in another
        summation order)."""
        comm = self.dist.comm
        inline = self.pc.inline
        for k in range(n):
            self.dist.exchange_rows(self.d)
            self._cg_matvec()
            self.pq[None] = comm.allreduce(float(self.pq[None]))
            self._cg_update(1)
            if not inline:          # the rank's block of the preconditioner (precond/multigrid.py), and its r.z
                self.pc.apply_in_cg()
            rz, rr = comm.allreduce(np.array([self.rz_new[None], self.rr[None]]))
            self.rz_new[None], self.rr[None] = float(rz), float(rr)
            self._cg_direction()
    # residual replacements a solve may make when the recursive residual has met tol but the true one has not
    MAX_RESTARTS = 2

    def cg(self) -> SolveStats:
        """Solve A p = b in place in ``state.p`` (warm start from its current values).  b is kept, so a second call
        solves the same system again (from the first call's answer).

        The CG stops on its recursive residual, which in f32 keeps falling after the true residual b - A p has
        stalled.  So at exit the true residual is computed (f64 products); if it misses tol while the recursive
        one met it, the CG restarts from the true residual (residual replacement), at most MAX_RESTARTS times and
        only while each restart halves it.  The reported residual and flag are the true ones.

        In f32 a large system's true residual cannot fall below what storing p rounds into it (``reachable``), which
        can be above tol: a solve then stops at ``floor`` times that instead (its iterations and restarts could not
        lower it), and counts as converged, ``at_floor``.  The floor of the last solve's residual sets where this
        solve's recursive residual stops; its own true residual decides."""
        it, restarts, last_true = 0, 0, math.inf
        self.checks = 0
        while True:
            n, rr, bb = self._run(self.max_iter - it, restart=restarts > 0)
            it += n
            if bb == 0.0:
                return self._stats(0, 0.0, 0.0)
            if not math.isfinite(rr):
                return self._stats(it, rr, bb, restarts)
            if self.serial is not None:    # the serial CG's launch summed it already
                rr_true, self._aa = self._serial_true
            else:
                rr_true, self._aa = self._true_residual()
            if self.dist is not None:
                rr_true, self._aa = self.dist.comm.allreduce(np.array([rr_true, self._aa]))
            if (rr_true <= self.stop_tol(bb) ** 2 * bb or it >= self.max_iter or restarts >= self.MAX_RESTARTS
                    or not rr_true < 0.25 * last_true):
                return self._stats(it, rr_true, bb, restarts)
            last_true = rr_true
            restarts += 1

    def _run(self, max_iter: int, restart: bool = False):
        """One CG run from the current p: r = b - A p (f64 products), then iterations until the recursive residual
        meets the stop tolerance (stop_tol) or max_iter.  Returns (iterations, recursive |r|^2, |b|^2); b = 0 gives
        p = 0."""
        if self.serial is not None:
            it, rr, bb, self._serial_true = self.serial.solve(self.stop_tol(), max_iter)
            return it, rr, bb
        bb, rr, fullest = self._cg_init()
        full = 1.0 if fullest > self.K else 0.0     # a row lost entries: regrow and assemble again (solve)
        if self.dist is not None:                 # every rank takes the same decision
            bb, rz, rr, full = self.dist.comm.allreduce(np.array([bb, self.rz_new[None], rr, full]))
            self.rz_new[None] = float(rz)
        if full > 0:
            raise MatrixFull()
        if bb == 0.0:
            self._zero_unknowns()
            return 0, 0.0, 0.0
        if self.dist is None and not self.pc.inline:
            self._cg_iteration(0, 1)           # z = M r, r.z, d = z; rz and pq as _cg_begin sets them
        else:
            if not self.pc.inline:
                self.pc.apply()
                if self.dist is not None:
                    self.rz_new[None] = float(self.dist.comm.allreduce(float(self.rz_new[None])))
                self._direction_from_z()
            self._cg_begin()
        target = self.stop_tol(bb) ** 2 * bb
        it, rr0 = 0, rr
        n = self.first_batch(rr, target)
        while rr > target and it < max_iter:
            n = min(n, max_iter - it)
            self.iterate(n)
            it += n
            rr_prev, rr = rr, self.rr[None]
            self.checks += 1
            if not math.isfinite(rr):
                break
            n = self.next_batch(rr_prev, rr, n, target)
        if not restart and it > 0 and 0.0 < rr < rr0:
            self._rate = math.log(rr / rr0) / it
        return it, rr, bb

    # adaptive residual checks (cg_check_every = 0): the first batch, and the largest one
    ADAPTIVE_FIRST = 8
    ADAPTIVE_MAX = 32

    def first_batch(self, rr: float, target: float) -> int:
        """Iterations before the first residual check: check_every, or (adaptive) what the last solve's mean rate
        (``_rate``) needs to bring this run's initial |r|^2 to ``target`` (a warm start near the answer, a restart:
        few), ADAPTIVE_FIRST before any solve."""
        if not self.adaptive_checks:
            return self.check_every
        if not (self._rate < 0.0 and 0.0 < target < rr):
            return self.ADAPTIVE_FIRST
        return max(1, min(self.ADAPTIVE_MAX, int(math.ceil(math.log(target / rr) / self._rate))))

    def next_batch(self, rr_prev: float, rr: float, n: int, target: float) -> int:
        """Iterations before the next check.  Fixed checks: check_every.  Adaptive: the iterations that the last
        batch's reduction of |r|^2 per iteration, (rr / rr_prev)^(1/n), needs to bring rr to ``target``, rounded up,
        within 1 .. ADAPTIVE_MAX (a batch that did not reduce it: ADAPTIVE_FIRST).  With fixed batches of 8 a solve
        that needs 13 iterations runs 16, three iterations of 0.55 ms each at the paper's size on an H200 (7 % of
        its step); a predicted batch costs one more check (a read of the device, about 0.05 ms) where it falls short."""
        if not self.adaptive_checks:
            return self.check_every
        if not (0.0 < rr < rr_prev) or target <= 0.0:
            return self.ADAPTIVE_FIRST
        rate = math.log(rr / rr_prev) / n        # log of the reduction per iteration (< 0)
        need = math.log(target / rr) / rate
        return max(1, min(self.ADAPTIVE_MAX, int(math.ceil(need))))

    def reachable(self, bb: float) -> float:
        """About the smallest relative residual that storing p in its precision allows on the last system: p_j
        rounded to nearest is off by up to eps |p_j| (eps the unit round-off), uniformly, so b - A p carries an error
        of RMS eps/sqrt(3) (sum_ij (A_ij p_j)^2)^(1/2) whatever the solver does."""
        eps = 2.0 ** -53 if self.s.real == ti.f64 else 2.0 ** -24
        return eps / math.sqrt(3.0) * math.sqrt(self._aa / bb) if bb > 0 else 0.0

    def stop_tol(self, bb: float | None = None) -> float:
        """The relative residual a solve stops at: max(tol, floor x reachable), with reachable from the last true
        residual's sum (A p)^2 over |b|^2 = ``bb`` (None: the last solve's |b|^2)."""
        if self.floor <= 0.0 or self._aa <= 0.0:
            return self.tol
        bb = self._bb if bb is None else bb
        return max(self.tol, self.floor * self.reachable(bb)) if bb and bb > 0 else self.tol

    def _stats(self, it: int, rr: float, bb: float, restarts: int = 0) -> SolveStats:
        """Iterations, relative residual |r|/|b| and convergence (|r| <= the stop tolerance |b|) of a solve; b = 0 is
        solved by 0."""
        nu = -1 if self.defer_checks else self.n_unknown[None]
        self._bb = bb
        if bb == 0.0:
            return SolveStats(0, 0.0, True, nu)
        res = math.sqrt(rr / bb) if math.isfinite(rr) else float("nan")
        conv = bool(rr <= self.stop_tol(bb) ** 2 * bb)
        return SolveStats(it, res, conv, nu, reachable=self.reachable(bb), restarts=restarts,
                          at_floor=conv and not rr <= self.tol ** 2 * bb)

    # -- ghosts -----------------------------------------------------------------------------------------------------
    @ti.func
    def _ghost_term(self, i, j, xij, r):
        """Hydrostatically corrected pressure of a fluid/wall neighbour, weighted by W(r; re_pnd)."""
        w = weight(r, self.ops.re_pnd)    # 0 beyond re_pnd: no branch on r (operators.weight)
        out = ti.Vector([0.0, 0.0], dt=self.s.real)
        if j < self.rows:                # a fluid or wall neighbour
            pj = self.s.p[j]  # a surface neighbour carries its Dirichlet value, with no hydrostatic shift
            if self.unknown[j]:
                # p_i = p_j + rho (g - a_tank) . (x_i - x_j), with x_ij = x_j - x_i and g = (0, .., -g)
                pj = self.s.p[j] + self.rho * self.g * xij[self.s.dim - 1]
                if ti.static(self.moving_tank):   # the wall's acceleration midway between the two
                    pj += self.rho * self.frame.acceleration_at(self.s.x[i] + 0.5 * xij).dot(xij)
            out = ti.Vector([w * pj, w], dt=self.s.real)
        return out

    def interpolate_ghosts(self):
        self.nbrs.ensure()
        self._interpolate_ghosts()

    @ti.kernel
    def _interpolate_ghosts(self):
        """Ghost pressure: W-weighted mean of fluid/wall neighbour pressures, shifted hydrostatically (with the tank's
        acceleration for a moving tank), clamped >= 0."""
        for g in range(self.N - self.rows):
            i = self.rows + g             # the ghosts follow the PPE rows
            if self.s.active[i]:
                acc = self.nbrs.for_each_neighbour(i, self.s.x, self._ghost_term, ti.Vector([0.0, 0.0], dt=self.s.real))
                pg = 0.0
                if acc[1] > 0:
                    pg = ti.max(acc[0] / acc[1], 0.0)
                self.s.p[i] = pg

    def solve(self, dt: float, timer=None) -> SolveStats:
        """Assemble eq. 8 for a step of dt, solve it, set the ghosts' pressures.  ``timer`` (timing.PhaseTimer)
        times the parts when enabled."""
        tm = timer if timer is not None else PhaseTimer()
        tm.part_start()
        self.assemble(dt, tm)
        if self.serial is not None or not self.defer_checks:     # (the parallel CG's first read tells it too)
            self._fit(dt, tm)
        while True:
            try:
                stats = self.cg()
                break
            except MatrixFull:    # a row (on some rank) was fuller than the slots: regrow, assemble, solve again
                self._fit(dt, tm)
        tm.part("ppe_cg")
        for _ in range(self.release_passes):   # numerics.negative_pressure = "release": water holds no tension
            released = self._release_tension()
            if self.dist is not None:           # every rank takes the same decision (each counts its own rows)
                released = self.dist.comm.allreduce(int(released))
            if released == 0:
                break
            self.assemble(dt, tm)
            again = self.cg()
            tm.part("ppe_cg")
            again.iterations += stats.iterations
            again.restarts += stats.restarts
            stats = again
        if not self.defer_checks:
            stats.max_row, stats.unknowns = int(self.max_row[None]), int(self.n_unknown[None])
        self.interpolate_ghosts()
        tm.part("ppe_ghosts")
        return stats

    def _fit(self, dt: float, timer):
        """Regrow the slots and assemble again until the fullest row fits (a rank whose rows fit keeps its
        assembly)."""
        fullest = self.fullest_row()
        while fullest > self.K:
            self.regrow_matrix(fullest)
            self.assemble(dt, timer)
            fullest = self.fullest_row()

    def fullest_row(self) -> int:
        """Entries of the fullest row of the last assembly (its return value on the serial path, else a read)."""
        return self._fullest if self._fullest is not None else int(self.max_row[None])

    def overflow(self, fullest: int) -> NeighbourOverflow:
        return NeighbourOverflow(
            f"PPE row capacity exceeded: a row needs {fullest} of {self.K} slots (numerics.neighbour_capacity "
            f"x {self.K_lattice} lattice neighbours); particles are over-compressed: reduce numerics.dt or raise "
            "numerics.neighbour_capacity")

    @ti.kernel
    def _release_tension(self) -> ti.i32:
        """Unknowns whose pressure came out negative become Dirichlet rows with p = 0, as free-surface particles
        are (an active-set step towards the PPE with p >= 0); returns how many."""
        n = 0
        for i in self.r:
            if self.unknown[i] and self.s.p[i] < 0:
                self.unknown[i] = 0
                self.s.p[i] = 0.0
                if ti.static(self.s.has_owned):
                    n += self.s.owned[i]
                else:
                    n += 1
        return n
