"""The PPE's Laplacian (``numerics.laplacian``), a strategy each, chosen from the case.

Each gives the weight K(r) of a neighbour in the PPE rows and the constant c of

    <lap p>_i = c sum_j (p_j - p_i) K(r_ij),   K = 0 for r >= re_lap,

with c set on the ideal lattice so that the sum is the exact Laplacian of a quadratic field there:
sum_j K x_ij x_ij^T = (sum_j K r^2 / D) I by the lattice's symmetry, so c = 2D / sum_lattice K r^2.

* ``eq6`` (the paper's): K = W(r), the kernel of eq. (3), and c = 2D / (n0 lambda) (eq. 6 and 7;
  n0 lambda = sum W r^2 on the lattice, the same constant).
* ``hl``: Khayyer & Gotoh's higher-order Laplacian (2010, Appl. Ocean Res. 32; 3-D: 2012, Appl. Math. Model.
  36), the divergence of the kernel-weighted gradient, d^2W/dr^2 - (3 - D)/r dW/dr (in 2-D W'' - W'/r, in 3-D
  W''), here of eq. (3)'s kernel, with s = 0.85 r + 0.15 re:

      W' = -0.85 re / s^2,   W'' = 2 (0.85)^2 re / s^3,

  and normalised on the lattice as above instead of by 1/n0 (with the original kernel re/r - 1 K&G's 1/n0
  is not the lattice's constant; with this kernel it is not either), in units of re^-2 so that f16 storage
  holds it (K re^2 is at most 2 (0.85)^2 / 0.15^3 = 428 in 3-D).  It weights near neighbours more than W does
  (at l0 about 15 times its value at re, where W is 0) and K&G report it reduces the pressure's noise.  It is
  not zero at re: a neighbour that crosses re changes its row by K(re), as with K&G's kernel.

The viscous term keeps eq. (6) (``Operators.lap_v_term``): the option is the PPE's.  Measured effect in
docs/method.md ("The PPE's Laplacian: Khayyer & Gotoh's higher-order form").
"""
from __future__ import annotations

import math

import taichi as ti

from .lattice import _offsets, lattice_constants, weight as _w
from .operators import weight as _kernel

A_K = 0.85          # eq. (3): W = re / (A_K r + (1 - A_K) re) - 1


def hl_weight(r: float, re: float, dim: int) -> float:
    """K of ``hl`` times re^2 (plain Python: the lattice sum and the tests)."""
    if r >= re:
        return 0.0
    s = A_K * r + (1.0 - A_K) * re
    k = 2.0 * A_K * A_K * re ** 3 / s ** 3
    if dim == 2:
        k += A_K * re ** 3 / (r * s * s)
    return k


@ti.data_oriented
class KernelLaplacian:
    """``eq6``: see the module's doc."""
    name = "eq6"

    def __init__(self, dim: int, l0: float, re: float):
        self.dim, self.l0, self.re = int(dim), float(l0), float(re)
        self.c = self.lattice_c()

    def lattice_c(self) -> float:
        """c = 2D / (n0 lambda), computed as solver.py's lattice constants are (eq. 6 and 7)."""
        lat = lattice_constants(self.dim, self.l0, self.re)
        return 2.0 * self.dim / (lat.n0 * lat.lambda0)

    def weight_py(self, r: float) -> float:
        return _w(r, self.re)

    def lattice_sum(self) -> float:
        """sum_j K r^2 over the ideal lattice's neighbours within re (n0 lambda for eq. 6)."""
        tot = 0.0
        for _, q in _offsets(self.dim, self.re / self.l0):
            r = q * self.l0
            tot += self.weight_py(r) * r * r
        return tot

    @ti.func
    def weight(self, r):
        return _kernel(r, self.re)            # eq. (3), without a branch (operators.weight)


@ti.data_oriented
class HigherOrderLaplacian(KernelLaplacian):
    """``hl``: see the module's doc."""
    name = "hl"

    def __init__(self, dim: int, l0: float, re: float):
        self.r_min = 1e-6 * float(re)      # coincident particles: the 2-D term's 1/r held finite
        super().__init__(dim, l0, re)

    def weight_py(self, r: float) -> float:
        return hl_weight(r, self.re, self.dim)

    def lattice_c(self) -> float:
        return 2.0 * self.dim / self.lattice_sum()

    @ti.func
    def weight(self, r):
        re = self.re
        s = A_K * r + (1.0 - A_K) * re
        k = 2.0 * A_K * A_K * re * re * re / (s * s * s)
        if ti.static(self.dim == 2):
            k += A_K * re * re * re / (ti.max(r, self.r_min) * s * s)
        return ti.select(r < re, k, 0.0)


LAPLACIANS = {"eq6": KernelLaplacian, "hl": HigherOrderLaplacian}


def lattice_laplacian_check(lap, dim: int) -> float:
    """The Laplacian of phi = x^2 / 2 on the ideal lattice, c sum_j K(r_j) x_j^2 / 2: 1 when c normalises K
    (tests/test_lattice.py)."""
    tot = 0.0
    for idx, q in _offsets(dim, lap.re / lap.l0):
        r = q * lap.l0
        tot += lap.weight_py(r) * (idx[0] * lap.l0) ** 2 / 2.0
    return lap.c * tot if math.isfinite(tot) else float("nan")
