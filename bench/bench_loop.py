"""Time the onboard control loop against the simulated links, in real time.

The whole process runs as in ``companion run --sim``: the App (asyncio thread),
the control thread and its watchdog, the non-blocking MCAP writer, and the
simulated world's plant thread (``hil.links``), with the vehicle in the air and
the pilot's offboard entry, so the loop spends the run in ``tracking`` (LSMC).

1. The loop at 100 Hz for ``--seconds`` (default 60): p50/p99/max start
   lateness, compute time and I/O time, overruns. Targets: p99 lateness < 1 ms,
   zero overruns.
2. The highest rate that holds with zero overruns: 100, 200, 250, 400, 500 and
   1000 Hz for ``--rate-seconds`` (default 10) each (1000 Hz is above what the
   config accepts; the benchmark sets it directly).
3. With ``--matrix``: the timing choices of ``companion.runtime.loop`` side by
   side (switch interval 5 / 1 / 0.5 / 0.2 ms, gc ``manual`` / ``freeze`` /
   ``off``, spin 300 us / none, SCHED_FIFO or not, ``LoopOptions.warm``: the compiled
   step's warm-up late in the spin, through it, or none), the switch intervals again
   with a CPU-bound pure-Python thread in the process (the case the switch
   interval is for), and, for reference, an asyncio loop sleeping to the same
   deadlines.
4. With ``--profile S``: ``ControlLoop._cycle`` under cProfile in the control thread for S seconds
   of tracking at 100 Hz (issue 14, item 2): the functions by cumulative time, and which of them run
   before the setpoint send (``_compute``) and after it.

Usage: python bench/bench_loop.py [--quick] [--seconds S] [--rate-seconds S] [--matrix] [--profile S]
"""

from __future__ import annotations

import argparse
import asyncio
import platform
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.config import parse_config  # noqa: E402
from companion.runtime.app import App  # noqa: E402
from companion.runtime.loop import LoopOptions  # noqa: E402
from hil.links import SimWorld  # noqa: E402

RATES = (100, 200, 250, 400, 500, 1000)


def make_cfg(log_dir: str, rate_hz: float):
    cfg = parse_config(
        {
            "flight_controller": {"url": "udpin://0.0.0.0:14540", "connect_retry_s": 0.2},
            "arm": {"port": "/dev/sim-arm"},
            "control": {"rate_hz": 100, "compensator": "lsmc"},
            "trajectory": {
                "approach": True,
                "approach_speed": 0.5,
                "station_time": 5.0,
                "trajectory": {"kind": "lemniscate", "time_scale": 5.0, "origin": [0.0, 0.0, 2.0]},
            },
            "log": {"dir": log_dir},
            "arming": {"policy": "pilot"},
        },
        "bench",
    )
    return replace(cfg, control=replace(cfg.control, rate_hz=float(rate_hz)))  # 1000 Hz bypasses validation


def _busy(stop: threading.Event) -> None:
    """A CPU-bound pure-Python thread that never sleeps (DESIGN.md's worst case for the GIL)."""
    while not stop.is_set():
        sum(range(2000))


def run_once(rate_hz: float, seconds: float, options: LoopOptions | None = None, adversary: bool = False) -> dict:
    """One real-time run in tracking; returns the loop's timing summary and a few counters."""
    stop_busy = threading.Event()
    if adversary:
        threading.Thread(target=_busy, args=(stop_busy,), daemon=True).start()
    try:
        return _run_once(rate_hz, seconds, options)
    finally:
        stop_busy.set()


def _run_once(rate_hz: float, seconds: float, options: LoopOptions | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = make_cfg(tmp, rate_hz)
        world = SimWorld(cfg, start_in_air=True, joints0=(0.0, 0.3, -0.3))
        app = App(cfg, world.flight, world.arm, links="sim", print_status=False, loop_options=options)
        result: dict = {}
        th = threading.Thread(target=lambda: result.setdefault("code", asyncio.run(app.run())), daemon=True)
        th.start()
        t_end = time.monotonic() + 10
        while (app.loop is None or app.loop.status.state != "ready") and time.monotonic() < t_end:
            time.sleep(0.01)
        time.sleep(0.1)
        world.flight.pilot_set_mode("offboard")
        while app.loop.status.state != "tracking" and time.monotonic() < t_end + 3:
            time.sleep(0.01)
        tracking = app.loop.status.state == "tracking"
        # measure only the tracking part: reset the statistics now
        from companion.runtime.timing import LoopTiming

        app.loop.timing = LoopTiming()
        time.sleep(seconds)
        timing = app.loop.timing
        s = timing.summary()
        s["state"] = app.loop.status.state if tracking else "never tracked"
        app.request_stop("bench")
        th.join(20)
        world.stop()
        s["dropped"] = app.log.dropped if app.log is not None else -1
        s["exit"] = result.get("code")
        return s


def profile_cycle(seconds: float, top: int = 30) -> str:
    """``ControlLoop._cycle`` under cProfile for ``seconds`` of tracking; the report (text)."""
    import cProfile
    import io
    import pstats

    from companion.runtime.loop import ControlLoop

    prof = cProfile.Profile()
    cycle = ControlLoop._cycle

    def profiled(self, *args):
        if self.status.state != "tracking":
            return cycle(self, *args)
        prof.enable()
        try:
            return cycle(self, *args)
        finally:
            prof.disable()

    ControlLoop._cycle = profiled  # type: ignore[method-assign]
    try:
        s = _run_once(100.0, seconds, None)
    finally:
        ControlLoop._cycle = cycle  # type: ignore[method-assign]
    buf = io.StringIO()
    stats = pstats.Stats(prof, stream=buf)
    stats.sort_stats("cumulative").print_stats(top)
    return line(f"100 Hz, {seconds:g} s, profiled", s) + "\n" + buf.getvalue()


def line(label: str, s: dict) -> str:
    def ms(name: str) -> str:
        return " ".join(f"{s[f'{name}_{q}_s'] * 1e3:7.3f}" for q in ("p50", "p99", "max"))

    return (
        f"{label:<28} lateness {ms('lateness')} | compute {ms('compute')} | io {ms('io')} | "
        f"overruns {s['overruns']:4d} / {s['cycles']} cycles, dropped {s['dropped']}"
    )


def asyncio_baseline(rate_hz: float, seconds: float) -> dict:
    """Start lateness of an asyncio task sleeping to absolute deadlines (no work)."""

    async def main() -> list[int]:
        loop = asyncio.get_running_loop()
        period = int(1e9 / rate_hz)
        start = time.perf_counter_ns() + period
        late = []
        for k in range(int(seconds * rate_hz)):
            deadline = start + k * period
            await asyncio.sleep(max(0.0, (deadline - time.perf_counter_ns()) * 1e-9))
            late.append(time.perf_counter_ns() - deadline)
        del loop
        return late

    late = np.asarray(asyncio.run(main())) * 1e-9
    return {
        "p50": np.percentile(late, 50),
        "p99": np.percentile(late, 99),
        "max": late.max(),
        "overruns": int(np.sum(late > 1.0 / rate_hz)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the 100 Hz run [s]")
    ap.add_argument("--rate-seconds", type=float, default=10.0, help="length of each rate trial [s]")
    ap.add_argument("--quick", action="store_true", help="10 s at 100 Hz, 3 s per rate")
    ap.add_argument("--matrix", action="store_true", help="also compare the timing choices (10 s each)")
    ap.add_argument("--no-rates", action="store_true", help="skip the rate search")
    ap.add_argument("--profile", type=float, default=0.0, metavar="S", help="only: profile _cycle for S s")
    args = ap.parse_args()
    if args.profile > 0:
        print(profile_cycle(args.profile))
        return 0
    if args.quick:
        args.seconds, args.rate_seconds = 10.0, 3.0
    print(
        f"control loop against the simulated links, CPython {platform.python_version()}, "
        f"{platform.machine()}, {platform.node()}"
    )
    print("times in ms: p50 p99 max\n")

    s = run_once(100, args.seconds)
    print(line(f"100 Hz, {args.seconds:g} s", s))
    ok = s["lateness_p99_s"] < 1e-3 and s["overruns"] == 0 and s["state"] == "tracking"
    print(f"targets (p99 lateness < 1 ms, zero overruns at 100 Hz, in tracking): {'met' if ok else 'NOT met'}\n")

    if not args.no_rates:
        best = None
        for rate in RATES:
            r = run_once(rate, args.rate_seconds)
            print(line(f"{rate} Hz, {args.rate_seconds:g} s", r))
            if r["overruns"] == 0 and r["state"] == "tracking":
                best = rate
            else:
                break
        print(f"highest rate with zero overruns: {best} Hz\n")

    if args.matrix:
        secs = 3.0 if args.quick else 10.0
        for label, opt, adv in (
            ("switch 5 ms (Python default)", LoopOptions(switch_interval_s=None), False),
            ("switch 1 ms", LoopOptions(switch_interval_s=1e-3), False),
            ("switch 0.5 ms", LoopOptions(switch_interval_s=5e-4), False),
            ("switch 0.2 ms (default)", LoopOptions(switch_interval_s=2e-4), False),
            ("gc freeze, automatic", LoopOptions(gc_mode="freeze"), False),
            ("gc untouched", LoopOptions(gc_mode="off"), False),
            ("no spin (sleep only)", LoopOptions(spin_s=0.0), False),
            ("normal priority", LoopOptions(realtime=False), False),
            ("warm late in the spin", LoopOptions(warm="late"), False),
            ("warm through the spin", LoopOptions(warm="spin"), False),
            ("no warm in the spin", LoopOptions(warm="off"), False),
            ("busy thread, switch 5 ms", LoopOptions(switch_interval_s=None), True),
            ("busy thread, switch 1 ms", LoopOptions(switch_interval_s=1e-3), True),
            ("busy thread, switch 0.5 ms", LoopOptions(switch_interval_s=5e-4), True),
            ("busy thread, switch 0.2 ms", LoopOptions(switch_interval_s=2e-4), True),
        ):
            print(line(label, run_once(100, secs, opt, adversary=adv)))
        b = asyncio_baseline(100, secs)
        print(
            f"{'asyncio.sleep to deadline':<28} lateness {b['p50'] * 1e3:7.3f} {b['p99'] * 1e3:7.3f} "
            f"{b['max'] * 1e3:7.3f} (no work, no other threads)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
