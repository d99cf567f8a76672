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
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.cli import main
from companion.links.arm_dynamixel import DynamixelArmLink
from companion.links.flight_mavsdk import MavsdkFlightLink
from companion.runtime.loop import ControlLoop

_now = {"start": float("nan"), "read": float("nan")}
_sends: collections.deque = collections.deque(maxlen=200_000)
_cycles: collections.deque = collections.deque(maxlen=200_000)

_cycle, _read, _send = ControlLoop._cycle, DynamixelArmLink.read, MavsdkFlightLink.send_velocity


def _timed_cycle(self, *a, **k):
    _now["start"] = t = time.monotonic()
    _cycles.append((t, time.thread_time()))  # the control thread's own CPU time, at each cycle start
    return _cycle(self, *a, **k)


def _timed_read(self, *a, **k):
    out = _read(self, *a, **k)
    _now["read"] = time.monotonic()
    return out


def _timed_send(self, *a, **k):
    t = time.monotonic()
    _send(self, *a, **k)
    _sends.append((_now["start"], _now["read"], t))


ControlLoop._cycle, DynamixelArmLink.read, MavsdkFlightLink.send_velocity = _timed_cycle, _timed_read, _timed_send
_out = Path(sys.argv[1])
atexit.register(lambda: _out.write_text(json.dumps({"send": list(_sends), "cycles": list(_cycles)})))
sys.exit(main(sys.argv[2:]))
