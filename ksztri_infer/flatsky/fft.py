"""Real 2D FFT backend: pyfftw with plans cached per shape, numpy as a fallback.

Only the raw discrete transforms live here; the physical normalisation (factors of the
pixel area, ``docs/conventions.md`` "Fourier conventions") is applied by
:class:`~ksztri_infer.flatsky.geometry.FlatSkyGeometry`.

Threads and processes
---------------------
Every transform of a process runs under one global lock (``_LOCK``: the plans and their
buffers are shared), so Python threads that call FFTs take turns: they do not run
transforms in parallel. Parallelism inside one transform comes from FFTW's own threads
(``KSZTRI_FFT_THREADS``). Loops over simulations (mean-field, RDN0, covariance,
foreground templates) must therefore use *processes*, each with one FFT thread, not
threads: call :func:`worker_initializer` in every worker (e.g.
``ProcessPoolExecutor(initializer=worker_initializer)``) or set
``KSZTRI_FFT_THREADS=1`` in the workers' environment. The variable is read whenever a
plan is looked up (plans are cached per shape *and* thread count), so a worker that sets
it before its first transform gets one thread for every transform it does. Results do
not depend on the thread count. See ``docs/conventions.md`` ("Threads and processes").

Environment variables
---------------------
``KSZTRI_FFT_THREADS``  number of FFTW threads (default: the cores this process may use,
                        for grids of at least 512² pixels; one thread below that).
``KSZTRI_FFT_BACKEND``  ``pyfftw`` (default) or ``numpy``.
``KSZTRI_FFTW_EFFORT``  FFTW planner effort (default ``FFTW_ESTIMATE``: plans in milliseconds;
                        ``FFTW_MEASURE`` plans for seconds per shape and pays off in long runs).

Every transform increments :data:`COUNTER`, which the benchmarks use to report how
many transforms an operation costs. :func:`rfft2_columns` (the first few l_x columns of
an r2c transform, for outputs that only need low multipoles) counts as one transform
and also under ``COUNTER["r2c_columns"]``.
"""

from __future__ import annotations

import os
import threading
import warnings
from collections import Counter

import numpy as np

from ..readers import threads_from_env

__all__ = ["rfft2", "rfft2_columns", "irfft2", "backend_name", "n_threads", "worker_initializer",
           "COUNTER", "count_transforms"]

COUNTER: Counter = Counter()
_LOCK = threading.Lock()


def n_threads() -> int:
    """Threads for FFTW: ``KSZTRI_FFT_THREADS`` if set, else the usable cores."""
    return threads_from_env("KSZTRI_FFT_THREADS")


def worker_initializer(threads: int = 1) -> None:
    """Give this (worker) process ``threads`` FFT threads: sets ``KSZTRI_FFT_THREADS``.

    Meant as the initializer of simulation worker processes (one FFT thread each, so N
    workers use N cores); effective for every transform made after the call.
    """
    if isinstance(threads, bool) or int(threads) != threads or threads < 1:
        raise ValueError(f"threads must be an integer ≥ 1, got {threads!r}")
    os.environ["KSZTRI_FFT_THREADS"] = str(int(threads))


def _load_pyfftw():
    if os.environ.get("KSZTRI_FFT_BACKEND", "pyfftw").lower() == "numpy":
        return None
    try:
        import pyfftw
        import pyfftw.builders
    except Exception as exc:  # pragma: no cover - depends on the machine
        warnings.warn(
            f"pyfftw could not be loaded ({exc}); falling back to numpy.fft (slower)",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    return pyfftw


_PYFFTW = _load_pyfftw()
_PLANS: dict = {}
_BUFFERS: dict = {}


def backend_name() -> str:
    """``'pyfftw'`` or ``'numpy'``."""
    return "numpy" if _PYFFTW is None else "pyfftw"


#: grids smaller than this (pixels) use one thread: thread start-up costs more than it saves
SMALL_GRID = 512 * 512


def _threads_for(shape) -> int:
    if os.environ.get("KSZTRI_FFT_THREADS") or shape[0] * shape[1] >= SMALL_GRID:
        return n_threads()
    return 1


def _plan(kind: str, shape: tuple[int, int]):
    key = (kind, shape, _threads_for(shape))
    plan = _PLANS.get(key)
    if plan is None:
        with _LOCK:
            plan = _PLANS.get(key)
            if plan is None:
                effort = os.environ.get("KSZTRI_FFTW_EFFORT", "FFTW_ESTIMATE")
                if kind == "r2c":
                    arr = _PYFFTW.empty_aligned(shape, dtype="float64")
                    plan = _PYFFTW.builders.rfft2(
                        arr, threads=key[2], planner_effort=effort, avoid_copy=False
                    )
                elif kind == "r2c_rows":  # 1D r2c of every row (batched)
                    arr = _PYFFTW.empty_aligned(shape, dtype="float64")
                    plan = _PYFFTW.builders.rfft(
                        arr, axis=-1, threads=key[2], planner_effort=effort, avoid_copy=False
                    )
                else:
                    hshape = (shape[0], shape[1] // 2 + 1)
                    arr = _PYFFTW.empty_aligned(hshape, dtype="complex128")
                    plan = _PYFFTW.builders.irfft2(
                        arr, s=shape, threads=key[2], planner_effort=effort, avoid_copy=False
                    )
                _BUFFERS[key] = plan.input_array  # the plan's own input buffer
                _PLANS[key] = plan
    return plan, _BUFFERS[key]


def _fresh_output(plan):
    out = plan.output_array
    return _PYFFTW.empty_aligned(out.shape, dtype=out.dtype, n=plan.output_alignment)


def rfft2(x: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``scale ·`` the real-to-complex 2D DFT ``Σ_x x e^{-i k x}``; shape (ny, nx//2+1).

    The result is a new array (the scale is applied in place on it: one pass).
    """
    COUNTER["r2c"] += 1
    out = np.fft.rfft2(x) if _PYFFTW is None else _execute_r2c("r2c", x)
    if scale != 1.0:
        out *= scale
    return out


def _run(plan, buf, arr, use_arr: bool) -> np.ndarray:
    """Execute ``plan`` into a fresh output: on ``arr`` itself when ``use_arr`` and FFTW can
    (contiguous, aligned, the plan's dtype and shape), else on a copy in the plan's buffer."""
    with _LOCK:
        if (use_arr and arr.dtype == buf.dtype and arr.shape == buf.shape and arr.flags.c_contiguous
                and _PYFFTW.is_n_byte_aligned(arr, plan.input_alignment)):
            inp = arr
        else:
            buf[...] = arr
            inp = buf
        out = _fresh_output(plan)
        plan.update_arrays(inp, out)
        plan.execute()
    return out


def _execute_r2c(kind: str, x: np.ndarray) -> np.ndarray:
    """Run the cached r2c plan ``kind`` on x (r2c preserves its input: x itself is used
    when FFTW can; pyfftw only)."""
    plan, buf = _plan(kind, tuple(x.shape))
    return _run(plan, buf, np.asarray(x, dtype=np.float64), True)


def rfft2_columns(x: np.ndarray, ncols: int, scale: float = 1.0) -> np.ndarray:
    """``scale ·`` the first ``ncols`` columns (l_x indices 0 … ncols−1, all l_y) of
    :func:`rfft2` ``(x)``; shape (ny, ncols).

    A pruned transform: the 1D r2c of every row, then the l_y transform of only the kept
    columns, so it costs about half a full 2D transform when ncols ≪ nx/2 (used for
    quadratic-estimator outputs that are needed at low L only).
    """
    COUNTER["r2c"] += 1
    COUNTER["r2c_columns"] += 1
    ny, nx = x.shape
    if not 1 <= ncols <= nx // 2 + 1:
        raise ValueError(f"ncols must be in [1, {nx // 2 + 1}], got {ncols}")
    full = np.fft.rfft(x, axis=-1) if _PYFFTW is None else _execute_r2c("r2c_rows", x)
    rows = full[:, :ncols]
    out = np.fft.fft(rows, axis=0)
    if scale != 1.0:
        out *= scale
    return out


def irfft2(h: np.ndarray, shape: tuple[int, int], scale: float = 1.0,
           overwrite_input: bool = False) -> np.ndarray:
    """``scale ·`` the inverse of :func:`rfft2` (with the DFT's 1/N), real output of ``shape``.

    c2r transforms destroy their input, so ``h`` is copied first unless
    ``overwrite_input`` (for temporaries the caller no longer needs).
    """
    COUNTER["c2r"] += 1
    if _PYFFTW is None:
        out = np.fft.irfft2(h, s=shape)
        if scale != 1.0:
            out *= scale
        return out
    plan, buf = _plan("c2r", tuple(shape))
    out = _run(plan, buf, np.asarray(h), overwrite_input)
    out *= scale / (shape[0] * shape[1])
    return out


class count_transforms:
    """Context manager counting the transforms done inside it (``.total``; ``.pruned`` of
    them are :func:`rfft2_columns` transforms)."""

    def __enter__(self):
        self._start = COUNTER["r2c"] + COUNTER["c2r"]
        self._start_pruned = COUNTER["r2c_columns"]
        self.total = 0
        self.pruned = 0
        return self

    def __exit__(self, *exc):
        self.total = COUNTER["r2c"] + COUNTER["c2r"] - self._start
        self.pruned = COUNTER["r2c_columns"] - self._start_pruned
        return False
