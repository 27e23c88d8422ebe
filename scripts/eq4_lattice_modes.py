"""Lattice modes of eq. 4's absolute-pressure term (issue #15, docs/study.md "Eq. 4 in 3-D at the paper's size").

Eq. 4's pair force on i from j is -(1/rho) (D/n0) (p_i + p_j) x_ij W(r)/r^2.  Under a uniform pressure p0 it is a
lattice of repulsive pairs, each pushing with 2 p0 W(r)/r: a compressed lattice.  For a displacement wave
u_j = U exp(i k . x_j) the linearised force is  u'' = (p0/rho) (D/n0) Phi(k) U / l0^2  with

    Phi(k) = sum_j J(x_j) (1 - cos k . x_j),   J = d/dx [2 x W(|x|)/|x|^2]   (lattice units, l0 = 1).

A negative eigenvalue of (D/n0) Phi is a restoring (longitudinal) mode, a positive one a mode that grows (the
compressed lattice buckles sideways) at sigma = sqrt(eig p0/rho)/l0.  With p0 = rho g H and the step dt = C l0 /
sqrt(2 g H) of Courant number C, sigma dt = C sqrt(eig / 2), whatever l0: the growth per step of the deepest water.
The p^ form's pair, (p_j - p^_i), has no such term.  Prints, per dimension and radius, the largest growth eigenvalue
over the Brillouin zone and sigma dt at Courant 0.3.

    python scripts/eq4_lattice_modes.py
"""
import itertools

import numpy as np

from taichi_mps.lattice import _offsets, lattice_constants, weight


def modes(dim, re, courant=0.3, samples=13):
    pts = [np.array(idx, float) for idx, _ in _offsets(dim, re)]
    n0 = lattice_constants(dim, 1.0, re).n0

    def pair(x):
        r = np.linalg.norm(x)
        return 2.0 * x * weight(r, re) / (r * r)

    def jac(x, h=1e-6):
        return np.array([(pair(x + h * e) - pair(x - h * e)) / (2 * h) for e in np.eye(dim)]).T

    js = [jac(p) for p in pts]
    grow, at, restore = 0.0, None, 0.0
    for k in itertools.product(np.linspace(0.0, np.pi, samples), repeat=dim):
        k = np.array(k)
        phi = sum(j * (1.0 - np.cos(k @ p)) for j, p in zip(js, pts)) * dim / n0
        lam = np.linalg.eigvalsh(0.5 * (phi + phi.T))
        if lam.max() > grow:
            grow, at = float(lam.max()), k / np.pi
        restore = min(restore, float(lam.min()))
    return len(pts), n0, grow, at, restore, courant * np.sqrt(grow / 2.0)


if __name__ == "__main__":
    print("| dim | re / l0 | neighbours | n0 | largest growth eig | at k l0 / pi | sigma dt, Courant 0.3 | largest restoring eig |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for dim, re in ((3, 2.1), (3, 2.3), (3, 2.6), (3, 3.1), (2, 2.1), (2, 3.1)):
        n, n0, g, at, r, sdt = modes(dim, re)
        print(f"| {dim} | {re} | {n} | {n0:.2f} | {g:.2f} | {np.round(at, 2).tolist()} | {sdt:.2f} | {r:.2f} |")
