"""Initial particle sets built from a case: fluid blocks, the tank's wall and ghost layers, box obstacles.

Conventions (all in numpy, before any Taichi field exists):

* The tank's inner faces are the planes x_a = 0 and x_a = L_a.  Fluid particles sit at lo + (i + 1/2) l0 inside their
  block, so a block holds floor(size / l0) particles per axis and its volume is that count times l0^D.
* The tank is a whole number of spacings on each axis (``config.resolve`` snaps it to round(L / l0) l0), so the
  fluid, wall and ghost particles form one lattice and every wall particle has the lattice PND n0.
* The wall layer sits half a spacing behind each inner face (at -l0/2 and L + l0/2): its particles take part in the
  PPE (seed paper section II.F).  Behind it lie ``ghost_layers`` layers of ghost (dummy) particles that complete
  the particle number density near the wall; their pressure is interpolated, not solved.
* An open tank (``lid = false``) has no top layers; the simulation domain extends ``headroom`` above the walls.
* Box obstacles are solid blocks in the tank: their outer layer is wall, the next ``ghost_layers`` are ghosts.
  Mesh obstacles (3-D) are the lattice points inside a closed surface mesh (taichi_mps/mesh.py): those less than
  l0 below its surface are wall, the next ``ghost_layers`` spacings ghosts; the fluid loses the points inside.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .config import Case, MeshObstacle

FLUID, WALL, GHOST = 0, 1, 2
KIND_NAMES = {FLUID: "fluid", WALL: "wall", GHOST: "ghost"}


@dataclass
class ParticleSet:
    x: np.ndarray          # (N, dim) positions
    kind: np.ndarray       # (N,) FLUID / WALL / GHOST
    domain_lo: np.ndarray  # (dim,) lower corner of the simulation domain
    domain_hi: np.ndarray  # (dim,) upper corner
    v: np.ndarray | None = None   # (N, dim) initial velocities, when a fluid block has one (else at rest)

    def count(self, kind: int) -> int:
        return int(np.count_nonzero(self.kind == kind))


def _block_axis(lo: float, hi: float, l0: float) -> np.ndarray:
    n = int(np.floor((hi - lo) / l0 + 1e-6))
    return lo + (np.arange(n) + 0.5) * l0


def _fluid_blocks(case: Case):
    """(block, its lattice points) per fluid block, less the points inside a mesh obstacle."""
    meshes = [ob for ob in case.obstacles if isinstance(ob, MeshObstacle)]
    out = []
    for b in case.fluid:
        axes = [_block_axis(b.lo[a], b.hi[a], case.l0) for a in range(case.dim)]
        x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, case.dim)
        for ob in meshes:
            x = x[~_inside_mesh(case, ob, x)]
        if case.walls:                    # a tank from meshes holds the fluid inside them only
            keep = np.zeros(len(x), bool)
            for w in case.walls:
                keep |= _inside_mesh(case, w, x)
            x = x[keep]
        out.append((b, x))
    return out


def fluid_particles(case: Case, blocks=None) -> np.ndarray:
    """The fluid's lattice points (``blocks``: ``_fluid_blocks(case)`` if already at hand)."""
    xs = [x for _, x in (blocks if blocks is not None else _fluid_blocks(case))]
    return np.concatenate(xs) if xs else np.zeros((0, case.dim))


def fluid_velocities(case: Case, blocks=None) -> np.ndarray:
    """The fluid blocks' initial velocities, in the order of ``fluid_particles``: velocity + angular_velocity x
    (x - center) of each block (0 unless the case gives one)."""
    out = []
    for b, x in (blocks if blocks is not None else _fluid_blocks(case)):
        if case.dim == 2:
            x3 = np.stack([x[:, 0], np.zeros(len(x)), x[:, 1]], axis=1)
        else:
            x3 = x
        v3 = np.asarray(b.velocity, float) + np.cross(np.asarray(b.angular_velocity, float),
                                                      x3 - np.asarray(b.center, float))
        out.append(v3 if case.dim == 3 else v3[:, [0, 2]])
    return np.concatenate(out) if out else np.zeros((0, case.dim))


def _lattice_axes(lo, hi, l0: float, pad: float = 0.0) -> list:
    """The lattice's coordinates ((i + 1/2) l0 from the tank's corner, as the fluid's) over the box lo - pad ..
    hi + pad, per axis (3-D)."""
    return [(np.arange(math.floor((lo[a] - pad) / l0 - 0.5), math.ceil((hi[a] + pad) / l0 - 0.5) + 1) + 0.5) * l0
            for a in range(3)]


def mesh_wall_particles(case: Case, w: MeshObstacle) -> tuple[np.ndarray, np.ndarray]:
    """A tank from a closed mesh: the lattice points outside it within 1 + ghost_layers spacings of its surface, the
    wall layer those less than l0 from it (as the box tank's layer at l0/2 behind each face)."""
    from .mesh import depth, inside, load_mesh
    l0, band = case.l0, (1 + case.ghost_layers) * case.l0
    axes = _lattice_axes(w.lo, w.hi, l0, band)
    V, F = load_mesh(w.path, w.scale, w.rotate, w.translate)
    out = ~inside(V, F, axes).reshape(-1)
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)[out]
    d = depth(g, V, F, band)
    keep = d < band
    return g[keep], np.where(d[keep] < l0, WALL, GHOST)


def tank_particles(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """Wall and ghost particles of the tank: a shell of ``1 + ghost_layers`` layers around the inner box, or those
    of its [[geometry.walls]] meshes."""
    if case.walls:
        parts = [mesh_wall_particles(case, w) for w in case.walls]
        return np.concatenate([x for x, _ in parts]), np.concatenate([k for _, k in parts])
    l0, dim, layers = case.l0, case.dim, 1 + case.ghost_layers
    coords, depth = [], []
    for a in range(dim):
        n = int(round(case.tank[a] / l0))  # the tank is a whole number of spacings (config.resolve snaps it)
        inner = (np.arange(n) + 0.5) * l0
        below = -(np.arange(layers) + 0.5) * l0
        above = case.tank[a] + (np.arange(layers) + 0.5) * l0
        top_open = a == dim - 1 and not case.lid
        c = np.concatenate([below[::-1], inner] + ([] if top_open else [above]))
        d = np.concatenate([np.arange(layers, 0, -1), np.zeros(n, int)] + ([] if top_open else [np.arange(1, layers + 1)]))
        coords.append(c)
        depth.append(d)
    grids = np.meshgrid(*coords, indexing="ij")
    dgrids = np.meshgrid(*depth, indexing="ij")
    x = np.stack(grids, axis=-1).reshape(-1, dim)
    k = np.max(np.stack(dgrids, axis=-1).reshape(-1, dim), axis=1)
    keep = k > 0
    x, k = x[keep], k[keep]
    kind = np.where(k == 1, WALL, GHOST)
    return x, kind


def _mesh_lattice(case: Case, ob: MeshObstacle):
    """The lattice axes ((i + 1/2) l0 from the tank's corner, as the fluid's) over the mesh's box and which of its
    points lie inside the mesh."""
    return _mesh_lattice_cached(ob, case.l0)


@lru_cache(maxsize=8)
def _mesh_lattice_cached(ob: MeshObstacle, l0: float):
    from .mesh import inside, load_mesh
    axes = _lattice_axes(ob.lo, ob.hi, l0)
    V, F = load_mesh(ob.path, ob.scale, ob.rotate, ob.translate)
    return axes, inside(V, F, axes)


def _inside_mesh(case: Case, ob: MeshObstacle, x) -> np.ndarray:
    """Which lattice points of x lie inside the mesh."""
    axes, ins = _mesh_lattice(case, ob)
    idx = [np.rint(x[:, a] / case.l0 - 0.5).astype(np.int64) - np.rint(axes[a][0] / case.l0 - 0.5).astype(np.int64)
           for a in range(3)]
    ok = np.all([(idx[a] >= 0) & (idx[a] < len(axes[a])) for a in range(3)], axis=0)
    out = np.zeros(len(x), bool)
    out[ok] = ins[idx[0][ok], idx[1][ok], idx[2][ok]]
    return out


def mesh_obstacle_particles(case: Case, ob: MeshObstacle) -> tuple[np.ndarray, np.ndarray]:
    """The lattice points inside a mesh obstacle within 1 + ghost_layers spacings of its surface: the wall layer
    (depth < l0, as a box obstacle's outermost layer at l0/2) and ghost layers below it."""
    from .mesh import depth, load_mesh
    axes, ins = _mesh_lattice(case, ob)
    band = (1 + case.ghost_layers) * case.l0
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    V, F = load_mesh(ob.path, ob.scale, ob.rotate, ob.translate)
    d = np.full(len(g), band)
    m = ins.reshape(-1)
    d[m] = depth(g[m], V, F, band)
    keep = m & (d < band)
    inner = (g[:, 0] > 0) & (g[:, 1] > 0) & (g[:, 2] > 0)
    for a in range(3):
        inner &= g[:, a] < case.tank[a]
    keep &= inner                        # within the tank (the tank's own walls are there outside it)
    return g[keep], np.where(d[keep] < case.l0, WALL, GHOST)


def obstacle_particles(case: Case) -> tuple[np.ndarray, np.ndarray]:
    xs, kinds = [], []
    for b in case.obstacles:
        if isinstance(b, MeshObstacle):
            x, k = mesh_obstacle_particles(case, b)
            xs.append(x)
            kinds.append(k)
            continue
        axes = [_block_axis(b.lo[a], b.hi[a], case.l0) for a in range(case.dim)]
        idx = [np.arange(len(ax)) for ax in axes]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, case.dim)
        # depth from the box surface, in layers (1 = outermost)
        dg = [np.minimum(i, len(i) - 1 - i) + 1 for i in idx]
        d = np.min(np.stack(np.meshgrid(*dg, indexing="ij"), axis=-1).reshape(-1, case.dim), axis=1)
        keep = d <= 1 + case.ghost_layers
        xs.append(g[keep])
        kinds.append(np.where(d[keep] == 1, WALL, GHOST))
    if not xs:
        return np.zeros((0, case.dim)), np.zeros(0, int)
    return np.concatenate(xs), np.concatenate(kinds)


def build_particles(case: Case) -> ParticleSet:
    """All particles of the scene ordered by kind: fluid, then wall (tank, then obstacles), then ghost.

    The order is an invariant the solver relies on: the PPE's rows are the first ``fluid + wall`` particles, so its
    matrix and CG vectors are not allocated for the ghosts (a third of a 3-D scene)."""
    blocks = _fluid_blocks(case)
    xf = fluid_particles(case, blocks)
    xw, kw = tank_particles(case)
    xo, ko = obstacle_particles(case)
    x = np.concatenate([xf, xw, xo])
    kind = np.concatenate([np.full(len(xf), FLUID), kw, ko]).astype(np.int32)
    layers = 1 + case.ghost_layers
    pad = (layers + 1) * case.l0
    lo = np.full(case.dim, -pad)
    hi = np.array(case.tank, dtype=float) + pad
    if not case.lid:
        hi[-1] = case.tank[-1] + max(case.headroom, pad)
    if case.motion is not None:  # the domain covers the tank wherever its prescribed motion takes it
        lo, hi = case.motion.bounds(lo, hi, case.t_end)
    # within each kind, the particles go in the order of the neighbour grid's cells (cell size = the larger
    # effective radius, row-major as in grid.cell_id), so that one cell's particles lie together in memory
    h = max(case.re_pnd, case.re_lap) * case.l0
    c = np.floor((x - lo) / h).astype(np.int64)
    order = np.lexsort([c[:, a] for a in reversed(range(case.dim))] + [kind])
    x, kind = x[order], kind[order]
    v = None
    if any(b.moving() for b in case.fluid):
        v = np.concatenate([fluid_velocities(case, blocks), np.zeros((len(x) - len(xf), case.dim))])[order]
    return ParticleSet(x=x, kind=kind, domain_lo=lo, domain_hi=hi, v=v)
