"""Slabs along one axis of the cell grid, their zones (slab + halo) and the load balance that moves the cuts."""
import numpy as np


class SlabDecomposition:
    """``size`` slabs along ``axis``: rank r owns lo <= x[axis] < hi with (lo, hi) = (cuts[r], cuts[r + 1]) (the first
    and last are open), and holds the particles of its zone [lo - halo, hi + halo).  Cuts lie on the grid's cell
    boundaries (``origin + k h``)."""

    def __init__(self, size: int, axis: int, origin: float, h: float, ncell: int, halo: float):
        self.size, self.axis = int(size), int(axis)
        self.origin, self.h, self.ncell = float(origin), float(h), int(ncell)
        self.halo = float(halo)
        self.cells = np.linspace(0, ncell, size + 1).round().astype(np.int64)   # cut k at cell boundary cells[k]

    @property
    def cuts(self) -> np.ndarray:
        c = self.origin + self.cells * self.h
        c = c.astype(np.float64)
        c[0], c[-1] = -np.inf, np.inf
        return c

    def owner(self, coord: np.ndarray) -> np.ndarray:
        """The rank that owns each coordinate (along the axis); non-finite ones go to rank 0."""
        inner = self.cuts[1:-1]
        out = np.searchsorted(inner, np.where(np.isfinite(coord), coord, -np.inf), side="right")
        return out.astype(np.int32)

    def in_zone(self, coord: np.ndarray, r: int) -> np.ndarray:
        c = self.cuts
        return (coord >= c[r] - self.halo) & (coord < c[r + 1] + self.halo)

    def zone_cells(self, r: int, margin: int = 0) -> tuple:
        """The cell columns [c0, c1) that hold rank r's zone, widened by ``margin`` columns on each side (within the
        grid)."""
        w = int(np.ceil(self.halo / self.h))
        return (max(0, int(self.cells[r]) - w - margin), min(self.ncell, int(self.cells[r + 1]) + w + margin))

    def balance(self, counts_per_cell: np.ndarray) -> np.ndarray:
        """Cuts at the cell boundaries that split the (global) work per cell column into ``size`` near-equal parts:
        cut k at the first boundary where the cumulative work reaches k/size of the total.  Returns the new cell
        boundaries (the decomposition takes them)."""
        w = np.asarray(counts_per_cell, dtype=np.float64)
        cum = np.concatenate([[0.0], np.cumsum(w)])
        total = cum[-1]
        cells = np.zeros(self.size + 1, dtype=np.int64)
        cells[-1] = self.ncell
        if total <= 0:
            return np.linspace(0, self.ncell, self.size + 1).round().astype(np.int64)
        for k in range(1, self.size):
            b = int(np.searchsorted(cum, k * total / self.size, side="left"))
            cells[k] = min(max(b, cells[k - 1] + 1), self.ncell - (self.size - k))   # every slab >= one cell
        return cells

    def imbalance(self, counts: np.ndarray) -> float:
        """max / mean of the per-rank work (1 = perfect)."""
        c = np.asarray(counts, dtype=np.float64)
        return float(c.max() / c.mean()) if c.mean() > 0 else 1.0
