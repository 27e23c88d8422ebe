"""The communication layer of a multi-process run: MPI through mpi4py, or a one-rank stand-in.

Every collective here is called by every rank in the same order (the solver's host decisions -- CG stop, restarts,
release passes, failures -- are taken on globally reduced numbers, so the ranks never diverge).  Arrays travel as numpy
buffers through the host.  GPU transport (CUDA-aware MPI or NCCL) is not implemented: on CUDA the halo vectors go
device -> host -> MPI -> host -> device (docs/parallel.md).
"""
import os

import numpy as np

_SIZE_ENV = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE")   # launchers that say the size
_MPI_ENV = _SIZE_ENV + ("PMIX_RANK", "HYDRA_CONTROL_FD", "PMI_RANK")

class SerialComm:
    """One rank: every collective is the identity."""
    rank, size, local_rank, local_size = 0, 1, 0, 1
    name = "serial"

    def allreduce(self, a, op: str = "sum"):
        return a

    def bcast(self, obj, root: int = 0):
        return obj

    def gather(self, obj, root: int = 0):
        return [obj]

    def allgather(self, obj):
        return [obj]

    def alltoall(self, objs):
        return list(objs)

    def alltoallv(self, sendbuf, send_counts, recv_counts):
        return np.array(sendbuf, copy=True)

    def barrier(self):
        pass


class MPIComm:
    """COMM_WORLD through mpi4py.  ``allreduce`` of numpy arrays uses the buffer interface (no pickling)."""
    name = "mpi"

    def __init__(self, comm):
        from mpi4py import MPI
        self.MPI = MPI
        self.c = comm
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        node = comm.Split_type(MPI.COMM_TYPE_SHARED)      # ranks on this host: one GPU each, by local rank
        self.local_rank, self.local_size = node.Get_rank(), node.Get_size()
        node.Free()
        self._ops = {"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}

    def allreduce(self, a, op: str = "sum"):
        if np.isscalar(a):
            return self.c.allreduce(a, op=self._ops[op])
        a = np.ascontiguousarray(a)
        out = np.empty_like(a)
        self.c.Allreduce(a, out, op=self._ops[op])
        return out

    def bcast(self, obj, root: int = 0):
        return self.c.bcast(obj, root=root)

    def gather(self, obj, root: int = 0):
        return self.c.gather(obj, root=root)

    def allgather(self, obj):
        return self.c.allgather(obj)

    def alltoall(self, objs):
        return self.c.alltoall(list(objs))

    def alltoallv(self, sendbuf, send_counts, recv_counts):
        """One numpy buffer to all ranks, ``send_counts[r]`` items to rank r (in rank order), without pickling."""
        sendbuf = np.ascontiguousarray(sendbuf)
        recvbuf = np.empty(int(np.sum(recv_counts)), sendbuf.dtype)
        self.c.Alltoallv([sendbuf, list(map(int, send_counts))], [recvbuf, list(map(int, recv_counts))])
        return recvbuf

    def barrier(self):
        self.c.Barrier()


_WORLD = None


def launched_by_mpi() -> bool:
    """True when an MPI launcher started this process (its environment names a size or a control channel)."""
    return any(k in os.environ for k in _MPI_ENV)


def _launcher_size() -> int:
    for k in _SIZE_ENV:
        try:
            return int(os.environ[k])
        except (KeyError, ValueError):
            continue
    return 1


def world():
    """COMM_WORLD when started by an MPI launcher with more than one rank, else the one-rank stand-in.  A launcher
    that started several ranks without mpi4py installed is an error that says how to install it; a lone process
    (a launcher of one, a batch job's plain python) runs without it."""
    global _WORLD
    if _WORLD is not None:
        return _WORLD
    _WORLD = SerialComm()
    if launched_by_mpi():
        try:
            from mpi4py import MPI
        except ImportError:
            if _launcher_size() > 1:
                raise RuntimeError("started as one of several MPI ranks but mpi4py is not installed: pip install "
                                   "mpi4py (and mpich on a machine without MPI)") from None
            return _WORLD
        if MPI.COMM_WORLD.Get_size() > 1:
            _WORLD = MPIComm(MPI.COMM_WORLD)
    return _WORLD
