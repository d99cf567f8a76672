"""Per-thread scheduling figures for the full-stack bench (diagnostics only, Linux; empty elsewhere)."""

from __future__ import annotations

import ctypes
import threading
from pathlib import Path


def name_threads() -> None:
    """Give every Python thread started from now on its name in /proc (``comm``, PR_SET_NAME, 15 characters)."""
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return
    run = threading.Thread.run

    def named_run(self: threading.Thread) -> None:
        libc.prctl(15, self.name.encode()[:15], 0, 0, 0)
        run(self)

    threading.Thread.run = named_run  # type: ignore[method-assign]


def threads_sched(pid: int | str = "self") -> list[tuple[str, int, int, int, int]]:
    """Per live thread of ``pid``: name, scheduling policy (0 other, 1 FIFO), CPU [ns], run-queue wait [ns], slices."""
    out: list[tuple[str, int, int, int, int]] = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            name = (task / "comm").read_text().strip()
            run, wait, slices = (int(x) for x in (task / "schedstat").read_text().split())
            policy = int((task / "stat").read_text().rsplit(")", 1)[1].split()[38])
        except (OSError, ValueError, IndexError):
            continue
        out.append((name, policy, run, wait, slices))
    return out


class GilWatch:
    """A thread that sleeps 1 ms again and again; when it gets the GIL back more than ``late_s`` late, it counts where
    every other thread of the process is (its innermost frame: the likely holder of the GIL or of the CPU)."""

    def __init__(self, late_s: float = 1.5e-3, fifo: int = 0) -> None:
        import collections
        import time

        self.late_s = late_s
        self.fifo = fifo  # SCHED_FIFO priority of the watch (0: the creator's), so that late means the GIL, not the CPU
        self.where: collections.Counter = collections.Counter()
        self.lates: list[float] = []
        self.events: list[tuple[float, float, str]] = []  # (woken at, how late [s], where the others were)
        self._stop = threading.Event()
        self._time = time
        self._t = threading.Thread(target=self._run, name="gil-watch", daemon=True)

    def __enter__(self) -> GilWatch:
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join(1.0)

    def _run(self) -> None:
        import os
        import sys

        if self.fifo > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.fifo))
            except OSError:
                pass
        me = threading.get_ident()
        names: dict[int | None, str] = {}
        while not self._stop.is_set():
            t0 = self._time.monotonic()
            self._time.sleep(0.001)
            late = self._time.monotonic() - t0 - 0.001
            if late > self.late_s:
                self.lates.append(late)
                seen = []
                if not names or len(names) != threading.active_count():
                    names = {t.ident: t.name for t in threading.enumerate()}
                for tid, f in sys._current_frames().items():
                    if tid != me:
                        co = f.f_code
                        up = f.f_back
                        caller = f" < {up.f_code.co_name}:{up.f_lineno}" if up is not None else ""
                        where = f"{names.get(tid, tid)}:{Path(co.co_filename).name}:{co.co_name}:{f.f_lineno}{caller}"
                        self.where[where] += 1
                        seen.append(where)
                self.events.append((self._time.monotonic(), late, "; ".join(seen)))

    def top(self, n: int = 8) -> str:
        return f"{len(self.lates)} wake-ups > {self.late_s * 1e3:.1f} ms late; " + ", ".join(
            f"{k} x{v}" for k, v in self.where.most_common(n)
        )
