"""``njit`` from numba when it is installed, else a no-op decorator.

numba is a base dependency (the airframe's compiled control step, ``companion.model.jit``, which
also decides ``HAVE_NUMBA``); without it every kernel of ``hil`` still runs, as plain Python
(about 100x slower; ``bench/bench_plant.py``).
"""

from companion.model.jit import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit
else:  # pragma: no cover - exercised only without numba

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        """Stand-in for ``numba.njit``: returns the function unchanged."""
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


__all__ = ["HAVE_NUMBA", "njit"]
