"""``kernel``: numba's ``njit`` with the settings of the control kernels, or the plain function without numba.

The compiled control step (``companion.model.kernels``, ``companion.control.kernels``) uses
``cache=True`` (the machine code is kept in ``NUMBA_CACHE_DIR`` or beside the source, so a start
loads it instead of compiling) and ``error_model="numpy"`` (a division by zero gives inf/NaN as in
numpy instead of raising). Without numba every kernel still runs, as plain Python, and the
``Controller`` takes the readable numpy path instead (``HAVE_NUMBA``).
"""

from __future__ import annotations

import struct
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


def _njit(f: F, **options: Any) -> F:
    if not HAVE_NUMBA:
        return f
    out: F = cast(F, numba.njit(cache=True, error_model="numpy", **options)(f))
    return out


def kernel(f: F) -> F:
    """Compile ``f`` with ``numba.njit(cache=True, error_model="numpy")``; unchanged without numba.

    Parameters
    ----------
    f : callable
        A function numba's nopython mode can compile.
    """
    return _njit(f)


def fma_kernel(f: F) -> F:
    """As `kernel`, and ``fastmath={"contract"}``: ``a * b + c`` may become one fused multiply-add.

    The only fast-math flag: a contraction rounds once instead of twice (never less accurate, and the
    ordering, NaN and infinity semantics stay IEEE's), which shortens the polynomial chains of the
    LSMC's exp and log. Results may differ from the uncontracted ones by an ulp (well inside the
    1e-12 the kernels are held to).

    Parameters
    ----------
    f : callable
        A function numba's nopython mode can compile.
    """
    return _njit(f, fastmath={"contract"})


def fma_inline_kernel(f: F) -> F:
    """As `fma_kernel`, and inlined into its callers by numba (``inline="always"``).

    For a helper called inside a loop that must vectorise: LLVM does not inline a helper that is
    itself a few inlined exp and log long, and a call in the loop body keeps the loop scalar.

    Parameters
    ----------
    f : callable
        A function numba's nopython mode can compile.
    """
    return _njit(f, fastmath={"contract"}, inline="always")


def float_bits(x: float) -> int:
    """The IEEE 754 bits of a float64 as an int64 (a reinterpretation, no conversion).

    Inside a kernel a single ``bitcast`` instruction (so loops using it still vectorise).

    Parameters
    ----------
    x : float
        Any float64, NaN and infinities included [-] (its bits, not its value, matter).
    """
    out: int = struct.unpack("<q", struct.pack("<d", x))[0]
    return out


def bits_float(i: int) -> float:
    """The float64 whose IEEE 754 bits are the int64 ``i`` (inverse of `float_bits`).

    Parameters
    ----------
    i : int
        The bits, in ``[-2**63, 2**63)`` [-].
    """
    out: float = struct.unpack("<d", struct.pack("<q", i))[0]
    return out


if HAVE_NUMBA:
    import numpy as np
    from llvmlite import ir  # type: ignore[import-untyped]
    from numba import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def _bitcast_f2i(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.IntType(64))

        return types.int64(types.float64), codegen

    @intrinsic
    def _bitcast_i2f(typingctx: Any, i: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.DoubleType())

        return types.float64(types.int64), codegen

    @overload(float_bits, inline="always")
    def _float_bits(x: Any) -> Any:
        if x != types.float64:
            return None

        def impl(x: Any) -> Any:  # the overload's own signature, as numba requires
            return _bitcast_f2i(x)  # type: ignore[call-arg]

        return impl

    @overload(bits_float, inline="always")
    def _bits_float(i: Any) -> Any:
        if not isinstance(i, types.Integer):
            return None

        def impl(i: Any) -> Any:
            return _bitcast_i2f(np.int64(i))  # type: ignore[call-arg]

        return impl


__all__ = ["HAVE_NUMBA", "NUMBA_VERSION", "bits_float", "float_bits", "fma_inline_kernel", "fma_kernel", "kernel"]
