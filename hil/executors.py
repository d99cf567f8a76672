"""Where the lockstep runs of ``companion sweep`` and ``companion compare`` run.

Two executors with one method, ``imap_unordered(fn, items)`` (``(position, fn(item))`` as
the runs finish): a local process pool over all cores (the default, nothing to start), and
Dask distributed (a scheduler at an address, or a ``LocalCluster`` for one machine and CI).
Why Dask rather than Ray: docs/sweep.md. ``fn`` must be a picklable top-level function
and the runs deterministic, so the executor changes the wall time only.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any


class LocalExecutor:
    """A local process pool (``spawn``: safe with numba and threads) over ``workers`` processes.

    The pool starts at the first parallel call and is kept for the next ones until `close`
    (its workers' imports and compiled caches are paid once). One worker, or one item,
    runs in this process.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        self._pool: ProcessPoolExecutor | None = None

    def imap_unordered(self, fn: Callable, items: list) -> Iterator[tuple[int, Any]]:
        """``(position in items, fn(item))`` as they finish."""
        if self.workers == 1 or len(items) <= 1:
            for i, x in enumerate(items):
                yield i, fn(x)
            return
        import multiprocessing as mp
        from concurrent.futures import as_completed

        pool = self._pool
        if pool is None:
            pool = self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))
        futs = {pool.submit(fn, x): i for i, x in enumerate(items)}
        try:
            for f in as_completed(futs):
                yield futs[f], f.result()
        finally:
            for f in futs:
                f.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def describe(self) -> str:
        return f"local pool, {self.workers} process{'es' if self.workers > 1 else ''}"


class DaskExecutor:
    """Dask distributed: the scheduler at ``address``, or a ``LocalCluster`` of ``workers`` processes."""

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        from distributed import Client, LocalCluster

        self.cluster: LocalCluster | None = None
        if address is None:
            self.cluster = cluster = LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            self.client = Client(cluster)
            self.address = str(cluster.scheduler_address)
        else:
            self.client = Client(address)
            self.address = address

    def imap_unordered(self, fn: Callable, items: list) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        futs = [self.client.submit(fn, x, pure=False) for x in items]
        pos = {f.key: i for i, f in enumerate(futs)}
        for f, res in as_completed(futs, with_results=True):
            yield pos[f.key], res

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def describe(self) -> str:
        return f"dask {'LocalCluster' if self.cluster is not None else 'scheduler'} at {self.address}"


def make_executor(kind: str = "local", address: str | None = None, workers: int | None = None):
    """``local`` (`LocalExecutor`) or ``dask`` (`DaskExecutor`)."""
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "dask":
        return DaskExecutor(address, workers)
    raise ValueError(f"executor: {kind!r}, allowed: local, dask")
