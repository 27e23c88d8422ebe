"""In-run measurements (recorded in ``probes.h5``), computed on the device by brute-force reductions.

* ``pressure``   mean pressure of the fluid, wall *and ghost* particles within ``radius`` l0 of the sensor point.  A
  sensor on a wall face thus averages the fluid layers in front of the face and the wall and ghost layers behind it,
  mirror images of each other, so it reads the pressure at the face: exactly, for a linear (hydrostatic) field
  (tests/test_probes.py), and never a constant zero.  Wall pressures come from the PPE, ghost pressures from the
  hydrostatically shifted interpolation.  With ``numerics.clamp_negative_pressure`` (the default) the probe averages
  max(p, 0), the pressure the gradient model acts with (a tensile PPE value is not a pressure the fluid feels).
  No particle in range -> 0.
  With ``diameter`` D > 0 the sensor has a face: the mean over the particles within ``radius`` of a disc of
  diameter D on the tank face the probe lies on (a segment of length D in 2-D), as a transducer's membrane
  averages the load on it.  A linear field still reads its value at the centre.
  With ``fit = "linear"`` (the default within 3 l0 of an inclined mesh face) the probe reads, at its point, the
  least-squares plane through the pressures of the particles in range instead of their mean: on an inclined mesh
  face the lattice's particles in range are not centred on the point (by up to 0.4 l0 along the normal), and the
  mean would read the field there; the plane reads a linear field exactly on any particle set.
* ``wave_gauge`` free-surface height at (x[, y]).  ``method = "fraction"`` (the default) reads like a resistive
  gauge: the first height, from the floor up, where the fluid fraction phi(z) = sum_j W(|x_j - z|; re_pnd) / nbar
  falls below 1/2 (nbar: the kernel's integral over a full lattice, per particle volume), between samples l0/4
  apart; spray and sheets flying above the water do not count.  ``method = "highest"``: the top of the highest
  fluid particle (centre + l0/2) within a horizontal distance ``radius`` l0; 0 when the column is dry.
* ``front``      the water front along x (or y): the furthest leading edge (centre + l0/2) among fluid particles that
  have at least ``min_neighbours`` fluid neighbours within re_pnd, so that a few detached droplets do not count;
  capped at the tank's length.

All positions are measured from the tank's inner faces (x = 0 is the inner face of the upstream wall).

Each kind is a reader class in ``PROBE_KINDS`` (its fields, kernels and ``read``); its keys are validated by
``config.PROBE_SCHEMA[kind]``.  A new kind is a class here and its keys there; :class:`ProbeSet` makes the readers
of the kinds a case uses (no fields for the others) and puts their values in the case's order.

Across ranks (taichi_mps/parallel) every probe is a sum, maximum or fit over particles: each rank reduces its owned
particles (its halo copies are masked out by ``state.owned``) and ``comm`` combines the ranks' parts; sampled after
the halo refresh, a neighbour count near a cut sees the same neighbours as on one process.
"""
import math

import numpy as np
import taichi as ti

from .config import embed3
from .geometry import FLUID
from .operators import weight
from .reduce import PartialSums, decode_max, max_nonneg


def kernel_mean(dim: int, re: float, l0: float) -> float:
    """The mean of sum_j W(|x_j - p|; re) over points p of a full lattice of spacing l0: the integral of eq. (3)'s
    kernel over the radius, per particle volume l0^D (the fraction gauge's full-water value)."""
    r = np.linspace(0.0, re, 20001)
    w = re / (0.85 * r + 0.15 * re) - 1.0
    shell = 2.0 * np.pi * r if dim == 2 else 4.0 * np.pi * r * r
    f = w * shell
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(r)) / l0 ** dim)


class _Reader:
    """What every kind's reader holds: its ProbeSet ``ps`` (the shared helpers), its probes in the case's order,
    and the solver's state, grid and ranks' reducer."""

    def __init__(self, ps, probes):
        self.ps, self.probes = ps, list(probes)
        self.solver, self.s, self.grid, self.comm = ps.solver, ps.s, ps.grid, ps.comm
        self.dim, self.l0 = ps.dim, ps.l0


@ti.data_oriented
class PressureProbes(_Reader):
    """``pressure`` probes, all sampled in one pass over the particles (one kernel, one read for all of them): each
    one's point c (3), face normal n (3), half face, radius and fit (``_spec``); its sums: count, sum p, sum d (D),
    sum d p (D), sum d d^T (D x D), d = x - c (``_fit``); its reading (``_read``)."""

    def __init__(self, ps, probes):
        super().__init__(ps, probes)
        self._n_pressure = max(1, len(self.probes))
        self._spec = ti.field(ti.f64, shape=(self._n_pressure, 9))
        self._fit = ti.field(ti.f64, shape=(self._n_pressure, 2 + 2 * self.dim + self.dim * self.dim))
        self._read = ti.field(ti.f64, shape=self._n_pressure)

    def read(self, R) -> list:
        """The probes' values; their points are carried by the (moving) tank, one pose for all of them."""
        m = self.solver.motion
        points = np.array([p.position for p in self.probes], float).reshape(-1, self.dim)
        if m is not None and len(points):
            points = m.transform(points, self.solver.t)
        specs = [(*self.ps._pad(pos), *self.ps._turned(max(p.normal, 0), R), 0.5 * p.diameter, p.radius * self.l0,
                  float(p.fit == "linear")) for p, pos in zip(self.probes, points)]
        return [float(v) for v in self._pressures(specs)] if specs else []

    def _pressure(self, c, n, half, radius, linear) -> float:
        """Acting pressure of the particles within ``radius`` of a disc (segment in 2-D) of radius ``half`` centred
        at c (3 floats, [x, y, z]) in the face with unit normal n (3 floats; a turned tank's face turns with it);
        ``half`` = 0 is the point sensor (then n does not matter): the particles within ``radius`` of c.  Their
        mean, or (``linear``) the least-squares plane through their pressures read at c: p_mean - g . (x_mean - c)
        with g = C^-1 cov(x, p) (the mean where C is singular).  One probe of ``_pressures``."""
        return float(self._pressures([(*c, *n, half, radius, linear)])[0])

    def _pressures(self, specs) -> np.ndarray:
        """``_pressure`` of every row of ``specs`` ((c0, c1, c2, n0, n1, n2, half, radius, linear) each) at once:
        the sums in one pass over the particles, (summed over the ranks) their fits, one read."""
        k = len(specs)
        if k > self._n_pressure:
            raise ValueError(f"{k} pressure probes for {self._n_pressure} slots")
        spec = np.zeros((self._n_pressure, 9))
        spec[:k] = specs
        self._spec.from_numpy(spec)
        self._pressure_sums(k)
        if self.comm.size > 1:
            self._fit.from_numpy(self.comm.allreduce(self._fit.to_numpy()))
        self._pressure_fit(k)
        return self._read.to_numpy()[:k]

    @ti.kernel
    def _pressure_sums(self, k_n: ti.i32):
        """The sums of ``_pressures``' first k_n probes (the vectors are [x, y, z]; the 2-D form uses x and z)."""
        for k, m in self._fit:
            self._fit[k, m] = 0.0
        D = ti.static(self.dim)
        for i in self.s.x:
            if self.s.active[i] and self.ps._mine(i):
                for k in range(k_n):
                    c = self.ps._dvec(self._spec[k, 0], self._spec[k, 1], self._spec[k, 2])
                    nv = self.ps._dvec(self._spec[k, 3], self._spec[k, 4], self._spec[k, 5])
                    half, radius = self._spec[k, 6], self._spec[k, 7]
                    d = ti.Vector.zero(ti.f64, D)
                    for a in ti.static(range(D)):
                        d[a] = ti.cast(self.s.x[i][a], ti.f64) - c[a]
                    dn = d.dot(nv)
                    dn2 = dn * dn
                    q = d - dn * nv           # in the face (exact for an axis normal: the other components as they are)
                    q2 = q.dot(q)
                    rim = ti.max(ti.sqrt(q2) - half, 0.0)
                    if dn2 + rim * rim < radius * radius:
                        p = ti.cast(self.solver.ops.acting_pressure(i), ti.f64)
                        self._fit[k, 0] += 1.0
                        self._fit[k, 1] += p
                        for a in ti.static(range(D)):
                            self._fit[k, 2 + a] += d[a]
                            self._fit[k, 2 + D + a] += d[a] * p
                            for b in ti.static(range(D)):
                                self._fit[k, 2 + 2 * D + a * D + b] += d[a] * d[b]

    @ti.kernel
    def _pressure_fit(self, k_n: ti.i32):
        D = ti.static(self.dim)
        for k in range(k_n):
            out = ti.cast(0.0, ti.f64)
            n = self._fit[k, 0]
            if n > 0:
                out = self._fit[k, 1] / n
                if self._spec[k, 8] > 0.5 and n > D:
                    xm = ti.Vector.zero(ti.f64, D)
                    cxp = ti.Vector.zero(ti.f64, D)
                    C = ti.Matrix.zero(ti.f64, D, D)
                    for a in ti.static(range(D)):
                        xm[a] = self._fit[k, 2 + a] / n
                    for a in ti.static(range(D)):
                        cxp[a] = self._fit[k, 2 + D + a] / n - xm[a] * out
                        for b in ti.static(range(D)):
                            C[a, b] = self._fit[k, 2 + 2 * D + a * D + b] / n - xm[a] * xm[b]
                    scale = C.trace() / D
                    if scale > 0 and ti.abs(C.determinant()) > 1e-9 * scale ** D:
                        g = C.inverse() @ cxp
                        out -= g.dot(xm)
            self._read[k] = out


@ti.data_oriented
class WaveGauges(_Reader):
    """``wave_gauge`` probes: ``method = "fraction"`` (the fluid fraction at column points l0/4 apart, from the
    gauge's foot to the domain's top) or ``"highest"``."""

    def __init__(self, ps, probes):
        super().__init__(ps, probes)
        self._max = ti.field(ti.f64, shape=())
        self.dz = 0.25 * self.l0
        top = float(self.grid.lo[-1]) + self.grid.shape[-1] * self.grid.h
        self._nz = {p.name: max(1, int(math.ceil((top - 0.0) / self.dz))) for p in self.probes
                    if p.method == "fraction"}
        self._col = ti.field(ti.f64, shape=max(self._nz.values())) if self._nz else None
        self.nbar = kernel_mean(self.dim, self.solver.re_pnd, self.l0)

    def read(self, R) -> list:
        """Each gauge measured along the tank's up, from its (moving) floor."""
        out = []
        for p in self.probes:
            foot, up = self._gauge_line(p.position)
            if p.method == "fraction":
                out.append(self._fraction_gauge(foot, up, self._nz[p.name]))
            else:
                z = self.comm.allreduce(float(self._wave_gauge(*foot, *up, p.radius * self.l0)), "max")
                out.append(z + 0.5 * self.l0 if z > -1e29 else 0.0)
        return out

    @ti.func
    def _fraction_term(self, j, d, r):
        out = ti.cast(0.0, ti.f64)
        if self.s.kind[j] == FLUID and self.s.active[j] and self.ps._mine(j):
            out = ti.cast(weight(r, self.solver.re_pnd), ti.f64)
        return out

    @ti.kernel
    def _column(self, o0: ti.f64, o1: ti.f64, o2: ti.f64, e0: ti.f64, e1: ti.f64, e2: ti.f64, nz: ti.i32):
        """Fluid fraction at the column points o + (k + 1/2) dz e, k < nz (o: the gauge's foot on the floor, e: the
        tank's up direction; (o0, o1, o2) and (e0, e1, e2) are [x, y, z], of which the 2-D form uses x and z)."""
        for k in range(nz):
            o3 = ti.Vector([o0, o1, o2])
            e3 = ti.Vector([e0, e1, e2])
            q = o3 + (k + 0.5) * self.dz * e3
            pt = ti.Vector.zero(self.s.real, self.dim)
            if ti.static(self.dim == 3):
                pt = ti.Vector([q[0], q[1], q[2]], dt=self.s.real)
            else:
                pt = ti.Vector([q[0], q[2]], dt=self.s.real)
            self._col[k] = self.grid.reduce_near_point(pt, self.s.x, self._fraction_term,
                                                       ti.cast(0.0, ti.f64)) / self.nbar

    def _fraction_gauge(self, o, e, nz: int) -> float:
        """The first distance along e from the foot o where the fluid fraction falls below 1/2 (linear between
        samples); 0 for a dry column, the column's length if it never falls."""
        self._column(*o, *e, nz)
        phi = self.comm.allreduce(self._col.to_numpy()[:nz])
        below = np.nonzero(phi < 0.5)[0]
        if len(below) == 0:
            return nz * self.dz
        k = int(below[0])
        if k == 0:
            return 0.5 * self.dz * min(1.0, phi[0] / 0.5)
        zk1, zk = (k - 0.5) * self.dz, (k + 0.5) * self.dz
        return float(zk1 + (phi[k - 1] - 0.5) / (phi[k - 1] - phi[k]) * (zk - zk1))

    @ti.kernel
    def _wave_gauge(self, o0: ti.f64, o1: ti.f64, o2: ti.f64, e0: ti.f64, e1: ti.f64, e2: ti.f64,
                    radius: ti.f64) -> ti.f64:
        """The highest fluid particle centre along e above the foot o within ``radius`` of the gauge's line."""
        self._max[None] = -1e30
        o3 = ti.Vector([o0, o1, o2])
        e3 = ti.Vector([e0, e1, e2])
        for i in self.s.x:
            if self.s.active[i] and self.s.kind[i] == FLUID and self.ps._mine(i):
                d = ti.Vector.zero(ti.f64, 3)
                if ti.static(self.dim == 3):
                    d = ti.Vector([ti.cast(self.s.x[i][0], ti.f64), ti.cast(self.s.x[i][1], ti.f64),
                                   ti.cast(self.s.x[i][2], ti.f64)]) - o3
                else:
                    d = ti.Vector([ti.cast(self.s.x[i][0], ti.f64), o1, ti.cast(self.s.x[i][1], ti.f64)]) - o3
                along = d.dot(e3)
                if d.norm_sqr() - along * along < radius * radius:
                    ti.atomic_max(self._max[None], along)
        return self._max[None]

    def _gauge_line(self, position):
        """A wave gauge's foot on the (moving) floor and the tank's up direction, both [x, y, z]."""
        m, t = self.solver.motion, self.solver.t
        foot = np.array(list(position) + [0.0])    # (x[, y]) on the floor, in the tank's frame
        up = np.array([0.0, 0.0, 1.0])
        if m is not None:
            foot, up = m.transform(foot, t), m.pose(t).R @ up
        return [float(v) for v in embed3(foot, self.dim)], [float(v) for v in up]


@ti.data_oriented
class FrontProbes(_Reader):
    """``front`` probes, measured from the (moving, turning) upstream wall along the tank's axis."""

    def __init__(self, ps, probes):
        super().__init__(ps, probes)
        self._imax = ti.field(ti.i32, shape=())       # f32 bits of the front's distance (_front)

    def read(self, R) -> list:
        out = []
        m = self.solver.motion
        for p in self.probes:
            u = self.ps._turned(p.axis, R)
            wall = m.transform(np.zeros(self.dim), self.solver.t) if m is not None else np.zeros(self.dim)
            lo = self._front_floor(u, p.axis, R)
            x = self._front_along(u, p.min_neighbours, lo)
            if x > -1e29:
                # measured along the tank's axis from the (moving, turning) upstream wall's inner face; a particle
                # pressed against the far wall cannot put the front past the wall's inner face
                off = float(np.dot(self.ps._pad(wall), u))
                out.append(min(x - off + 0.5 * self.l0, self.solver.case.tank[p.axis]))
            else:
                out.append(0.0)
        return out

    def _front_floor(self, u, axis: int, R) -> float:
        """A lower bound of x . u over the scene: its lower corner on ``axis`` (unturned), else the least x . u over
        the corners of the domain box."""
        if np.array_equal(R, np.eye(3)):
            return float(self.solver.origin[axis])
        from .motion import _box_corners        # only a moving tank turns, so only it imports the motion module
        corners = _box_corners(self.solver.particles.domain_lo, self.solver.particles.domain_hi, self.dim)
        return float(min(np.dot(self.ps._pad(c), u) for c in corners)) - self.l0

    @ti.func
    def _fluid_nb(self, i, j, xij, r):
        out = 0
        if self.s.kind[j] == FLUID and r < self.solver.re_pnd:
            out = 1
        return out

    @ti.kernel
    def _front(self, u0: ti.f64, u1: ti.f64, u2: ti.f64, min_nb: ti.i32, lo: ti.f64, band: ti.f64) -> ti.f64:
        """Furthest centre along the unit vector u ([x, y, z]; the tank's axis, turned with it) of a fluid particle
        with >= min_nb fluid neighbours among those with x . u >= ``band`` (min_nb = 0: of every fluid particle, and
        no neighbour is counted); -1e30 if none.  An integer max over the f32 bits of x . u - lo >= 0
        (reduce.max_nonneg; lo: the least x . u over the scene's corners, so that no bucketed particle lies below
        it): an f64 max into one address serialises on a GPU.  The f32 distance costs at most 2.4e-7 m in a tank up
        to 4 m long.  ``lo`` is the scene's, not a rank's grid's, so that the rounding is the same on every rank
        count.  Along an axis, x . u is that coordinate exactly."""
        D = ti.static(self.dim)
        u = self.ps._dvec(u0, u1, u2)
        self._imax[None] = -1
        for i in self.s.x:
            if self.s.active[i] and self.s.kind[i] == FLUID and self.ps._mine(i):
                xu = ti.cast(0.0, ti.f64)
                for a in ti.static(range(D)):
                    xu += ti.cast(self.s.x[i][a], ti.f64) * u[a]
                if xu >= band:
                    nb = min_nb
                    if min_nb > 0:
                        nb = self.grid.for_each_neighbour(i, self.s.x, self._fluid_nb, 0)
                    if nb >= min_nb:
                        max_nonneg(self._imax, ti.max(xu - lo, 0.0))
        out = ti.cast(-1e30, ti.f64)
        if self._imax[None] >= 0:
            out = ti.cast(decode_max(self._imax), ti.f64) + lo
        return out

    def _front_along(self, u, min_nb: int, lo: float) -> float:
        """``_front`` over every fluid particle, counting neighbours only near the leading edge: first the furthest
        particle of all (no neighbours counted), then the furthest with enough neighbours among those within a band
        behind it, the band widened fourfold until one qualifies or it holds every particle.  The answer is the
        full pass's exactly (a qualifying particle in the band lies ahead of every one outside it), at a fraction
        of its neighbour counts (issue #16: the front was most of a probe sample's cost)."""
        top = self.comm.allreduce(float(self._front(*u, 0, lo, -1e30)), "max")
        if top < -1e29 or min_nb <= 0:
            return top
        width = 8.0 * self.solver.re_pnd
        while True:
            x = self.comm.allreduce(float(self._front(*u, min_nb, lo, top - width)), "max")
            if x > -1e29 or top - width <= lo:
                return x
            width *= 4.0


PROBE_KINDS = {"pressure": PressureProbes, "wave_gauge": WaveGauges, "front": FrontProbes}


@ti.data_oriented
class ProbeSet:
    def __init__(self, solver, probes, comm=None, excluded=None):
        """``comm``: the ranks' reducer (taichi_mps/parallel/comm.py; None on one process); ``excluded``: the run's
        global excluded count (default: the solver's)."""
        from .parallel.comm import SerialComm
        self.comm = comm if comm is not None else SerialComm()
        self.excluded = excluded if excluded is not None else (lambda: solver.excluded)
        self.solver = solver
        self.s = solver.state
        self.grid = solver.grid
        self.dim = solver.dim
        self.l0 = solver.case.l0
        self.probes = list(probes)
        self.names = [p.name for p in self.probes]
        unknown = sorted({p.kind for p in self.probes} - set(PROBE_KINDS))
        if unknown:
            raise ValueError(f"probe kind {unknown[0]!r}: not one of {', '.join(PROBE_KINDS)}")
        # one reader per kind the case uses, with the indices of its probes in the case's order
        self.readers = {kind: (cls(self, [p for p in self.probes if p.kind == kind]),
                               [k for k, p in enumerate(self.probes) if p.kind == kind])
                        for kind, cls in PROBE_KINDS.items() if any(p.kind == kind for p in self.probes)}
        # on a GPU the diagnostics' six f64 sums go through per-warp partial sums, as the CG's (reduce.py)
        self.partials = bool(getattr(solver.ppe, "block_partials", False))
        self._diag = ti.Vector.field(6, ti.f64, shape=()) if self.partials else None
        self._diag_sums = PartialSums(self.s.N, components=6) if self.partials else None

    def reader(self, kind: str):
        """The reader of ``kind`` (PROBE_KINDS), or None when the case has no probe of it."""
        entry = self.readers.get(kind)
        return entry[0] if entry else None

    def _pad(self, pos):
        """A dim-D point as [x, y, z] (2-D: y = 0)."""
        v = [float(c) for c in pos]
        return (v[0], 0.0, v[1]) if self.dim == 2 else (v[0], v[1], v[2])

    def _turned(self, axis: int, R) -> tuple:
        """The tank's unit vector along its dim-D ``axis``, turned by R: [x, y, z] (exact 0s and 1s unturned)."""
        e = np.zeros(self.dim)
        e[axis] = 1.0
        e3 = np.array(self._pad(e))
        return tuple(float(v) for v in (e3 if np.array_equal(R, np.eye(3)) else R @ e3))

    @ti.func
    def _dvec(self, a0, a1, a2):
        """[x, y, z] as the solver's dim-D f64 vector (2-D: x and z)."""
        v = ti.Vector.zero(ti.f64, self.dim)
        if ti.static(self.dim == 3):
            v = ti.Vector([a0, a1, a2], dt=ti.f64)
        else:
            v = ti.Vector([a0, a2], dt=ti.f64)
        return v

    @ti.func
    def _mine(self, i):
        """1 unless particle i is a halo copy of another rank's (a multi-rank run)."""
        out = 1
        if ti.static(self.s.has_owned):
            out = self.s.owned[i]
        return out

    @ti.kernel
    def _energies(self, gravity: ti.f64) -> ti.types.vector(6, ti.f64):
        """Sums over the active fluid: |u|^2 / 2 and g z (per unit mass), surface particles, particles, and the PND
        and count of the interior (non-surface) fluid particles."""
        out = ti.Vector.zero(ti.f64, 6)
        if ti.static(self.partials):
            self._diag[None] = ti.Vector.zero(ti.f64, 6)
        for i in self.s.x:
            if self.s.active[i] and self.s.kind[i] == FLUID and self._mine(i):
                interior = ti.cast(1 - self.s.surface[i], ti.f64)
                t = ti.Vector([0.5 * ti.cast(self.s.v[i].norm_sqr(), ti.f64),
                               gravity * ti.cast(self.s.x[i][self.dim - 1], ti.f64),
                               ti.cast(self.s.surface[i], ti.f64), 1.0,
                               interior * ti.cast(self.s.n[i], ti.f64), interior])
                if ti.static(self.partials):
                    self._diag_sums.add(0, i, t)
                else:
                    out += t
        if ti.static(self.partials):
            self._diag_sums.fold(0, self._diag)
            out = self._diag[None]
        return out

    DIAGNOSTICS = ("kinetic_energy", "potential_energy", "fluid_volume", "surface_particles", "excluded_particles")
    DIAGNOSTIC_UNITS = {"kinetic_energy": "J (per m in 2-D)", "potential_energy": "J (per m in 2-D)",
                        "fluid_volume": "m^3 (m^2 in 2-D)"}

    def diagnostics(self) -> np.ndarray:
        """Global diagnostics: kinetic and potential energy of the fluid (mass rho l0^D per particle, z from the tank
        floor), fluid volume, surface and excluded particle counts.

        Fluid volume = (active fluid particles) x l0^D / (mean n*/n0 of the interior fluid): each particle's volume
        is l0^D n0/n*, so a compressed fluid (n* > n0) has a smaller volume.  Surface particles, whose n* is low for
        want of neighbours, not from expansion, are left out of the mean."""
        c = self.solver.case
        m = c.density * c.l0 ** self.dim
        ke, pe, ns, n_act, nsum, n_int = self.comm.allreduce(np.asarray(self._energies(c.gravity), dtype=np.float64))
        ratio = (nsum / n_int) / self.solver.n0 if n_int > 0 and nsum > 0 else 1.0
        if self.solver.motion is not None:  # potential energy from the moving floor
            pe -= c.gravity * self.solver.motion.displacement(self.solver.t)[-1] * n_act
        return np.array([m * ke, m * pe, n_act * c.l0 ** self.dim / ratio, ns, self.excluded()],
                        dtype=np.float64)

    def sample(self) -> np.ndarray:
        """One value per probe, in the order of ``names``.  Probes are fixed to the tank: with a moving tank their
        points move with it, and the front is measured from the moving upstream wall."""
        m = self.solver.motion
        R = m.pose(self.solver.t).R if m is not None else np.eye(3)
        out = np.zeros(len(self.probes), dtype=np.float64)
        for reader, index in self.readers.values():
            out[index] = reader.read(R)
        return out
