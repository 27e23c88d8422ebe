"""Exclusive prefix sums on the device, in chunks (the neighbour grid's counting sort, the multigrid's numbering of
its occupied cells): one thread scans each chunk of CHUNK entries and leaves its total, one thread scans the chunk
totals (there are n / 1024 of them), then every entry adds its chunk's offset.  ti.funcs of top-level loops: call
them in this order at a kernel's top level (each loop runs once the one before has finished)."""
import taichi as ti

CHUNK = 1024


@ti.func
def scan_chunks(src: ti.template(), dst: ti.template(), n, totals: ti.template()):
    """dst[0:n] <- the exclusive scan of src[0:n] within each chunk (src may be dst); chunk k's total to totals[k]."""
    for k in range((n + CHUNK - 1) // CHUNK):
        s = 0
        for c in range(k * CHUNK, ti.min((k + 1) * CHUNK, n)):
            t = src[c]
            dst[c] = s
            s += t
        totals[k] = s


@ti.func
def scan_totals(totals: ti.template(), nchunk):
    """totals[0:nchunk] <- their exclusive scan, the grand total to totals[nchunk] (one thread)."""
    for t0 in range(1):
        s = 0
        for m in range(nchunk):
            t = totals[m]
            totals[m] = s
            s += t
        totals[nchunk] = s


@ti.func
def add_offsets(f: ti.template(), n, totals: ti.template()):
    """f[c] += the offset of c's chunk: the chunked scan made whole."""
    for c in range(n):
        f[c] += totals[c // CHUNK]
