"""The plausibility gates and the tracking-error failsafe in the running loop, over the in-process simulated links.

What must hold (issue 12): a 5 m position step -> ``failsafe`` within one cycle of its arrival and the
vehicle's true position moves no more towards where the glitch would drive it than stopping takes; an
announced estimator reset -> ``holding``, then ``tracking`` again only after the stable time; a 90 degree
yaw jump -> ``failsafe``; an announced heading reset -> ``holding`` and resume; a tracking error held
beyond the bound -> ``failsafe``.
"""

from __future__ import annotations

import re
import threading
import time

import numpy as np
from test_runtime_loop import PERIOD, assert_holds_from, failsafe_event, start_tracking, to_run

from hil.plant import Plant


def stopping_distance(world, speed: float) -> float:
    """How far the world's plant flies after a hold setpoint from ``speed`` forward [m] (its own model).

    A fresh plant of the same config flies forward at ``speed`` for 3 s, then is commanded zero
    velocity; the distance until it is at rest is the stopping distance (dead time and velocity loop).
    """
    plant = Plant(world.plant.cfg)
    dt, t = 0.01, 0.0
    cmd = np.zeros(7)
    cmd[0] = speed
    for _ in range(300):
        plant.step(cmd, t, dt)
        t += dt
    p0 = plant.true_state()[0][0:2].copy()
    cmd[:] = 0.0
    for _ in range(300):
        plant.step(cmd, t, dt)
        t += dt
    return float(np.linalg.norm(plant.true_state()[0][0:2] - p0))


class TruePath:
    """Polls the plant's true position (every 2 ms, from the test's own thread)."""

    def __init__(self, world) -> None:
        self.world = world
        self.samples: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            q, mu = self.world.plant.true_state()
            c, s = np.cos(q[3]), np.sin(q[3])
            v = np.array([c * mu[0] - s * mu[1], s * mu[0] + c * mu[1], mu[2]])
            self.samples.append((time.monotonic(), q[0:3].copy(), v))
            time.sleep(0.002)

    def stop(self) -> None:
        self._stop.set()
        self._th.join(1.0)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        k = min(range(len(self.samples)), key=lambda i: abs(self.samples[i][0] - t))
        return self.samples[k][1], self.samples[k][2]

    def after(self, t: float):
        return [(tt, p, v) for tt, p, v in self.samples if tt >= t]


def test_a_5m_position_step_is_a_failsafe_within_one_cycle_and_the_vehicle_stops(tmp_path):
    run = start_tracking(tmp_path, track_s=3.0)
    path = TruePath(run.world)
    time.sleep(0.1)
    # the worst direction: a glitch 5 m behind the vehicle's motion, which the controller would fly towards
    _, v_now = path.at(time.monotonic())
    offset = -5.0 * np.array([v_now[0], v_now[1], 0.0]) / np.linalg.norm(v_now[0:2])
    run.world.flight.inject_position_offset(offset)
    time.sleep(2.0)
    path.stop()
    assert run.stop() == 0
    log = run.log()
    t_arrival = run.world.flight.offset_reported_at
    first = assert_holds_from(run, log, t_arrival, state="failsafe")
    assert first["t"] - to_run(log, t_arrival) <= PERIOD + 0.005
    ev = failsafe_event(log, "glitch")
    assert "position jumped" in ev["reason"] and "no reset counter" in ev["reason"], ev["reason"]
    # the glitched estimate says "5 m behind where it is": the controller would fly ahead; it must only stop
    towards = -offset / np.linalg.norm(offset)
    p0, v0 = path.at(t_arrival)
    stop_m = stopping_distance(run.world, max(0.0, float(v0 @ towards)))
    moved = max(float((p - p0) @ towards) for _, p, _ in path.after(t_arrival))
    print(f"v0 towards {float(v0 @ towards):+.3f} m/s, stopping {stop_m:.3f} m, moved towards {moved:+.3f} m")
    assert moved <= stop_m + 0.1, (moved, stop_m)
    # and it never sped up towards the glitch
    fastest = max(float(v @ towards) for _, _, v in path.after(t_arrival))
    assert fastest <= max(0.0, float(v0 @ towards)) + 0.05, fastest


def test_a_90_degree_yaw_jump_is_a_failsafe(tmp_path):
    run = start_tracking(tmp_path)
    run.world.flight.inject_yaw_offset(np.pi / 2)
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    assert_holds_from(run, log, run.world.flight.yaw_reported_at, state="failsafe")
    reason = failsafe_event(log, "glitch")["reason"]
    m = re.search(r"yaw jumped ([-+\d.]+) deg", reason)
    assert m and abs(float(m[1]) - 90.0) < 2.0, reason  # 90 deg plus what the vehicle turned in one sample


def _announced(tmp_path, **reset) -> None:
    stable_s = 0.5
    run = start_tracking(tmp_path, safety={"reset_stable_s": stable_s})
    run.world.flight.enable_reset_counter()
    time.sleep(0.3)
    run.world.flight.announce_reset(**reset)
    t_reset = time.monotonic()
    run.wait(lambda s: s.state == "holding", 1.0, "holding")
    run.wait(lambda s: s.state == "tracking", 3.0, "tracking again")
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    cycles = log.cycles
    t_rep = to_run(log, t_reset)
    after = [c for c in cycles if c["t"] >= t_rep]
    holding = [c for c in after if c["state"] == "holding"]
    assert holding and holding[0]["t"] - t_rep <= PERIOD + 0.025  # the next telemetry sample (50 Hz) + a cycle
    back = next(c for c in after if c["t"] > holding[0]["t"] and c["state"] == "tracking")
    held_s = back["t"] - holding[0]["t"]
    print(f"held {held_s:.3f} s (stable time {stable_s} s)")
    assert stable_s - 1e-6 <= held_s <= stable_s + 0.1  # 1e-6: the run clock and the monotonic clock round apart
    assert not any(c["state"] == "failsafe" for c in cycles)
    assert all(list(c["mu_ref"][0:4]) == [0.0] * 4 for c in holding)
    evs = [e for e in log.events if e["kind"] == "state"]
    assert any(e["state"] == "holding" and "estimator reset announced" in e["reason"] for e in evs)
    assert any(e["state"] == "tracking" and "tracking resumes" in e["reason"] for e in evs)
    notes = [e["reason"] for e in log.events if e["kind"] == "info"]
    assert any("estimator reset announced (reset counter 1)" in r for r in notes), notes
    assert any("home point shifted" in r for r in notes)
    # no step in the measured state across the hold: the home point moved with the estimate
    q = np.array([c["q"][0:3] for c in cycles if c["t"] >= t_rep - 0.1 and c["t"] <= back["t"] + 0.1])
    assert np.max(np.linalg.norm(np.diff(q, axis=0), axis=1)) < 0.1


def test_an_announced_position_reset_holds_then_resumes_after_the_stable_time(tmp_path):
    _announced(tmp_path, position_offset=[3.0, -4.0, 0.0])


def test_an_announced_heading_reset_holds_then_resumes(tmp_path):
    _announced(tmp_path, yaw_offset=0.73)  # the shared real-PX4 flight's reset


def test_a_tracking_error_held_beyond_the_bound_is_a_failsafe(tmp_path):
    # the case was a lemniscate 1e6 times too fast, which the config now refuses (its speed beyond the
    # limits); the same error, metres held for seconds, from a station 6 m away without the approach segment
    traj = {
        "approach": False,
        "station_time": 1.0,
        "trajectory": {"kind": "station", "point": [6.0, 0.0, 2.0], "duration": 30.0},
    }
    run = start_tracking(
        tmp_path, track_s=0.0, trajectory=traj, safety={"tracking_error_max_m": 0.5, "tracking_error_time_s": 0.3}
    )
    run.wait(lambda s: s.state == "failsafe", 5.0, "failsafe")
    time.sleep(0.3)
    assert run.stop() == 0
    log = run.log()
    ev = failsafe_event(log, "tracking_error")
    assert "above 0.5 m for 0.3" in ev["reason"], ev["reason"]
    c = log.arrays()
    err = np.linalg.norm(c["xi_tilde"], axis=1)
    tracking = c["state"] == "tracking"
    k_fs = int(np.argmax(c["state"] == "failsafe"))
    assert k_fs > 0 and tracking[k_fs - 1]
    # the run of tracking cycles above the bound that ends at the failsafe lasted the configured time
    k = k_fs - 1
    while k > 0 and tracking[k - 1] and err[k - 1] > 0.5:
        k -= 1
    assert err[k_fs - 1] > 0.5 and (not tracking[k - 1] or err[k - 1] <= 0.5)
    if not tracking[k - 1]:  # above the bound from the first tracking cycle, which the timer does not count
        k += 1  # (the gates and the timer judge a cycle by the state it began in, and that one began before)
    held = c["t"][k_fs] - c["t"][k]
    held_before = c["t"][k_fs - 1] - c["t"][k]
    print(f"error above 0.5 m for {held:.3f} s before the failsafe (max {err[tracking].max():.2f} m)")
    # the failsafe comes on the first cycle at or past the 0.3 s, judged on the cycles' own run times: one
    # period after the limit at most while the cycles keep time; a late cycle (a loaded CI run measured
    # 0.3100339 s: the limit's own cycle at 0.29999... s in floats, then one 34 us late) is still the first
    assert 0.3 - 1e-6 <= held and held_before < 0.3 + 1e-9, (held_before, held)


def test_telemetry_stamped_in_the_future_is_a_glitch(tmp_path):
    """A clock step forward (samples stamped 0.5 s ahead): negative ages used to pass the stale check."""
    run = start_tracking(tmp_path)
    run.world.flight.inject_stamp_offset(0.5)
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    assert_holds_from(run, log, run.world.flight.stamp_reported_at, state="failsafe")
    reason = failsafe_event(log, "glitch")["reason"]
    assert "ms in the future" in reason and "not monotonic" in reason, reason


def test_an_infinite_yaw_is_a_nonfinite_failsafe_and_the_control_thread_lives(tmp_path):
    """yaw = inf used to reach math.cos(inf) in forward_kinematics and kill the control thread."""
    run = start_tracking(tmp_path)
    run.world.flight.inject_nan("yaw", value=float("inf"))
    time.sleep(0.5)
    assert run.app.loop.error is None and run.app.loop.running
    assert run.stop() == 0
    log = run.log()
    assert_holds_from(run, log, run.world.flight.nan_reported_at, state="failsafe")
    assert "NaN/inf in yaw" in failsafe_event(log, "nonfinite")["reason"]
