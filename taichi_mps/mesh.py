"""Solids from a closed triangle mesh (STL, OBJ, PLY, VTK/VTU, read with meshio): the lattice points inside it, and
their depth below its surface, for the wall and ghost layers of a mesh obstacle (issue #18).

Only a case with a mesh obstacle imports this module.  Everything here runs once, on the host, with numpy:

* ``load_mesh``: the triangles, scaled, rotated (degrees about x, then y, then z) and translated, with duplicate
  vertices merged; refuses a mesh that is not closed (an edge that does not border exactly two triangles), since
  inside and outside are not defined for it.
* ``inside``: lattice points inside the mesh, by the parity of the mesh's crossings of a vertical ray above each
  point (one pass over the triangles, for whole lattice columns at once).
* ``depth``: the distance from each point to the nearest triangle (exact point-triangle distance), for points
  within a band of the surface; farther ones get the band.
"""
import math
from pathlib import Path

import numpy as np


class MeshError(ValueError):
    pass


def _rotation(deg) -> np.ndarray:
    """Rotation by deg = [rx, ry, rz] degrees about x, then y, then z (fixed axes)."""
    out = np.eye(3)
    for axis, a in enumerate(deg):
        c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
        R = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        out = R @ out
    return out


def load_mesh(path, scale=1.0, rotate=(0.0, 0.0, 0.0), translate=(0.0, 0.0, 0.0)):
    """(vertices (n, 3), triangles (m, 3)) of a closed surface mesh file, transformed: x -> R (scale x) + translate."""
    import meshio
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} not found")
    import warnings
    try:
        with warnings.catch_warnings():          # meshio's binary-STL size probe overflows a numpy scalar: harmless
            warnings.simplefilter("ignore", RuntimeWarning)
            m = meshio.read(str(path))
    except Exception as e:               # meshio raises many kinds for a file it cannot read
        raise MeshError(f"mesh file {str(path)!r}: cannot read it ({type(e).__name__}: {e})") from None
    tris = [c.data for c in m.cells if c.type == "triangle"]
    if not tris:
        raise MeshError(f"mesh file {str(path)!r} has no triangles (cell types: "
                        f"{', '.join(sorted({c.type for c in m.cells})) or 'none'})")
    F = np.concatenate(tris).astype(np.int64)
    V = np.asarray(m.points, float)[:, :3]
    V = (V * np.asarray(scale, float)) @ _rotation(rotate).T + np.asarray(translate, float)
    # merge duplicate vertices (STL repeats them per triangle), to a tolerance relative to the mesh's size
    tol = 1e-9 * max(1.0, float(np.abs(V).max()))
    key = np.round(V / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    V, F = V[first], inv.reshape(-1)[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]      # degenerate triangles
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts != 2):
        raise MeshError(f"mesh file {str(path)!r} is not closed: {int(np.count_nonzero(counts != 2))} edges do not "
                        "border exactly two triangles, so it has no inside (close its holes, or merge its vertices)")
    return V, F


def inside(V, F, axes) -> np.ndarray:
    """Boolean grid (len(axes[0]), len(axes[1]), len(axes[2])): lattice point (x_i, y_j, z_k) inside the mesh.

    A point is inside when a vertical ray upwards from it crosses the surface an odd number of times; the columns
    (x_i, y_j) of each triangle's footprint are tested at once (barycentric coordinates in the x-y plane)."""
    ax, ay, az = (np.asarray(a, float) for a in axes)
    # the rays pass a hair beside the lattice columns, at irrational offsets, so that none runs exactly through an
    # edge or a vertex (where two triangles would count it twice, or neither); the inside/outside answer is that of
    # the lattice point unless the surface passes within that hair of it
    scale = max(1.0, float(np.abs(V).max()))
    ax = ax + 1.2345678e-9 * math.sqrt(2.0) * scale
    ay = ay + 1.2345678e-9 * math.sqrt(3.0) * scale
    crossings = [[] for _ in range(len(ax) * len(ay))]
    T = V[F]                                             # (m, 3 vertices, 3)
    for tri in T:
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = tri
        det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        if abs(det) < 1e-300:
            continue                                     # a vertical triangle: no ray crosses it
        i0, i1 = np.searchsorted(ax, min(x0, x1, x2)), np.searchsorted(ax, max(x0, x1, x2), side="right")
        j0, j1 = np.searchsorted(ay, min(y0, y1, y2)), np.searchsorted(ay, max(y0, y1, y2), side="right")
        if i0 >= i1 or j0 >= j1:
            continue
        X, Y = np.meshgrid(ax[i0:i1], ay[j0:j1], indexing="ij")
        l0 = ((y1 - y2) * (X - x2) + (x2 - x1) * (Y - y2)) / det
        l1 = ((y2 - y0) * (X - x2) + (x0 - x2) * (Y - y2)) / det
        l2 = 1.0 - l0 - l1
        hit = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        for a, b in zip(*np.nonzero(hit)):
            crossings[(i0 + a) * len(ay) + j0 + b].append(l0[a, b] * z0 + l1[a, b] * z1 + l2[a, b] * z2)
    out = np.zeros((len(ax), len(ay), len(az)), bool)
    for c, zs in enumerate(crossings):
        if zs:
            zs = np.sort(zs)
            above = len(zs) - np.searchsorted(zs, az, side="right")
            out[c // len(ay), c % len(ay)] = above % 2 == 1
    return out


def _point_triangle_distance(P, a, b, c) -> np.ndarray:
    """Distance from each point of P (n, 3) to the triangle abc (closest-point regions, Ericson 2005, 5.1.5)."""
    ab, ac, ap = b - a, c - a, P - a
    d1, d2 = ap @ ab, ap @ ac
    bp = P - b
    d3, d4 = bp @ ab, bp @ ac
    cp = P - c
    d5, d6 = cp @ ab, cp @ ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v = np.where(den != 0, vb / den, 0.0)
        w = np.where(den != 0, vc / den, 0.0)
        Q = a + np.outer(v, ab) + np.outer(w, ac)                            # inside the face
        # edges
        v_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        v_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        w_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    reg = [((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, P.shape)),
           ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, P.shape)),
           ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, P.shape)),
           ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + np.outer(v_ab, ab)),
           ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + np.outer(v_ac, ac)),
           ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + np.outer(w_bc, c - b))]
    done = np.zeros(len(P), bool)
    for m, q in reg:                  # the Voronoi regions of the vertices and edges; the rest is the face's
        m = m & ~done
        Q[m] = q[m]
        done |= m
    return np.linalg.norm(P - Q, axis=1)


def depth(points, V, F, band: float) -> np.ndarray:
    """Distance from each point (n, 3) to the mesh surface, for points within ``band`` of it (``band`` beyond)."""
    P = np.asarray(points, float)
    out = np.full(len(P), float(band))
    if not len(P):
        return out
    lo, hi = P.min(axis=0), P.max(axis=0)
    # bucket the points on a grid of cell size band, so that each triangle looks at the points near it only
    h = float(band)
    cell = np.floor((P - lo) / h).astype(np.int64)
    shape = cell.max(axis=0) + 1
    flat = (cell[:, 0] * shape[1] + cell[:, 1]) * shape[2] + cell[:, 2]
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(int(np.prod(shape)) + 1))
    for tri in V[F]:
        tlo = np.floor((tri.min(axis=0) - h - lo) / h).astype(np.int64)
        thi = np.floor((tri.max(axis=0) + h - lo) / h).astype(np.int64)
        if np.any(thi < 0) or np.any(tlo >= shape):
            continue
        tlo, thi = np.maximum(tlo, 0), np.minimum(thi, shape - 1)
        ids = []
        for i in range(tlo[0], thi[0] + 1):
            for j in range(tlo[1], thi[1] + 1):
                c0 = (i * shape[1] + j) * shape[2]
                ids.append(order[starts[c0 + tlo[2]]:starts[c0 + thi[2] + 1]])
        ids = np.concatenate(ids) if ids else np.zeros(0, np.int64)
        if len(ids):
            d = _point_triangle_distance(P[ids], tri[0], tri[1], tri[2])
            np.minimum.at(out, ids, d)
    return out
