"""f64 sums over every particle or PPE row on a GPU: per-warp partial sums, then a chunked fold.

Taichi combines an f32 sum into one 0-D field within each warp, but an f64 one not: every row's add then goes to the
same address, 1.49 ms for one sum over 847 k rows on an H100 against 0.011 ms for the same pass with no sum
(docs/performance.md).  Here row i adds into the partial sum of its 2**PARTIAL_SHIFT-row group (one warp), and a
second top-level loop of the same kernel folds the partials, FOLD_CHUNK per thread with one atomic add each, zeroing
them for the next kernel.  The CPU keeps the direct sums, which a CPU thread accumulates privately.
"""
import taichi as ti

PARTIAL_SHIFT = 5        # rows per partial sum: 2**5, one warp
FOLD_CHUNK = 32          # partial sums one thread of the fold adds up before its single atomic add


@ti.data_oriented
class PartialSums:
    """``slots`` independent f64 sums (of scalars, or of vectors of ``components``) over ``n`` rows."""

    def __init__(self, n: int, slots: int = 1, components: int = 1):
        self.shift = PARTIAL_SHIFT
        self.n = (max(n, 1) >> self.shift) + 1
        make = ((lambda: ti.field(ti.f64, shape=self.n)) if components == 1
                else (lambda: ti.Vector.field(components, ti.f64, shape=self.n)))
        self.fields = [make() for _ in range(slots)]

    @ti.func
    def add(self, slot: ti.template(), i, v):
        """Sum ``slot`` += v for row i (inside the rows' loop)."""
        p = ti.static(self.fields[slot])
        p[i >> ti.static(self.shift)] += v

    @ti.func
    def fold(self, slot: ti.template(), target: ti.template()):
        """target[None] += sum ``slot``, and its partials back to zero.  Call at a kernel's top level, after the rows'
        loop: it is a loop of its own, so it runs once that loop has finished."""
        p = ti.static(self.fields[slot])
        for c in range((self.n + FOLD_CHUNK - 1) // FOLD_CHUNK):
            acc = ti.zero(p[0])
            for b in range(c * FOLD_CHUNK, ti.min((c + 1) * FOLD_CHUNK, self.n)):
                acc += p[b]
                p[b] = ti.zero(p[b])
            target[None] += acc
