"""A max over every particle on the card: f64 and f32 atomic_max into one 0-D field, and the i32 bits of an f32.
Usage: python scripts/max_probe.py [N]"""
import sys, time, numpy as np, taichi as ti
ti.init(arch=ti.cpu if "cpu" in sys.argv else ti.cuda, log_level=ti.ERROR)
N = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 712800
v = ti.field(ti.f32, shape=N)
v.from_numpy(np.random.default_rng(0).random(N).astype(np.float32))
m64 = ti.field(ti.f64, shape=()); m32 = ti.field(ti.f32, shape=()); mi = ti.field(ti.i32, shape=())

@ti.kernel
def max64() -> ti.f64:
    m64[None] = 0.0
    for i in range(N):
        ti.atomic_max(m64[None], ti.cast(v[i], ti.f64))
    return m64[None]

@ti.kernel
def max32() -> ti.f32:
    m32[None] = 0.0
    for i in range(N):
        ti.atomic_max(m32[None], v[i])
    return m32[None]

@ti.kernel
def maxbits() -> ti.f32:
    mi[None] = 0
    for i in range(N):
        ti.atomic_max(mi[None], ti.bit_cast(v[i], ti.i32))    # v >= 0: the bits order as the values
    return ti.bit_cast(mi[None], ti.f32)

exact = float(v.to_numpy().max())
for name, f in (("f64 atomic_max", max64), ("f32 atomic_max", max32), ("i32 bits atomic_max", maxbits)):
    r = f(); ti.sync(); t = time.perf_counter()
    for _ in range(50):
        r = f()
    print(f"{name:22s} {1e3 * (time.perf_counter() - t) / 50:.4f} ms per call with its read-back, N = {N}, exact {r == exact}")
