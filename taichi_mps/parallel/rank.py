"""One rank of a multi-process run: its local ``MPSSolver``, the refresh between steps, the global reductions.

Layout of a rank's local particles (the invariant ``MPSSolver`` needs, fluid before wall before ghost), one block of
slots per kind:

    [ fluid slots (cap_f) | wall slots (cap_w) | ghost slots (cap_g) ]

each block holding the zone's particles of that kind, owned first, each group by global id, then inactive padding.
A rank holds only its zone's particles (the zone is its slab widened by the halo width W on both sides); walls and
ghosts move between ranks as the fluid does (when the cuts move or the tank does).  What a solid particle carries
besides its state -- its reference position in the tank's frame (a moving tank), its staircase flag (a mesh wall) --
every rank knows from the scene, by global id; the wall normals are recomputed when the held solids change.  The
slots are sized from the zone's own count of each kind with HEADROOM; a zone that outgrows them makes its rank
rebuild its local solver with larger blocks (``regrowths`` in the summary; the old solver's fields are freed first,
taichi_mps/fieldtree.py).  Likewise the rank's neighbour grid, and
the multigrid's levels on its cells, cover only the zone's cell columns of the scene's grid (its box, with
BOX_MARGIN to spare): when the cuts move the zone out of the box the rank rebuilds over the new box (``rebuilds``).

Redundant halo, refreshed once inside the step.  Every kernel of a step runs on the whole zone, halo included.  A
halo particle's values are right as long as every particle within the reach of the operators that made them is in
the zone; the reach grows with each neighbour operator of the step.  After the surface detection (step 5) each rank
takes its halo particles' values from their owners (``exchange_halo``: positions, velocities, n*, the surface and
PPE flags, the Dirichlet pressures) and rebuilds its grid, so the reach starts again from there: W is the larger of
the two chains, shifting + viscosity + collision + PND before it and the PPE row or ghost interpolation + pressure
gradient after it, plus a margin for the step's motion (``halo_width``; 6.0 l0 in 3-D, 11.1 l0 in 2-D, against
10.2 and 17.3 for the one chain of the whole step), and the owned particles -- the ones the step is for -- see
exactly what they would see on one process.  Only two things cannot be made local: the PPE's CG, whose
direction vector is refreshed on the halo rows from their owners before every matrix product (``exchange_rows``),
whose dot products are summed over the ranks and whose multigrid acts on the rank's own rows (a block
preconditioner, precond/multigrid.py), and the step's global numbers (max speed, the "sum" gradient's
pressure floor, failures), reduced over the ranks.  After the step, ``refresh`` sends each owned particle to every
rank whose zone holds it (its new owner included: migration and halo are one exchange) and lays the zone out again.
"""
import math
import time

import numpy as np
import taichi as ti

from .. import fieldtree
from ..errors import CaseError, SimulationError
from ..geometry import FLUID, GHOST, WALL, ParticleSet, build_particles
from ..solver import MPSSolver
from .decomp import SlabDecomposition

BALANCE_EVERY = 50       # steps between load-balance checks (the cuts move when max/mean load > BALANCE_THRESHOLD)
BALANCE_THRESHOLD = 1.05
# the work of a particle, as the neighbour loops of a step it runs: fluid 6 (viscosity, collision, PND, surface, PPE row,
# gradient), wall 3 (PND, surface, PPE row), ghost 1 (its pressure), by kind (FLUID, WALL, GHOST = 0, 1, 2)
WORK = np.array([1.0, 0.5, 1.0 / 6.0])
MOTION_MARGIN = 1.0      # l0 of motion within one step allowed for in the halo (max_courant <= 1 holds it)
# slots per kind: the rank's zone's count times HEADROOM plus SLACK (the load balance keeps the zones' loads within
# BALANCE_THRESHOLD of each other; a zone that outgrows its slots regrows them, see RankSolver._rebuild)
HEADROOM = 1.1
SLACK = 32
# a rank's neighbour grid (and the multigrid's levels on it) covers its zone's cell columns widened by this fraction of
# its slab's (at least 2 columns) on each side, so that the cuts can move that far before the rank rebuilds
BOX_MARGIN = 0.2
# a load balance moves the cuts only as far as every zone stays inside its grid box, unless that leaves the largest
# rank's work above this times the mean: then the cuts go where the work says and the ranks whose zones left their
# boxes rebuild (a rebuild frees the old solver's fields but compiles every kernel again)
REBUILD_IMBALANCE = 1.15


def halo_width(case) -> float:
    """W: the reaches of the step's neighbour operators that a halo particle's values pass through before an owned
    particle reads them, summed over each of the step's two stretches (before and after the mid-step halo exchange,
    ``RankSolver.exchange_halo``), the larger, plus the step's motion (see the module docstring)."""
    l0 = case.l0
    re_p, re_l = case.re_pnd * l0, case.re_lap * l0
    before = re_l                                  # explicit viscosity (u of the neighbours)
    if case.shifting != "none":
        before += re_p                             # the shift at x^n
    if case.collision_distance > 0:
        before += case.collision_distance * l0     # the collision pass
    before += re_p                                 # PND and surface flag at x* (of the particles the PPE rows read)
    # after: the PPE row (its neighbours' flags, n*, u*, exchanged), or a ghost's (or a wall strategy's) read of the
    # rows' pressures (the CG keeps the halo rows' pressures their owners') and the pressure gradient's of the ghosts
    after = max(re_l, max(re_p, re_l) + re_p)
    return max(before, after) + max(MOTION_MARGIN, case.max_courant) * l0


def work_hist(dec, coord: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """The step's work per cell column of ``dec``: each particle weighted by the neighbour loops it runs (WORK)."""
    ok = np.isfinite(coord)
    c = np.floor((coord[ok] - dec.origin) / dec.h).astype(np.int64)
    c = np.clip(c, 0, dec.ncell - 1)
    w = WORK[np.asarray(kind)[ok]]
    return np.bincount(c, weights=w, minlength=dec.ncell).astype(np.float64)


def held_counts(dec, coord, active, kind) -> np.ndarray:
    """[rank, kind]: the particles each rank's zone holds (active in the zone, or owned)."""
    own = dec.owner(coord)
    out = np.zeros((dec.size, 3), np.int64)
    for r in range(dec.size):
        held = (active & dec.in_zone(coord, r)) | (own == r)
        out[r] = np.bincount(np.asarray(kind)[held], minlength=3)[:3]
    return out


def slot_caps(need, n_kind, size: int) -> list:
    """Slots per kind for a zone's counts ``need``: HEADROOM over them plus SLACK, at most the scene's."""
    if size == 1:
        return [int(n) for n in n_kind]
    return [int(min(tot, math.ceil(HEADROOM * n) + SLACK)) if tot else 0 for n, tot in zip(need, n_kind)]


def grid_box(dec, r: int) -> tuple:
    """The cell columns [c0, c1) rank r's grid covers: its zone's, widened by BOX_MARGIN of its slab."""
    slab = int(dec.cells[r + 1] - dec.cells[r])
    return dec.zone_cells(r, max(2, int(math.ceil(BOX_MARGIN * slab))))


def start_plan(case, particles, size: int) -> dict:
    """The decomposition a run on ``size`` ranks starts with (slabs along the longest horizontal axis, cut on grid
    cells, balanced on the work of the initial particles) and the slots per kind it lays out: ``axis``, ``halo``
    (W), ``dec``, ``held`` and ``owned`` [rank, kind], ``caps`` [rank][kind] (each rank sizes its blocks from its
    own zone) and the grids' ``boxes`` [rank].  Needs no ranks (the memory report uses it)."""
    g = particles
    lo, hi = np.asarray(g.domain_lo, float), np.asarray(g.domain_hi, float)
    # slabs along the longest horizontal axis: a free-surface flow is layered by gravity, and its load moves along
    # the tank
    axis = int(np.argmax((hi - lo)[:-1])) if case.dim > 1 else 0
    h = max(case.re_pnd, case.re_lap) * case.l0           # the neighbour grid's cell
    ncell = max(1, int(math.ceil((hi[axis] - lo[axis]) / h)))
    halo = halo_width(case)
    dec = SlabDecomposition(size, axis, lo[axis], h, ncell, halo)
    coord = g.x[:, axis].astype(np.float64)
    kind = g.kind.astype(np.int32)
    dec.cells = dec.balance(work_hist(dec, coord, kind))
    held = held_counts(dec, coord, np.ones(len(kind), bool), kind)
    n_kind = np.bincount(kind, minlength=3)[:3]
    own = dec.owner(coord)
    owned = np.array([np.bincount(kind[own == r], minlength=3)[:3] for r in range(size)], np.int64)
    boxes = [grid_box(dec, r) if size > 1 else (0, ncell) for r in range(size)]
    return {"axis": axis, "halo": halo, "dec": dec, "held": held, "owned": owned, "boxes": boxes,
            "caps": [slot_caps(held[r], n_kind, size) for r in range(size)]}


@ti.data_oriented
class HaloSlots:
    """A halo refresh: a field's values on the slots other ranks asked for, gathered in one kernel (vector fields by
    component) and scattered into the asking rank's slots in another; only those slots cross the device boundary.
    One plan over the PPE rows (the CG's vectors, the unknown flags), one over every slot (the mid-step exchange).
    The plan's indices are checked against the fields' length on the host when they are made (``set_plan``)."""

    def __init__(self, comm, n_slots: int):
        self.comm, self.n = comm, int(n_slots)
        self.set_plan([np.zeros(0, np.int64)] * comm.size, [np.zeros(0, np.int64)] * comm.size)

    def set_plan(self, send, recv):
        for ix in list(send) + list(recv):
            if len(ix) and (ix.min() < 0 or ix.max() >= self.n):
                raise IndexError(f"halo plan names slot {int(ix.min())}..{int(ix.max())} of {self.n}")
        self.send_counts = np.array([len(ix) for ix in send], np.int64)
        self.recv_counts = np.array([len(ix) for ix in recv], np.int64)
        self.send_idx = np.ascontiguousarray(np.concatenate(list(send)).astype(np.int32))
        self.recv_idx = np.ascontiguousarray(np.concatenate(list(recv)).astype(np.int32))

    @ti.kernel
    def _gather(self, src: ti.template(), c: ti.template(), idx: ti.types.ndarray(), out: ti.types.ndarray()):
        for k in range(idx.shape[0]):
            for a in ti.static(range(c)):
                if ti.static(c == 1):
                    out[k, 0] = src[idx[k]]
                else:
                    out[k, a] = src[idx[k]][a]

    @ti.kernel
    def _scatter(self, dst: ti.template(), c: ti.template(), idx: ti.types.ndarray(), vals: ti.types.ndarray()):
        for k in range(idx.shape[0]):
            for a in ti.static(range(c)):
                if ti.static(c == 1):
                    dst[idx[k]] = vals[k, 0]
                else:
                    dst[idx[k]][a] = vals[k, a]

    def exchange(self, field, components: int, dtype):
        out = np.zeros((len(self.send_idx), components), dtype)
        if len(out):
            self._gather(field, components, self.send_idx, out)
        vals = self.comm.alltoallv(out.reshape(-1), self.send_counts * components, self.recv_counts * components)
        if len(vals):
            self._scatter(field, components, self.recv_idx, vals.reshape(-1, components))


class RankSolver:
    """What ``Simulation`` needs of a solver, over ``comm.size`` ranks.  ``local`` is this rank's ``MPSSolver``."""

    def __init__(self, case, comm, balance_every: int | None = None, balance_threshold: float | None = None):
        self.case, self.comm = case, comm
        self.rank, self.size = comm.rank, comm.size
        self.steps_rejected = 0        # steps taken again (numerics.reject_courant), over local solvers' rebuilds
        self.particles = g = build_particles(case)
        self.N = len(g.kind)
        self.dim = case.dim
        self.nf = int(np.count_nonzero(g.kind == FLUID))
        self.rows_global = int(np.count_nonzero(g.kind != GHOST))
        plan = start_plan(case, g, self.size)
        self.axis, self.halo, self.dec = plan["axis"], plan["halo"], plan["dec"]
        self.balance_every = int(BALANCE_EVERY if balance_every is None else balance_every)
        self.balance_threshold = float(BALANCE_THRESHOLD if balance_threshold is None else balance_threshold)
        self.kind_g = g.kind.astype(np.int32)
        self.n_kind = np.bincount(self.kind_g, minlength=3)[:3]          # fluid, wall, ghost (global order)
        # the solids' staircase flags (a mesh wall's inclined faces), by global solid id; None: there are none
        self.staircase_g = None
        if case.wall_divergence == "normal":
            from ..solver import solid_staircase
            self.staircase_g = solid_staircase(case, g.x[self.nf:])
            if self.staircase_g is not None and not np.any(self.staircase_g):
                self.staircase_g = None
        self.origin = np.asarray(g.domain_lo, float)       # the scene's corner (the local grids cover boxes of it)
        self.regrowths = 0
        self.rebuilds = 0                    # local solvers rebuilt for a zone that left its grid's box
        self.bytes_per_owned_max = 0.0      # the largest field bytes per owned particle of a rank at any layout
        self.generation = 0                 # +1 at every (re)build of the local solver (Simulation rebuilds its probes)
        self._build_local(plan["caps"][self.rank], self._box())
        self.owned_counts = np.zeros(self.size)
        self._excluded = 0
        self.imbalance_max = 1.0
        self.imbalance_sum = 0.0
        self.refreshes = 0
        self.rebalances = 0
        # wall time in the exchanges (device copies included)
        self.exchange_s = {"refresh": 0.0, "cg_halo_rows": 0.0, "mid_step_halo": 0.0}
        self.zone_fluid_max = 0           # the most fluid particles (owned + halo) one rank's zone held
        self._scatter_global(self._initial_arrays())

    def _box(self) -> tuple:
        return grid_box(self.dec, self.rank)

    def _build_local(self, caps, box):
        """(Re)build the rank's MPSSolver with ``caps`` = [fluid, wall, ghost] slots (every slot inactive until a
        layout fills it) and its grid over the cell columns ``box`` of the scene's grid (the other axes whole); a
        rebuild keeps the clock, the last step's maxima and the phase timer."""
        g = self.particles
        old = getattr(self, "local", None)
        self.cap_f, self.cap_w, self.cap_g = (int(c) for c in caps)
        self.box = (int(box[0]), int(box[1]))
        self.base = np.array([0, self.cap_f, self.cap_f + self.cap_w], np.int64)
        kind = np.concatenate([np.full(c, k, np.int32) for k, c in zip((FLUID, WALL, GHOST), caps)])
        lo, hi = np.asarray(g.domain_lo, float).copy(), np.asarray(g.domain_hi, float).copy()
        if self.size > 1:        # the box's columns of the scene's grid (its cells keep the scene's boundaries)
            lo[self.axis], hi[self.axis] = (self.dec.origin + self.box[0] * self.dec.h,
                                            self.dec.origin + self.box[1] * self.dec.h)
        xl = np.tile(0.5 * (lo + hi), (len(kind), 1))
        local_set = ParticleSet(x=xl, kind=kind, domain_lo=lo, domain_hi=hi)
        if old is not None:                  # the old solver's fields go before the new ones are placed
            clock = (old.t, old.step_count, old.timer, old.last_vmax, old.last_amax, old.last_rel_speed)
            self.local = None
            fieldtree.free(self._trees + list(getattr(old.ppe.pc, "trees", [])))   # a regrown multigrid's too
        self.local, self._trees = fieldtree.allocate(lambda: MPSSolver(self.case, particles=local_set, dist=self))
        if old is not None:
            loc = self.local
            loc.t, loc.step_count, loc.timer, loc.last_vmax, loc.last_amax, loc.last_rel_speed = clock
        self.n_local = self.local.N
        self.rows_local = self.local.ppe.rows
        self._np_real = np.float64 if self.local.real == ti.f64 else np.float32
        self.halo_rows = HaloSlots(self.comm, self.rows_local)
        self.halo_slots = HaloSlots(self.comm, self.n_local)
        self.gid = np.full(self.n_local, -1, np.int64)
        self.owned = np.zeros(self.n_local, bool)
        self._blank = {name: np.zeros_like(f.to_numpy()) for name, f, _ in self._fields()}
        self._solids = None                 # the global ids in the solid slots at the last layout
        self._count_field_bytes()
        self.generation += 1

    def _count_field_bytes(self) -> int:
        """The local solver's field bytes, counted again after its multigrid regrew its slots (or it was rebuilt)."""
        from ..memory import solver_bytes
        n = (id(self.local), int(getattr(self.local.ppe.pc, "regrowths", 0)))
        if getattr(self, "_bytes_counted_at", None) != n:
            self.field_bytes = int(solver_bytes(self.local))
            self._bytes_counted_at = n
        return self.field_bytes

    def local_staircase(self):
        """The staircase flags the local solver starts with (set per layout by ``_layout``): None where the scene
        has no inclined mesh face."""
        return None if self.staircase_g is None else np.ones(self.cap_w + self.cap_g, np.uint8)

    # -- what Simulation reads ---------------------------------------------------------------------------------
    # the local solver's clock, timer, PPE (and its weights' precision), lattice constants and tank motion (the same on
    # every rank)
    _LOCAL = ("t", "step_count", "timer", "ppe", "n0", "lat_lap", "motion", "x0", "matrix_precision")

    def __getattr__(self, name):
        if name in RankSolver._LOCAL:
            return getattr(self.local, name)
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    @property
    def excluded(self) -> int:
        return self._excluded

    # the last step's global maxima, which the next dt and shift depend on (reduced over the ranks in ``step``)
    last_vmax = property(lambda self: self.local.last_vmax, lambda self, v: setattr(self.local, "last_vmax", v))
    last_amax = property(lambda self: self.local.last_amax, lambda self, v: setattr(self.local, "last_amax", v))
    last_rel_speed = property(lambda self: self.local.last_rel_speed,
                              lambda self, v: setattr(self.local, "last_rel_speed", v))

    def counts(self) -> dict:
        return {"fluid": self.nf, "wall": self.rows_global - self.nf, "ghost": self.N - self.rows_global,
                "total": self.N}

    def choose_dt(self, vmax: float) -> float:
        return self.local.choose_dt(vmax)

    def build_grid(self):
        self.local.build_grid()

    # -- the step ---------------------------------------------------------------------------------------------------
    def step(self, dt: float):
        """The local step on every rank, its global numbers reduced, then the refresh.  A failure on any rank is
        raised on every rank (the lowest failing rank's message)."""
        err, info = None, None
        try:
            info = self.local.step(dt)
        except SimulationError as e:
            err = str(e)
        self._agree(err)
        loc = self.local
        self.steps_rejected += info.rejected      # the same on every rank (solver._attempt decides globally)
        vmax, amax, rel = self.comm.allreduce(np.array([info.max_speed, loc.last_amax, loc.last_rel_speed]), "max")
        loc.last_vmax, loc.last_amax, loc.last_rel_speed = float(vmax), float(amax), float(rel)
        info.max_speed, info.courant = float(vmax), float(vmax) * info.dt / self.case.l0   # the step taken
        info.cg.max_row = int(self.comm.allreduce(int(info.cg.max_row), "max"))
        info.cg.unknowns = int(self.comm.allreduce(int(info.cg.unknowns)))
        before = self._excluded
        t0 = time.perf_counter()
        self.refresh()
        self.exchange_s["refresh"] += time.perf_counter() - t0
        info.excluded_new = self._excluded - before
        return info

    # -- halo rows of a CG vector -------------------------------------------------------------------------------------
    def exchange_rows(self, field):
        """field[i] of every halo row i <- its owner's value (one all-to-all of the rows each rank asked for)."""
        t0 = time.perf_counter()
        self.halo_rows.exchange(field, 1, self._np_real)
        self.exchange_s["cg_halo_rows"] += time.perf_counter() - t0

    # -- refresh: migration, halo, load balance ----------------------------------------------------------------------
    def _fields(self):
        return self.local.state.per_particle_fields()

    def _initial_arrays(self) -> dict:
        g = self.particles
        real = np.float64 if self.case.precision == "f64" else np.float32
        out = {}
        for name, f, comps in self._fields():
            shape = (self.N, comps) if comps > 1 else (self.N,)
            dt = real if name not in ("kind", "surface", "active") else np.int32
            out[name] = np.zeros(shape, dt)
        out["x"][:] = g.x
        if g.v is not None:
            out["v"][:] = g.v
        out["kind"][:] = g.kind
        out["active"][:] = 1
        return out

    def _scatter_global(self, arrays: dict):
        """Every rank takes the particles of its zone from whole-scene arrays (start, resume) -- no messages."""
        x = arrays["x"][:, self.axis].astype(np.float64)
        active = arrays["active"].astype(bool)
        own = self.dec.owner(x)
        own[~active] = 0                    # an excluded particle stays with rank 0 (for the gathered outputs)
        held = active & self.dec.in_zone(x, self.rank)
        held |= own == self.rank
        ids = np.nonzero(held)[0]
        self._layout(ids, {k: v[ids] for k, v in arrays.items()}, own[ids] == self.rank)

    def refresh(self):
        """After a step: send every owned particle to each rank whose zone holds it (its new owner among them), move
        the cuts when the ranks' loads drift apart, lay the zone out again and plan the CG's halo rows."""
        a = {name: f.to_numpy() for name, f, _ in self._fields()}
        a["cell"] = self._cells_to_scene(self.local.grid.particle_cell.to_numpy())   # the step's last grid
        mine = np.nonzero(self.owned)[0]
        x = a["x"][mine, self.axis].astype(np.float64)
        active = a["active"][mine].astype(bool)
        kind = a["kind"][mine]
        if (self.size > 1 and self.balance_every > 0 and self.local.step_count % self.balance_every == 0
                and self.dec.imbalance(self.owned_counts) > self.balance_threshold):
            hist = self.comm.allreduce(work_hist(self.dec, x[active], kind[active]))
            self.dec.cells = self._cuts_within_boxes(hist)
            self.rebalances += 1
        new_owner = self.dec.owner(x)
        new_owner[~active] = self.rank      # excluded particles stay where they are
        sends = []
        for r in range(self.size):
            to_r = (new_owner == r) | (active & self.dec.in_zone(x, r))
            ix = mine[to_r]
            rec = {k: v[ix] for k, v in a.items()}
            rec["gid"] = self.gid[ix]
            rec["owner"] = new_owner[to_r]
            sends.append(rec)
        got = self.comm.alltoall(sends)
        rec = {k: np.concatenate([g[k] for g in got]) for k in got[0]}
        self._layout(None, rec, rec["owner"] == self.rank, gids=rec["gid"])

    def _layout(self, ids, rec: dict, owned: np.ndarray, gids=None):
        """Write the zone's particles (records ``rec`` with global ids ``ids`` or ``gids``) into the local fields:
        each kind into its block of slots, owned first, each group by global id.  A zone that outgrows a block, or
        leaves the grid's box, makes this rank rebuild its local solver first."""
        gids = np.asarray(ids if gids is None else gids, np.int64)
        kind = self.kind_g[gids]
        groups = []
        for k in (FLUID, WALL, GHOST):
            ix = np.nonzero(kind == k)[0]
            groups.append(ix[np.lexsort((gids[ix], ~owned[ix]))])    # owned first, then by global id
        counts = self._held = np.array([len(ix) for ix in groups], np.int64)
        c0, c1 = self.dec.zone_cells(self.rank, 1)      # the zone, and a column for the step's motion
        grow = bool(np.any(counts > [self.cap_f, self.cap_w, self.cap_g]))
        if grow or c0 < self.box[0] or c1 > self.box[1]:
            self._rebuild(counts, grow)
        slot = np.empty(len(gids), np.int64)
        for k, ix in enumerate(groups):
            slot[ix] = self.base[k] + np.arange(len(ix))
        f_idx = groups[0]
        for name, f, _ in self._fields():
            if name == "kind":                 # a block's kind never changes
                continue
            arr = self._blank[name].copy()
            arr[slot] = rec[name]
            f.from_numpy(arr)
        self.gid[:] = -1
        self.gid[slot] = gids
        self.owned[:] = False
        self.owned[slot] = owned
        solids = self.gid[self.cap_f:]
        if self._solids is None or not np.array_equal(solids, self._solids):
            self._set_solids(solids)
        if "cell" in rec:                 # the step's last grid, under the new ids (the probes read it)
            cells = np.full(self.n_local, -1, np.int64)
            cells[slot] = np.where(rec["active"].astype(bool), self._cells_from_scene(rec["cell"]), -1)
            self.local.grid.rebucket(cells)
        self.local.state.owned.from_numpy(self.owned.astype(np.int32))
        # the CG's halo rows: ask each owner for the rows of its particles this rank holds
        act = np.zeros(self.n_local, bool)
        act[slot] = rec["active"].astype(bool)
        xs = np.zeros(self.n_local)
        xs[slot] = rec["x"][:, self.axis]
        is_row = np.arange(self.n_local) < self.rows_local
        self.send_rows, self.recv_rows = self._halo_plan(act & is_row, xs)
        self.halo_rows.set_plan(self.send_rows, self.recv_rows)
        # the mid-step exchange: every halo slot (rows and ghosts) from its owner
        self.halo_slots.set_plan(*self._halo_plan(act, xs))
        # global counts: the excluded particles, the ranks' loads
        own_work = float(np.sum(WORK[self.local.state.kind_np[self.owned & act]]))
        n_excl = int(np.count_nonzero(self.owned & ~act))
        n_own_f = int(np.count_nonzero(owned[f_idx]))
        n_own = int(np.count_nonzero(self.owned))
        loads = self.comm.allgather((own_work, n_excl, len(f_idx), n_own_f, n_own,
                                     (self.cap_f, self.cap_w, self.cap_g), self.regrowths, self._count_field_bytes(),
                                     tuple(int(c) for c in self._held), self.rebuilds, self.box))
        self.boxes = [tuple(l[10]) for l in loads]
        self.rank_held = [list(l[8]) for l in loads]
        self.rank_slots = [list(l[5]) for l in loads]
        self.rank_regrowths = [int(l[6]) for l in loads]
        self.rank_rebuilds = [int(l[9]) for l in loads]
        self.rank_field_bytes = [int(l[7]) for l in loads]
        self.rank_owned = [int(l[4]) for l in loads]
        self.bytes_per_owned_max = max(self.bytes_per_owned_max,
                                       max(b / max(o, 1) for b, o in zip(self.rank_field_bytes, self.rank_owned)))
        if self.refreshes == 0:
            self.owned_fluid_first = [int(l[3]) for l in loads]
        self.owned_counts = np.array([l[0] for l in loads], np.float64)   # the ranks' work (WORK-weighted)
        self._excluded = int(sum(l[1] for l in loads))
        self.zone_fluid_max = max(self.zone_fluid_max, max(l[2] for l in loads))
        self.zone_fluid_min = min(getattr(self, "zone_fluid_min", self.nf), min(l[2] for l in loads))
        imb = self.dec.imbalance(self.owned_counts)
        self.imbalance_max = max(self.imbalance_max, imb)
        self.imbalance_sum += imb
        self.refreshes += 1
        self.local.grid.n_excluded[None] = 0

    def _halo_plan(self, held, xs):
        """(send, recv) per rank for the slots ``held`` (a mask of active local slots): each halo slot among them
        asks the rank owning it (by its axis coordinate ``xs``), in global-id order; each rank answers with the slots
        of the particles it owns that were asked for."""
        halo = np.nonzero(held & ~self.owned)[0]
        h_owner = self.dec.owner(xs[halo])
        recv, asks = [], []
        for s in range(self.size):
            ix = halo[h_owner == s]
            ix = ix[np.argsort(self.gid[ix], kind="stable")]
            recv.append(ix)
            asks.append(self.gid[ix])
        wanted = self.comm.alltoall(asks)
        own = np.nonzero(held & self.owned)[0]
        og = self.gid[own]
        srt = np.argsort(og)
        send, bad = [], None
        for r, want in enumerate(wanted):
            pos = np.searchsorted(og[srt], want)
            if len(want) and (np.any(pos >= len(og)) or np.any(og[srt][np.minimum(pos, len(og) - 1)] != want)):
                bad = f"rank {self.rank}: rank {r} asked for particles it does not own (halo plan)"
                pos = np.zeros(0, np.int64)
            send.append(own[srt[pos]] if len(pos) else np.zeros(0, np.int64))
        self._agree(bad)
        return send, recv

    def exchange_halo(self):
        """The halo slots' per-particle values and PPE flags from their owners (after step 5, see the module's doc);
        the local solver rebuilds its grid after it."""
        t0 = time.perf_counter()
        for name, f, c in self._fields():
            if name == "kind":                 # a slot's kind never changes
                continue
            self.halo_slots.exchange(f, c, np.int32 if f.dtype == ti.i32 else self._np_real)
        self.halo_rows.exchange(self.local.ppe.unknown, 1, np.int32)
        self.exchange_s["mid_step_halo"] += time.perf_counter() - t0

    def _cuts_within_boxes(self, hist) -> np.ndarray:
        """The balanced cuts for the work per column ``hist``, each held where every zone stays inside its rank's
        grid box (no rank rebuilds), unless that leaves the largest rank's work above REBUILD_IMBALANCE x the mean:
        then the balanced cuts as they are (the ranks whose zones leave their boxes rebuild).  Every rank takes the
        same decision (the histogram and the boxes are known to all)."""
        cells = self.dec.balance(hist)
        w = int(math.ceil(self.halo / self.dec.h)) + 1    # a zone's reach past its slab, and the step's column
        held = cells.copy()
        for k in range(1, self.size):         # cut k closes rank k - 1's slab and opens rank k's
            lo = self.boxes[k][0] + w
            hi = self.boxes[k - 1][1] - w
            if lo <= hi:
                held[k] = min(max(held[k], lo, held[k - 1] + 1), hi)
        held[1:-1] = np.minimum(held[1:-1], self.dec.ncell - (self.size - np.arange(1, self.size)))
        ok = bool(np.all(np.diff(held) >= 1))
        cum = np.concatenate([[0.0], np.cumsum(hist)])
        loads = cum[held[1:]] - cum[held[:-1]]
        if ok and self.dec.imbalance(loads) <= REBUILD_IMBALANCE:
            return held
        return cells

    def _cells_to_scene(self, cells):
        """Local grid cell ids -> the scene grid's (the same cells: the box's columns are columns of the scene's
        grid); -1 stays -1."""
        local, scene = self._cell_shapes()
        return self._recode_cells(cells, local, scene, self.box[0] * self.local.grid.subdiv)

    def _cells_from_scene(self, cells):
        """The scene grid's cell ids -> this rank's grid's (-1 outside its box)."""
        local, scene = self._cell_shapes()
        return self._recode_cells(cells, scene, local, -self.box[0] * self.local.grid.subdiv)

    def _cell_shapes(self):
        """The local grid's shape and the scene grid's as this rank numbers it (the local one with the axis whole,
        two columns to spare for the rounding of a box's edges)."""
        local = list(self.local.grid.shape)
        scene = list(local)
        scene[self.axis] = (self.dec.ncell + 2) * self.local.grid.subdiv   # the grid's cells: subdiv per column
        return local, scene

    def _recode_cells(self, cells, src, dst, shift: int):
        """Cell ids of the grid of shape ``src`` -> those of the grid ``dst``, the column along the axis moved by
        ``shift``; -1 where there is no cell or it falls outside ``dst``."""
        cells = np.asarray(cells, np.int64)
        out = np.full(len(cells), -1, np.int64)
        ok = np.nonzero(cells >= 0)[0]
        idx = list(np.unravel_index(cells[ok], src))
        idx[self.axis] = idx[self.axis] + shift
        inside = (idx[self.axis] >= 0) & (idx[self.axis] < dst[self.axis])
        out[ok[inside]] = np.ravel_multi_index([i[inside] for i in idx], dst)
        return out

    def _rebuild(self, need, grow: bool):
        """The zone holds more particles of a kind than its block has slots (``grow``: HEADROOM over the counts
        ``need``), or it left its grid's box (the cuts moved): the rank rebuilds its local solver over the zone's box
        now (its kernels compile again for the new sizes; the other ranks go on)."""
        caps = [self.cap_f, self.cap_w, self.cap_g]
        if grow:
            caps = np.maximum(np.array(slot_caps(need, self.n_kind, self.size)), caps)
            self.regrowths += 1
        else:
            self.rebuilds += 1
        self._build_local(caps, self._box())

    def _set_solids(self, solids):
        """The solid slots now hold the global ids ``solids`` (-1: padding): their reference positions (a moving
        tank) and staircase flags from the scene, and the wall normals recomputed."""
        self._solids = solids.copy()
        loc = self.local
        held = solids >= 0
        if loc.x0 is not None:
            x0 = np.zeros((self.n_local, self.dim), self._blank["x"].dtype)
            x0[self.cap_f:][held] = self.particles.x[solids[held]]
            loc.x0.from_numpy(x0)
        if self.staircase_g is not None:
            flags = np.zeros(self.cap_w + self.cap_g, np.uint8)
            flags[held] = self.staircase_g[solids[held] - self.nf]
            loc.ppe.div.set_staircase(flags)
        loc.ppe.div.invalidate()

    def _agree(self, error: str | None):
        """Every rank learns whether any rank met ``error``; then all raise the first one (no rank is left waiting
        in a collective the failing one never reaches)."""
        errs = self.comm.allgather(error)
        first = next((e for e in errs if e), None)
        if first is not None:
            raise SimulationError(first)

    # -- gathered outputs ------------------------------------------------------------------------------------------
    # the particle fields of a snapshot or a rendered frame
    _OUTPUT = ("x", "v", "p", "n", "surface", "active")

    def _owned_part(self, names=None) -> dict:
        """This rank's owned particles (no messages): ``gid`` (their global ids) and the fields ``names`` (all)."""
        mine = np.nonzero(self.owned)[0]
        part = {"gid": self.gid[mine]}
        for n, f, _ in self._fields():
            if names is None or n in names:
                part[n] = f.to_numpy()[mine]
        return part

    def gather_arrays(self, names=None) -> dict | None:
        """Whole-scene arrays of the owned particles of every rank, in global order, on rank 0 (None elsewhere)."""
        parts = self.comm.gather(self._owned_part(names), root=0)
        if self.rank != 0:
            return None
        out = {}
        for n, first in parts[0].items():
            if n == "gid":
                continue
            out[n] = np.zeros((self.N,) + first.shape[1:], first.dtype)
            for p in parts:
                out[n][p["gid"]] = p[n]
        return out

    def owned_arrays(self) -> dict:
        """This rank's owned particles for its part of a snapshot: ``gid``, the output fields and ``kind``."""
        out = self._owned_part(self._OUTPUT)
        out["kind"] = self.kind_g[out["gid"]]
        return out

    def output_arrays(self) -> dict | None:
        a = self.gather_arrays(self._OUTPUT)
        if a is not None:
            a["kind"] = self.particles.kind.astype(np.int32)
        return a

    def checkpoint_arrays(self) -> dict | None:
        a = self.gather_arrays()
        if a is not None:
            a["kind"] = self.particles.kind.astype(np.int32)
            if self.local.x0 is not None:
                a["x0"] = self.particles.x.astype(a["x"].dtype)
        return a

    def restore(self, arrays: dict, meta: dict):
        """A checkpoint (written on any number of ranks: it is whole-scene) back into this run's ranks."""
        if meta["N"] != self.N or meta["dim"] != self.dim or meta["precision"] != self.case.precision:
            raise CaseError(f"checkpoint does not match the case: {meta['N']} particles, {meta['dim']}-D, "
                            f"{meta['precision']} vs {self.N}, {self.dim}-D, {self.case.precision}")
        if "kind" in arrays and not np.array_equal(arrays["kind"], self.particles.kind.astype(np.int32)):
            raise CaseError("checkpoint does not match the case: its particles are in another order")
        loc = self.local
        loc.t, loc.step_count = float(meta["t"]), int(meta["step"])
        loc.last_vmax = float(meta.get("last_vmax", 0.0))
        loc.last_amax = float(meta.get("last_amax", 0.0))
        loc.last_rel_speed = float(meta.get("last_rel_speed", 0.0))
        self._scatter_global({k: v for k, v in arrays.items() if k != "x0"})
        # the excluded count is the number of inactive particles (_layout counted them)

    def summary_extra(self) -> dict:
        return {"ranks": self.size, "halo_width_l0": self.halo / self.case.l0, "decomposition_axis": self.axis,
                # [fluid, wall, ghost] particles each rank's zone holds and its slots, its regrowths and rebuilds
                # for a zone that left its grid's box, its fields' bytes and owned particles at
                # the last layout, and the largest bytes per owned particle of any rank at any layout
                "held": self.rank_held, "slots": self.rank_slots, "regrowths": self.rank_regrowths,
                "rebuilds": self.rank_rebuilds, "field_bytes": self.rank_field_bytes,
                "owned": self.rank_owned, "field_bytes_per_owned_max": self.bytes_per_owned_max,
                "fluid_slots_per_rank": max(c[0] for c in self.rank_slots),
                "wall_slots_per_rank": max(c[1] for c in self.rank_slots),
                "ghost_slots_per_rank": max(c[2] for c in self.rank_slots), "fluid_total": self.nf,
                "wall_total": int(self.n_kind[1]), "ghost_total": int(self.n_kind[2]), "zone_fluid_max": self.zone_fluid_max,
                "zone_fluid_min": self.zone_fluid_min,
                "owned_fluid_at_start": self.owned_fluid_first, "imbalance_max": self.imbalance_max,
                "imbalance_mean": self.imbalance_sum / max(self.refreshes, 1), "layouts": self.refreshes, "rebalances": self.rebalances,
                "cuts": [float(c) for c in self.dec.cuts[1:-1]], "exchange_s": dict(self.exchange_s)}
