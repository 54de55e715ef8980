"""Executors for simulation loops: serial, local processes, MPI (mpi4py).

A loop is ``run_indices(task, indices, executor)`` where ``task(idx)`` computes one
simulation and writes its result to a :class:`~ksztri_infer.measure.cache.ResultCache`
(results are never sent back: the final step reads the cache, so no gathering of
arrays and no barriers beyond the end of the loop are needed).

FFTs run under one global lock (``docs/conventions.md``, "Threads and processes"), so
loops are parallelised with *processes*, each with one FFT thread: the process executor
starts its workers with ``KSZTRI_FFT_THREADS=1`` (spawned, so no FFTW state is
inherited) and sends the task to each worker once. Under MPI, rank r takes the r-th of
``size`` contiguous blocks of the indices; the process executor hands out contiguous
chunks too (a task may reuse work between consecutive indices, e.g. the MCN0 partner
simulation idx + 1). mpi4py is imported only when asked for (extra ``[mpi]``). Each
simulation's randomness comes from named streams keyed by its index, so results do not
depend on the executor or the number of workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

__all__ = ["EXECUTORS", "run_indices", "mpi_world"]

EXECUTORS = ("serial", "processes", "mpi")

_TASK = None


def _init_worker(task):
    global _TASK
    os.environ["KSZTRI_FFT_THREADS"] = "1"
    _TASK = task


def _call(idx):
    _TASK(idx)
    return idx


def mpi_world():
    """(comm, rank, size) of MPI.COMM_WORLD; ValueError if mpi4py is missing."""
    try:
        from mpi4py import MPI
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ValueError("executor 'mpi' needs mpi4py (pip install 'ksztri_infer[mpi]')") from exc
    comm = MPI.COMM_WORLD
    return comm, comm.Get_rank(), comm.Get_size()


def run_indices(
    task,
    indices,
    executor: str = "serial",
    processes: int | None = None,
    progress: bool = False,
    desc: str = "sims",
) -> None:
    """Run ``task(idx)`` for every index (module doc); returns when all are done."""
    indices = [int(i) for i in indices]
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "mpi":
        comm, rank, size = mpi_world()
        n = len(indices)
        mine = indices[rank * n // size:(rank + 1) * n // size]
        for idx in _progress(mine, progress and rank == 0, desc):
            task(idx)
        comm.Barrier()
        return
    if not indices:
        return
    if executor == "serial" or (processes or 1) <= 1 or len(indices) == 1:
        for idx in _progress(indices, progress, desc):
            task(idx)
        return
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=int(processes), mp_context=ctx, initializer=_init_worker, initargs=(task,)
    ) as pool:
        chunk = max(1, -(-len(indices) // (4 * int(processes))))  # contiguous, 4 per worker
        for _ in _progress(pool.map(_call, indices, chunksize=chunk), progress, desc, total=len(indices)):
            pass


def _progress(it, enabled: bool, desc: str, total: int | None = None):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, total=total, leave=False)
