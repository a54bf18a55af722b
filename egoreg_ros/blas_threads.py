"""One BLAS thread for the continuous localizer's offline runs, as the node has.

The node sets ``OPENBLAS_NUM_THREADS=1`` before numpy loads (egoreg_ros/ros/node.py): a
multi-threaded BLAS in the registration fights the front end for the cores. ``egoreg bench
continuous`` and ``egoreg demo`` simulate the node with each registration taking effect after
its **CPU time**, and OpenBLAS's idle threads spin: with its default two threads on a loaded
machine, a `sp_temp` registration measured 2.5 s of CPU against 0.7 s with one (docs/BENCHMARKS.md,
"Continuous localization"). numpy is loaded long before those commands run, so the thread
count is set at run time through OpenBLAS's own ``*_set_num_threads`` (as threadpoolctl does),
on every OpenBLAS the process has loaded (numpy's and scipy's). Linux only (it reads
/proc/self/maps); elsewhere, or when the user exported ``OPENBLAS_NUM_THREADS``, nothing changes.
"""
from __future__ import annotations

import ctypes
import logging
import os

log = logging.getLogger(__name__)

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")
_GETTERS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
            "openblas_get_num_threads64_", "openblas_get_num_threads")


def loaded_openblas() -> list[str]:
    """Paths of the OpenBLAS libraries mapped into this process (numpy's; scipy's once
    scipy.linalg is imported)."""
    try:
        with open("/proc/self/maps") as f:
            return sorted({line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []


def _call(path: str, names, *args):
    lib = ctypes.CDLL(path)
    for name in names:
        fn = getattr(lib, name, None)
        if fn is not None:
            return fn(*args)
    return None


def blas_threads() -> dict[str, int]:
    """{library path: its current thread count}."""
    out = {}
    for path in loaded_openblas():
        n = _call(path, _GETTERS)
        if n is not None:
            out[path] = int(n)
    return out


def limit_blas_threads(n: int = 1) -> dict[str, int]:
    """Set every loaded OpenBLAS to ``n`` threads unless ``OPENBLAS_NUM_THREADS`` was exported;
    returns the thread counts after the call."""
    import numpy  # noqa: F401  (loads numpy's OpenBLAS)
    import scipy.linalg  # noqa: F401  (and scipy's)
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return blas_threads()
    for path in loaded_openblas():
        _call(path, _SETTERS, int(n))
    counts = blas_threads()
    log.debug("BLAS threads: %s", counts)
    return counts
