"""Jacobi (diagonal) preconditioning: z_i = r_i / A_ii, formed where the CG needs it, never stored."""
import taichi as ti


@ti.data_oriented
class Jacobi:
    name = "jacobi"
    inline = True

    def __init__(self, ppe, **_):
        self.ppe = ppe

    def setup(self):
        pass

    @ti.func
    def precondition(self, i, ri):
        """z_i = r_i / A_ii; 0 for an empty row."""
        zi = ti.cast(0.0, self.ppe.s.real)
        if self.ppe.diag[i] > 0:
            zi = ri / self.ppe.diag[i]
        return zi

    def memory_bytes(self) -> int:
        return 0

    def apply_bytes(self, nnz: int) -> int:
        """Nothing beyond the CG's own traffic: z = r / diag is formed in the CG's loops."""
        return 0
