"""Reference constants of MPS computed on the ideal particle lattice.

MPS normalises its operators with constants taken from a particle that sits inside a perfect square (2-D) or cubic
(3-D) lattice of spacing ``l0`` (Koshizuka & Oka 1996; seed paper section II.C):

* ``n0``      the particle number density, eq. (9):  n0 = sum_{j != i} W(|r_j - r_i|)
* ``lambda0`` the Laplacian correction, eq. (7):     lambda0 = sum W r^2 / sum W
* ``F0``      the neighbour-asymmetry magnitude of a particle on a flat free surface, eq. (10)-(12): the lattice is cut
  by a plane through the particle and only the half-space below it (plus the particle's own layer) is kept.

Everything here is plain Python/numpy: it runs once per case, before any Taichi field exists.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass


def weight(r: float, re: float) -> float:
    """Modified MPS kernel of Zhang & Wan (2012), seed paper eq. (3).

    W(r) = re / (0.85 r + 0.15 re) - 1 for 0 <= r < re, else 0.  Finite at r = 0 (W(0) = 1/0.15 - 1).
    """
    if r >= re:
        return 0.0
    return re / (0.85 * r + 0.15 * re) - 1.0


def _offsets(dim: int, re_over_l0: float):
    """Integer lattice offsets j != 0 with |j| < re/l0 (the neighbours of a lattice particle)."""
    m = int(math.ceil(re_over_l0))
    for idx in itertools.product(range(-m, m + 1), repeat=dim):
        if any(idx):
            r = math.sqrt(sum(k * k for k in idx))
            if r < re_over_l0:
                yield idx, r


@dataclass(frozen=True)
class LatticeConstants:
    """n0, lambda0 and F0 for one effective radius, all in physical units (spacing l0)."""

    dim: int
    l0: float
    re: float
    n0: float
    lambda0: float
    f0: float
    neighbours: int


def lattice_constants(dim: int, l0: float, re: float) -> LatticeConstants:
    """Compute n0 (eq. 9), lambda0 (eq. 7) and |F|0 (eq. 10, flat surface) on the ideal lattice.

    ``re`` is the effective radius in metres.  The lattice sums are exact finite sums over integer offsets.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    if not (l0 > 0 and re > l0):
        raise ValueError(f"need 0 < l0 < re, got l0={l0}, re={re}")
    q = re / l0
    n0 = 0.0
    wr2 = 0.0
    count = 0
    f_vert = 0.0  # vertical component of eq. (10) for a particle on a flat surface
    for idx, r in _offsets(dim, q):
        w = weight(r * l0, re)
        n0 += w
        wr2 += w * (r * l0) ** 2
        count += 1
        # Half-space lattice: keep neighbours with vertical offset <= 0 (the layer of the particle and below).
        if idx[-1] <= 0:
            # (r_i - r_j)/|r_i - r_j| has vertical component -idx[-1]/r (j below i -> points up).
            f_vert += (-idx[-1] / r) * w
    lambda0 = wr2 / n0
    f0 = dim / n0 * abs(f_vert)
    return LatticeConstants(dim=dim, l0=l0, re=re, n0=n0, lambda0=lambda0, f0=f0, neighbours=count)
