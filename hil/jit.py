"""``njit`` from numba when it is installed (the ``sim`` extra), else a no-op decorator.

numba is a simulation-only dependency: without it every kernel of ``hil``
still runs, as plain Python (about 100x slower; ``bench/bench_plant.py``).
"""

try:
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        """Stand-in for ``numba.njit``: returns the function unchanged."""
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


__all__ = ["HAVE_NUMBA", "njit"]
