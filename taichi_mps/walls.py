"""The wall particles' rows of the PPE (``numerics.wall_rows``), a strategy each, chosen from the case.

* ``ppe`` (the paper's, the default): a wall particle that is not on the surface is an unknown with the fluid's own
  equation, eq. (8): its Laplacian over every fluid and wall neighbour, and the divergence and PND source of its
  neighbourhood.
* ``neumann``: a wall particle's pressure is that of its fluid neighbours carried to it hydrostatically, the wall's
  Neumann condition dp/dn = rho (g - a_tank) . n in the weighted least-change form

      sum_j W_ij (p_i - p_j - rho (g z_ij + a_tank . x_ij)) = 0      over the fluid neighbours j, x_ij = x_j - x_i,

  which keeps A symmetric (the fluid-wall weights are the fluid rows' own) and definite; wall-wall pairs drop out.
  The wall row then has no source of its own: the divergence and PND noise of the wall's neighbourhood does not
  reach the wall pressure (measured in docs/method.md, "Pressure noise at the wall").
"""
import taichi as ti

from .geometry import FLUID


@ti.data_oriented
class FluidEquationRows:
    """``ppe``: wall rows are assembled as the fluid's (nothing of their own)."""
    own_rows = False

    def __init__(self, ppe):
        self.ppe = ppe

    @ti.func
    def assemble_row(self, i, dt):
        pass                                 # never called: own_rows is False


@ti.data_oriented
class NeumannRows(FluidEquationRows):
    """``neumann``: see the module's doc."""
    own_rows = True

    @ti.func
    def _term(self, i, j, xij, r):
        """Diagonal weight and right-hand side of fluid neighbour j; stores the off-diagonal if j is an unknown."""
        w = self.ppe.lap.weight(r)
        out = ti.Vector([0.0, 0.0], dt=self.ppe.s.real)
        if w > 0 and j < self.ppe.rows and self.ppe.s.kind[j] == FLUID:   # stored only within re (pressure.py)
            h = self.ppe.rho * self.ppe.g * xij[self.ppe.s.dim - 1]
            if ti.static(self.ppe.moving_tank):   # the wall's acceleration midway between the two
                h += self.ppe.rho * self.ppe.frame.acceleration_at(self.ppe.s.x[i] + 0.5 * xij).dot(xij)
            out = ti.Vector([w, w * h], dt=self.ppe.s.real)
            if self.ppe.unknown[j]:
                wq = self.ppe.stored_weight(w)
                out[0] = wq
                k = self.ppe.cnt[i]
                if k < self.ppe.K:                # a fuller row is reported by max_row > K after the assembly
                    self.ppe.col[k, i] = j
                    self.ppe.val[k, i] = ti.cast(-wq, self.ppe.vtype)
                self.ppe.cnt[i] = k + 1
            else:
                out[1] += w * self.ppe.s.p[j]     # a surface neighbour's Dirichlet value
        return out

    @ti.func
    def assemble_row(self, i, dt):
        """Row i (an unknown wall particle): off-diagonals, b_i and the diagonal (with the quasi-compressibility)."""
        acc = self.ppe.nbrs.for_each_neighbour(i, self.ppe.s.x, self._term, ti.Vector([0.0, 0.0], dt=self.ppe.s.real))
        self.ppe.b[i] = acc[1]
        self.ppe.diag[i] = acc[0] + self.ppe.rho * self.ppe.alpha_c / (self.ppe.lap.c * dt * dt)


WALL_ROWS = {"ppe": FluidEquationRows, "neumann": NeumannRows}
