"""``companion ...`` with timestamps for bench_fullstack.py: nothing else changes.

Usage: python bench/_onboard_timed.py STAMPS.json run --config FILE

Per ``send_velocity`` call it records (cycle start, arm read done, send), ``time.monotonic()``
seconds, and per cycle (cycle start, the control thread's CPU time ``time.thread_time()``), written to
STAMPS.json when the process exits (the last 200000 of each).
"""

from __future__ import annotations

import atexit
import collections
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _threads import GilWatch, name_threads, threads_sched  # bench/ (this file's folder) is on sys.path

from companion.cli import main
from companion.links.arm_dynamixel import DynamixelArmLink
from companion.links.flight_mavsdk import MavsdkFlightLink
from companion.runtime.loop import ControlLoop

_now = {"start": float("nan"), "read": float("nan")}
_sends: collections.deque = collections.deque(maxlen=200_000)
_cycles: collections.deque = collections.deque(maxlen=200_000)
_parts: collections.deque = collections.deque(maxlen=200_000)
_idles: collections.deque = collections.deque(maxlen=200_000)
_cur: list = []

_cycle, _read, _send = ControlLoop._cycle, DynamixelArmLink.read, MavsdkFlightLink.send_velocity
_idle, _health = ControlLoop._idle, DynamixelArmLink.read_health


def _timed_cycle(self, *a, **k):
    _now["start"] = t = time.monotonic()
    c = time.thread_time()
    _cycles.append((t, c))  # the control thread's own CPU time, at each cycle start
    _cur[:] = [t, c, float("nan"), float("nan"), float("nan"), 0]
    try:
        return _cycle(self, *a, **k)
    finally:
        # per cycle: start, CPU at start, read start, read done, CPU at read done, wide read (1/0), cycle end,
        # CPU at cycle end (monotonic [s], thread_time [s])
        _parts.append((*_cur, time.monotonic(), time.thread_time()))


def _timed_read(self, *a, **k):
    t_wide = self._t_wide
    t0 = time.monotonic()
    out = _read(self, *a, **k)
    _now["read"] = t1 = time.monotonic()
    if _cur:
        _cur[2:6] = [t0, t1, time.thread_time(), int(self._t_wide != t_wide)]
    return out


def _timed_idle(self, *a, **k):
    t0, c0 = time.monotonic(), time.thread_time()
    h0 = _n_health[0]
    _idle(self, *a, **k)
    # per idle: start, end, CPU spent, read_health calls in it
    _idles.append((t0, time.monotonic(), time.thread_time() - c0, _n_health[0] - h0))


_n_health = [0]


def _counted_health(self, *a, **k):
    _n_health[0] += 1
    return _health(self, *a, **k)


def _timed_send(self, *a, **k):
    t = time.monotonic()
    _send(self, *a, **k)
    _sends.append((_now["start"], _now["read"], t))


ControlLoop._cycle, DynamixelArmLink.read, MavsdkFlightLink.send_velocity = _timed_cycle, _timed_read, _timed_send
ControlLoop._idle, DynamixelArmLink.read_health = _timed_idle, _counted_health  # type: ignore[method-assign]
_out = Path(sys.argv[1])
name_threads()


_gil = GilWatch(fifo=8).__enter__() if os.environ.get("BENCH_GIL_WATCH") else None  # bench_fullstack --gil-watch
atexit.register(
    lambda: _out.write_text(
        json.dumps(
            {
                "send": list(_sends),
                "cycles": list(_cycles),
                "parts": list(_parts),
                "idles": list(_idles),
                "threads": threads_sched(),
                "gil": _gil.top(12) if _gil is not None else "",
                "gil_events": _gil.events[-5000:] if _gil is not None else [],
            }
        )
    )
)
sys.exit(main(sys.argv[2:]))
