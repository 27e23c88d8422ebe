"""The moving tank's frame on the device: its velocity and acceleration at any point, for the wall particles'
velocity, the PPE's ghost and wall rows and the Galilean shifting scale (taichi_mps/motion.py gives the pose).

Only a case with ``[motion]`` builds one.  Vectors are 3-D here; a 2-D case's (x, z) is (x, 0, z), so one cross
product serves both forms (a 2-D tank turns about y).
"""
import taichi as ti


@ti.data_oriented
class TankFrame:
    def __init__(self, dim: int, real, rotates: bool):
        self.dim = dim
        self.real = real
        self.rotates = bool(rotates)            # a translation needs no omega, alpha or centre
        self.u = ti.Vector.field(3, real, shape=())        # velocity of the centre (translation), m/s
        self.a = ti.Vector.field(3, real, shape=())        # its acceleration
        self.omega = self.alpha = self.c = None            # a turning tank's only: no rotation code or field else
        if self.rotates:
            self.omega = ti.Vector.field(3, real, shape=())    # angular velocity, rad/s
            self.alpha = ti.Vector.field(3, real, shape=())    # angular acceleration
            self.c = ti.Vector.field(3, real, shape=())        # the rotation centre now (centre + d)

    def set(self, pose):
        """The pose of taichi_mps.motion (3-D vectors) for this step."""
        self.u[None] = list(pose.u)
        self.a[None] = list(pose.a)
        if self.rotates:
            self.omega[None] = list(pose.omega)
            self.alpha[None] = list(pose.alpha)
            self.c[None] = list(pose.center + pose.d)

    @ti.func
    def embed(self, v):
        out = ti.Vector.zero(self.real, 3)
        if ti.static(self.dim == 3):
            out = ti.Vector([v[0], v[1], v[2]], dt=self.real)
        else:
            out = ti.Vector([v[0], 0.0, v[1]], dt=self.real)
        return out

    @ti.func
    def project(self, v3):
        out = ti.Vector.zero(self.real, self.dim)
        if ti.static(self.dim == 3):
            out = v3
        else:
            out = ti.Vector([v3[0], v3[2]], dt=self.real)
        return out

    @ti.func
    def velocity_at(self, x):
        """The tank's velocity at point x (dim-D): u + omega x r."""
        v = self.u[None]
        if ti.static(self.rotates):
            v += self.omega[None].cross(self.embed(x) - self.c[None])
        return self.project(v)

    @ti.func
    def acceleration_at(self, x):
        """The tank's acceleration at point x (dim-D): a + alpha x r + omega x (omega x r)."""
        a = self.a[None]
        if ti.static(self.rotates):
            r = self.embed(x) - self.c[None]
            w = self.omega[None]
            a += self.alpha[None].cross(r) + w.cross(w.cross(r))
        return self.project(a)
