"""Sweep throughput: scenarios per second on one process, the local pool and a Dask LocalCluster.

    python bench/bench_sweep.py [--scenarios 8] [--duration 10] [--workers N]

Prints scenarios/s in one process and on the local pool (goal on 2 cores: >= 1.8x), the
per-scenario overhead of a Dask ``LocalCluster`` against the pool, the start-up of each, and
the projected wall time of 10,000 scenarios on 2 and on 64 cores (the one-process rate
scaled by the measured pool efficiency, plus Dask's per-scenario overhead). The rates are
after the executor's start-up (its workers' imports and numba caches), printed apart.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from hil import sweep


def _spec(n: int, duration: float) -> sweep.SweepSpec:
    return sweep.parse_spec(
        {
            "sweep": {"seed": 1, "duration_s": duration, "transient_s": duration / 2, "samples": n},
            "variants": [{"compensator": "lsmc"}],
            "random": {"wind_kmh": {"min": 0.0, "max": 25.0}, "time_scale": [3.0, 5.0]},
        }
    )


def _timed(spec: sweep.SweepSpec, ex) -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        tbl = sweep.run_sweep(spec, Path(d), executor=ex, progress=False)
        wall = time.perf_counter() - t0
    assert tbl.num_rows == len(sweep.scenarios(spec))
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=8)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per scenario")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    spec = _spec(args.scenarios, args.duration)
    n = args.scenarios
    sweep.run_scenario(sweep.scenarios(spec)[0])  # numba caches
    load = os.getloadavg()[0]
    print(
        f"{n} scenarios of {args.duration:g} s (lsmc, lemniscate 3x/5x), {args.workers} workers, "
        f"{os.cpu_count()} cores, load average {load:.1f}"
    )
    warm = _spec(args.workers, 0.5)  # one tiny scenario per worker: the workers' start, imports, caches
    one = _timed(spec, sweep.LocalExecutor(1))
    print(f"one process        {n / one:6.3f} scenarios/s  ({one:6.1f} s)")
    rates = {}
    for name, make in (
        ("local pool", lambda: sweep.LocalExecutor(args.workers)),
        ("dask LocalCluster", lambda: sweep.DaskExecutor(workers=args.workers)),
    ):
        t0 = time.perf_counter()
        ex = make()
        try:
            _timed(warm, ex)
            start = time.perf_counter() - t0
            wall = _timed(spec, ex)
        finally:
            ex.close()
        rates[name] = wall
        print(
            f"{name:18s} {n / wall:6.3f} scenarios/s  ({wall:6.1f} s after {start:.1f} s start-up)  "
            f"speed-up {one / wall:.2f}x"
        )
    pool, dask = rates["local pool"], rates["dask LocalCluster"]
    print(f"dask overhead vs the pool: {(dask - pool) / n * 1000:+.0f} ms/scenario")
    per = one / n  # one scenario on one core [s]
    eff = (one / pool) / min(args.workers, n)
    dask_over = max(0.0, (dask - pool) / n)
    for cores in (2, 64):
        wall = 10_000 * per / (cores * eff) + 10_000 * dask_over / cores * (cores > 2)
        print(
            f"10,000 scenarios on {cores:2d} cores: ~{wall / 60:.0f} min "
            f"({per:.2f} s/scenario/core, pool efficiency {eff:.0%}{', + Dask overhead' if cores > 2 else ''})"
        )


if __name__ == "__main__":
    main()
