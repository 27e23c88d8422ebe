"""The PPE's Jacobi-PCG as one serial kernel: the CPU path for small problems.

On the CPU a Taichi kernel launch costs about 0.1-0.3 ms, and the parallel CG of ``pressure.py`` launches three
kernels per iteration: below some ten thousand unknowns the launches, not the arithmetic, set the time of a solve.
This kernel runs the whole solve (init, every iteration, the residual test) in one launch on one thread. It calls
the parallel CG's own row functions (``PressureSolver._init_row`` ...) and a stored preconditioner's own cycle
(``apply_rows``, its loops run serially here), so it has the same operator, preconditioner,
warm start, f64 dot products and stopping rule |r| <= tol |b|, and gives the same iterates up to the order of the
floating-point sums.  ``PressureSolver`` picks it on the CPU when the particle
count is at most ``numerics.cg_serial_below`` (0 disables it); CUDA always runs the parallel CG.
"""
import taichi as ti


@ti.data_oriented
class SerialCG:
    def __init__(self, ppe):
        self.ppe = ppe
        self.out = ti.field(ti.f64, shape=5)      # iterations, |r|^2, |b|^2, true |b - A p|^2, sum (A_ij p_j)^2

    @ti.kernel
    def _solve(self, max_iter: ti.i32, tol2: ti.f64) -> ti.types.vector(5, ti.f64):
        ti.loop_config(serialize=True)
        for _ in range(1):
            bb = ti.cast(0.0, ti.f64)
            rz = ti.cast(0.0, ti.f64)
            rr = ti.cast(0.0, ti.f64)
            for i in range(self.ppe.rows):
                c = self.ppe._init_row(i)
                bb += c[0]
                rz += c[1]
                rr += c[2]
            it = 0
            if bb == 0.0:
                for i in range(self.ppe.rows):
                    if self.ppe.unknown[i]:
                        self.ppe.s.p[i] = 0.0
            else:
                while rr > tol2 * bb and it < max_iter:
                    if ti.static(not self.ppe.pc.inline):
                        # a stored preconditioner: z = M r, then d = z + beta d (the first d = z: init left d = 0);
                        # its cycle has one call site, so the kernel compiles it once
                        rz_new = self._apply_pc()
                        bt = ti.cast(0.0, ti.f64)
                        if it > 0 and rz != 0.0:
                            bt = rz_new / rz
                        rz = rz_new
                        for i in range(self.ppe.rows):
                            self.ppe._direction_row(i, ti.cast(bt, self.ppe.s.real))
                    pq = ti.cast(0.0, ti.f64)
                    for i in range(self.ppe.rows):
                        pq += self.ppe._matvec_row(i)
                    al = ti.cast(0.0, ti.f64)
                    if pq != 0.0:
                        al = rz / pq
                    rz_new = ti.cast(0.0, ti.f64)
                    rr = 0.0
                    for i in range(self.ppe.rows):
                        c = self.ppe._update_row(i, ti.cast(al, self.ppe.s.real))
                        rz_new += c[0]
                        rr += c[1]
                    if ti.static(self.ppe.pc.inline):
                        bt = ti.cast(0.0, ti.f64)
                        if rz != 0.0:
                            bt = rz_new / rz
                        rz = rz_new
                        for i in range(self.ppe.rows):
                            self.ppe._direction_row(i, ti.cast(bt, self.ppe.s.real))
                    it += 1
                    if not (rr < 1e300):   # non-finite: stop, the caller reports it
                        break
            rt = ti.cast(0.0, ti.f64)     # the true residual, in the same launch (PressureSolver.cg reads it)
            aa = ti.cast(0.0, ti.f64)
            for i in range(self.ppe.rows):
                if self.ppe.unknown[i]:
                    c = self.ppe._residual_row(i)
                    rt += c[0] * c[0]
                    aa += c[1]
            self.out[0] = it
            self.out[1] = rr
            self.out[2] = bb
            self.out[3] = rt
            self.out[4] = aa
        # returned, not read with to_numpy: that is one more launch and a host array (0.5 ms a read on a 2-core CPU)
        return ti.Vector([self.out[k] for k in ti.static(range(5))], dt=ti.f64)

    @ti.func
    def _apply_pc(self):
        """z = M r with the preconditioner's own loops (run serially here); returns r.z."""
        self.ppe.rz_new[None] = 0.0
        self.ppe.pc.apply_rows()
        return self.ppe.rz_new[None]

    def solve(self, tol: float, max_iter: int):
        """(iterations, |r|^2, |b|^2, (true |b - A p|^2, sum_ij (A_ij p_j)^2)) after solving A p = b in place in
        ``state.p``: the last pair is what ``PressureSolver._true_residual`` returns, summed in one order."""
        o = self._solve(max_iter, tol * tol)
        return int(o[0]), float(o[1]), float(o[2]), (float(o[3]), float(o[4]))
