"""The plausibility gates over the real wire: ``companion run`` against the world (UDP MAVLink, pty servo bus).

The simulated autopilot's estimate gets a step (``Telemetry.inject_estimate_step``; the true state is
unchanged) in LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT and ODOMETRY at once; announced, ODOMETRY's
``reset_counter`` goes up with it. The onboard link reads the counter from ODOMETRY (30 Hz), so a jump
holds at once and waits up to ``[safety] reset_wait_s`` for it.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import test_sitl_faults
from test_runtime_gates_loop import stopping_distance
from test_sitl_faults import ARRIVAL_S, PERIOD_S, arrivals_after, run_to_mono, speed

world = test_sitl_faults.world  # the fixtures: the world, and the onboard process tracking for 2 s
tracking = test_sitl_faults.tracking


class TruePath:
    """The simulated vehicle's true position (NED) every 2 ms."""

    def __init__(self, ap) -> None:
        self.ap, self.samples = ap, []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            vs = self.ap.vs
            self.samples.append((time.monotonic(), np.array(vs.position_ned), np.array(vs.velocity_ned)))
            time.sleep(0.002)

    def stop(self) -> None:
        self._stop.set()
        self._th.join(1.0)


def _first_state(log, state: str, t_mono: float):
    return next(c for c in log.cycles if run_to_mono(log, c["t"]) >= t_mono and c["state"] == state)


def test_a_5m_position_step_over_the_wire_holds_at_once_and_fails_safe(world, tracking):
    ap = world.autopilot
    path = TruePath(ap)
    time.sleep(0.1)
    v = np.array(ap.vs.velocity_ned)
    behind = -5.0 * np.array([v[0], v[1], 0.0]) / max(np.hypot(v[0], v[1]), 1e-6)
    ap.telemetry.inject_estimate_step(position_ned=tuple(behind))
    time.sleep(1.5)
    path.stop()
    assert tracking.stop() == 0
    log = tracking.log()
    t_step = ap.telemetry.step_sent_at
    assert t_step is not None
    fs = [e for e in log.events if e["kind"] == "failsafe"]
    assert fs and "glitch: position jumped" in fs[0]["reason"] and "no reset announced" in fs[0]["reason"], [
        e["reason"] for e in log.events
    ]
    wait = tracking.cfg.safety.reset_wait_s
    hold = next(c for c in log.cycles if run_to_mono(log, c["t"]) >= t_step and c["state"] != "tracking")
    failsafe = _first_state(log, "failsafe", t_step)
    # from the first LOCAL_POSITION_NED with the step (the companion's position source, 50 Hz; ATTITUDE often
    # carries the step up to 10 ms before it)
    t_lpn = ap.telemetry.position_step_sent_at
    assert t_lpn is not None and t_lpn >= t_step
    dt_hold, dt_fs = run_to_mono(log, hold["t"]) - t_lpn, run_to_mono(log, failsafe["t"]) - t_lpn
    print(f"hold {dt_hold * 1e3:.1f} ms, failsafe {dt_fs * 1e3:.1f} ms after the step's LOCAL_POSITION_NED left")
    # the first position with the step is held in the cycle that reads it: one cycle after its arrival. Arrival
    # is not stamped in the log; through MAVSDK's receive thread it came up to ~12 ms after the send on a quiet
    # machine (the cycle 11 ms after the send still held the sample before), so: send -> arrival <= 20 ms
    assert hold["state"] == "holding" and dt_hold <= PERIOD_S + 0.02
    assert dt_fs <= dt_hold + wait + PERIOD_S + 1e-3  # the wait for the counter, from the holding cycle
    late = arrivals_after(world, run_to_mono(log, hold["t"]) + ARRIVAL_S)
    assert late and max(speed(d) for d in late) == 0.0
    # the vehicle moves no further towards where the glitch would drive it than stopping takes
    towards = -behind / np.linalg.norm(behind)
    k0 = min(range(len(path.samples)), key=lambda i: abs(path.samples[i][0] - t_step))
    p0, v0 = path.samples[k0][1], path.samples[k0][2]
    rest = [p for t, p, _ in path.samples if t >= t_step]
    moved = max(float((p - p0) @ towards) for p in rest)
    stop_m = stopping_distance(world, max(0.0, float(v0 @ towards)))
    print(f"v0 towards {float(v0 @ towards):+.3f} m/s, stopping {stop_m:.3f} m, moved towards {moved:+.3f} m")
    assert moved <= stop_m + 0.1


def _announced(world, tracking, **step):
    ap = world.autopilot
    ap.telemetry.inject_estimate_step(announce=True, **step)
    tracking.wait_for("state -> holding", 3.0)
    time.sleep(tracking.cfg.safety.reset_stable_s + 1.0)  # (the console folds long lines: the log is checked)
    assert tracking.stop() == 0
    log = tracking.log()
    t_step = ap.telemetry.step_sent_at
    assert not [e for e in log.events if e["kind"] == "failsafe"], [e["reason"] for e in log.events]
    hold = _first_state(log, "holding", t_step)
    back = _first_state(log, "tracking", run_to_mono(log, hold["t"]))
    held = back["t"] - hold["t"]
    stable = tracking.cfg.safety.reset_stable_s
    print(f"held {held:.3f} s (stable time {stable} s), hold {run_to_mono(log, hold['t']) - t_step:.3f} s after")
    assert run_to_mono(log, hold["t"]) - t_step <= PERIOD_S + 0.04  # the 30 Hz ODOMETRY or the jump itself
    assert stable - 1e-6 <= held <= stable + 0.1
    notes = [e["reason"] for e in log.events if e["kind"] == "info"]
    assert any("estimator reset announced (reset counter 1)" in r for r in notes), notes
    return log


def test_an_announced_position_reset_over_the_wire_holds_then_resumes(world, tracking):
    log = _announced(world, tracking, position_ned=(3.0, -4.0, 0.0))
    shifted = [e for e in log.events if e["kind"] == "info" and "home point shifted" in e["reason"]]
    assert len(shifted) == 1
    # the NED step (3, -4, 0) is ENU (-4, 3, 0): the home point moved with the estimate
    np.testing.assert_allclose(shifted[0]["detail"]["delta_m"], [-4.0, 3.0, 0.0], atol=0.1)


def test_an_announced_heading_reset_over_the_wire_holds_then_resumes(world, tracking):
    _announced(world, tracking, yaw_rad=0.73)


def test_a_90_degree_yaw_jump_over_the_wire_fails_safe(world, tracking):
    ap = world.autopilot
    ap.telemetry.inject_estimate_step(yaw_rad=math.pi / 2)
    tracking.wait_for("failsafe", 3.0)
    time.sleep(0.3)
    tracking.stop()
    log = tracking.log()
    fs = [e for e in log.events if e["kind"] == "failsafe"]
    assert fs and "glitch: yaw jumped" in fs[0]["reason"], [e["reason"] for e in log.events]
