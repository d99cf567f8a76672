"""``kernel``: numba's ``njit`` with the settings of the control kernels, or the plain function without numba.

The compiled control step (``companion.model.kernels``, ``companion.control.kernels``) uses
``cache=True`` (the machine code is kept in ``NUMBA_CACHE_DIR`` or beside the source, so a start
loads it instead of compiling) and ``error_model="numpy"`` (a division by zero gives inf/NaN as in
numpy instead of raising). Without numba every kernel still runs, as plain Python, and the
``Controller`` takes the readable numpy path instead (``HAVE_NUMBA``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

try:
    import numba

    HAVE_NUMBA = True
    NUMBA_VERSION: str = numba.__version__
except ImportError:  # pragma: no cover - exercised in a subprocess without numba (tests/test_kernels.py)
    HAVE_NUMBA = False
    NUMBA_VERSION = ""


def kernel(f: F) -> F:
    """Compile ``f`` with ``numba.njit(cache=True, error_model="numpy")``; unchanged without numba.

    Parameters
    ----------
    f : callable
        A function numba's nopython mode can compile.
    """
    if not HAVE_NUMBA:
        return f
    out: F = cast(F, numba.njit(cache=True, error_model="numpy")(f))
    return out


__all__ = ["HAVE_NUMBA", "NUMBA_VERSION", "kernel"]
