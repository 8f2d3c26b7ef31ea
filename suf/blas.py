"""Limit the OpenBLAS thread pools of numpy and scipy (process-wide).

The SUF works on small dense matrices (tens of rows). With OpenBLAS' default of one thread per
core, every small product wakes the pool; on a loaded 2-core machine the waiting threads cost
more than the arithmetic (the Fibonacci certificate: 10-18 ms with the default pool, 1.7 ms
with one thread). :func:`limit_blas_threads` is what ``OPENBLAS_NUM_THREADS=1``
does, for a process that has already imported numpy. It changes the whole process: the CLI
calls it; :class:`suf.monitor.SufMonitor` calls it unless told not to.
"""

from __future__ import annotations

import ctypes
import glob
import os

_SYMBOLS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")


def _openblas_libraries() -> list[str]:
    paths: list[str] = []
    for pkg in ("numpy", "scipy"):
        try:
            mod = __import__(pkg)
        except ImportError:  # pragma: no cover - numpy is a hard dependency
            continue
        root = os.path.dirname(os.path.dirname(os.path.abspath(mod.__file__ or "")))
        paths += sorted(glob.glob(os.path.join(root, f"{pkg}.libs", "*openblas*.so*")))
    return paths


def limit_blas_threads(n_threads: int = 1) -> dict[str, int]:
    """Set the OpenBLAS thread count of numpy's and scipy's bundled libraries.

    Args:
        n_threads: threads per OpenBLAS pool (>= 1).

    Returns:
        {library path: n_threads} for every library that was changed (empty if none found).
    """
    if n_threads < 1:
        raise ValueError(f"n_threads: must be >= 1, got {n_threads}")
    done: dict[str, int] = {}
    for path in _openblas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SYMBOLS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn.restype = None
                fn(int(n_threads))
                done[path] = int(n_threads)
                break
    return done
