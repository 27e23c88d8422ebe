"""The MPS time step: the eight steps of the seed paper's section III, one ``ti.kernel`` (or kernel group) each.

    1. neighbour search        grid.build at x^n                                   (grid.py)
                               (every sort_every steps the fluid is renumbered in cell order, sort_fluid)
    2. explicit forces         a_i = nu <lap u>_i + g                               eq. (6)
    3. temporary velocity      u* = u^n + dt a,  x* = x^n + dt u*    (then the grid is rebuilt at x*, and the
                               collision model of Koshizuka et al. 1998 separates approaching close pairs)
    4. particle number density n*_i = sum_j W(r*_ij)                                eq. (9)
    5. free-surface detection  n* < beta_low n0, or n* < beta n0 and |F| > alpha |F|0   eq. (10)-(12)
    6. pressure Poisson eq.    mixed source, wall particles solved, ghosts interpolated  eq. (8)   (pressure.py)
    7. pressure gradient       g_i = -1/rho <grad p>_i                    eq. (4) or its p^ forms (gradient.py)
    8. final update            u^{n+1} = u* + dt g,  x^{n+1} = x* + dt^2 g

Only fluid particles move; wall and ghost particles are fixed.  The solver owns Taichi fields and kernels only: it
never imports output, plotting or rendering, and it never calls ``ti.init``.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .arch import check_running
from .config import Case, inclined_mesh_boxes, near_inclined_faces
from .geometry import FLUID, GHOST, WALL, build_particles
from .gradient import GRADIENTS
from .laplacian import LAPLACIANS
from .grid import NeighbourGrid
from .lattice import lattice_constants
from .operators import Operators
from .pressure import PressureSolver, SolveStats
from .reduce import PartialMax, decode_max_host, max_nonneg
from .state import ParticleState
from .timing import PhaseTimer

FORCE_COURANT = 0.1         # choose_dt's force bounds: a dt^2 <= 0.1 l0, whatever the velocity Courant target
GAMMA_REF_COURANT = 0.1     # numerics.gamma_scaling = "time": gamma holds at this Courant number's step


from .errors import SimulationError  # noqa: E402,F401  (re-exported)


@dataclass
class StepInfo:
    dt: float
    cg: SolveStats
    max_speed: float
    courant: float
    excluded_new: int
    rejected: int = 0       # attempts of this step rejected before this one (taichi_mps/rejection.py)


def solid_staircase(case, x_solid):
    """Solid particles (at ``x_solid``, ids n_fluid..N-1) within the wall and ghost band of an inclined mesh
    triangle: their lattice normal is a staircase's, not the wall's (numerics.wall_divergence = "normal" takes eq. 5
    for them).  None without inclined mesh triangles (a case without meshes never imports the mesh module)."""
    boxes = inclined_mesh_boxes(case) if case.dim == 3 else ((),)
    if not len(boxes[0]):
        return None
    reach = (case.ghost_layers + 1.5) * case.l0
    return near_inclined_faces(x_solid, boxes, reach)


@ti.data_oriented
class MPSSolver:
    def __init__(self, case: Case, particles=None, gpu_path: bool | None = None, dist=None):
        """``gpu_path``: None (the default) takes the GPU or CPU settings (parallel CG with per-warp partial sums and
        a residual check every 8 iterations, or the serial small-scene CG) from the arch Taichi runs on; True/False
        forces them (tests run the GPU path on the CPU).  Taichi must run with the case's precision (ArchError).

        ``dist``: the rank's side of a multi-rank run (taichi_mps/parallel/rank.py), which builds this solver over its
        zone's particles; then the state has an ``owned`` mask, the CG is the parallel one (a multigrid
        preconditioner acts on the rank's own rows), and the fluid is never renumbered here (the rank lays out its
        particles itself)."""
        self.dist = dist
        self.case = case
        self.arch = check_running(case.precision)
        arch_is_gpu = (self.arch == "cuda") if gpu_path is None else bool(gpu_path)
        self.particles = particles if particles is not None else build_particles(case)
        self.dim = case.dim
        self.real = ti.f64 if case.precision == "f64" else ti.f32
        l0 = case.l0
        self.re_pnd = case.re_pnd * l0
        self.re_lap = case.re_lap * l0
        self.lat_pnd = lattice_constants(self.dim, l0, self.re_pnd)
        self.lat_lap = lattice_constants(self.dim, l0, self.re_lap)
        self.n0 = self.lat_pnd.n0
        self.f0 = self.lat_pnd.f0
        self.extrapolate_surface = case.surface_pressure == "extrapolated"
        self.state = ParticleState(self.particles, self.real,
                                   surface_acceleration=self.extrapolate_surface, owned=dist is not None)
        self.N = self.state.N
        self.n_fluid = int(np.sum(self.particles.kind == FLUID))   # fluid particles are ids 0 .. n_fluid - 1
        # the scene's lower corner: a rank's local grid covers only its zone's box (taichi_mps/parallel/rank.py), and
        # a probe that measures from the corner must not depend on the rank
        self.origin = np.asarray(dist.origin if dist is not None else self.particles.domain_lo, float)
        # small scenes on the CPU: the CG in one serial kernel, the grid build and the multigrid's setup in one
        # serial task each (launch-bound there: docs/performance.md)
        serial_cg = (not arch_is_gpu) and self.N <= case.cg_serial_below and dist is None
        self.grid = NeighbourGrid(self.dim, self.N, self.particles.domain_lo, self.particles.domain_hi,
                                  max(self.re_pnd, self.re_lap), self.real, serial=serial_cg,
                                  subdiv=case.grid_subdivision or (1 if arch_is_gpu else 2),
                                  branch_cut=case.traversal_cut == "branch" or (case.traversal_cut == "auto"
                                                                               and arch_is_gpu))
        # steps 4-7's neighbours: per-particle lists built at x* (the CPU on one process: neighbour_list.py), or the
        # grid's cells
        self.nlist = None
        if dist is None and (case.neighbour_list == "on" or (case.neighbour_list == "auto" and not arch_is_gpu)):
            from .neighbour_list import NeighbourList, lattice_count
            reach = max(case.re_pnd, case.re_lap)
            self.nlist = NeighbourList(self.grid, self.state.x, self.state.active, self.N, reach * l0,
                                       lattice_count(self.dim, reach), case.neighbour_capacity)
        self.nbrs = self.nlist if self.nlist is not None else self.grid
        self.ops = Operators(self.state, self.re_pnd, self.re_lap, self.n0, self.lat_lap.n0, self.lat_lap.lambda0,
                             case.clamp_negative_pressure)
        self.gradient = GRADIENTS[case.gradient](self.ops)      # step 7's model (taichi_mps/gradient.py)
        slots = int(math.ceil(case.neighbour_capacity * self.lat_lap.neighbours))
        self.matrix_precision = case.matrix_precision     # auto: f16 weights for an f32 run on a GPU (config.py)
        if self.matrix_precision == "auto":
            self.matrix_precision = "f16" if arch_is_gpu and case.precision == "f32" else "real"
        check = case.cg_check_every or (0 if arch_is_gpu else 1)     # auto: adaptive batches on a GPU (pressure.py)
        # auto: the additive form on the serial small-scene path, the V-cycle elsewhere (docs/study.md); across
        # ranks the multigrid is a block preconditioner, one block per rank (precond/multigrid.py)
        pc = case.preconditioner if case.preconditioner != "auto" else ("additive" if serial_cg else "multigrid")
        self.motion = case.motion
        self.frame = None                 # the moving tank's frame (taichi_mps/tank.py): only with [motion]
        self.motion_on = self.motion is not None
        if self.motion is not None:
            from .tank import TankFrame
            self.frame = TankFrame(self.dim, self.real, self.motion.rotates)
        self.ppe = PressureSolver(self.state, self.grid, self.ops, case.density, case.gravity, case.gamma,
                                  case.compressibility, slots, self.lat_lap.neighbours, case.cg_tol,
                                  case.cg_max_iter, check,
                                  frame=self.frame,
                                  serial=serial_cg,
                                  matrix_precision=self.matrix_precision, deficit_cap=case.pnd_deficit_cap,
                                  block_partials=arch_is_gpu,
                                  row_major=case.matrix_layout == "row",
                                  release_passes=case.release_passes if case.negative_pressure == "release" else 0,
                                  preconditioner=pc,
                                  preconditioner_options={"omega": case.mg_omega, "correction": case.mg_correction,
                                                          "tail_slots": case.mg_tail_slots}
                                  if pc in ("multigrid", "additive") else None,
                                  wall_rows=case.wall_rows, wall_divergence=case.wall_divergence,
                                  n_fluid=self.n_fluid,
                                  staircase=(None if case.wall_divergence != "normal" else
                                             dist.local_staircase() if dist is not None else
                                             solid_staircase(case, self.particles.x[self.n_fluid:])),
                                  dist=dist, floor=case.cg_floor,
                                  laplacian=LAPLACIANS[case.laplacian](self.dim, l0, self.re_lap))
        self.ppe.defer_checks = True        # step() reads max_row and the unknown count with its packed status
        self.ppe.nbrs = self.nbrs           # the rows' and the ghosts' neighbours (the multigrid keeps the grid)
        self.rejection = None                # numerics.reject_courant > 0: steps taken again (taichi_mps/rejection.py)
        if case.reject_courant > 0:
            from .rejection import StepRejection
            self.rejection = StepRejection(self.state, self.n_fluid, case.reject_courant, case.courant)
        self.shifting = None
        if case.shifting != "none":          # only a case that asks for shifting allocates or compiles it
            from .shifting import SHIFTINGS
            self.shifting = SHIFTINGS[case.shifting](self.state, self.grid, self.re_pnd, l0,
                                                     case.shifting_coefficient, self.n_fluid, self.n0,
                                                     case.beta_surface)
        self.last_vmax = 0.0
        self.last_rel_speed = 0.0        # max |u - u_tank| of the last step (the shifting's distance scale)
        self.last_amax = 0.0             # max |a_p + g| of the last step (choose_dt's force bound)
        if case.gamma_scaling == "time":     # gamma is the paper's at Courant 0.1; other steps keep gamma / dt
            self.ppe.gamma_dt_ref = GAMMA_REF_COURANT * case.l0 / case.u_ref
        g = [0.0] * self.dim
        g[-1] = -case.gravity
        self.g_vec = ti.Vector(g, dt=self.real)
        self.nu = case.viscosity
        self.inv_rho = 1.0 / case.density
        # explicit-viscosity limit: forward Euler on eq. (6) is stable for dt <= lambda / (2 D nu); keep half of it
        self.dt_visc = self.lat_lap.lambda0 / (4 * self.dim * self.nu) if self.nu > 0 else math.inf
        self.dt_max = min(case.dt_max, self.dt_visc)
        self.max_speed_ref = 50.0 * case.u_ref  # runaway-velocity guard
        self.r_coll = case.collision_distance * l0
        self.restitution = case.restitution
        self.t = 0.0
        self.step_count = 0
        self.timer = PhaseTimer()
        self._reduce = ti.field(ti.i32, shape=())   # the max speed's f32 bits (_max_speed)
        self._reduce_acc = ti.field(ti.i32, shape=())   # max |a| as f32 bits (the force bound of choose_dt)
        self._reduce_rel = ti.field(ti.i32, shape=())   # max |u - u_tank| as f32 bits (the shifting's scale)
        # on a GPU the three maxima go through per-warp partial maxima (reduce.PartialMax): one address for every
        # particle serialises there
        self._pmax = PartialMax(self.N, slots=3) if arch_is_gpu else None
        self._partial_max = self._pmax is not None       # for ti.static
        self._status = ti.field(ti.i32, shape=len(self.STATUS))
        self._sort_buf = ti.field(self.real, shape=max(self.n_fluid, 1))   # sort_fluid's gather buffer
        self.x0 = None
        if self.motion is not None:  # reference positions of the solid particles (only a moving tank has them)
            self.x0 = ti.Vector.field(self.dim, self.real, shape=self.N)
            self.x0.copy_from(self.state.x)

    # -- 0. prescribed tank motion ------------------------------------------------------------------------------------
    @ti.kernel
    def move_tank(self, R: ti.types.matrix(3, 3, float), c: ti.types.vector(3, float),
                  d: ti.types.vector(3, float)):
        """Wall and ghost particles at c + d + R (x0 - c), with the tank's velocity there (rigid motion)."""
        for i in self.state.x:
            if self.state.kind[i] != FLUID:
                X = self.frame.embed(self.x0[i])
                x = self.frame.project(c + d + R @ (X - c))
                self.state.x[i] = x
                self.state.v[i] = self.frame.velocity_at(x)

    # -- 1b. renumbering the fluid in cell order ---------------------------------------------------------------------
    def sort_fluid(self, force: bool = False) -> bool:
        """Renumber the fluid particles in the order of their grid cells (``numerics.sort_every``), so that the
        particles one cell holds, and hence every neighbour sum and CG row, read memory that lies together.

        Uses the cells of the last ``grid.build``, which must be rebuilt afterwards.  Only the fluid moves: its
        particles stay ids 0 .. n_fluid - 1 (walls and ghosts keep their ids, so the fluid-wall-ghost order and the
        PPE's rows hold), excluded ones go last.  The sort is stable (ties keep their order), so the new order is
        the same on every arch and thread count.  Every particle field moves, the pressure (the CG's warm start)
        included.  Returns False when the fluid was already in order (then nothing moves, unless ``force``)."""
        nf = self.n_fluid
        if nf < 2:
            return False
        # the permutation, computed on the device into the grid's particle list (rebuilt next); each component
        # goes through the solver's own gather buffer
        if self.grid.fluid_order(nf) == 0 and not force:
            return False
        self._gather_all(nf)
        return True

    def _sort_plan(self) -> list:
        """(field, component) of every per-particle field that a renumbering moves (component -1: a scalar field);
        the fluid's kind stays fluid."""
        return [(f, a) for name, f, components in self.state.per_particle_fields() if name != "kind"
                for a in (range(components) if components > 1 else [-1])]

    @ti.kernel
    def _gather_all(self, nf: ti.i32):
        """f[i] = f[perm[i]] for i < nf, for every field and component of ``_sort_plan``, through the one gather
        buffer, in one launch.  One kernel, compiled once: with a kernel per field and component (17 in the 3-D
        default run) the first sort that moved a particle (step 101) took 5.9 s of that 88-s run on the 2-core CPU,
        1.8 s with Taichi's offline cache; with this one, 2.0 s and 1.6 s (summary.json step_time_ms)."""
        for f, a in ti.static(self._sort_plan()):
            for i in range(nf):
                j = self.grid.cell_particles[i]
                if ti.static(a >= 0):
                    self._sort_buf[i] = ti.cast(f[j][a], self.real)
                else:
                    self._sort_buf[i] = ti.cast(f[j], self.real)
            for i in range(nf):
                if ti.static(a >= 0):
                    f[i][a] = ti.cast(self._sort_buf[i], f.dtype)
                else:
                    f[i] = ti.cast(self._sort_buf[i], f.dtype)

    # -- 2. explicit forces ----------------------------------------------------------------------------------------
    @ti.kernel
    def explicit_forces(self):
        """a_i = nu * 2D/(n0 lambda) sum_j (u_j - u_i) W(r_ij; re_lap) + g  for fluid particles, eq. (6)."""
        for i in self.state.x:
            if self.state.kind[i] == FLUID and self.state.active[i]:
                a = self.g_vec
                if ti.static(self.nu > 0):
                    lap = self.grid.for_each_neighbour(i, self.state.x, self.ops.lap_v_term,
                                                       ti.Vector.zero(self.real, self.dim))
                    a += self.nu * self.ops.c_lap * lap
                self.state.acc[i] = a

    # -- 3. temporary velocity and position ------------------------------------------------------------------------
    @ti.kernel
    def temporary_velocity(self, dt: float):
        """u* = u^n + dt a,  x* = x^n + dt u*."""
        for i in self.state.x:
            if self.state.kind[i] == FLUID and self.state.active[i]:
                v = self.state.v[i] + dt * self.state.acc[i]
                self.state.v[i] = v
                self.state.x[i] += dt * v

    # the builds of a step, by the phase id they report a non-finite position with
    PHASE_NAMES = ("the update (step 8) of the previous step", "explicit forces / temporary velocity (steps 2-3)",
                   "the collision pass (step 3)", "the mid-step halo exchange (after step 5, across ranks)")

    def predict(self, dt: float):
        """Step 3: u*, x*, the grid at x*, then the collision pass, which moves particles again: the grid is rebuilt
        after it, so that steps 4-7 find every neighbour of the positions they use.  What the builds exclude is
        read at the end of the step (``grid.step_new``).  Four launches, the builds those of step 1: one kernel
        with the two builds inlined (2026-12-22) saved three launches a step (about 0.3 ms on a 2-core CPU, 20 us on
        a card) but compiled the build twice more, 1-2.5 s of every run's first step (docs/performance.md)."""
        self.temporary_velocity(dt)
        self.grid.build(self.state.x, self.state.active, phase=1)
        if self.r_coll > 0:
            self._collision(dt)
            self.grid.build(self.state.x, self.state.active, phase=2)

    # -- 3b. collision (Koshizuka et al. 1998) ------------------------------------------------------------------------
    @ti.func
    def _collision_term(self, i, j, xij, r):
        """Velocity change of i from an approaching neighbour closer than the collision distance: an inelastic
        impulse along the line of centres (restitution e), the whole impulse if j is a wall or ghost (fixed)."""
        dv = ti.Vector.zero(self.real, self.dim)
        if r < self.r_coll and r > 1e-9 * self.r_coll:
            nrm = xij / r
            rel = (self.state.v[j] - self.state.v[i]).dot(nrm)
            if rel < 0:
                share = 0.5
                if self.state.kind[j] != FLUID:
                    share = 1.0
                dv = share * (1.0 + self.restitution) * rel * nrm
        return dv

    @ti.kernel
    def _collision(self, dt: float):
        """Jacobi-parallel collision pass on u*: each fluid particle takes its share of every pair impulse, then
        moves by dt times its velocity change (in ``predict``; none when numerics.collision_distance = 0)."""
        for i in self.state.x:
            if self.state.kind[i] == FLUID and self.state.active[i]:
                self.state.acc[i] = self.grid.sum_within(i, self.state.x, self._collision_term,
                                                         ti.Vector.zero(self.real, self.dim), self.r_coll)
        for i in self.state.x:
            if self.state.kind[i] == FLUID and self.state.active[i]:
                dv = self.state.acc[i]
                self.state.v[i] += dv
                self.state.x[i] += dt * dv

    # -- 4. particle number density -----------------------------------------------------------------------------------
    def pnd(self):
        """n*_i = sum_{j != i} W(r_ij; re_pnd), eq. (9), for fluid and wall particles (on the neighbour lists of
        these positions, built first when the grid was built since)."""
        self.nbrs.ensure()
        self._pnd()

    @ti.kernel
    def _pnd(self):
        for i in self.state.x:
            if self.state.kind[i] != GHOST and self.state.active[i]:
                self.state.n[i] = self.nbrs.for_each_neighbour(i, self.state.x, self.ops.pnd_term, 0.0)

    # -- 5. free-surface detection ------------------------------------------------------------------------------------
    def detect_surface(self, beta_low: float, beta: float, alpha_f0: float):
        """Step 5 (``_detect_surface``)."""
        self.nbrs.ensure()
        self._detect_surface(beta_low, beta, alpha_f0)

    @ti.kernel
    def _detect_surface(self, beta_low: float, beta: float, alpha_f0: float):
        """Surface if n* < beta_low n0, or if n* < beta n0 and |F| > alpha |F|0 with F of eq. (10).

        Sets the PPE unknown mask: fluid and wall particles that are not surface."""
        for i in self.state.x:
            s = 0
            unknown = 0
            ps = 0.0
            if self.state.kind[i] != GHOST and self.state.active[i]:
                ni = self.state.n[i]
                F = ti.Vector.zero(self.real, self.dim)
                # F is needed to confirm a candidate (beta_low n0 <= n* < beta n0) and, for the extrapolated surface
                # pressure, as the normal of every surface particle
                if ni < beta * self.ops.n0 and (ti.static(self.extrapolate_surface) or ni >= beta_low * self.ops.n0):
                    F = self.ops.c_grad * self.nbrs.for_each_neighbour(i, self.state.x, self.ops.asym_term,
                                                                       ti.Vector.zero(self.real, self.dim))
                if ni < beta_low * self.ops.n0:
                    s = 1
                elif ni < beta * self.ops.n0 and F.norm() > alpha_f0:
                    s = 1
                unknown = 1 - s
                if ti.static(self.extrapolate_surface):
                    # Dirichlet value half a spacing inside the free surface: p_s = rho (l0/2) a_p . n, with n = F/|F|
                    # the outward normal and a_p = -grad p / rho of the last step (rho g l0/2 at rest, 0 in free fall)
                    fn = F.norm()
                    if s == 1 and self.state.kind[i] == FLUID and fn > 0:
                        ps = ti.max(0.0, self.case.density * 0.5 * self.case.l0 * self.state.ap[i].dot(F / fn))
            self.state.surface[i] = s
            if i < self.ppe.rows:  # the PPE's rows are the fluid and wall particles (ghosts come after them)
                self.ppe.unknown[i] = unknown
            if unknown == 0 and self.state.kind[i] != GHOST:
                self.state.p[i] = ps  # Dirichlet value of surface (and excluded) particles

    # -- 7. pressure gradient -------------------------------------------------------------------------------------------
    def pressure_gradient(self):
        """acc_i = -1/rho * D/n0 * the gradient model's sum (taichi_mps/gradient.py: eq. (4), its p^ form or eq. (4)'s
        pair measured from p^_i), for fluid particles.  A model with a floor (eq. (4)'s lowest acting pressure)
        finds it in the same launch on one process; across ranks the ranks' floors are reduced between its loop and
        the gradient's."""
        self.nbrs.ensure()
        if self.dist is not None and self.gradient.has_floor:
            self._pressure_floor()
            self.gradient.reduce_floor(self.dist.comm)
            self._pressure_gradient(0)
        else:
            self._pressure_gradient(1)

    @ti.func
    def _find_floor(self, owned_only: ti.template()):
        """The floor takes the acting pressures of the fluid particles: every one on one process; across ranks
        (``owned_only``) a rank's own, the floor then reduced over the ranks.  Top-level loops."""
        self.gradient.reset_floor()
        for i in self.state.x:
            mine = 1
            if ti.static(owned_only):
                mine = self.state.owned[i]
            if self.state.kind[i] == FLUID and self.state.active[i] and mine:
                self.gradient.note_floor(i)

    @ti.kernel
    def _pressure_floor(self):
        self._find_floor(1)

    @ti.kernel
    def _pressure_gradient(self, floor: ti.template()):
        if ti.static(self.gradient.has_floor):
            if ti.static(floor):
                self._find_floor(0)
            self.gradient.finish_floor()
        for i in self.state.x:
            if self.state.kind[i] == FLUID and self.state.active[i]:
                gp = self.gradient.grad(i, self.nbrs)
                a = -self.inv_rho * self.ops.c_grad * gp
                self.state.acc[i] = a
                if ti.static(self.extrapolate_surface):
                    self.state.ap[i] = a

    # -- 8. update ----------------------------------------------------------------------------------------------------
    @ti.kernel
    def _finish(self, dt: float) -> ti.types.vector(9, ti.i32):
        """Step 8, the step's maxima and its packed status in one launch (three before: on a 2-core CPU a launch
        costs 65-85 us and Taichi's Python side as much again, docs/performance.md)."""
        self._update_rows(dt)
        self._max_speed_rows()
        return self._pack_rows()

    @ti.func
    def _update_rows(self, dt):
        """u^{n+1} = u* + dt acc,  x^{n+1} = x* + dt^2 acc."""
        for i in self.state.x:
            if self.state.kind[i] == FLUID and self.state.active[i]:
                a = self.state.acc[i]
                self.state.v[i] += dt * a
                self.state.x[i] += dt * dt * a

    # -- reductions ----------------------------------------------------------------------------------------------------
    @ti.func
    def _keep_max(self, target: ti.template(), slot: ti.template(), i, v):
        """target (f32 bits, reduce.max_nonneg) = max(target, v) for v >= 0; a non-finite (or f32-overflowing) v
        counts as 3e38.  An integer max over the f32 bits: an f64 max into one address serialises on a GPU.  On the
        GPU path particle i's value goes to partial max ``slot`` instead (folded into target by the kernel)."""
        v32 = ti.cast(3.0e38, ti.f32)
        if v < 3.0e38:          # false for NaN and inf
            v32 = ti.cast(v, ti.f32)
        if ti.static(self._partial_max):
            self._pmax.add(slot, i, v32)
        else:
            max_nonneg(target, v32)

    @ti.kernel
    def _max_speed_kernel(self):
        self._max_speed_rows()

    @ti.func
    def _max_speed_rows(self):
        """max |u| into ``_reduce``, max |u - u_tank| into ``_reduce_rel`` and max |a_p + g| (the pressure
        acceleration of step 7 and gravity) into ``_reduce_acc``, over the active fluid (0 if none), as f32 bits read
        with the step's packed status.  Top-level loops."""
        for t0 in range(1):
            self._reduce[None] = 0
            self._reduce_acc[None] = 0
            self._reduce_rel[None] = 0
        for i in self.state.v:
            mine = 1
            if ti.static(self.state.has_owned):     # a halo copy: its owner counts it
                mine = self.state.owned[i]
            if self.state.kind[i] == FLUID and self.state.active[i] and mine:
                s = self.state.v[i].norm()
                du = self.state.v[i]
                if ti.static(self.motion_on):     # relative to the tank where the fluid is
                    du -= self.frame.velocity_at(self.state.x[i])
                self._keep_max(self._reduce_rel, 0, i, du.norm())
                self._keep_max(self._reduce, 1, i, s)
                self._keep_max(self._reduce_acc, 2, i, (self.state.acc[i] + self.g_vec).norm())
        if ti.static(self._partial_max):
            self._pmax.fold(0, self._reduce_rel)
            self._pmax.fold(1, self._reduce)
            self._pmax.fold(2, self._reduce_acc)

    def max_speed(self) -> float:
        """max |u| over the active fluid now (0 if none; nan for a non-finite velocity): one read of the device."""
        self._max_speed_kernel()
        v = decode_max_host(int(self._reduce[None]))[0]
        return v if v < 3.0e38 else math.nan

    # -- the step -------------------------------------------------------------------------------------------------------
    def choose_dt(self, vmax: float) -> float:
        """dt = min(dt_max, C l0 / max|u|, sqrt(F l0 / g), sqrt(F l0 / max|a|)) when adaptive, with C the case's
        Courant number and F = FORCE_COURANT: the gravity bound keeps the step's fall within F l0 / 2 even from rest,
        and the force bound (max|a| = the largest |pressure acceleration + g| of the last step, as SPH's force
        condition) does the same for what the pressure adds."""
        dt = self.dt_max
        if self.case.adaptive_dt:
            c, l0 = self.case.courant, self.case.l0
            if vmax > 0:
                dt = min(dt, c * l0 / vmax)
            # the force bounds hold the step's displacement from an acceleration to FORCE_COURANT l0 / 2
            if self.case.gravity > 0:
                dt = min(dt, math.sqrt(FORCE_COURANT * l0 / self.case.gravity))
            if self.last_amax > 0:
                dt = min(dt, math.sqrt(FORCE_COURANT * l0 / self.last_amax))
        return dt

    @property
    def steps_rejected(self) -> int:
        """Steps taken again with a shorter dt so far (taichi_mps/rejection.py)."""
        return self.rejection.rejected if self.rejection is not None else 0

    def step(self, dt: float) -> StepInfo:
        """Advance by ``dt`` through the paper's eight steps; raises SimulationError on NaN or a blown limit.  With
        ``numerics.reject_courant`` a step whose Courant number after the update exceeds it is taken again from its
        start with a shorter dt (taichi_mps/rejection.py): the returned StepInfo's dt is the one taken."""
        retries = 0
        while True:
            info = self._attempt(dt, retries)
            if isinstance(info, StepInfo):
                info.rejected = retries
                return info
            dt = self.rejection.retry_dt(dt, info)
            retries += 1
            self.rejection.rejected += 1

    def _attempt(self, dt: float, retries: int):
        """One attempt at a step of ``dt`` (``step``): its StepInfo, or, where the step was rejected and the fluid
        restored, the Courant number that rejected it."""
        c, tm = self.case, self.timer
        tm.start()
        if self.motion is not None:
            t1 = self.t + dt  # walls take their end-of-step position and velocity for the whole step
            pose = self.motion.pose(t1)
            self.frame.set(pose)
            self.move_tank(ti.Matrix(pose.R.tolist()), pose.center.tolist(), pose.d.tolist())
        self.grid.build(self.state.x, self.state.active, phase=0, reset=True)             # 1
        if (retries == 0 and c.sort_every and self.dist is None and self.step_count % c.sort_every == 0
                and self.sort_fluid()):      # (a retry starts from the sorted, saved fluid)
            self.grid.build(self.state.x, self.state.active, phase=0)
        if self.rejection is not None and retries == 0:
            self.rejection.save()            # the fluid at the start of the step, for a retry
        if self.shifting is not None:        # 1c. particle shifting at x^n, on this grid (moves by << re)
            self.shifting.shift(self.last_rel_speed * dt)     # Galilean: the speed relative to the tank
        tm.lap("neighbour_search")
        self.explicit_forces()                                                            # 2
        tm.lap("explicit_forces")
        self.predict(dt)                                                                  # 3
        tm.lap("temporary_velocity")
        self.pnd()                                                                        # 4 (the lists of x*)
        tm.lap("pnd")
        self.detect_surface(c.beta_low, c.beta_surface, c.alpha_surface * self.f0)        # 5
        if self.dist is not None:          # across ranks: the halo's values from their owners, and the grid again
            self.dist.exchange_halo()
            self.grid.build(self.state.x, self.state.active, phase=3)
        tm.lap("surface_detection")
        stats = self.ppe.solve(dt, timer=tm)                                              # 6
        tm.lap("ppe_solve")
        self.pressure_gradient()                                                          # 7
        tm.lap("pressure_gradient")
        st = self._read_status(self._finish(dt))                                          # 8
        # (the step's one read, besides the CG's residual checks: its status is the kernel's return value)
        tm.lap("update")
        if st["nonfinite_phase"] >= 0:
            self._raise_nonfinite(st["nonfinite_id"], self.PHASE_NAMES[st["nonfinite_phase"]])
        if st["max_row"] > self.ppe.K:
            raise self.ppe.overflow(st["max_row"])
        if st["pc_short"] > 0:               # this step's cycle left some cells out: more slots for the next
            self.ppe.pc.regrow()
        stats.max_row, stats.unknowns = st["max_row"], st["n_unknown"]
        excluded = st["step_new"]
        vmax = st["max_speed"] if st["max_speed"] < 3.0e38 else math.nan
        if self.rejection is not None:
            after = vmax * dt / c.l0 if math.isfinite(stats.residual) else math.nan
            gone = excluded
            if self.dist is not None:        # every rank decides on the scene's largest Courant number
                a = after if math.isfinite(after) else math.inf
                after, gone = (float(v) for v in self.dist.comm.allreduce(np.array([a, float(excluded)]), "max"))
            if self.rejection.rejects(after, gone, retries):
                self.rejection.restore()
                return after if math.isfinite(after) else 2.0 * self.rejection.threshold
        self.last_vmax = vmax if math.isfinite(vmax) else 0.0
        rel = st["max_rel_speed"]
        self.last_rel_speed = rel if 0 <= rel < 3.0e38 else 0.0
        self.last_amax = st["max_acc"] if 0 < st["max_acc"] < 3.0e38 else 0.0
        self.t += dt
        self.step_count += 1
        courant = vmax * dt / c.l0
        if not math.isfinite(stats.residual):
            raise SimulationError(f"non-finite pressure in the PPE solve (step 6) at step {self.step_count} "
                                  f"(t = {self.t:.6g} s); reduce numerics.dt or check the case")
        if not math.isfinite(vmax):
            bad = np.nonzero(~np.all(np.isfinite(self.state.v.to_numpy()), axis=1))[0]
            raise SimulationError(f"non-finite velocity of particle {int(bad[0]) if len(bad) else -1} after the "
                                  f"pressure gradient and update (steps 7-8) at step {self.step_count} "
                                  f"(t = {self.t:.6g} s); reduce numerics.dt or check the case")
        if vmax > self.max_speed_ref:
            raise SimulationError(f"runaway velocity {vmax:.3g} m/s (> 50 sqrt(2 g H) = {self.max_speed_ref:.3g}) at "
                                  f"step {self.step_count}; reduce numerics.dt")
        if courant > c.max_courant:
            raise SimulationError(f"Courant number {courant:.3g} exceeds numerics.max_courant = {c.max_courant} at "
                                  f"step {self.step_count} (dt = {dt:.3g} s, max|u| = {vmax:.3g} m/s); reduce numerics.dt "
                                  "or set numerics.adaptive_dt = true")
        if not stats.converged and c.on_cg_failure == "stop":
            raise SimulationError(f"PPE did not converge at step {self.step_count}: residual {stats.residual:.3g} after "
                                  f"{stats.iterations} iterations (numerics.cg_tol = {c.cg_tol}, cg_max_iter = "
                                  f"{c.cg_max_iter})")
        return StepInfo(dt=dt, cg=stats, max_speed=vmax, courant=courant, excluded_new=excluded)

    def _raise_nonfinite(self, i: int, phase: str):
        """A particle excluded for a non-finite position is a numerical failure, not an escape: stop and say where."""
        kind = {FLUID: "fluid", WALL: "wall", GHOST: "ghost"}[int(self.particles.kind[i])] if 0 <= i < self.N else "?"
        raise SimulationError(f"non-finite position of {kind} particle {i} after {phase}, at step "
                              f"{self.step_count + 1} (t = {self.t:.6g} s); the last good state is the last "
                              "snapshot or checkpoint; reduce numerics.dt or check the case")

    STATUS = ("step_new", "nonfinite_phase", "nonfinite_id", "max_row", "n_unknown", "max_speed_bits", "max_acc_bits",
              "max_rel_bits", "pc_short")

    @ti.func
    def _pack_rows(self):
        """The status vector (``STATUS``), also left in ``_status``, that ``_finish`` returns.  Top-level
        statements."""
        self._status[0] = self.grid.step_new[None]
        self._status[1] = self.grid.nonfinite_phase[None]
        self._status[2] = self.grid.nonfinite_id[None]
        self._status[3] = self.ppe.max_row[None]
        self._status[4] = self.ppe.n_unknown[None]
        self._status[5] = self._reduce[None]
        self._status[6] = self._reduce_acc[None]
        self._status[7] = self._reduce_rel[None]
        if ti.static(hasattr(self.ppe.pc, "short")):    # the multigrid had fewer aggregate slots than cells
            self._status[8] = self.ppe.pc.short[None]
        # returned, not read with to_numpy: that is one more launch and a host array (0.5 ms a read on a 2-core CPU)
        return ti.Vector([self._status[k] for k in ti.static(range(9))], dt=ti.i32)

    def _read_status(self, v) -> dict:
        """Everything the host needs of a step, from the one device read of its packed status ``v`` (``_finish``):
        excluded particles, a non-finite position, the fullest PPE row, the unknown count and the max speed."""
        out = {k: int(x) for k, x in zip(self.STATUS, v)}
        out["max_speed"], out["max_acc"], out["max_rel_speed"] = decode_max_host(*(int(b) for b in v[5:8]))
        return out

    # -- helpers for probes, tests and output -------------------------------------------------------------------------
    def build_grid(self):
        """Bucket the particles where they are now (before the first step, after a restore)."""
        self.grid.build(self.state.x, self.state.active)

    def counts(self) -> dict:
        k = self.particles.kind
        return {"fluid": int(np.sum(k == FLUID)), "wall": int(np.sum(k == WALL)), "ghost": int(np.sum(k == GHOST)),
                "total": int(len(k))}

    @property
    def excluded(self) -> int:
        return int(self.grid.n_excluded[None])
