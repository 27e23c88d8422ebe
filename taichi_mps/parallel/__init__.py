"""One simulation over several processes (issue #19): slab decomposition along the cell grid over MPI (mpi4py).

* ``comm``    the communication layer: ``world()`` gives MPI's COMM_WORLD when the process was started by mpirun /
              mpiexec / srun with more than one rank, else a one-rank stand-in that does nothing (mpi4py is then
              never imported).
* ``decomp``  slabs along one axis, cut on cell boundaries; each rank's zone is its slab plus a halo of width W on
              both sides; cuts move so that the ranks hold similar counts of PPE rows (load balance).
* ``rank``    ``RankSolver``: the local ``MPSSolver`` of one rank (its owned particles and the halo, walls and ghosts
              of every rank held with the ones outside the zone inactive), the refresh between steps (migration and
              halo in one exchange), the global reductions of a step, the gathered snapshot and checkpoint.
"""
from .comm import SerialComm, world  # noqa: F401
