"""Case files: loading, strict validation and the frozen configuration the solver is built from.

A case is a TOML file (see ``cases/*.toml``) with the tables ``[geometry]``, ``[physics]``, ``[numerics]``,
``[output]`` and a list ``[[probes]]``.  Coordinates are always written in 3-D form ``[x, y, z]`` (x along the tank,
y across it, z up); the 2-D form of a case drops y.  Tables ``[dim2]`` and ``[dim3]`` hold overrides that apply only
to that form (same structure as the top level), so one file describes both forms of a scene.

Every key is checked on load: an unknown key, a wrong type, a zero or negative size, fluid outside the tank or an
impossible radius raises :class:`CaseError` with a one-line message naming the key and what is allowed.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import sys
from dataclasses import dataclass, field, asdict
from functools import lru_cache
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

CASES_DIR = Path(__file__).resolve().parent.parent / "cases"


from .errors import CaseError  # noqa: E402,F401  (re-exported: taichi_mps.config.CaseError)


# ----------------------------------------------------------------------------------------------------------------
# Schema.  Each entry: key -> (type, default, constraint).  `None` default = required.
# Types: "float", "int", "bool", "str", "vec3" (3 floats), "vec2|3", "list", or a tuple of allowed strings.
# ----------------------------------------------------------------------------------------------------------------
_POS = "positive"
_NONNEG = "nonnegative"
_UNIT = "unit"  # in [0, 1]

SNAPSHOT_FIELDS = ("v", "p", "n", "kind", "surface", "active")

SCHEMA: dict[str, dict[str, tuple]] = {
    "geometry": {
        "tank": ("vec3", None, _POS),          # inner size of the tank [length x, width y, height z] in m
        "lid": ("bool", False, None),          # closed top (wall + ghost layers on top) or open
        "headroom": ("float", 1.0, _NONNEG),   # open top: domain extends this far above the walls (m); beyond -> excluded
        "ghost_layers": ("int", -1, None),     # ghost (dummy) layers behind the wall layer; -1 = auto: enough for a
                                               # full PND at the wall, ceil(re_pnd) - 1 (the paper's 2 for re = 2.1)
        "fluid": ("list", None, None),         # [[geometry.fluid]] blocks: min, max
        # [[geometry.obstacles]] solids: a box (min, max), or in 3-D a closed surface mesh (mesh = path relative to the
        # case file, scale, rotate = [rx, ry, rz] degrees about x then y then z, translate; taichi_mps/mesh.py)
        "obstacles": ("list", [], None),
        # [[geometry.walls]] (3-D): the tank itself from closed surface meshes (the same keys as a mesh obstacle): its
        # wall and ghost layers are the lattice points outside the mesh near its surface, the fluid the blocks' points
        # inside it; the box `tank` is then only the domain that holds the mesh, with no walls of its own
        "walls": ("list", [], None),
    },
    "physics": {
        "density": ("float", 1000.0, _POS),
        "viscosity": ("float", 1.0e-6, _NONNEG),  # kinematic, m^2/s
        "gravity": ("float", 9.81, _NONNEG),      # magnitude, acting along -z
    },
    "numerics": {
        "l0": ("float", None, _POS),              # initial particle spacing (m)
        "dt": ("float", 0.0, _NONNEG),            # fixed/maximum time step (s); 0 = auto: courant * l0 / u_ref
        # target Courant number u dt / l0 (with u_ref = sqrt(2 g H)); 0 = auto: 0.3 in 2-D and 3-D, where with
        # gamma_scaling = time it keeps the validation metrics of 0.1 at a third of the cost (docs/study.md)
        "courant": ("float", 0.0, _NONNEG),
        "adaptive_dt": ("bool", True, None),      # shrink dt so that max|u| dt / l0 <= courant
        "max_courant": ("float", 1.0, _POS),      # hard stop above this Courant number
        # a step whose Courant number after its update exceeds this is taken again from its start with a shorter
        # dt (taichi_mps/rejection.py); -1 = auto: 2 x courant; 0 = never (no backup of the fluid is kept)
        "reject_courant": ("float", -1.0, None),
        "re_pnd": ("float", 0.0, _NONNEG),        # effective radius / l0 for PND, gradient, divergence, surface
        "re_lap": ("float", 0.0, _NONNEG),        # effective radius / l0 for the Laplacian (viscosity, PPE)
        # 0 = auto: 3.1 in 2-D (calmer free surface, see docs/method.md), 2.1 in 3-D (32 neighbours instead of 122)
        "gamma": ("float", 0.01, _UNIT),          # mixed source weight, eq. (8)
        # step: gamma per step, as the paper; time: gamma is the value at the Courant-0.1 step and scales with dt,
        # so the PND term relaxes density errors over a fixed physical time whatever the step (docs/study.md)
        "gamma_scaling": (("auto", "step", "time"), "auto", None),   # auto: time (2-D and 3-D)
        # largest PND deficit (n0 - n*)/n0 that eq. (8)'s PND term acts on: 1 = all (the paper's), 0 = compression
        # only (no suction from short neighbourhoods; raises the dam-break wall pressure, costs volume: method.md)
        "pnd_deficit_cap": ("float", 1.0, _UNIT),
        "beta_surface": ("float", 0.97, _UNIT),   # n* < beta n0 is a surface candidate
        "beta_low": ("float", 0.80, _UNIT),       # n* < beta_low n0 is always surface
        "alpha_surface": ("float", 0.9, _UNIT),   # |F| > alpha |F|0 confirms a candidate, eq. (11)-(12)
        "compressibility": ("float", 1.0e-9, _NONNEG),  # quasi-compressibility (1/Pa) added to the PPE diagonal
        # wall particles' PPE rows (taichi_mps/walls.py): "ppe" = the fluid's equation (the paper), "neumann" = the
        # fluid neighbours' pressure carried to the wall hydrostatically (dp/dn = rho (g - a_tank) . n)
        "wall_rows": (("ppe", "neumann"), "ppe", None),
        # the PPE source's divergence at a wall (taichi_mps/divergence.py): "lattice" = eq. (5) for every pair (the
        # paper's); "normal" = a fluid row's solid neighbours count only the relative velocity along the wall's
        # normal, which takes the wall lattice's corrugation out of the wall pressure (docs/method.md)
        "wall_divergence": (("lattice", "normal"), "normal", None),
        # the PPE's Laplacian (taichi_mps/laplacian.py): "eq6" = the paper's eq. (6) with eq. (3)'s kernel; "hl" =
        # Khayyer & Gotoh's higher-order Laplacian of the same kernel, normalised on the lattice (docs/method.md)
        "laplacian": (("eq6", "hl"), "eq6", None),
        "clamp_negative_pressure": ("bool", True, None),  # use max(p, 0) in the gradient (suppresses tensile clumping)
        # a negative PPE pressure: "clamp" keeps it in the solve (and clamps it in the gradient); "release" makes
        # its particle a p = 0 Dirichlet row and solves again, up to release_passes times (water holds no tension)
        "negative_pressure": (("clamp", "release"), "clamp", None),
        "release_passes": ("int", 3, _NONNEG),
        # pressure-gradient model: sum = the paper's eq. 4, pmin = Koshizuka's p^ form, sum_pmin = eq. 4's pair sum
        # measured from p^_i (taichi_mps/gradient.py); auto = sum in 2-D, pmin in 3-D
        "gradient": (("auto", "pmin", "sum", "sum_pmin"), "auto", None),
        # Dirichlet value on surface particles; auto = zero in 2-D, extrapolated in 3-D with the p^ gradient, zero
        # with eq. 4's (docs/method.md)
        "surface_pressure": (("auto", "zero", "extrapolated"), "auto", None),
        # particle shifting: none, or xu (Xu, Stansby & Laurence 2009) with its coefficient C (taichi_mps/shifting.py)
        "shifting": (("auto", "none", "xu"), "auto", None),   # auto = xu in 2-D, none in 3-D (docs/study.md)
        "shifting_coefficient": ("float", 0.05, _NONNEG),
        "collision_distance": ("float", 0.8, _NONNEG),  # / l0; approaching pairs closer than this collide (0 = off)
        "restitution": ("float", 0.2, _UNIT),            # coefficient of restitution of the collision model
        # true relative residual |b - A p| / |b| of the PPE solve; 0 = auto: 1e-5 in f32, 1e-6 in f64.  f32 p cannot
        # give much below 1e-6 on these systems (its rounding alone leaves that much, pressure.PressureSolver.reachable)
        "cg_tol": ("float", 0.0, _NONNEG),
        "cg_max_iter": ("int", 2000, _POS),
        # a solve also stops when its true residual is within cg_floor times the smallest one the precision can give
        # on the system (pressure.PressureSolver.reachable): more iterations cannot lower it.  0 = cg_tol only
        "cg_floor": ("float", 2.0, _NONNEG),
        # PPE preconditioner (taichi_mps/precond/): jacobi; multigrid (aggregation on the neighbour grid's cells,
        # one Jacobi sweep of weight mg_omega around each coarse correction, scaled by mg_correction); additive
        # (Jacobi plus the same cycle's correction over the cells, no fine-level sweep); auto = additive where the CG
        # runs as one serial kernel (small CPU scenes), multigrid otherwise: the faster of the two on every case
        # measured (docs/study.md); summary.json names the one used
        "preconditioner": (("auto", "jacobi", "multigrid", "additive"), "auto", None),
        "mg_omega": ("float", 0.8, _POS),
        "mg_correction": ("float", 1.8, _POS),
        # CUDA: the multigrid's coarse levels of at most this many aggregate slots run in one thread block, one
        # launch for all of them (each level's loop is otherwise its own launch); 0 = a launch a level, the
        # default: 1024 measured no faster on an H100 (docs/performance.md, "The levels packed")
        "mg_tail_slots": ("int", 0, _NONNEG),
        # iterations between residual checks; 0 = auto: 1 on the CPU, on a GPU batches predicted from the last
        # batch's convergence (pressure.PressureSolver.next_batch)
        "cg_check_every": ("int", 0, _NONNEG),
        "cg_serial_below": ("int", 20000, _NONNEG),  # CPU: whole CG in one serial kernel up to this many particles
        "sort_every": ("int", 100, _NONNEG),      # steps between renumbering the fluid in cell order; 0 = never
        "on_cg_failure": (("continue", "stop"), "continue", None),
        "precision": (("f32", "f64"), "f32", None),
        "t_end": ("float", 1.0, _POS),
        # PPE row slots at the start = capacity x lattice neighbour count; a fuller row regrows them (1.15 x its
        # entries) and the step assembles again.  1.6: the fullest rows measured, 46-49 in 3-D (32 lattice
        # neighbours: 52 slots) and 34 in 2-D (28: 45 slots), fit without a regrowth (docs/performance.md)
        "neighbour_capacity": ("float", 1.6, _POS),
        # neighbour-grid cells per effective radius along each axis (1-4; 0 = auto: 2 on the CPU, 1 on a GPU).  2
        # scans 31 % (2-D) / 42 % (3-D) fewer candidates than cells of the radius: steps 20-25 % faster on the CPU;
        # on an H100 level within 1 % at the paper's size, for 43 B a particle more (docs/performance.md)
        "grid_subdivision": ("int", 0, _NONNEG),
        # per-particle lists of the neighbours within the reach at x*, read by steps 4-7 instead of the cells
        # (taichi_mps/neighbour_list.py; bit-identical steps): auto = on the CPU on one process, off on a GPU
        "neighbour_list": (("auto", "on", "off"), "auto", None),
        # a grid traversal's candidates beyond the reach: "branch" skips them (a warp then loads no v_j, p_j, kind_j
        # for the 85 % of a 3-D cell box that lies outside the sphere), "arithmetic" hands them to the task, whose
        # kernel is exactly 0 there (no branch the CPU mispredicts); auto = branch on a GPU, arithmetic on the CPU.
        # The sums are bit-identical either way (docs/performance.md)
        "traversal_cut": (("auto", "branch", "arithmetic"), "auto", None),
        # storage of the PPE's off-diagonal weights: the solver's precision ("real"), or f16 (2 B a slot: -17 % memory
        # at the paper's size, 5-9 % faster steps on a card, P1 within the runs' scatter: docs/performance.md); auto =
        # f16 for an f32 run on a GPU, real otherwise (an f64 run asks for accuracy, a CPU has the memory)
        "matrix_precision": (("auto", "real", "f16"), "auto", None),
        # the PPE matrix's layout: "slot" (slot-major: coalesced reads on a GPU), "row" (a row's entries adjacent:
        # a CPU core's caches; no faster on the 2-core CPU beyond its noise, and its round-off moved a sloshing wall
        # probe's mean by +0.5 %: docs/performance.md)
        "matrix_layout": (("slot", "row"), "slot", None),
    },
    "output": {
        "probe_interval": ("float", 0.005, _POS),  # s of simulated time between probe samples
        "snapshot_interval": ("float", 0.0, _NONNEG),  # s between particle snapshots; 0 = none (--snapshots sets it)
        "snapshot_fields": (("strlist", SNAPSHOT_FIELDS), ["v", "p", "n", "kind", "surface"], None),
        "snapshot_kinds": (("strlist", ("fluid", "wall", "ghost")), ["fluid"], None),  # particle kinds written
        "snapshot_format": (("xdmf", "vtu"), "xdmf", None),  # HDF5 + XDMF index, or VTU files + a .pvd series
        "snapshot_precision": (("f32", "f64"), "f32", None),
    },
    "render": {                                     # off-screen GGUI frames (only with --render or `render`)
        "interval": ("float", 0.0, _NONNEG),         # s between frames; 0 = the snapshot interval, else t_end / 50
        "field": (("pressure", "speed", "kind"), "pressure", None),  # colour of the fluid particles
        "resolution": ("int2", [960, 540], _POS),
        "walls": (("faint", "hidden", "all"), "faint", None),  # faint: walls on the camera side clipped, rest grey
        "camera_position": ("vec3?", [], None),      # [] = auto from the tank (3/4 view in 3-D, front view in 2-D)
        "camera_lookat": ("vec3?", [], None),
        "fov": ("float", 40.0, _POS),
        "radius_scale": ("float", 0.5, _POS),        # drawn radius / l0
        "max_value": ("float", 0.0, _NONNEG),        # top of the colour scale (Pa or m/s); 0 = auto (rho g H, u_ref)
    },
}

MOTION_SCHEMA = {
    "sinusoid": {"type": ("str", None, None), "axis": (("x", "y", "z"), "x", None), "amplitude": ("float", None, None),
                 "omega": ("float", None, _POS), "phase": ("float", 0.0, None), "start": ("float", 0.0, _NONNEG)},
    "ramp": {"type": ("str", None, None), "axis": (("x", "y", "z"), "x", None),
             "acceleration": ("float", None, None), "ramp": ("float", 1.0, _POS), "start": ("float", 0.0, _NONNEG)},
    # displacement rows and/or orientation rows (rotation: degrees about axis through center), one per time
    # or the rows in a CSV file (path relative to the case file): a header naming its columns, "time" and any of
    # "dx", "dy", "dz" (m) and "rotation" (degrees), e.g. a measured roll history; or, for a turn about all three
    # axes, orientation rows [roll, pitch, yaw] (degrees about x, y, z through center: R = Rz(yaw) Ry(pitch) Rx(roll))
    # or the file's "roll", "pitch", "yaw" columns (with 6 DOF, a ship's motions)
    "table": {"type": ("str", None, None), "times": ("list", [], None), "displacement": ("list", [], None),
              "file": ("str", "", None), "orientation": ("list", [], None),
              "rotation": ("list", [], None), "axis": (("x", "y", "z"), "y", None),
              "center": ("vec3", [0.0, 0.0, 0.0], None)},
    # theta(t) = rate (t - start) + amplitude [sin(omega (t - start) + phase) - sin(phase)] about axis through
    # center (degrees, degrees per second; right-hand rule; 2-D: axis y only)
    "rotation": {"type": ("str", None, None), "axis": (("x", "y", "z"), "y", None), "center": ("vec3", None, None),
                 "amplitude": ("float", 0.0, None), "omega": ("float", 0.0, _NONNEG), "phase": ("float", 0.0, None),
                 "start": ("float", 0.0, _NONNEG), "rate": ("float", 0.0, None)},
}

PROBE_SCHEMA: dict[str, dict[str, tuple]] = {
    "pressure": {"name": ("str", None, None), "kind": ("str", None, None),
                 "position": ("vec3", None, None), "radius": ("float", 1.6, _POS),
                 "expected": ("float", 0.0, None),
                 # sensor face: 0 = a point sensor; D > 0 (m) averages over a disc of diameter D on the tank face the
                 # probe lies on (a segment of length D in 2-D), as a transducer's membrane does
                 "diameter": ("float", 0.0, _NONNEG),
                 # mean: the particles' mean pressure; linear: a least-squares plane through their pressures,
                 # read at the probe's point (exact for a linear field on any particle set, as on an inclined mesh
                 # face, where the particles in range are not centred on the point); auto: linear within 3 l0 of an
                 # inclined mesh face, mean elsewhere (on faces normal to an axis both read a linear field exactly)
                 "fit": (("auto", "mean", "linear"), "auto", None)},
    "wave_gauge": {"name": ("str", None, None), "kind": ("str", None, None),
                   "position": ("vec3", None, None), "radius": ("float", 1.0, _POS),
                   # fraction: the first height, from the floor up, where the kernel-interpolated fluid fraction
                   # falls below 1/2 (a resistive gauge: water, not spray); highest: top of the highest fluid particle
                   "method": (("fraction", "highest"), "fraction", None)},
    "front": {"name": ("str", None, None), "kind": ("str", None, None),
              "axis": (("x", "y"), "x", None), "min_neighbours": ("int", 3, _NONNEG)},
}

AUTO_RE = {2: 3.1, 3: 2.1}  # default effective radii / l0 by dimension
# default PPE tolerance by precision (10x above what f32 storage of p can reach: docs/method.md) and the smallest
# tolerance accepted (a relative residual below a few unit round-offs of the precision cannot be reached)
AUTO_CG_TOL = {"f32": 1.0e-5, "f64": 1.0e-6}
MIN_CG_TOL = {"f32": 1.0e-7, "f64": 1.0e-14}
# default surface pressure by dimension, for the p^ gradient: measured, 2-D still water and sloshing probes read high
# by about rho g l0/2 with the extrapolation and within 3-5 % with p = 0; in 3-D the extrapolation removes a -6 %
# deficit (docs/method.md).  With eq. 4's gradient it is p = 0 in 3-D too: its pair sum p_i + p_j pushes a surface
# particle of p_i > 0 out of the water, and the 3-D dam break's volume grew by 4.6 % (0.8 % with p = 0; l0 = 0.04 m,
# docs/study.md, "eq. 4 in 3-D")
AUTO_SURFACE_PRESSURE = {2: "zero", 3: "extrapolated"}
PAIR_SUM_GRADIENTS = ("sum", "sum_pmin")    # gradients with eq. 4's pair sum p_i + p_j: p = 0 on the surface
# default gradient and shifting by dimension, measured (docs/study.md): in 2-D (radius 3.1 l0) eq. 4 with shifting
# passes every validation check and brings the low wall pressures of the dam break to the SPH references'; in 3-D
# (radius 2.1 l0, 32 neighbours) the same pair grows the dam break's volume by 3.6-5 % (0.37 % without), so 3-D
# keeps the p^ form without shifting until a finer run says otherwise.  Eq. 4 itself is unstable in deep 3-D water at
# 2.1 l0 (the paper's size on a card); sum_pmin is not, but it damps a gentle wave (validate's LNG tank: period
# -13 %) and needs p = 0 on the surface (rho g l0/2 low in still water), so it is an option for impact scenes
# (docs/study.md, "Eq. 4 in 3-D at the paper's size")
AUTO_GRADIENT = {2: "sum", 3: "pmin"}
# Courant 0.3 with gamma per time in both dimensions: in 3-D still water at l0 = 0.025 m it reads within 0.8 points of
# Courant 0.1 in a third of the steps, and the 3-D dam break's P1 and volume are as good or better (docs/study.md)
AUTO_COURANT = {2: 0.3, 3: 0.3}
AUTO_GAMMA_SCALING = {2: "time", 3: "time"}
AUTO_SHIFTING = {2: "xu", 3: "none"}

TOP_KEYS = {"name": ("str", "", None), "description": ("str", "", None), "dim": ("int", 2, None),
            "reference": ("str", "", None),
            "forms": ("list", [2, 3], None)}    # the dimensions the case has a form in (a mesh tank: [3])
SECTIONS = set(SCHEMA) | {"probes", "motion", "dim2", "dim3"}


# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Box:
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    # a fluid block's initial velocity: velocity + angular_velocity x (x - center), 3-D vectors (m/s, rad/s, m)
    velocity: tuple[float, ...] = (0.0, 0.0, 0.0)
    angular_velocity: tuple[float, ...] = (0.0, 0.0, 0.0)
    center: tuple[float, ...] = (0.0, 0.0, 0.0)

    def moving(self) -> bool:
        return any(self.velocity) or any(self.angular_velocity)


@dataclass(frozen=True)
class MeshObstacle:
    """A solid from a closed surface mesh (taichi_mps/mesh.py): the file (absolute path), its transform, and the
    box that holds it once transformed."""
    path: str
    scale: float
    rotate: tuple[float, float, float]
    translate: tuple[float, float, float]
    lo: tuple[float, ...]
    hi: tuple[float, ...]


@dataclass(frozen=True)
class Probe:
    name: str
    kind: str
    position: tuple[float, ...] = ()
    radius: float = 0.0        # in units of l0
    axis: int = 0
    min_neighbours: int = 3
    expected: float = 0.0
    diameter: float = 0.0      # pressure: sensor face diameter (m); 0 = point
    normal: int = -1           # pressure with a face: the axis of the tank face it lies on
    method: str = "fraction"   # wave gauge
    fit: str = "mean"          # pressure: "mean" of the particles in range, or "linear" (least-squares plane)


@dataclass(frozen=True)
class Case:
    """A validated case in the form (2-D or 3-D) that will run.  Lengths in m, vectors of length ``dim``."""

    name: str
    description: str
    reference: str
    dim: int
    tank: tuple[float, ...]
    lid: bool
    headroom: float
    ghost_layers: int
    fluid: tuple[Box, ...]
    obstacles: tuple  # Box or MeshObstacle
    density: float
    viscosity: float
    gravity: float
    l0: float
    dt: float
    courant: float
    adaptive_dt: bool
    max_courant: float
    reject_courant: float
    re_pnd: float
    re_lap: float
    gamma: float
    gamma_scaling: str
    pnd_deficit_cap: float
    beta_surface: float
    beta_low: float
    alpha_surface: float
    compressibility: float
    wall_rows: str
    wall_divergence: str
    laplacian: str
    clamp_negative_pressure: bool
    negative_pressure: str
    release_passes: int
    gradient: str
    surface_pressure: str
    shifting: str
    shifting_coefficient: float
    collision_distance: float
    restitution: float
    cg_tol: float
    cg_max_iter: int
    cg_floor: float
    preconditioner: str
    mg_omega: float
    mg_correction: float
    mg_tail_slots: int
    cg_check_every: int
    cg_serial_below: int
    sort_every: int
    on_cg_failure: str
    precision: str
    t_end: float
    neighbour_capacity: float
    grid_subdivision: int
    neighbour_list: str
    traversal_cut: str
    matrix_precision: str
    matrix_layout: str
    probe_interval: float
    snapshot_interval: float
    snapshot_fields: tuple
    snapshot_kinds: tuple
    snapshot_format: str
    snapshot_precision: str
    probes: tuple[Probe, ...]
    motion: object = None        # taichi_mps.motion.Motion, or None for a fixed tank
    walls: tuple = ()            # MeshObstacle each: a tank from meshes ([[geometry.walls]]); () = the box's walls
    render: dict = field(default_factory=dict, compare=False)  # the [render] table (used only when rendering)
    raw: dict = field(default_factory=dict, compare=False, repr=False)

    def resolved_raw(self) -> dict:
        """The case as a TOML-ready dictionary with every key filled in (auto values resolved), for ``case.toml``.

        Geometry boxes and probe positions keep the user's 3-D form; re-loading it gives this same case."""
        out = copy.deepcopy(self.raw)
        for sec in ("physics", "numerics", "output"):
            out[sec] = {k: (list(v) if isinstance(v, tuple) else v) for k in SCHEMA[sec] for v in [getattr(self, k)]}
        out["render"] = dict(self.render)
        g = out.setdefault("geometry", {})
        g.update(lid=self.lid, headroom=self.headroom, ghost_layers=self.ghost_layers)
        out["dim"] = self.dim
        return out

    @property
    def u_ref(self) -> float:
        """Velocity scale: sqrt(2 g H) of the tallest fluid block (free fall from its top), or the largest initial
        speed a fluid block is given, if that is more."""
        h = max(b.hi[-1] - b.lo[-1] for b in self.fluid) if self.fluid else 0.0
        u = math.sqrt(2.0 * max(self.gravity, 1e-12) * max(h, self.l0))
        for b in self.fluid:
            if b.moving():
                lo, hi = embed3(b.lo, self.dim), embed3(b.hi, self.dim)
                c = b.center
                reach = math.sqrt(sum(max(abs(lo[a] - c[a]), abs(hi[a] - c[a])) ** 2 for a in range(3)))
                u = max(u, math.sqrt(sum(v * v for v in b.velocity))
                        + math.sqrt(sum(w * w for w in b.angular_velocity)) * reach)
        return u

    @property
    def dt_max(self) -> float:
        """The largest time step: the case's `dt`, or courant * l0 / u_ref when dt = 0 (auto)."""
        return self.dt if self.dt > 0 else self.courant * self.l0 / self.u_ref

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("raw", None)
        return d


# ----------------------------------------------------------------------------------------------------------------
def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _check_value(where: str, value: Any, typ, constraint):
    def fail(msg):
        raise CaseError(f"{where}: {msg}")

    if isinstance(typ, tuple) and typ[0] == "strlist":
        if not isinstance(value, list) or any(v not in typ[1] for v in value):
            fail(f"expected a list of names from {', '.join(map(repr, typ[1]))}, got {value!r}")
        if len(set(value)) != len(value):
            fail(f"names repeat in {value!r}")
        return list(value)
    if isinstance(typ, tuple):
        if value not in typ:
            fail(f"{value!r} is not one of {', '.join(map(repr, typ))}")
        return value
    if typ == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(f"expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            fail(f"must be finite, got {value}")
    elif typ == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            fail(f"expected an integer, got {type(value).__name__} {value!r}")
    elif typ == "bool":
        if not isinstance(value, bool):
            fail(f"expected true or false, got {value!r}")
    elif typ == "str":
        if not isinstance(value, str):
            fail(f"expected a string, got {type(value).__name__} {value!r}")
    elif typ == "vec3":
        if (not isinstance(value, list) or len(value) != 3
                or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in value)):
            fail(f"expected 3 numbers [x, y, z], got {value!r}")
        value = tuple(float(c) for c in value)
        if not all(math.isfinite(c) for c in value):
            fail(f"must be finite, got {value!r}")
    elif typ == "int2":
        if (not isinstance(value, list) or len(value) != 2
                or any(isinstance(c, bool) or not isinstance(c, int) for c in value)):
            fail(f"expected 2 integers [width, height], got {value!r}")
        value = list(value)
    elif typ == "vec3?":
        if value == []:
            return []
        return list(_check_value(where, value, "vec3", None))
    elif typ == "list":
        if not isinstance(value, list):
            fail(f"expected a list of tables, got {type(value).__name__}")
    if constraint == _POS:
        vals = value if isinstance(value, (tuple, list)) else (value,)
        if any(v <= 0 for v in vals):
            fail(f"must be > 0, got {value!r}")
    elif constraint == _NONNEG:
        if value < 0:
            fail(f"must be >= 0, got {value!r}")
    elif constraint == _UNIT:
        if not 0.0 <= value <= 1.0:
            fail(f"must be between 0 and 1, got {value!r}")
    return value


def _check_table(where: str, table: Any, schema: dict) -> dict:
    if not isinstance(table, dict):
        raise CaseError(f"{where}: expected a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(schema))
    if unknown:
        raise CaseError(f"{where}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(schema))}")
    out = {}
    for key, (typ, default, constraint) in schema.items():
        if key in table:
            out[key] = _check_value(f"{where}.{key}", table[key], typ, constraint)
        elif default is None:
            raise CaseError(f"{where}: missing required key {key!r}")
        else:
            out[key] = copy.deepcopy(default)
    return out


FLUID_MOTION_KEYS = {"velocity": ("vec3", [0.0, 0.0, 0.0], None), "angular_velocity": ("vec3", [0.0, 0.0, 0.0], None),
                     "center": ("vec3", [0.0, 0.0, 0.0], None)}


def _box(where: str, table: Any, dim: int, fluid: bool = False) -> Box:
    """A [[geometry.fluid]] (``fluid``: with its optional initial velocity) or [[geometry.obstacles]] box."""
    schema = {"min": ("vec3", None, None), "max": ("vec3", None, None)}
    if fluid:
        schema |= FLUID_MOTION_KEYS
    t = _check_table(where, table, schema)
    lo, hi = _project(t["min"], dim), _project(t["max"], dim)
    for a in range(dim):
        if not hi[a] > lo[a]:
            raise CaseError(f"{where}: max must exceed min on every axis (axis {a}: {lo[a]} .. {hi[a]})")
    if not fluid:
        return Box(lo, hi)
    v, w = tuple(float(c) for c in t["velocity"]), tuple(float(c) for c in t["angular_velocity"])
    if dim == 2 and (v[1] != 0 or w[0] != 0 or w[2] != 0):
        raise CaseError(f"{where}: a 2-D block (the x-z plane) moves in x and z and turns about y only; "
                        f"velocity [{v[0]}, 0, {v[2]}], angular_velocity [0, {w[1]}, 0]")
    return Box(lo, hi, v, w, tuple(float(c) for c in t["center"]))


MESH_KEYS = {"mesh": ("str", None, None), "scale": ("float", 1.0, _POS), "rotate": ("vec3", [0.0, 0.0, 0.0], None),
             "translate": ("vec3", [0.0, 0.0, 0.0], None)}


def _obstacle(where: str, table: Any, dim: int):
    """A [[geometry.obstacles]] entry: a box (min, max) or a closed surface mesh (mesh, scale, rotate, translate)."""
    if not (isinstance(table, dict) and "mesh" in table):
        return _box(where, table, dim)
    t = _check_table(where, table, MESH_KEYS)
    if dim != 3:
        raise CaseError(f"{where}: a mesh needs the 3-D form of the case (--dim 3)")
    from .mesh import MeshError, load_mesh
    try:
        V, _ = load_mesh(t["mesh"], t["scale"], t["rotate"], t["translate"])
    except MeshError as e:
        raise CaseError(f"{where}: {e}") from None
    return MeshObstacle(str(t["mesh"]), float(t["scale"]), tuple(float(v) for v in t["rotate"]),
                        tuple(float(v) for v in t["translate"]), tuple(float(v) for v in V.min(axis=0)),
                        tuple(float(v) for v in V.max(axis=0)))


def embed3(v: tuple[float, ...], dim: int) -> tuple[float, ...]:
    """(x, z) of a 2-D case -> (x, 0, z); 3-D unchanged."""
    return tuple(v) if dim == 3 else (v[0], 0.0, v[1])


def _project(v: tuple[float, ...], dim: int) -> tuple[float, ...]:
    """[x, y, z] -> (x, y, z) in 3-D, (x, z) in 2-D."""
    return tuple(v) if dim == 3 else (v[0], v[2])


def _inside(b: Box, tank: tuple[float, ...], tol: float) -> bool:
    return all(b.lo[a] >= -tol and b.hi[a] <= tank[a] + tol for a in range(len(tank)))


def _overlap(a: Box, b: Box) -> bool:
    return all(a.lo[k] < b.hi[k] and b.lo[k] < a.hi[k] for k in range(len(a.lo)))


@lru_cache(maxsize=8)
def _inclined_boxes(meshes: tuple):
    """Bounding boxes (lo (n, 3), hi (n, 3)) of the mesh triangles that are not normal to an axis, over all meshes
    (MeshObstacle each).  Cached: the case's probes (resolve) and the solver's divergence read the same boxes, and
    the files once; the arrays are read-only."""
    import numpy as np

    los, his = [np.zeros((0, 3))], [np.zeros((0, 3))]
    if meshes:                       # a case without meshes must not import the mesh module (test_scene_needs)
        from .mesh import load_mesh
    for m in meshes:
        V, F = load_mesh(m.path, m.scale, m.rotate, m.translate)
        T = V[F]
        n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        tilted = np.abs(n).max(axis=1) < 1.0 - 1e-6
        los.append(T[tilted].min(axis=1))
        his.append(T[tilted].max(axis=1))
    lo, hi = np.concatenate(los), np.concatenate(his)
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


def inclined_mesh_boxes(case) -> tuple:
    """``_inclined_boxes`` over a resolved case's meshes (mesh walls and mesh obstacles)."""
    return _inclined_boxes(tuple(case.walls) + tuple(o for o in case.obstacles if isinstance(o, MeshObstacle)))


def near_inclined_faces(X, boxes, reach: float):
    """For each point of X (n, 3), whether an inclined mesh triangle's bounding box widened by ``reach`` holds it."""
    import numpy as np

    X = np.asarray(X, float)
    lo, hi = boxes
    out = np.zeros(len(X), bool)
    for a in range(0, len(lo), 64):                       # 64 triangles at a time: n x 64 x 3 booleans
        inside = (lo[None, a:a + 64] - reach <= X[:, None]) & (X[:, None] <= hi[None, a:a + 64] + reach)
        out |= inside.all(axis=2).any(axis=1)
    return out


def _near_inclined_face(pos, boxes, reach: float) -> bool:
    """Whether an inclined mesh triangle (``_inclined_boxes``) lies within ``reach`` of the point (its bounding box,
    widened by reach, holds it): a pressure probe there reads through the least-squares plane (fit = auto)."""
    if len(pos) != 3 or not len(boxes[0]):
        return False
    return bool(near_inclined_faces([pos], boxes, reach)[0])


def resolve(raw: dict, dim: int | None = None) -> Case:
    """Validate a raw case dictionary and return the :class:`Case` for dimension ``dim`` (default: the case's)."""
    if not isinstance(raw, dict):
        raise CaseError("case: expected a table at the top level")
    unknown = sorted(set(raw) - SECTIONS - set(TOP_KEYS))
    if unknown:
        raise CaseError(f"case: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(SECTIONS | set(TOP_KEYS)))}")
    top = {k: _check_value(k, raw[k], t, c) if k in raw else d for k, (t, d, c) in TOP_KEYS.items()}
    dim = top["dim"] if dim is None else dim
    if dim not in (2, 3):
        raise CaseError(f"dim: must be 2 or 3, got {dim!r}")
    if not (top["forms"] and all(f in (2, 3) for f in top["forms"])):
        raise CaseError(f"forms: the case's dimensions, a list of 2 and/or 3, got {top['forms']!r}")
    if dim not in top["forms"]:
        raise CaseError(f"this case has no {dim}-D form (forms = {top['forms']}); run it with --dim {top['forms'][0]}")
    merged = {k: v for k, v in raw.items() if k not in ("dim2", "dim3")}
    over = raw.get(f"dim{dim}", {})
    if not isinstance(over, dict):
        raise CaseError(f"dim{dim}: expected a table")
    bad = sorted(set(over) - set(SCHEMA) - {"probes", "motion"})
    if bad:
        raise CaseError(f"dim{dim}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(set(SCHEMA) | {'probes'}))}")
    merged = _deep_merge(merged, over)
    merged["dim"] = dim

    sec = {s: _check_table(s, merged.get(s, {}), SCHEMA[s]) for s in SCHEMA}
    g, ph, nu, out = sec["geometry"], sec["physics"], sec["numerics"], sec["output"]
    tank = _project(g["tank"], dim)
    l0 = nu["l0"]
    for a, size in enumerate(tank):
        if size < 2 * l0:
            raise CaseError(f"geometry.tank: size {size} m on axis {a} is below 2 l0 = {2 * l0} m; refine numerics.l0")
    tol = 1e-9 * max(tank)
    fluid = tuple(_box(f"geometry.fluid[{i}]", b, dim, fluid=True) for i, b in enumerate(g["fluid"]))
    if not fluid:
        raise CaseError("geometry.fluid: the scene has no fluid block; add a [[geometry.fluid]] table with min and max")
    for i, b in enumerate(fluid):
        if not _inside(b, tank, tol):
            raise CaseError(f"geometry.fluid[{i}]: block {list(b.lo)}..{list(b.hi)} lies outside the tank "
                            f"0..{list(tank)}")
        if any(b.hi[a] - b.lo[a] < l0 * (1 - 1e-9) for a in range(dim)):
            raise CaseError(f"geometry.fluid[{i}]: block thinner than one particle spacing l0 = {l0} m")
    for i in range(len(fluid)):
        for j in range(i):
            if _overlap(fluid[i], fluid[j]):
                raise CaseError(f"geometry.fluid[{i}]: overlaps geometry.fluid[{j}]; fluid blocks must be disjoint")
    obstacles = tuple(_obstacle(f"geometry.obstacles[{i}]", b, dim) for i, b in enumerate(g["obstacles"]))
    walls = []
    for i, w in enumerate(g["walls"]):
        where = f"geometry.walls[{i}]"
        if not (isinstance(w, dict) and "mesh" in w):
            raise CaseError(f"{where}: a wall is a closed surface mesh: give mesh = \"file.stl\" (and scale, rotate, "
                            "translate)")
        walls.append(_obstacle(where, w, dim))
        if not _inside(walls[-1], tuple(L for L in _project(g["tank"], dim)), 1e-9 * max(g["tank"])):
            raise CaseError(f"{where}: the mesh ({[round(v, 4) for v in walls[-1].lo]} .. "
                            f"{[round(v, 4) for v in walls[-1].hi]}) must lie within the box tank 0 .. {list(g['tank'])}, "
                            "which is the domain that holds it")
    for i, ob in enumerate(obstacles):
        if not _inside(ob, tank, tol):
            raise CaseError(f"geometry.obstacles[{i}]: box lies outside the tank 0..{list(tank)}")
        for j, b in enumerate(fluid):
            if isinstance(ob, Box) and _overlap(ob, b):   # a mesh obstacle takes its inside out of the fluid
                raise CaseError(f"geometry.obstacles[{i}]: overlaps geometry.fluid[{j}]")
    auto_re = AUTO_RE[dim]
    nu["re_pnd"] = nu["re_pnd"] or auto_re
    nu["re_lap"] = nu["re_lap"] or auto_re
    if nu["gradient"] == "auto":
        nu["gradient"] = AUTO_GRADIENT[dim]
    if nu["surface_pressure"] == "auto":      # p = 0 with eq. 4's gradient in either dimension (AUTO_SURFACE_PRESSURE)
        nu["surface_pressure"] = "zero" if nu["gradient"] in PAIR_SUM_GRADIENTS else AUTO_SURFACE_PRESSURE[dim]
    if nu["shifting"] == "auto":
        nu["shifting"] = AUTO_SHIFTING[dim]
    nu["courant"] = nu["courant"] or AUTO_COURANT[dim]
    if nu["reject_courant"] == -1.0:
        nu["reject_courant"] = 2.0 * nu["courant"] if nu["adaptive_dt"] else 0.0
    elif nu["reject_courant"] != 0.0 and not nu["reject_courant"] > nu["courant"]:
        raise CaseError(f"numerics.reject_courant: {nu['reject_courant']:g} would reject steps the Courant number "
                        f"{nu['courant']:g} allows; use a value above numerics.courant (auto: -1), or 0 for never")
    elif nu["reject_courant"] != 0.0 and not nu["adaptive_dt"]:
        raise CaseError("numerics.reject_courant: a fixed step (adaptive_dt = false) is never shortened; use 0")
    if nu["gamma_scaling"] == "auto":
        nu["gamma_scaling"] = AUTO_GAMMA_SCALING[dim]
    nu["cg_tol"] = nu["cg_tol"] or AUTO_CG_TOL[nu["precision"]]
    if not nu["mg_omega"] <= 1.0:
        raise CaseError(f"numerics.mg_omega: {nu['mg_omega']:g} lets the Jacobi smoother diverge (D^-1 A reaches 2); "
                        "use 0 < mg_omega <= 1")
    if not nu["mg_correction"] < 2.0:
        raise CaseError(f"numerics.mg_correction: {nu['mg_correction']:g} makes the coarse correction diverge; use "
                        "0 < mg_correction < 2")
    if nu["cg_tol"] < MIN_CG_TOL[nu["precision"]]:
        raise CaseError(f"numerics.cg_tol: {nu['cg_tol']:g} cannot be reached in {nu['precision']} (the pressure's "
                        f"rounding alone leaves a relative residual of about 1e-6 in f32, 1e-15 in f64); use "
                        f"cg_tol >= {MIN_CG_TOL[nu['precision']]:g}" + (" or precision = \"f64\""
                                                                         if nu["precision"] == "f32" else ""))
    if g["ghost_layers"] == -1:
        g["ghost_layers"] = max(1, math.ceil(nu["re_pnd"] - 1e-9) - 1)
    elif g["ghost_layers"] < 0:
        raise CaseError(f"geometry.ghost_layers: must be >= 0 (or -1 = auto), got {g['ghost_layers']}")
    if not nu["re_lap"] > 1.0 or not nu["re_pnd"] > 1.0:
        raise CaseError("numerics.re_pnd/re_lap: effective radii are in units of l0 and must exceed 1 "
                        f"(got re_pnd={nu['re_pnd']}, re_lap={nu['re_lap']}); typical 2.1 and 4.0")
    if max(nu["re_pnd"], nu["re_lap"]) > 8.0:
        raise CaseError(f"numerics.re_lap: {max(nu['re_pnd'], nu['re_lap'])} l0 is impossibly large (max 8); "
                        "typical 2.1 to 4.0")
    if nu["beta_low"] > nu["beta_surface"]:
        raise CaseError("numerics.beta_low: must not exceed numerics.beta_surface")
    if nu["neighbour_capacity"] < 1.1:
        raise CaseError("numerics.neighbour_capacity: must be >= 1.1 (slots per lattice neighbour)")
    if not 0 <= nu["grid_subdivision"] <= 4:
        raise CaseError(f"numerics.grid_subdivision: {nu['grid_subdivision']} cells per effective radius; "
                        "use 1 to 4, or 0 (auto)")

    probes_raw = merged.get("probes", [])
    if not isinstance(probes_raw, list):
        raise CaseError("probes: expected a list of [[probes]] tables")
    probes = []
    names = set()
    inclined = None                          # the inclined mesh triangles' boxes (fit = auto), read when needed
    for i, p in enumerate(probes_raw):
        where = f"probes[{i}]"
        if not isinstance(p, dict):
            raise CaseError(f"{where}: expected a table")
        kind = p.get("kind")
        if kind not in PROBE_SCHEMA:
            raise CaseError(f"{where}.kind: {kind!r} is not one of {', '.join(map(repr, PROBE_SCHEMA))}")
        t = _check_table(where, p, PROBE_SCHEMA[kind])
        if not t["name"] or not t["name"].replace("_", "").isalnum():
            raise CaseError(f"{where}.name: {t['name']!r} must be a non-empty name of letters, digits and _")
        if t["name"] in names or t["name"] == "time":
            raise CaseError(f"{where}.name: {t['name']!r} is used twice (or is the reserved 'time')")
        names.add(t["name"])
        kw = dict(name=t["name"], kind=kind)
        if "position" in t:
            pos = _project(t["position"], dim)
            if kind == "wave_gauge":
                pos = pos[:-1]
            if any(pos[a] < -tol or pos[a] > tank[a] + tol for a in range(len(pos))):
                raise CaseError(f"{where}.position: {list(t['position'])} lies outside the tank 0..{list(g['tank'])}")
            kw["position"] = pos
            kw["radius"] = t["radius"]
        if kind == "pressure":
            kw["expected"] = t["expected"]
            kw["diameter"] = t["diameter"]
            kw["fit"] = t["fit"]
            if t["fit"] == "auto":
                if inclined is None:         # read the meshes once, for the first probe that needs them
                    inclined = _inclined_boxes(tuple(walls) + tuple(o for o in obstacles if isinstance(o, MeshObstacle)))
                kw["fit"] = "linear" if _near_inclined_face(pos, inclined, 3.0 * nu["l0"]) else "mean"
            if t["diameter"] > 0:
                faces = [a for a in range(dim) if min(abs(pos[a]), abs(pos[a] - tank[a])) <= tol]
                if len(faces) != 1:
                    raise CaseError(f"{where}.diameter: a sensor face needs the probe on one tank face (a wall, "
                                    f"the floor or the lid), not {'an edge' if faces else 'inside the tank'}: "
                                    f"position {list(t['position'])}")
                kw["normal"] = faces[0]
        if kind == "wave_gauge":
            kw["method"] = t["method"]
        if kind == "front":
            if t["axis"] == "y" and dim == 2:
                raise CaseError(f"{where}.axis: 'y' needs the 3-D form of the case (--dim 3)")
            kw["axis"] = {"x": 0, "y": 1}[t["axis"]]
            kw["min_neighbours"] = t["min_neighbours"]
        probes.append(Probe(**kw))

    motion = _motion(merged.get("motion"), dim)

    # Snap the tank to a whole number of spacings so that fluid, wall and ghost particles form one lattice (no hole
    # or seam in a wall); fluid blocks and wall probes follow the moved faces.  Exact when l0 divides the tank.
    snapped = tuple(max(2, round(L / l0)) * l0 for L in tank)

    def snap(v, a):      # box faces to the lattice too, so that fluid, walls and obstacles form one lattice
        return min(max(round(v / l0) * l0, 0.0), snapped[a])

    fluid = tuple(dataclasses.replace(b, lo=tuple(snap(b.lo[a], a) for a in range(dim)),
                                      hi=tuple(snap(b.hi[a], a) for a in range(dim))) for b in fluid)
    snapped_obstacles = []
    for i, ob in enumerate(obstacles):
        if isinstance(ob, MeshObstacle):      # a mesh is not snapped: its particles are the lattice points inside it
            snapped_obstacles.append(ob)
            continue
        box = Box(tuple(snap(ob.lo[a], a) for a in range(dim)), tuple(snap(ob.hi[a], a) for a in range(dim)))
        if any(box.hi[a] <= box.lo[a] for a in range(dim)):
            raise CaseError(f"geometry.obstacles[{i}]: thinner than half a spacing (l0 = {l0}) on an axis once "
                            "snapped to the particle lattice; make it thicker or refine l0")
        snapped_obstacles.append(box)
    if any(b.hi[a] <= b.lo[a] for b in fluid for a in range(dim)):
        raise CaseError(f"geometry.fluid: a block is thinner than half a spacing (l0 = {l0}) once snapped to the "
                        "particle lattice; make it thicker or refine l0")
    moved = []
    for p in probes:
        if p.position:
            pos = []
            for a in range(len(p.position)):
                v = snapped[a] if abs(p.position[a] - tank[a]) <= tol else min(p.position[a], snapped[a])
                for ob, sob in zip(obstacles, snapped_obstacles):      # a probe on an obstacle face follows it
                    if isinstance(ob, MeshObstacle):
                        continue
                    if a < dim and abs(p.position[a] - ob.lo[a]) <= tol:
                        v = sob.lo[a]
                    elif a < dim and abs(p.position[a] - ob.hi[a]) <= tol:
                        v = sob.hi[a]
                pos.append(v)
            p = Probe(**{**p.__dict__, "position": tuple(pos)})
        moved.append(p)
    probes, tank, obstacles = moved, snapped, tuple(snapped_obstacles)

    return Case(name=top["name"], description=top["description"], reference=top["reference"], dim=dim,
                tank=tank, lid=g["lid"], headroom=g["headroom"], ghost_layers=g["ghost_layers"], fluid=fluid,
                obstacles=obstacles, walls=tuple(walls), **ph, **{k: v for k, v in nu.items()},
                **{k: (tuple(v) if isinstance(v, list) else v) for k, v in out.items()},
                probes=tuple(probes), motion=motion, render=sec["render"], raw=merged)


def _motion(raw, dim):
    """[motion] table -> taichi_mps.motion.Motion (None when absent)."""
    if raw is None:
        return None
    from .motion import Ramp, Rotation, Sinusoid, Table
    if not isinstance(raw, dict):
        raise CaseError("motion: expected a table")
    kind = raw.get("type")
    if kind not in MOTION_SCHEMA:
        raise CaseError(f"motion.type: {kind!r} is not one of {', '.join(map(repr, MOTION_SCHEMA))}")
    t = _check_table("motion", raw, MOTION_SCHEMA[kind])
    if kind == "rotation":
        axis = {"x": 0, "y": 1, "z": 2}[t["axis"]]
        if dim == 2 and axis != 1:
            raise CaseError(f"motion.axis: a 2-D tank (the x-z plane) turns about y, not {t['axis']}")
        if t["amplitude"] != 0 and t["omega"] <= 0:
            raise CaseError("motion.omega: a rotation with an amplitude needs omega > 0 (rad/s)")
        if t["amplitude"] == 0 and t["rate"] == 0:
            raise CaseError("motion: a rotation needs an amplitude (with omega) or a rate, in degrees (per second)")
        return Rotation(dim, axis=axis, center=tuple(float(v) for v in t["center"]),
                        amplitude=math.radians(t["amplitude"]), omega=t["omega"], phase=t["phase"],
                        start=t["start"], rate=math.radians(t["rate"]))
    if kind in ("sinusoid", "ramp"):
        axis = {"x": 0, "y": 1, "z": 2}[t["axis"]]
        if dim == 2:
            if axis == 1:
                raise CaseError("motion.axis: 'y' (sway) needs the 3-D form of the case (--dim 3)")
            axis = 0 if axis == 0 else 1
        if kind == "ramp":
            return Ramp(dim, axis=axis, acceleration_=t["acceleration"], ramp=t["ramp"], start=t["start"])
        return Sinusoid(dim, axis=axis, amplitude=t["amplitude"], omega=t["omega"], phase=t["phase"],
                        start=t["start"])
    if t["file"]:
        if t["times"] or t["displacement"] or t["rotation"] or t["orientation"]:
            raise CaseError("motion: give the table's rows either in file or as times/displacement/rotation/"
                            "orientation, not both")
        t.update(_motion_file(t["file"]))
    times = [_check_value(f"motion.times[{k}]", v, "float", None) for k, v in enumerate(t["times"])]
    if not t["displacement"] and not t["rotation"] and not t["orientation"]:
        raise CaseError("motion: a table needs displacement rows, rotation or orientation rows (degrees), or both, "
                        "one per time")
    if t["rotation"] and t["orientation"]:
        raise CaseError("motion: give rotation (about axis) or orientation ([roll, pitch, yaw]), not both")
    rows = [_project(_check_value(f"motion.displacement[{k}]", v, "vec3", None), dim)
            for k, v in enumerate(t["displacement"])] or [(0.0,) * dim] * len(times)
    angles = [math.radians(_check_value(f"motion.rotation[{k}]", v, "float", None))
              for k, v in enumerate(t["rotation"])]
    att = [tuple(math.radians(a) for a in _check_value(f"motion.orientation[{k}]", v, "vec3", None))
           for k, v in enumerate(t["orientation"])]
    if dim == 2 and any(a[0] or a[2] for a in att):
        raise CaseError("motion.orientation: a 2-D tank (the x-z plane) turns about y only: roll and yaw must be 0 "
                        "(use --dim 3)")
    if (len(times) < 2 or len(times) != len(rows) or (angles and len(angles) != len(times))
            or (att and len(att) != len(times))):
        raise CaseError("motion: times and displacement (and rotation or orientation) need the same length, at "
                        "least 2")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise CaseError("motion.times: must increase strictly")
    axis = {"x": 0, "y": 1, "z": 2}[t["axis"]]
    if angles and dim == 2 and axis != 1:
        raise CaseError(f"motion.axis: a 2-D tank (the x-z plane) turns about y, not {t['axis']}")
    return Table(dim, times=tuple(times), table=tuple(rows), angles=tuple(angles), axis=axis,
                 center=tuple(float(v) for v in t["center"]), orientation=tuple(att))


MOTION_FILE_COLUMNS = ("time", "dx", "dy", "dz", "rotation", "roll", "pitch", "yaw")


def _motion_file(path) -> dict:
    """A motion table's rows from a CSV file: {"times", "displacement", "rotation"} as the inline keys take them."""
    import numpy as np
    p = Path(path)
    if not p.is_file():
        raise CaseError(f"motion.file: {path} does not exist (a path relative to the case file)")
    try:
        with open(p) as f:
            header = [c.strip() for c in f.readline().split(",")]
            bad = [c for c in header if c not in MOTION_FILE_COLUMNS]
            if "time" not in header or bad or len(set(header)) != len(header):
                raise CaseError(f"motion.file: {p.name}: the header must name a 'time' column and any of "
                                f"{', '.join(MOTION_FILE_COLUMNS[1:])}, each once (got {','.join(header)})")
            rows = []
            for k, line in enumerate(f, start=2):
                if not line.strip():
                    continue
                vals = line.split(",")
                if len(vals) != len(header):
                    raise CaseError(f"motion.file: {p.name} line {k}: {len(vals)} values, expected {len(header)}")
                rows.append([float(v) for v in vals])
    except ValueError as e:
        raise CaseError(f"motion.file: {p.name}: not a number ({e})") from None
    if not rows:
        raise CaseError(f"motion.file: {p.name} has no rows")
    a = np.asarray(rows, float)
    if not np.all(np.isfinite(a)):
        raise CaseError(f"motion.file: {p.name} holds a value that is not finite")
    col = {c: a[:, k] for k, c in enumerate(header)}
    out = {"times": col["time"].tolist(), "displacement": [], "rotation": [], "orientation": []}
    z = np.zeros(len(a))
    if any(c in col for c in ("dx", "dy", "dz")):
        out["displacement"] = np.stack([col.get(c, z) for c in ("dx", "dy", "dz")], 1).tolist()
    if "rotation" in col:
        if any(c in col for c in ("roll", "pitch", "yaw")):
            raise CaseError(f"motion.file: {p.name}: give a 'rotation' column (about axis) or roll/pitch/yaw "
                            "columns, not both")
        out["rotation"] = col["rotation"].tolist()
    if any(c in col for c in ("roll", "pitch", "yaw")):
        out["orientation"] = np.stack([col.get(c, z) for c in ("roll", "pitch", "yaw")], 1).tolist()
    return out


# ----------------------------------------------------------------------------------------------------------------
def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``--set section.key=value`` (value in TOML syntax; bare words are taken as strings)."""
    if "=" not in text:
        raise CaseError(f"--set {text!r}: expected section.key=value, e.g. numerics.gamma=0.05")
    key, val = text.split("=", 1)
    path = [p for p in key.strip().split(".")]
    if len(path) < 2 or not all(path):
        raise CaseError(f"--set {text!r}: key must be section.key (sections: {', '.join(sorted(SCHEMA))}, dim2, dim3)")
    try:
        value = tomllib.loads(f"v = {val.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = val.strip()
    return path, value


def _override_items(overrides) -> list[tuple[list[str], Any, str]]:
    """(path, value, text) of each override: ``"section.key=value"`` strings (TOML values), or a dict
    ``{"section.key": value}`` of Python values."""
    if isinstance(overrides, dict):
        items = []
        for k, v in overrides.items():
            path = [p for p in str(k).strip().split(".")]
            if len(path) < 2 or not all(path):
                raise CaseError(f"override {k!r}: key must be section.key (sections: {', '.join(sorted(SCHEMA))}, "
                                "dim2, dim3)")
            items.append((path, list(v) if isinstance(v, tuple) else v, f"{k}={v!r}"))
        return items
    return [(*parse_override(t), t) for t in overrides]


def apply_overrides(raw: dict, overrides, dim: int | None = None) -> dict:
    """``raw`` with ``overrides`` set (see ``_override_items``).  An override of a top-level section (geometry,
    physics, numerics, output) also wins over the case's ``[dimN]`` table for the form that will run (``dim``, or
    the case's own): ``numerics.l0=0.05`` gives l0 = 0.05 even where ``[dim3.numerics]`` sets another l0."""
    raw = copy.deepcopy(raw)
    items = _override_items(overrides)
    d = dim if dim is not None else raw.get("dim", 2)
    dim_table = f"dim{d}"
    for path, value, text in list(items):
        if path[0] in ("geometry", "physics", "numerics", "output") and isinstance(raw.get(dim_table), dict):
            items.append(([dim_table] + path, value, text))
    for path, value, text in items:
        node = raw
        for p in path[:-1]:
            if p not in SECTIONS:
                raise CaseError(f"--set {text!r}: unknown section {p!r}; valid: {', '.join(sorted(SCHEMA))}, dim2, dim3")
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise CaseError(f"--set {text!r}: {p!r} is not a table")
        node[path[-1]] = value
    return raw


def list_cases() -> dict[str, Path]:
    return {p.stem: p for p in sorted(CASES_DIR.glob("*.toml"))}


def load_raw(name_or_path: str) -> dict:
    """Read a case by registry name (``cases/NAME.toml``) or by path to a TOML file."""
    p = Path(name_or_path)
    if not (p.suffix == ".toml" and p.exists()):
        cases = list_cases()
        if name_or_path not in cases:
            raise CaseError(f"unknown case {name_or_path!r}; available: {', '.join(cases)} (or a path to a .toml file)")
        p = cases[name_or_path]
    try:
        with open(p, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"{p}: not valid TOML ({e})") from None
    raw.setdefault("name", p.stem)
    _paths_absolute(raw, p.resolve().parent)
    return raw


def _paths_absolute(raw: dict, base: Path):
    """A mesh or motion file named relative to its case file, as an absolute path (in [geometry], [motion] and the
    [dimN] tables)."""
    for table in [raw] + [raw.get(k) for k in ("dim2", "dim3")]:
        if not isinstance(table, dict):
            continue
        geo = table.get("geometry")
        obs = [e for key in ("obstacles", "walls") for e in ((geo or {}).get(key) or [])] if isinstance(geo, dict) else []
        for ob in obs:
            if isinstance(ob, dict) and isinstance(ob.get("mesh"), str) and not Path(ob["mesh"]).is_absolute():
                ob["mesh"] = str(base / ob["mesh"])
        mo = table.get("motion")
        if isinstance(mo, dict) and isinstance(mo.get("file"), str) and mo["file"] and not Path(mo["file"]).is_absolute():
            mo["file"] = str(base / mo["file"])


def load_case(name_or_path: str, dim: int | None = None, overrides=()) -> Case:
    """The case ``name_or_path`` (a name from ``cases/`` or a .toml path) in its ``dim`` form (default: the case's),
    with ``overrides``: ``["numerics.l0=0.05", ...]`` or ``{"numerics.l0": 0.05}``.  A top-level override wins over
    the case's ``[dim2]``/``[dim3]`` table."""
    return resolve(apply_overrides(load_raw(name_or_path), overrides, dim), dim)


# ----------------------------------------------------------------------------------------------------------------
def dump_toml(d: dict) -> str:
    """Write the (restricted) structure of a case as TOML: scalars, arrays of scalars, tables, arrays of tables."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(v)

    lines: list[str] = []

    def table(prefix, t):
        simple = {k: v for k, v in t.items() if not isinstance(v, dict) and not _is_table_list(v)}
        for k, v in simple.items():
            lines.append(f"{k} = {val(v)}")
        for k, v in t.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                table(name, v)
            elif _is_table_list(v):
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table(name, item)

    table("", d)
    return "\n".join(lines) + "\n"


def _is_table_list(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)
