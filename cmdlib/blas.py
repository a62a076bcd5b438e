"""OpenBLAS thread counts through :mod:`ctypes`: read them, or pin them to one thread for a block.

numpy's and scipy's wheels each bundle an OpenBLAS (with prefixed symbol names).  A matrix
product computed with two threads can differ in its last bits from the one computed with one
(the summation order differs), and so can a controller design's QP rows.
:func:`cmdlib.controller.design_controller` therefore runs under :class:`single_blas_thread`, so a
design is the same bits whatever the thread settings of the process that computes it (and a
design loaded from the cache equals one computed afresh).  threadpoolctl is not a dependency.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

__all__ = ["single_blas_thread", "blas_threads"]

_OPENBLAS_PREFIXES = ("scipy_openblas_", "openblas_")
_OPENBLAS_SUFFIXES = ("64_", "")


def _openblas_functions(action: str) -> dict:
    """``{library file name: ctypes function}`` for ``<prefix><action>_num_threads<suffix>``."""
    out = {}
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return out
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in _OPENBLAS_PREFIXES:
            for suffix in _OPENBLAS_SUFFIXES:
                fn = getattr(lib, f"{prefix}{action}_num_threads{suffix}", None)
                if fn is not None:
                    out.setdefault(Path(path).name, fn)
    return out


class single_blas_thread:
    """Context manager: every OpenBLAS library loaded in this process runs one thread.

    Calls ``*_set_num_threads(1)`` of each loaded OpenBLAS (numpy's and scipy's wheels each
    bundle one) through :mod:`ctypes` on entry and restores the previous counts on exit; a
    library loaded later is not affected, so enter it after the imports.  This is the
    in-process counterpart of the environment variables that ``python -m cmdlib bench``
    sets before numpy is imported (threadpoolctl is not a dependency).
    """

    def __enter__(self):
        self._saved = {}
        getters = _openblas_functions("get")
        for name, fn in _openblas_functions("set").items():
            if name in getters:
                getters[name].restype = ctypes.c_int
                self._saved[name] = (fn, int(getters[name]()))
            fn.argtypes = [ctypes.c_int]
            fn(1)
        return self

    def __exit__(self, *exc):
        for fn, n in self._saved.values():
            fn(n)
        return False


def blas_threads() -> dict[str, int]:
    """Thread counts in force in the OpenBLAS libraries loaded into this process.

    Reads ``/proc/self/maps`` for loaded ``*openblas*`` shared objects and calls their
    ``*_get_num_threads`` function through :mod:`ctypes` (numpy's and scipy's wheels each
    bundle one, with prefixed symbol names).  File name of each library -> thread count (empty if
    none could be queried).
    """
    out: dict[str, int] = {}
    for name, fn in _openblas_functions("get").items():
        fn.restype = ctypes.c_int
        out[name] = int(fn())
    return out
