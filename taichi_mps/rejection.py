"""A step that breaks the Courant condition after the fact is taken again, shorter (``numerics.reject_courant``).

The adaptive step (solver.choose_dt) is set from the last step's largest speed and acceleration: it cannot see an
impact coming.  When a fast sheet of water meets a wall, the pressure step of that one step can accelerate a few
particles to several times the flow's speed (measured: the 2-D sloshing check of `validate`, l0 = 8 mm, a sheet at
3.3 m/s meeting the tank's side; in one step its leading particle went to 15 m/s and 0.25 l0 from the wall row,
Courant 1.13, and the run stopped; docs/method.md, "Steps taken again").  Such a step is not a solution of the
equations at that dt: its displacement is not small against l0, which every MPS operator assumes.

So, as an ODE integrator rejects a step whose error is too large, the solver rejects a step whose Courant number
after the update, max|u^{n+1}| dt / l0, exceeds ``reject_courant`` (default 2 x numerics.courant), restores the
fluid's positions and velocities from the start of the step, and takes it again with dt scaled by
courant / (that Courant number) and at most by 1/2, up to ``MAX_RETRIES`` times.  A step that excluded particles
(they left the domain) is not taken again.  The extrapolated surface pressure's last acceleration (state.ap) and the
pressure (the CG's warm start) are cleared for the retry: they are the rejected step's.  On several ranks every rank
decides on the scene's largest Courant number (one allreduce a step) and restores its own zone, halo included: the
halo was refreshed at the end of the last step, and particles migrate only after a step is accepted
(parallel/rank.py), so the restored zones fit together as they did at the start of the step.

Cost: two fields the size of the fluid (positions and velocities), 2 D x 4 B a fluid particle in f32 (16 B in 2-D,
24 B in 3-D: 15 B a particle at the paper's 3-D size), and one copy of them a step (not measurable on a card:
docs/performance.md, "Steps taken again, on a card").  A run in which no step is rejected is bit-identical to one without (tested).
``reject_courant = 0`` turns it off and allocates nothing.  ``summary.json``'s ``steps_rejected`` counts the steps
taken again in this session of a run (a resumed run counts from its resume).
"""
import taichi as ti

MAX_RETRIES = 3


@ti.data_oriented
class StepRejection:
    def __init__(self, state, n_fluid: int, threshold: float, courant: float):
        self.s = state
        self.nf = int(n_fluid)            # 0 on a rank whose zone holds no fluid: nothing to copy
        self.threshold = float(threshold)
        self.courant = float(courant)
        self.x = ti.Vector.field(state.dim, state.real, shape=max(self.nf, 1))
        self.v = ti.Vector.field(state.dim, state.real, shape=max(self.nf, 1))
        self.has_ap = state.ap is not None
        self.rejected = 0                 # steps taken again in this session of the run

    @ti.kernel
    def save(self):
        for i in range(self.nf):
            self.x[i] = self.s.x[i]
            self.v[i] = self.s.v[i]

    @ti.kernel
    def restore(self):
        for i in range(self.nf):             # the fluid's ids (solver.sort_fluid keeps them first)
            self.s.x[i] = self.x[i]
            self.s.v[i] = self.v[i]
            if ti.static(self.has_ap):
                self.s.ap[i] = ti.Vector.zero(self.s.real, self.s.dim)
        for i in range(self.s.N):            # the CG's warm start: the rejected step's (or non-finite) pressure
            self.s.p[i] = 0.0

    def retry_dt(self, dt: float, courant_after: float) -> float:
        """The next attempt's step: courant / courant_after of this one, at most half."""
        return dt * min(0.5, self.courant / courant_after)

    def rejects(self, courant_after: float, excluded: int, retries: int) -> bool:
        """Whether a step with this Courant number after its update (nan: a non-finite velocity) is taken again."""
        if retries >= MAX_RETRIES or excluded > 0:
            return False
        return not (courant_after <= self.threshold)      # nan rejects
