"""How much a flat wall of particles corrugates each wall term a fluid particle sees as it slides along the wall.

A fluid particle at distance d (in l0) from the wall layer of a flat lattice wall (the wall layer and the ghost
layers behind it, the lattice of the fluid) sums, over those solid particles,
  PND          sum W(r)                       (eq. 9; also the PPE Laplacian's wall coefficients, eq. 6)
  gradient     sum x_ij W(r) / r^2            (eq. 4's geometric factor; normal and tangential parts)
  divergence   sum x_ij W(r) / r^2 . t        (eq. 5 for a tangential slip u_t: what wall_divergence = normal drops)
Each sum swings with the particle's offset s along the wall (0 <= s < l0).  This script prints each swing and what it
does to the pressure in the 2-D dam break at l0 = 0.02 m (H = 0.6 m, u = 3 m/s sliding, Courant 0.3, wall pressure
0.5 rho g H): the divergence error's pressure rho l0 delta / dt, the gradient swing's acceleration and the pressure
the PPE answers it with, and the PND swing's share of eq. (8)'s source.  Pure numpy, no Taichi: python
scripts/wall_corrugation.py [--dim 2|3] [--re R].  Its output is quoted in docs/method.md ("What the wall lattice
does to each term").
"""
import argparse
import math

import numpy as np


def weight(r, re):
    return np.where(r < re, re / (0.85 * r + 0.15 * re) - 1.0, 0.0)


def lattice_n0(dim, re):
    g = np.arange(-int(re) - 2, int(re) + 3)
    pts = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), -1).reshape(-1, dim)
    r = np.linalg.norm(pts, axis=1)
    return weight(r[r > 0], re).sum(), (weight(r[r > 0], re) * r[r > 0] ** 2).sum()


def wall_sums(dim, re, d, s):
    """PND, normal and tangential gradient sums over the solid layers (y <= 0) seen from height d, offset s."""
    layers = int(math.ceil(re))                      # the wall layer and ceil(re) - 1 ghosts: a full PND at the wall
    t = np.arange(-int(re) - 2, int(re) + 3, dtype=float)
    if dim == 2:
        tang = (t + s[0])[:, None]
    else:
        a, b = np.meshgrid(t + s[0], t + s[1], indexing="ij")
        tang = np.stack([a.ravel(), b.ravel()], -1)
    pnd = gn = gt = 0.0
    for k in range(layers):
        y = -(d + k)
        r = np.sqrt((tang ** 2).sum(1) + y * y)
        w = weight(r, re)
        pnd += w.sum()
        gn += (y * w / r ** 2).sum()
        gt += (tang[:, 0] * w / r ** 2).sum()
    return pnd, gn, gt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--re", type=float, default=None, help="re / l0 (default: the code's, 3.1 in 2-D, 2.1 in 3-D)")
    a = ap.parse_args()
    re = a.re or {2: 3.1, 3: 2.1}[a.dim]
    n0, m2 = lattice_n0(a.dim, re)
    lam = m2 / n0
    # the 2-D dam break's scales (cases/dambreak.toml): H = 0.6 m, l0 = 0.02 m, u_ref = sqrt(2 g H), Courant 0.3
    rho, g, H, l0, u = 1000.0, 9.81, 0.6, 0.02, 3.0
    dt = 0.3 * l0 / math.sqrt(2 * g * H)
    p_wall = 0.5 * rho * g * H
    offs = np.linspace(0, 1, 21)[:-1]
    grid = [(s,) for s in offs] if a.dim == 2 else [(s, q) for s in offs for q in offs]
    print(f"dim {a.dim}, re = {re} l0, n0 = {n0:.3f}, lambda = {lam:.3f} l0^2; dam break 2-D scales: dt = {dt*1e3:.2f} ms, "
          f"rho g H = {rho*g*H:.0f} Pa")
    print("| d / l0 | PND swing / n0 | eq. 5 swing at u = 3 m/s (1/s) | its pressure / rho g H | gradient swing, normal / "
          "tangential (g) | its pressure / rho g H | PND swing's pressure / rho g H |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for d in (0.5, 1.0, 1.5, 2.0):
        v = np.array([wall_sums(a.dim, re, d, np.array(s)) for s in grid])
        dp, dn, dtg = (v.max(0) - v.min(0))
        # a divergence error delta (1/s) in eq. (8)'s source, rho delta / dt, makes a pressure of about
        # lambda l0^2 / (2 D) x rho delta / dt at the particle (one row of eq. (6)'s Laplacian); the same for the
        # others' sources
        k = lam * l0 ** 2 / (2 * a.dim) / (rho * g * H)
        delta = a.dim / n0 * u * dtg / l0                     # eq. (5) for a slip u along the wall
        p_div = k * rho * delta / dt
        acc_n = a.dim / n0 * 2 * p_wall * dn / (rho * l0) / g    # eq. (4) with p_i = p_j = p_wall, in g
        acc_t = a.dim / n0 * 2 * p_wall * dtg / (rho * l0) / g
        f = u / l0                                            # the particle passes a wall particle at u / l0
        du = max(acc_n, acc_t) * g / (2 * math.pi * f)        # the velocity that acceleration swings by
        p_grad = k * rho * (du / l0) / dt
        gamma = 0.01 * 3.0                                    # gamma per time at Courant 0.3 (0.01 at 0.1)
        p_pnd = k * gamma * rho / dt ** 2 * (dp / n0)
        print(f"| {d} | {dp/n0*100:.2f} % | {delta:.1f} | {p_div:.3f} | {acc_n:.3f} / {acc_t:.3f} | {p_grad:.4f} "
              f"| {p_pnd:.4f} |")


if __name__ == "__main__":
    main()
