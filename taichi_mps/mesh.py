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
    """Distance from each point of P (n, 3) to the triangle abc (closest-point regions, Ericson 2005, 5.1.5); a, b, c
    are one triangle's corners (3,) or one triangle per point (n, 3)."""
    def dot(u, v):
        return np.einsum("ij,ij->i", u, v) if u.ndim == 2 and v.ndim == 2 else u @ v
    a, b, c = (np.broadcast_to(q, P.shape) for q in (a, b, c))
    ab, ac, ap = b - a, c - a, P - a
    d1, d2 = dot(ap, ab), dot(ap, ac)
    bp = P - b
    d3, d4 = dot(bp, ab), dot(bp, ac)
    cp = P - c
    d5, d6 = dot(cp, ab), dot(cp, ac)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v = np.where(den != 0, vb / den, 0.0)
        w = np.where(den != 0, vc / den, 0.0)
        Q = a + v[:, None] * ab + w[:, None] * ac                            # inside the face
        # edges
        v_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        v_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        w_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    reg = [((d1 <= 0) & (d2 <= 0), lambda: a),
           ((d3 >= 0) & (d4 <= d3), lambda: b),
           ((d6 >= 0) & (d5 <= d6), lambda: c),
           ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: a + v_ab[:, None] * ab),
           ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: a + v_ac[:, None] * ac),
           ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), lambda: b + w_bc[:, None] * (c - b))]
    done = np.zeros(len(P), bool)
    for m, q in reg:                  # the Voronoi regions of the vertices and edges; the rest is the face's
        m = m & ~done
        if m.any():
            Q[m] = q()[m]
        done |= m
    return np.linalg.norm(P - Q, axis=1)


def _expand(counts):
    """For counts (n,): the owner of each of sum(counts) items and its rank within its owner."""
    owner = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    return owner, np.arange(int(counts.sum())) - first[owner]


def depth(points, V, F, band: float, pairs_per_batch: int = 400_000) -> np.ndarray:
    """Distance from each point (n, 3) to the mesh surface, for points within ``band`` of it (``band`` beyond).

    The points are bucketed on a grid of cell size ``band``; each triangle is paired with the points of the cells
    its box widened by ``band`` touches; the pairs within ``band`` of the triangle's box get the exact
    point-triangle distance, in batches of about ``pairs_per_batch`` (numpy over the pairs, not a Python loop over
    the triangles)."""
    P = np.asarray(points, float)
    out = np.full(len(P), float(band))
    if not len(P) or not len(F):
        return out
    lo = P.min(axis=0)
    h = float(band)
    cell = np.floor((P - lo) / h).astype(np.int64)
    shape = cell.max(axis=0) + 1
    flat = (cell[:, 0] * shape[1] + cell[:, 1]) * shape[2] + cell[:, 2]
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(int(np.prod(shape)) + 1))
    T = V[F]
    tlo = np.floor((T.min(axis=1) - h - lo) / h).astype(np.int64)
    thi = np.floor((T.max(axis=1) + h - lo) / h).astype(np.int64)
    near = ~(np.any(thi < 0, axis=1) | np.any(tlo >= shape, axis=1))
    T, tlo, thi = T[near], np.maximum(tlo[near], 0), np.minimum(thi[near], shape - 1)
    ext = thi - tlo + 1
    bmin, bmax = T.min(axis=1), T.max(axis=1)
    per_tri = 27 * max(1, len(P) // max(1, int(np.count_nonzero(np.diff(starts)))))   # a guess of pairs per triangle
    step = max(1, pairs_per_batch // per_tri)
    for s0 in range(0, len(T), step):
        ex, tl = ext[s0:s0 + step], tlo[s0:s0 + step]
        # (triangle, cell) pairs over each triangle's cell box
        tri, k = _expand(ex.prod(axis=1))
        e = ex[tri]
        ck = tl[tri] + np.stack([k // (e[:, 1] * e[:, 2]), (k // e[:, 2]) % e[:, 1], k % e[:, 2]], axis=1)
        cid = (ck[:, 0] * shape[1] + ck[:, 1]) * shape[2] + ck[:, 2]
        cnt = starts[cid + 1] - starts[cid]
        # (triangle, point) pairs, in batches
        pair_cell, rank = _expand(cnt)
        for b0 in range(0, len(pair_cell), pairs_per_batch):
            pc, rk = pair_cell[b0:b0 + pairs_per_batch], rank[b0:b0 + pairs_per_batch]
            pid = order[starts[cid[pc]] + rk]
            ti_ = s0 + tri[pc]
            # the distance to the triangle's box bounds the distance to the triangle: only pairs within the band
            # of the box need the exact distance (about a sixth of them)
            X = P[pid]
            gap = np.maximum(np.maximum(bmin[ti_] - X, X - bmax[ti_]), 0.0)
            m = np.einsum("ij,ij->i", gap, gap) < h * h
            pid, ti_ = pid[m], ti_[m]
            tt = T[ti_]
            d = _point_triangle_distance(X[m], tt[:, 0], tt[:, 1], tt[:, 2])
            np.minimum.at(out, pid, d)
    return out
