"""n0, lambda and |F|0 against sums written out by hand for the ideal lattice (independent of lattice.py's loops)."""
import math

import pytest

from taichi_mps.lattice import lattice_constants, weight


def W(r, re):
    return re / (0.85 * r + 0.15 * re) - 1.0 if r < re else 0.0


def test_kernel_eq3():
    assert weight(0.0, 1.0) == pytest.approx(1 / 0.15 - 1)
    assert weight(1.0, 1.0) == 0.0
    assert weight(2.0, 1.0) == 0.0
    assert weight(0.5, 1.0) == pytest.approx(1 / (0.425 + 0.15) - 1)


@pytest.mark.parametrize("l0", [1.0, 0.01])
def test_2d_re21_hand_sum(l0):
    re = 2.1 * l0
    # neighbours: 4 at l0, 4 at sqrt2 l0, 4 at 2 l0 (sqrt5 = 2.236 > 2.1)
    n0 = 4 * W(l0, re) + 4 * W(math.sqrt(2) * l0, re) + 4 * W(2 * l0, re)
    lam = (4 * W(l0, re) * l0**2 + 4 * W(math.sqrt(2) * l0, re) * 2 * l0**2 + 4 * W(2 * l0, re) * 4 * l0**2) / n0
    c = lattice_constants(2, l0, re)
    assert c.neighbours == 12
    assert c.n0 == pytest.approx(n0, rel=1e-12)
    assert c.lambda0 == pytest.approx(lam, rel=1e-12)


def test_3d_re21_hand_sum():
    l0, re = 1.0, 2.1
    # 6 at 1, 12 at sqrt2, 8 at sqrt3, 6 at 2
    shells = [(6, 1.0), (12, math.sqrt(2)), (8, math.sqrt(3)), (6, 2.0)]
    n0 = sum(k * W(r, re) for k, r in shells)
    lam = sum(k * W(r, re) * r * r for k, r in shells) / n0
    c = lattice_constants(3, l0, re)
    assert c.neighbours == 32
    assert c.n0 == pytest.approx(n0, rel=1e-12)
    assert c.lambda0 == pytest.approx(lam, rel=1e-12)


def test_2d_re40_count_and_f0():
    c = lattice_constants(2, 1.0, 4.0)
    # integer points with 0 < x^2 + y^2 < 16
    assert c.neighbours == sum(1 for x in range(-4, 5) for y in range(-4, 5) if 0 < x * x + y * y < 16)
    # flat surface (2-D, re = 2.1): below-layer neighbours (0,-1), (+-1,-1), (0,-2); own layer contributes no z
    re = 2.1
    f = (1.0 * W(1, re) + 2 * (1 / math.sqrt(2)) * W(math.sqrt(2), re) + 1.0 * W(2, re))
    c21 = lattice_constants(2, 1.0, re)
    assert c21.f0 == pytest.approx(2 / c21.n0 * f, rel=1e-12)


@pytest.mark.parametrize("dim,q", [(2, 3.1), (3, 2.1), (2, 2.1), (3, 3.1)])
def test_ppe_laplacians_are_exact_on_a_quadratic_on_the_lattice(dim, q):
    """Both PPE Laplacians (numerics.laplacian) give lap(x^2 / 2) = 1 on the ideal lattice: their constant c
    normalises their weight.  Catches HL left with eq. (6)'s constant, a wrong 2-D term, or a lattice sum over the
    wrong radius.  And eq. (6)'s c is the operators' 2D / (n0 lambda)."""
    from taichi_mps.laplacian import HigherOrderLaplacian, KernelLaplacian, hl_weight, lattice_laplacian_check
    l0 = 0.01
    eq6, hl = KernelLaplacian(dim, l0, q * l0), HigherOrderLaplacian(dim, l0, q * l0)
    assert lattice_laplacian_check(eq6, dim) == pytest.approx(1.0, rel=1e-12)
    assert lattice_laplacian_check(hl, dim) == pytest.approx(1.0, rel=1e-12)
    lat = lattice_constants(dim, l0, q * l0)
    assert eq6.c == pytest.approx(2 * dim / (lat.n0 * lat.lambda0), rel=1e-14)
    # HL's weight is not eq. (6)'s, so neither is its constant; and in 2-D it has the W'/r term (it would be the
    # 3-D weight without it)
    assert abs(hl.c / eq6.c - 1) > 0.5
    re = q * l0
    assert (hl_weight(l0, re, 2) > hl_weight(l0, re, 3)) and hl_weight(re, re, dim) == 0.0
