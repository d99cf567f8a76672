"""The runtime (App + ControlLoop) against the simulated links (hil.links), in real time.

Every check is made on what the simulated links received or applied and on the
flight log read back, with the link's own time of *reporting* a fault as the
reference ("within one cycle of the link reporting it", DESIGN.md).
"""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np

from companion.config import parse_config
from companion.record import read_log
from companion.runtime.app import App
from hil.links import SimWorld

RATE = 100.0
PERIOD = 1.0 / RATE
STALL_S = 0.05


def make_cfg(tmp_path, policy: str = "pilot", trajectory: dict | None = None, **tables) -> object:
    traj = trajectory or {
        "approach": True,
        "approach_speed": 0.5,
        "station_time": 1.0,
        "trajectory": {"kind": "lemniscate", "time_scale": 5.0, "duration": 30.0, "origin": [0.0, 0.0, 2.0]},
    }
    d = {
        "flight_controller": {"url": "udpin://127.0.0.1:9", "connect_retry_s": 0.2, "command_timeout_s": 2.0},
        "arm": {"port": "" if policy == "sitl" else "/dev/sim-arm"},
        "control": {"rate_hz": RATE, "compensator": "lsmc"},
        "trajectory": traj,
        "timeouts": {"telemetry_max_age_s": 0.2, "servo_read_failures": 2, "loop_stall_s": STALL_S},
        "log": {"dir": str(tmp_path / "logs"), "flush_interval_s": 0.5},
        "arming": {"policy": policy, "takeoff_alt_m": 2.0, "land_at_end": policy == "sitl"},
    }
    for k, v in tables.items():
        d.setdefault(k, {}).update(v)
    return parse_config(d, "test")


class StallingArmLink:
    """The simulated arm link, except that a read can be made to block (a stalled bus or thread).

    `stall_next_read` makes the control thread's next ``read()`` sleep before it reads: the
    cycle then completes nothing for that long, which is what the watchdog must catch.
    """

    def __init__(self, inner) -> None:
        self._inner = inner
        self._stall_s = 0.0
        self.stalled_at: float | None = None
        """``time.monotonic()`` when the stalled read began."""

    def stall_next_read(self, seconds: float) -> None:
        self._stall_s = float(seconds)

    def read(self):
        if self._stall_s:
            s, self._stall_s = self._stall_s, 0.0
            self.stalled_at = time.monotonic()
            time.sleep(s)
        return self._inner.read()

    def __getattr__(self, name):
        return getattr(self._inner, name)


class Run:
    """The App in a thread (asyncio.run), as the CLI runs it, against a SimWorld (arm: a `StallingArmLink`)."""

    def __init__(self, cfg, world: SimWorld) -> None:
        self.cfg, self.world = cfg, world
        self.arm = StallingArmLink(world.arm)
        self.app = App(cfg, world.flight, self.arm, links="sim", print_status=False)
        self.code: int | None = None
        self.statuses: list[str] = []
        self.app.on_status = self.statuses.append
        self._th = threading.Thread(target=self._main, daemon=True)
        self._th.start()

    def _main(self) -> None:
        self.code = asyncio.run(self.app.run())

    @property
    def status(self):
        return self.app.loop.status if self.app.loop is not None else None

    def wait(self, cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.status
            if st is not None and cond(st):
                return
            time.sleep(0.01)
        raise AssertionError(f"timeout waiting for {what}; status {self.status}; app {self.app.status}")

    def stop(self) -> int:
        self.app.request_stop("test")
        self._th.join(20.0)
        assert not self._th.is_alive(), "app did not stop"
        self.world.stop()
        return self.code

    def log(self):
        return read_log(self.app.log_path)


def start_tracking(tmp_path, track_s: float = 1.0, **cfg_tables) -> Run:
    """Pilot policy, vehicle already in the air: wait for ready, the pilot enters offboard, track a while."""
    cfg = make_cfg(tmp_path, **cfg_tables)
    world = SimWorld(cfg, start_in_air=True, joints0=(0.0, 0.3, -0.3))
    run = Run(cfg, world)
    run.wait(lambda s: s.state == "ready", 10, "ready")
    time.sleep(0.1)  # hold is streaming: PX4 accepts offboard
    assert world.flight.pilot_set_mode("offboard")
    run.wait(lambda s: s.state == "tracking", 3, "tracking")
    time.sleep(track_s)
    return run


def to_run(log, t_mono: float) -> float:
    return t_mono - log.meta["t0_monotonic_s"]


def to_mono(log, t_run: float) -> float:
    return t_run + log.meta["t0_monotonic_s"]


def assert_holds_from(
    run: Run, log, t_report_mono: float, *, state: str, eps: float = 0.0, t_visible_mono: float | None = None
):
    """Every cycle that started after the link reported the fault is in ``state``; after the
    first of them nothing non-zero reached the vehicle or the servos.

    ``t_visible_mono``: when a reader first got the faulty sample, if the link records it apart from
    when it made it (``t_report_mono``): a cycle that started in between may have read the sample before.
    """
    cycles = log.cycles
    t_rep = to_run(log, t_report_mono)
    t_vis = t_rep if t_visible_mono is None else to_run(log, t_visible_mono)
    after = [c for c in cycles if c["t"] >= t_vis - eps]
    assert after, "no cycle after the report"
    bad = [(c["cycle"], c["t"] - t_rep, c["state"]) for c in after if c["state"] != state]
    assert not bad, f"cycles after the report not in {state}: {bad[:5]}"
    first = after[0]
    assert first["t"] - t_rep <= PERIOD + 0.005, f"first {state} cycle {first['t'] - t_rep:.4f} s after the report"
    # the cycle before the report was not yet in that state (the fault, not something else, caused it)
    before = [c for c in cycles if c["t"] < t_rep - eps]
    assert before and before[-1]["state"] == "tracking"
    t_first = to_mono(log, first["t"])
    sent = [s for s in run.world.flight.sent if s[0] >= t_first]
    goals = [g for g in run.world.arm.goals if g[0] >= t_first]
    assert len(sent) > 10 and len(goals) > 10
    assert all(s[1:] == (0.0, 0.0, 0.0, 0.0) for s in sent), "non-zero setpoint after the failsafe"
    assert all(g[1:] == (0.0, 0.0, 0.0) for g in goals), "non-zero goal velocity after the failsafe"
    nonzero_before = [s for s in run.world.flight.sent if s[0] < t_first and any(s[1:])]
    assert nonzero_before, "the test never saw a non-zero command before the fault"
    return first


def failsafe_event(log, trigger: str):
    evs = [e for e in log.events if e["kind"] == "failsafe" and trigger in e["detail"].get("triggers", [trigger])]
    assert evs, f"no failsafe event for {trigger}: {[e['reason'] for e in log.events]}"
    return evs[0]


# ---------------------------------------------------------------------------------------- the SITL run


def test_sitl_run_tracks_lands_and_logs_every_cycle(tmp_path):
    traj = {
        "approach": True,
        "approach_speed": 0.5,
        "station_time": 1.0,
        "trajectory": {
            "kind": "helix",
            "centre": [0.0, 0.0, 2.0],
            "radius": 0.5,
            "omega": 0.6,
            "climb_rate": 0.0,
            "duration": 8.0,
        },
    }
    cfg = make_cfg(tmp_path, policy="sitl", trajectory=traj)
    world = SimWorld(cfg)
    run = Run(cfg, world)
    run.wait(lambda s: s.state == "tracking", 15, "tracking")
    t_track = time.monotonic()
    run.wait(lambda s: s.state == "holding" and s.hold_cause == "done", 25, "mission done")
    tracked_s = time.monotonic() - t_track
    run.wait(lambda s: s.state == "landed" and not s.torque_on, 20, "landed, torque off")
    assert world.arm.torque is False and world.ap.armed is False
    # armed again on the ground (the pilot): the arm is configured again, torque back on
    assert asyncio.run(world.flight.arm())
    run.wait(lambda s: s.torque_on and s.armed, 3, "torque on after re-arming")
    assert world.arm.torque is True
    assert run.stop() == 0
    log = run.log()
    assert log.warning is None and not log.truncated
    c = log.arrays()
    n = len(log.cycles)
    duration = c["t"][-1] - c["t"][0]
    assert duration > 20.0
    overruns = next(e for e in log.events if e["reason"].startswith("shutdown complete"))["detail"]["timing"][
        "overruns"
    ]
    expected = duration * RATE + 1
    assert abs(n - expected) <= 2 + 0.005 * expected, (n, duration, overruns)  # ~ every deadline got its cycle
    assert np.array_equal(c["cycle"], np.arange(n))  # no gaps in the counter
    assert log.dropped == 0
    states = [e["state"] for e in log.events if e["kind"] == "state"]
    assert states == ["ready", "tracking", "holding", "landed"], states
    assert tracked_s > 9.0
    # tracked: the end-effector followed the helix within a few centimetres after the approach
    tracking = c["state"] == "tracking"
    track_phase = tracking & (np.asarray([r["phase"] for r in log.cycles]) == "track")
    err = np.linalg.norm(c["xi_tilde"][track_phase], axis=1)
    assert track_phase.sum() > 700 and np.percentile(err, 95) < 0.15, np.percentile(err, 95)
    # commands only ever saturated and finite
    assert np.all(np.isfinite(c["mu_ref"]))
    assert np.all(np.abs(c["mu_ref"][:, 2]) <= cfg.limits.vertical_mps + 1e-9)
    # the SITL policy ran once: arm, take-off, offboard, land
    assert [name for _, name, ok in world.flight.commands] == ["arm", "takeoff", "start_offboard", "land", "arm"]
    assert not any(e["kind"] == "failsafe" for e in log.events)
    # timing went into every record; the loop held its rate
    assert np.all(c["lateness_s"] < PERIOD) and np.median(c["lateness_s"]) < 1e-3
    assert log.meta["links"] == "sim" and log.config["arming"]["policy"] == "sitl"
    assert "autopilot_boot_monotonic_s" in log.meta["fc_time_offset"]


# ---------------------------------------------------------------------------------------- failsafe triggers


def test_stale_telemetry(tmp_path):
    run = start_tracking(tmp_path)
    run.world.flight.stop_telemetry()
    time.sleep(0.6)
    assert run.stop() == 0  # in the air: PX4 Hold requested and acknowledged
    log = run.log()
    t_report = run.world.flight.stopped_at + run.cfg.timeouts.telemetry_max_age_s
    assert_holds_from(run, log, t_report, state="failsafe")
    assert "telemetry stale" in failsafe_event(log, "stale_telemetry")["reason"]


def test_servo_read_failure(tmp_path):
    run = start_tracking(tmp_path)
    run.world.arm.fail_reads()
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    fails = run.world.arm.failed_reads
    # reported by the second consecutive failed read (timeouts.servo_read_failures = 2): the cycle
    # that made it must already hold (eps: its record's t is its start, just before the read)
    assert_holds_from(run, log, fails[1], state="failsafe", eps=0.001)
    fs = [c for c in log.cycles if c["state"] == "failsafe"][0]
    assert 0 <= fails[1] - to_mono(log, fs["t"]) < 0.001
    assert "servo read failed 2 times" in failsafe_event(log, "servo_read")["reason"]


def test_nan_in_telemetry(tmp_path):
    run = start_tracking(tmp_path)
    run.world.flight.inject_nan("velocity")
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    assert_holds_from(run, log, run.world.flight.nan_reported_at, state="failsafe")
    assert "NaN/inf in velocity" in failsafe_event(log, "nonfinite")["reason"]


def test_geofence(tmp_path):
    run = start_tracking(tmp_path)
    run.world.flight.inject_position_offset([0.0, 12.0, 0.0])  # a position jump beyond y = 10 m
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    flight = run.world.flight
    assert_holds_from(run, log, flight.offset_reported_at, state="failsafe", t_visible_mono=flight.offset_visible_at)
    assert "geofence: vehicle y" in failsafe_event(log, "geofence")["reason"]


def test_joint_limit(tmp_path):
    run = start_tracking(tmp_path)
    run.world.arm.inject_joint_offset([0.0, 0.0, 3.0])  # joint 3 reads beyond 2.6 rad
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    assert_holds_from(run, log, run.world.arm.offset_reported_at, state="failsafe", eps=0.001)
    assert "joint limit: joint 3" in failsafe_event(log, "joint_limit")["reason"]


def test_servo_health_alarm(tmp_path):
    run = start_tracking(tmp_path)
    run.world.arm.health_alarm(temperature_c=85.0)
    time.sleep(1.0)  # health is read at 2 Hz
    assert run.stop() == 0
    log = run.log()
    assert_holds_from(run, log, run.world.arm.health_reported_at, state="failsafe")
    assert "temperature 85 C" in failsafe_event(log, "servo_health")["reason"]
    assert any(h["temperature_c"][1] == 85.0 for h in log.servo_health)


# ---------------------------------------------------------------------------------------- pilot, stall


def test_pilot_leaves_offboard_holding_within_one_cycle_of_the_heartbeat(tmp_path):
    run = start_tracking(tmp_path)
    t_pilot = time.monotonic()
    assert run.world.flight.pilot_set_mode("hold")
    run.wait(lambda s: s.state == "holding", 2.0, "holding")
    time.sleep(0.3)
    assert run.stop() == 0
    log = run.log()
    hb = next(h for h in run.world.heartbeats if h.t >= t_pilot and h.mode == "hold")
    assert hb.t - t_pilot <= 1.0 + 0.02  # the link reports it up to 1 s late, like PX4's heartbeat
    cycles = log.cycles
    t_vis = to_run(log, hb.t) + 0.0005  # the sample carrying the new mode is published right after the tick
    after = [c for c in cycles if c["t"] >= t_vis]
    assert after[0]["t"] - t_vis <= PERIOD + 0.005
    assert all(c["state"] == "holding" for c in after)
    assert not any(c["state"] == "failsafe" for c in cycles)
    ev = [e for e in log.events if e["kind"] == "state" and e["state"] == "holding"]
    assert len(ev) == 1 and "pilot left offboard (flight mode hold)" in ev[0]["reason"]
    assert all(s[1:] == (0.0, 0.0, 0.0, 0.0) for s in run.world.flight.sent if s[0] >= to_mono(log, after[0]["t"]))


def test_pilot_reentry_restarts_the_mission_from_the_approach(tmp_path):
    run = start_tracking(tmp_path, track_s=0.5)
    run.world.flight.pilot_set_mode("hold")
    run.wait(lambda s: s.state == "holding", 2.0, "holding")
    run.world.flight.pilot_set_mode("offboard")
    run.wait(lambda s: s.state == "tracking", 2.0, "tracking again")
    time.sleep(0.2)
    assert run.stop() == 0
    log = run.log()
    entries = [e for e in log.events if e["kind"] == "state" and e["state"] == "tracking"]
    assert len(entries) == 2 and "re-entered after hold" in entries[1]["reason"]
    k = next(i for i, c in enumerate(log.cycles) if c["t"] >= entries[1]["t"])
    assert log.cycles[k]["phase"] == "approach"  # the mission restarts with its approach segment
    assert np.allclose(log.cycles[k]["xi_d"], log.cycles[k]["xi"], atol=0.02)  # ... from where the tip is


def test_stalled_loop_is_held_within_the_bound(tmp_path):
    run = start_tracking(tmp_path, track_s=1.5)
    world = run.world
    run.arm.stall_next_read(1.0)
    time.sleep(1.6)
    assert world.ap.mode == "offboard"
    assert run.stop() == 0
    log = run.log()
    sent = list(world.flight.sent)
    t_stall = run.arm.stalled_at
    assert t_stall is not None, "the arm read never stalled"
    # the gap around the stalled read (a loaded machine can show shorter gaps before it)
    gaps = [
        (sent[i][0], sent[i + 1][0])
        for i in range(len(sent) - 1)
        if sent[i + 1][0] - sent[i][0] > 0.03 and sent[i][0] <= t_stall <= sent[i + 1][0]
    ]
    assert gaps, "no stall seen in the setpoint stream"
    t_last = gaps[0][0]  # the last setpoint of the control thread before it blocked
    last = next(s for s in sent if s[0] == t_last)
    assert any(last[1:]), "the setpoint before the stall was already zero: nothing tested"
    # The bound (companion.runtime.loop): period + loop_stall_s + loop_stall_s / 4 after the last
    # completed cycle, plus the simulated autopilot's 10 ms plant step and 5 ms of slack.
    bound = PERIOD + STALL_S + STALL_S / 4 + 0.010 + 0.005
    applied = [a for a in world.applied if t_last + bound <= a[0] <= t_last + 1.0]
    assert applied
    bad = [a for a in applied if a[1] == "offboard" and any(a[2:])]
    assert not bad, f"non-zero velocity applied {bad[0][0] - t_last:.3f} s after the last setpoint"
    # the watchdog streamed hold during the stall, then the loop came back in failsafe
    during = [s for s in sent if t_last < s[0] < t_last + 0.9]
    assert during and all(s[1:] == (0.0, 0.0, 0.0, 0.0) for s in during)
    assert during[0][0] - t_last <= PERIOD + STALL_S + STALL_S / 4 + 0.005
    ev = failsafe_event(log, "stalled_loop")
    assert "stalled loop" in ev["reason"]
    # the stalled cycle (its record's t is its start, before the block) entered failsafe; the next
    # cycle starts after the 1 s block
    k = next(i for i, c in enumerate(log.cycles) if c["t"] >= ev["t"])
    assert log.cycles[k]["state"] == "failsafe" and log.cycles[k - 1]["state"] == "tracking"
    assert to_mono(log, log.cycles[k + 1]["t"]) - t_last >= 0.99
    assert all(s[1:] == (0.0, 0.0, 0.0, 0.0) for s in sent if s[0] > t_last)
    assert world.ap.failsafe_at == []  # hold kept PX4 in offboard: its own loss failsafe did not have to fire


# ---------------------------------------------------------------------------------------- standby, ground


def test_standby_retries_streams_nothing_then_ground_shutdown_stows_and_cuts_torque(tmp_path):
    cfg = make_cfg(tmp_path)
    world = SimWorld(cfg, joints0=(0.0, 1.2, -2.0))
    world.flight.reachable = False
    run = Run(cfg, world)
    time.sleep(0.7)
    assert any("flight controller not found at udpin://127.0.0.1:9, retrying every 0.2 s" in s for s in run.statuses), (
        run.statuses
    )
    assert run.app.loop is None and not world.flight.sent and not world.arm.goals
    world.flight.reachable = True
    run.wait(lambda s: s.state == "ready", 5, "ready")
    time.sleep(0.5)
    assert run.stop() == 0
    log = run.log()
    assert world.arm.torque is False  # disarmed on the ground: torque off at shutdown
    assert all(abs(f) + abs(left) + abs(u) + abs(r) < 1.0 for _, f, left, u, r in world.flight.sent)
    stow = np.asarray(cfg.arm.stow_rad)
    q_end = log.cycles[-1]["q"][4:7]
    assert np.all(np.abs(q_end - stow) < 0.1), q_end  # stowed (pilot policy: nobody flew)
    reasons = [e["reason"] for e in log.events]
    assert any(r.startswith("shutdown (test) on the ground") for r in reasons), reasons
    assert any(r.startswith("shutdown complete: arm torque off") for r in reasons)
    assert not any(name == "arm" for _, name, _ in world.flight.commands)  # pilot policy never arms


def test_a_field_not_received_yet_keeps_standby_and_is_no_failsafe(tmp_path):
    """At start-up the yaw rate (its own MAVLink message) can arrive after position and attitude:
    NaN until then. That is "not ready", not a fault (seen in SITL: a failsafe event at 0.14 s)."""
    cfg = make_cfg(tmp_path)
    world = SimWorld(cfg)
    world.flight.inject_nan("yaw_rate")
    run = Run(cfg, world)
    run.wait(lambda s: s.state == "standby", 5, "the loop running")
    time.sleep(0.5)
    assert run.status.state == "standby"
    world.flight.clear_faults()
    run.wait(lambda s: s.state == "ready", 2, "ready once the yaw rate arrives")
    time.sleep(0.2)
    world.flight.inject_nan("yaw_rate")  # once out of standby the same NaN is a failsafe
    run.wait(lambda s: s.state == "failsafe", 2, "failsafe")
    assert run.stop() == 0
    log = run.log()
    fs = [e for e in log.events if e["kind"] == "failsafe"]
    assert len(fs) == 1 and "NaN/inf in yaw_rate" in fs[0]["reason"]
    assert log.cycles[0]["state"] == "standby"
    t_ready = next(c["t"] for c in log.cycles if c["state"] == "ready")
    assert t_ready > 0.5 and fs[0]["t"] > t_ready
