"""One rank of a multi-process run: its local ``MPSSolver``, the refresh between steps, the global reductions.

Layout of a rank's local particles (the invariant ``MPSSolver`` needs, fluid before wall before ghost):

    [ fluid slots (capacity cap_f): owned fluid by global id, then halo fluid by global id, then inactive padding ]
    [ every wall particle of the scene, then every ghost, in global order ]

Walls and ghosts are held by every rank (they never change local id), active only inside the rank's zone; their
state (pressure, PND, flags) comes from their owner like the fluid's.  A rank's zone is its slab widened by the halo
width W on both sides.

Redundant halo.  Every kernel of a step runs on the whole zone, halo included.  A halo particle's values are right
as long as every particle within the reach of the operators that made them is in the zone; the reach grows with each
neighbour operator of the step (shifting, viscosity, collision, PND and surface, the PPE row, the ghost interpolation),
so W is their sum plus a margin for the step's motion (``halo_width``), and the owned particles -- the ones the step is
for -- see exactly what they would see on one process.  Only two things cannot be made local: the PPE's CG, whose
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

from ..errors import CaseError, SimulationError
from ..geometry import FLUID, GHOST, ParticleSet, build_particles
from ..solver import MPSSolver
from .decomp import SlabDecomposition

BALANCE_EVERY = 50       # steps between load-balance checks (the cuts move when max/mean load > BALANCE_THRESHOLD)
BALANCE_THRESHOLD = 1.05
# the work of a particle, as the neighbour loops of a step it runs: fluid 6 (viscosity, collision, PND, surface, PPE row,
# gradient), wall 3 (PND, surface, PPE row), ghost 1 (its pressure), by kind (FLUID, WALL, GHOST = 0, 1, 2)
WORK = np.array([1.0, 0.5, 1.0 / 6.0])
MOTION_MARGIN = 1.0      # l0 of motion within one step allowed for in the halo (max_courant <= 1 holds it)


def halo_width(case) -> float:
    """W: the sum of the reaches of the step's neighbour operators that a halo particle's values pass through
    before an owned particle reads them, plus the step's motion (see the module docstring)."""
    l0 = case.l0
    re_p, re_l = case.re_pnd * l0, case.re_lap * l0
    w = re_l                                       # explicit viscosity (u of the neighbours)
    if case.shifting != "none":
        w += re_p                                  # the shift at x^n
    if case.collision_distance > 0:
        w += case.collision_distance * l0          # the collision pass
    w += re_p                                      # PND and surface flag at x*
    w += re_l                                      # the PPE row (its neighbours' flags, n*, u*)
    w += max(re_p, re_l)                           # ghost and wall-strategy reads of the rows' pressures
    return w + max(MOTION_MARGIN, case.max_courant) * l0


@ti.data_oriented
class HaloRows:
    """The CG's halo-row refresh: the rows other ranks asked for gathered from a field in one kernel, and the rows
    received scattered into it in another (only those rows cross the device boundary).  The plans' indices are
    checked against the field's length on the host when they are made (``set_plan``)."""

    def __init__(self, comm, n_rows: int, real):
        self.comm, self.n_rows = comm, int(n_rows)
        self.np_real = np.float64 if real == ti.f64 else np.float32
        self.set_plan([np.zeros(0, np.int64)] * comm.size, [np.zeros(0, np.int64)] * comm.size)

    def set_plan(self, send_rows, recv_rows):
        for ix in list(send_rows) + list(recv_rows):
            if len(ix) and (ix.min() < 0 or ix.max() >= self.n_rows):
                raise IndexError(f"halo plan names row {int(ix.min())}..{int(ix.max())} of {self.n_rows}")
        self.send_counts = [len(ix) for ix in send_rows]
        self.recv_counts = [len(ix) for ix in recv_rows]
        self.send_idx = np.ascontiguousarray(np.concatenate(list(send_rows)).astype(np.int32))
        self.recv_idx = np.ascontiguousarray(np.concatenate(list(recv_rows)).astype(np.int32))

    @ti.kernel
    def _gather(self, src: ti.template(), idx: ti.types.ndarray(), out: ti.types.ndarray()):
        for k in range(idx.shape[0]):
            out[k] = src[idx[k]]

    @ti.kernel
    def _scatter(self, dst: ti.template(), idx: ti.types.ndarray(), vals: ti.types.ndarray()):
        for k in range(idx.shape[0]):
            dst[idx[k]] = vals[k]

    def exchange(self, field):
        out = np.zeros(len(self.send_idx), self.np_real)
        if len(out):
            self._gather(field, self.send_idx, out)
        vals = self.comm.alltoallv(out, self.send_counts, self.recv_counts)
        if len(vals):
            self._scatter(field, self.recv_idx, vals)


class RankSolver:
    """What ``Simulation`` needs of a solver, over ``comm.size`` ranks.  ``local`` is this rank's ``MPSSolver``."""

    def __init__(self, case, comm, balance_every: int | None = None, balance_threshold: float | None = None):
        self.case, self.comm = case, comm
        self.rank, self.size = comm.rank, comm.size
        self.particles = g = build_particles(case)
        self.N = len(g.kind)
        self.dim = case.dim
        self.nf = int(np.count_nonzero(g.kind == FLUID))
        self.rows_global = int(np.count_nonzero(g.kind != GHOST))
        lo, hi = np.asarray(g.domain_lo, float), np.asarray(g.domain_hi, float)
        # slabs along the longest horizontal axis: a free-surface flow is layered by gravity, and its load moves
        # along the tank
        self.axis = int(np.argmax((hi - lo)[:-1])) if self.dim > 1 else 0
        h = max(case.re_pnd, case.re_lap) * case.l0           # the neighbour grid's cell
        ncell = max(1, int(math.ceil((hi[self.axis] - lo[self.axis]) / h)))
        self.halo = halo_width(case)
        self.dec = SlabDecomposition(self.size, self.axis, lo[self.axis], h, ncell, self.halo)
        self.balance_every = int(BALANCE_EVERY if balance_every is None else balance_every)
        self.balance_threshold = float(BALANCE_THRESHOLD if balance_threshold is None else balance_threshold)
        x0 = g.x.astype(np.float64)
        self.dec.cells = self.dec.balance(self._work_hist(x0[:, self.axis], g.kind))
        # fluid slots: the largest zone's fluid now, with room for the flow to gather (a fuller zone is an error
        # that says so; the load balance keeps the owned counts near N / ranks)
        fx = x0[:self.nf, self.axis]
        need = max(int(np.count_nonzero(self.dec.in_zone(fx, r))) for r in range(self.size))
        self.cap_f = min(self.nf, int(math.ceil(1.5 * need)) + 64) if self.size > 1 else self.nf
        kind = np.concatenate([np.full(self.cap_f, FLUID, np.int32), g.kind[self.nf:].astype(np.int32)])
        xl = np.concatenate([np.zeros((self.cap_f, self.dim)), x0[self.nf:]])
        xl[:self.cap_f] = 0.5 * (lo + hi)
        local_set = ParticleSet(x=xl, kind=kind, domain_lo=g.domain_lo, domain_hi=g.domain_hi)
        self.local = MPSSolver(case, particles=local_set, dist=self)
        self.n_local = self.local.N
        self.rows_local = self.local.ppe.rows
        self.halo_rows = HaloRows(comm, self.rows_local, self.local.real)
        self.gid = np.full(self.n_local, -1, np.int64)
        self.gid[self.cap_f:] = np.arange(self.nf, self.N)
        self.owned = np.zeros(self.n_local, bool)
        self._excluded = 0
        self.imbalance_max = 1.0
        self.imbalance_sum = 0.0
        self.refreshes = 0
        self.rebalances = 0
        self.owned_counts = np.zeros(self.size)
        self.exchange_s = {"refresh": 0.0, "cg_halo_rows": 0.0}   # wall time in the exchanges (device copies included)
        self.zone_fluid_max = 0           # the most fluid particles (owned + halo) one rank's zone held
        self._scatter_global(self._initial_arrays())

    # -- what Simulation reads ---------------------------------------------------------------------------------
    # the local solver's clock, timer, PPE, lattice constants and tank motion (the same on every rank)
    _LOCAL = ("t", "step_count", "timer", "ppe", "n0", "lat_lap", "motion", "x0")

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
        vmax, amax, rel = self.comm.allreduce(np.array([info.max_speed, loc.last_amax, loc.last_rel_speed]), "max")
        loc.last_vmax, loc.last_amax, loc.last_rel_speed = float(vmax), float(amax), float(rel)
        info.max_speed, info.courant = float(vmax), float(vmax) * dt / self.case.l0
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
        self.halo_rows.exchange(field)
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

    def _work_hist(self, coord: np.ndarray, kind: np.ndarray) -> np.ndarray:
        """The step's work per cell column: each particle weighted by the neighbour loops it runs (WORK)."""
        ok = np.isfinite(coord)
        c = np.floor((coord[ok] - self.dec.origin) / self.dec.h).astype(np.int64)
        c = np.clip(c, 0, self.dec.ncell - 1)
        w = WORK[np.asarray(kind)[ok]]
        return np.bincount(c, weights=w, minlength=self.dec.ncell).astype(np.float64)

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
        mine = np.nonzero(self.owned)[0]
        x = a["x"][mine, self.axis].astype(np.float64)
        active = a["active"][mine].astype(bool)
        kind = a["kind"][mine]
        if (self.size > 1 and self.balance_every > 0 and self.local.step_count % self.balance_every == 0
                and self.dec.imbalance(self.owned_counts) > self.balance_threshold):
            hist = self.comm.allreduce(self._work_hist(x[active], kind[active]))
            self.dec.cells = self.dec.balance(hist)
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
        fluid into the slots (owned first, each group by global id), walls and ghosts at their fixed slots."""
        gids = np.asarray(ids if gids is None else gids, np.int64)
        fl = gids < self.nf
        f_idx = np.nonzero(fl)[0]
        order = np.lexsort((gids[f_idx], ~owned[f_idx]))     # owned first, then by global id
        f_idx = f_idx[order]
        self._agree(None if len(f_idx) <= self.cap_f else
                    f"rank {self.rank}: its zone holds {len(f_idx)} fluid particles, more than its {self.cap_f} "
                    "slots; run on fewer ranks (or this flow gathers in one slab)")
        w_idx = np.nonzero(~fl)[0]
        slot = np.empty(len(gids), np.int64)
        slot[f_idx] = np.arange(len(f_idx))
        slot[w_idx] = self.cap_f + gids[w_idx] - self.nf
        if not hasattr(self, "_blank"):       # shapes and dtypes of the local fields (slots nobody fills stay 0:
            self._blank = {name: np.zeros_like(f.to_numpy()) for name, f, _ in self._fields()}   # inactive)
        for name, f, _ in self._fields():
            if name == "kind":                 # the local kinds never change
                continue
            arr = self._blank[name].copy()
            arr[slot] = rec[name]
            f.from_numpy(arr)
        self.gid[:self.cap_f] = -1
        self.gid[slot] = gids
        self.owned[:] = False
        self.owned[slot] = owned
        self.local.state.owned.from_numpy(self.owned.astype(np.int32))
        # the CG's halo rows: ask each owner for the rows of its particles this rank holds
        act = np.zeros(self.n_local, bool)
        act[slot] = rec["active"].astype(bool)
        xs = np.zeros(self.n_local)
        xs[slot] = rec["x"][:, self.axis]
        halo = np.nonzero(act & ~self.owned & (np.arange(self.n_local) < self.rows_local))[0]
        h_owner = self.dec.owner(xs[halo])
        self.recv_rows = []
        asks = []
        for s in range(self.size):
            ix = halo[h_owner == s]
            ix = ix[np.argsort(self.gid[ix], kind="stable")]
            self.recv_rows.append(ix)
            asks.append(self.gid[ix])
        wanted = self.comm.alltoall(asks)
        own_rows = np.nonzero(self.owned & (np.arange(self.n_local) < self.rows_local))[0]
        og = self.gid[own_rows]
        srt = np.argsort(og)
        self.send_rows, bad = [], None
        for r, want in enumerate(wanted):
            pos = np.searchsorted(og[srt], want)
            if len(want) and (np.any(pos >= len(og)) or np.any(og[srt][np.minimum(pos, len(og) - 1)] != want)):
                bad = f"rank {self.rank}: rank {r} asked for rows it does not own (halo plan)"
                pos = np.zeros(0, np.int64)
            self.send_rows.append(own_rows[srt[pos]] if len(pos) else np.zeros(0, np.int64))
        self._agree(bad)
        self.halo_rows.set_plan(self.send_rows, self.recv_rows)
        # global counts: the excluded particles, the ranks' loads
        own_work = float(np.sum(WORK[self.local.state.kind_np[self.owned & act]]))
        n_excl = int(np.count_nonzero(self.owned & ~act))
        n_own_f = int(np.count_nonzero(owned[f_idx]))
        loads = self.comm.allgather((own_work, n_excl, len(f_idx), n_own_f))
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

    def _agree(self, error: str | None):
        """Every rank learns whether any rank met ``error``; then all raise the first one (no rank is left waiting
        in a collective the failing one never reaches)."""
        errs = self.comm.allgather(error)
        first = next((e for e in errs if e), None)
        if first is not None:
            raise SimulationError(first)

    # -- gathered outputs ------------------------------------------------------------------------------------------
    def gather_arrays(self, names=None) -> dict | None:
        """Whole-scene arrays of the owned particles of every rank, in global order, on rank 0 (None elsewhere)."""
        mine = np.nonzero(self.owned)[0]
        fields = [(n, f) for n, f, _ in self._fields() if names is None or n in names]
        part = {"gid": self.gid[mine]}
        for n, f in fields:
            part[n] = f.to_numpy()[mine]
        parts = self.comm.gather(part, root=0)
        if self.rank != 0:
            return None
        out = {}
        for n, _ in fields:
            first = parts[0][n]
            out[n] = np.zeros((self.N,) + first.shape[1:], first.dtype)
            for p in parts:
                out[n][p["gid"]] = p[n]
        return out

    def output_arrays(self) -> dict | None:
        a = self.gather_arrays(("x", "v", "p", "n", "surface", "active"))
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
                "fluid_slots_per_rank": self.cap_f, "fluid_total": self.nf, "zone_fluid_max": self.zone_fluid_max,
                "zone_fluid_min": self.zone_fluid_min,
                "owned_fluid_at_start": self.owned_fluid_first, "imbalance_max": self.imbalance_max,
                "imbalance_mean": self.imbalance_sum / max(self.refreshes, 1), "layouts": self.refreshes, "rebalances": self.rebalances,
                "cuts": [float(c) for c in self.dec.cuts[1:-1]], "exchange_s": dict(self.exchange_s)}
