"""Device memory a run allocates: the bytes of its Taichi fields, counted from their shapes and types."""
import numpy as np


def field_bytes(*roots) -> int:
    """Bytes of every Taichi field reachable (one attribute level deep, then their attributes) from ``roots``."""
    from taichi.lang.field import Field
    from taichi.lang.util import to_numpy_type
    seen, total = set(), 0

    def visit(obj, depth):
        nonlocal total
        if obj is None or id(obj) in seen:
            return
        seen.add(id(obj))
        if isinstance(obj, Field):
            shape = obj.shape
            n = int(np.prod(shape)) if shape else 1
            comps = 1
            if hasattr(obj, "n"):
                comps = obj.n * getattr(obj, "m", 1)
            total += n * comps * np.dtype(to_numpy_type(obj.dtype)).itemsize
            return
        if depth > 2 or not hasattr(obj, "__dict__"):
            return
        for v in vars(obj).values():
            if isinstance(v, (list, tuple)):
                for e in v:
                    visit(e, depth + 1)
            else:
                visit(v, depth + 1)

    for r in roots:
        visit(r, 0)
    return total


def solver_bytes(solver) -> int:
    return field_bytes(solver, solver.state, solver.grid, solver.ppe, solver.ops)
