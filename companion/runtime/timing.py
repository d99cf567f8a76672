"""Running timing statistics of the control loop: fixed memory, exact to 0.1 us below 1 ms.

A cycle's start lateness, compute time and I/O time go into one `Histogram`
each (`LoopTiming`); percentiles come from the histogram, so an hour at
500 Hz costs the same ~1 MB as a minute. Bins: 0.1 us from 0 to 1 ms, 10 us
from 1 ms to 1 s, one overflow bin above; the maximum is kept exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_FINE_NS = 100
_FINE_N = 10_000  # 0 .. 1 ms
_COARSE_NS = 10_000
_COARSE_N = 100_000  # 0 .. 1 s (the first 100 bins are unused)


class Histogram:
    """Durations [ns] in fixed bins (see the module docstring)."""

    def __init__(self) -> None:
        self.fine = np.zeros(_FINE_N, dtype=np.int64)
        self.coarse = np.zeros(_COARSE_N, dtype=np.int64)
        self.over = 0
        self.n = 0
        self.max_ns = 0

    def add(self, ns: int) -> None:
        """Count one duration [ns] (negative values count as 0)."""
        if ns < 0:
            ns = 0
        if ns < _FINE_N * _FINE_NS:
            self.fine[ns // _FINE_NS] += 1
        elif ns < _COARSE_N * _COARSE_NS:
            self.coarse[ns // _COARSE_NS] += 1
        else:
            self.over += 1
        self.n += 1
        if ns > self.max_ns:
            self.max_ns = ns

    def percentile(self, p: float) -> float:
        """The ``p``-th percentile [s] (upper edge of its bin; NaN when empty)."""
        if self.n == 0:
            return float("nan")
        rank = max(1, int(np.ceil(p / 100.0 * self.n)))
        c = np.cumsum(self.fine)
        if c[-1] >= rank:
            i = int(np.searchsorted(c, rank))
            return min((i + 1) * _FINE_NS, self.max_ns) * 1e-9
        c2 = np.cumsum(self.coarse) + c[-1]
        if c2[-1] >= rank:
            i = int(np.searchsorted(c2, rank))
            return min((i + 1) * _COARSE_NS, self.max_ns) * 1e-9
        return self.max_ns * 1e-9

    @property
    def max_s(self) -> float:
        return self.max_ns * 1e-9 if self.n else float("nan")


@dataclass
class LoopTiming:
    """Per-cycle timing of the loop over the whole run.

    Attributes
    ----------
    lateness, compute, io : Histogram
        Start lateness after the deadline, reference + safety + state machine +
        control time, and link read/write time.
    idle : Histogram
        Work done after a cycle, before the next deadline (servo-health reads,
        manual garbage collections).
    overruns : int
        Cycles that started more than one period late (their deadline was skipped).
    cycles : int
        Cycles run.
    """

    lateness: Histogram = field(default_factory=Histogram)
    compute: Histogram = field(default_factory=Histogram)
    io: Histogram = field(default_factory=Histogram)
    idle: Histogram = field(default_factory=Histogram)
    overruns: int = 0
    cycles: int = 0

    def add_cycle(self, lateness_ns: int, compute_ns: int, io_ns: int) -> None:
        """Count one cycle: its start lateness, compute time and link time [ns]."""
        self.cycles += 1
        self.lateness.add(lateness_ns)
        self.compute.add(compute_ns)
        self.io.add(io_ns)

    def summary(self) -> dict[str, float]:
        """p50 / p99 / max of each histogram [s], the overrun and cycle counts."""
        out: dict[str, float] = {"cycles": self.cycles, "overruns": self.overruns}
        for name in ("lateness", "compute", "io", "idle"):
            h: Histogram = getattr(self, name)
            out[f"{name}_p50_s"] = h.percentile(50)
            out[f"{name}_p99_s"] = h.percentile(99)
            out[f"{name}_max_s"] = h.max_s
        return out

    def summary_line(self) -> str:
        """One line for the console, in milliseconds."""
        s = self.summary()

        def ms(name: str) -> str:
            return "/".join(f"{s[f'{name}_{q}_s'] * 1e3:.3f}" for q in ("p50", "p99", "max"))

        return (
            f"{self.cycles} cycles, {self.overruns} overruns; p50/p99/max [ms]: lateness {ms('lateness')}, "
            f"compute {ms('compute')}, io {ms('io')}, idle work {ms('idle')}"
        )
