"""Write the surface meshes that cases/ use (cases/meshes/), so that they can be regenerated and checked:

    python scripts/make_meshes.py

* ``cylinder.stl``: a closed vertical cylinder of radius 1 and height 4 (its axis the z axis, base at z = 0),
  128 facets around; a case scales and places it.
"""
from pathlib import Path

import meshio
import numpy as np


def cylinder(n: int = 128, height: float = 4.0):
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    V = np.concatenate([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, height)], [[0, 0, 0], [0, 0, height]]])
    b, t = 2 * n, 2 * n + 1
    F = []
    for i in range(n):
        j = (i + 1) % n
        F += [[i, j, n + j], [i, n + j, n + i],          # side, outward normals
              [b, j, i], [t, n + i, n + j]]              # bottom (normal -z), top (+z)
    return V, np.array(F)


if __name__ == "__main__":
    out = Path(__file__).resolve().parent.parent / "cases" / "meshes"
    out.mkdir(exist_ok=True)
    V, F = cylinder()
    meshio.write(out / "cylinder.stl", meshio.Mesh(V, [("triangle", F)]), binary=True)
    print(f"wrote {out / 'cylinder.stl'}: {len(F)} triangles")
