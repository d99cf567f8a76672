"""A bare MAVSDK sender for bench_fullstack.py: the baseline of the setpoint path.

Usage: python bench/_bare_send.py URL SECONDS RATE_HZ STAMPS.json

Connects to the world's autopilot with the product's own MAVSDK link (inline send, so the
send call is MAVSDK's ``send_message`` itself), and sends zero body-velocity setpoints at
RATE_HZ for SECONDS from a plain ``time.sleep`` loop: no control loop, no arm, no log. Each
send's ``time.monotonic()`` goes to STAMPS.json; the bench matches it with the autopilot's
arrival stamp, as for the onboard process.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.links.flight_mavsdk import MavsdkFlightLink


async def main(url: str, seconds: float, rate_hz: float, out: Path) -> int:
    # The onboard process sends from its control thread on SCHED_FIFO 10 (or its sender thread on 9):
    # the baseline sends at the control thread's priority, so that other work on the machine delays
    # both alike (at normal priority the baseline's p99 grew 1.5 -> 4.5 ms under load, the onboard's not).
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except (PermissionError, OSError):
            print("bare sender: normal priority (SCHED_FIFO not permitted)", file=sys.stderr)
    link = MavsdkFlightLink(url, inline_send=True)
    if not await link.connect(timeout_s=20.0):
        print(f"bare sender: {link.last_error}", file=sys.stderr)
        return 1
    sends = []
    period = 1.0 / rate_hz
    t_next = time.monotonic() + 0.5
    t_end = t_next + seconds
    while t_next < t_end:
        time.sleep(max(0.0, t_next - time.monotonic()))
        t = time.monotonic()
        link.send_velocity(0.0, 0.0, 0.0, 0.0)
        sends.append(t)
        t_next += period
    await asyncio.sleep(0.3)
    out.write_text(json.dumps({"send": sends}))
    await link.close()
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), Path(sys.argv[4]))))
