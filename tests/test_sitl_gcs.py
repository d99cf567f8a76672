"""What the pilot reads in the ground station, over the real wire: the world in this process (plant, the
PX4-like autopilot on UDP with its ground-station link, servo bus on a pty), `companion run` as a
subprocess (``tests/test_sitl_faults.py``), and a ground station on the autopilot's GCS port.

The companion's STATUSTEXTs go to the autopilot on the onboard link, which forwards them to its GCS
link as PX4 does; ``Autopilot.forwarded`` records each with its arrival time and source, and the
ground station here hears them on its own socket. Times: ``time.monotonic()`` of this process; the
companion's events are on its run clock, mapped to CLOCK_MONOTONIC (one clock for every process of
a machine) with its log's ``t0_monotonic_s``.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
import test_sitl_faults
from test_autopilot import GcsPeer
from test_sitl_faults import Onboard, run_to_mono, tracking, world  # noqa: F401 - fixtures

from companion.record import EventRecord
from companion.runtime.gcs_status import WINDOW_S, event_text, merge_key

COMPANION = (1, 191)  # MAV_COMP_ID_ONBOARD_COMPUTER: the companion's own component
LATENCY_MAX_S = 0.5  # the requirement: transition -> STATUSTEXT at the ground station
PERIOD_S = 0.01


class GroundStation(GcsPeer):
    """`GcsPeer` on the port the autopilot's GCS link sends to; what it heard from the companion."""

    def texts(self, src=COMPANION) -> list[tuple[float, int, str]]:
        """``(arrival, severity, text)`` of the STATUSTEXTs from ``src``."""
        return [
            (t, int(m.severity), m.text)
            for t, m in list(self.msgs)
            if m.get_type() == "STATUSTEXT" and (m.get_srcSystem(), m.get_srcComponent()) == src
        ]

    def values(self, src=COMPANION) -> list[tuple[float, str, float]]:
        return [
            (t, m.name, float(m.value))
            for t, m in list(self.msgs)
            if m.get_type() == "NAMED_VALUE_FLOAT" and (m.get_srcSystem(), m.get_srcComponent()) == src
        ]


@pytest.fixture
def gcs(world):  # noqa: F811 - the fixture imported above
    g = GroundStation(world.autopilot.links["gcs"].target[1])
    g.start()
    yield g
    g.stop()


FLAP_READ_FAILURES = 3
"""The flapping test's servo-read limit: 30 ms of failed reads, inside each 50 ms silence (sitl.toml's 15
would need 150 ms, for the loaded machine's bus pauses, which this limit may also see: every text is
checked, whatever fired it)."""


@pytest.fixture
def ready_flap(world, tmp_path, monkeypatch):  # noqa: F811
    """`companion run` on the ground in ``ready`` (policy ``pilot``: nobody arms), servo-read limit 3."""

    def derived(*args, **kw):
        data = real(*args, **kw)
        data["timeouts"]["servo_read_failures"] = FLAP_READ_FAILURES
        data["arming"]["policy"] = "pilot"
        return data

    real = test_sitl_faults.derived_config
    monkeypatch.setattr(test_sitl_faults, "derived_config", derived)
    ob = Onboard(world, tmp_path)
    try:
        assert ob.cfg.timeouts.servo_read_failures == FLAP_READ_FAILURES
        ob.wait_for("state -> ready", 30.0)
        time.sleep(1.5)
        yield ob
    finally:
        ob.stop(signal.SIGKILL)


def wait_text(gcs: GroundStation, needle: str, after: float, timeout: float) -> tuple[float, int, str]:
    """The first STATUSTEXT from the companion holding ``needle`` that arrived after ``after``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for t, sev, text in gcs.texts():
            if t > after and needle in text:
                return t, sev, text
        time.sleep(0.01)
    raise AssertionError(f"no STATUSTEXT {needle!r} within {timeout} s; got {[x[2] for x in gcs.texts()]}")


def first_event(log, kind: str, needle: str, after_mono: float) -> dict:
    evs = [e for e in log.events if e["kind"] == kind and needle in e["reason"]]
    evs = [e for e in evs if run_to_mono(log, e["t"]) > after_mono]
    assert evs, [(e["kind"], e["reason"]) for e in log.events]
    return evs[0]


def test_each_hold_and_failsafe_reaches_the_ground_station_within_half_a_second(world, gcs, tracking):  # noqa: F811
    ap = world.autopilot
    t_start = time.monotonic()
    # 1. the pilot takes over: holding (NOTICE); the companion learns of it with the next heartbeat
    assert ap.pilot_set_mode("POSCTL")
    wait_text(gcs, "holding: pilot left offboard", t_start, 3.0)
    # 2. the pilot gives it back: tracking (INFO)
    t = time.monotonic()
    assert ap.pilot_set_mode("OFFBOARD")
    wait_text(gcs, "tracking: offboard re-entered", t, 3.0)
    time.sleep(0.5)
    # 3. a servo stops answering: failsafe (CRITICAL)
    t_servo = time.monotonic()
    world.bus.silence(2)
    wait_text(gcs, "failsafe: servo 2 read failed", t_servo, 2.0)
    world.bus.silence(2, False)
    time.sleep(0.3)
    # 4. the autopilot's telemetry stops (the companion's own messages still reach it): a new trigger
    t_cut = time.monotonic()
    ap.cut_tx("onboard")
    wait_text(gcs, "failsafe: telemetry stale", t_cut, 2.0)
    ap.cut_tx("onboard", False)
    time.sleep(1.0)
    tracking.stop()
    log = tracking.log()

    rows = []
    for kind, reason, text, severity, t_after in (
        ("state", "pilot left offboard", "holding: pilot left offboard", 5, t_start),  # NOTICE
        ("state", "offboard re-entered after hold", "tracking: offboard re-entered", 6, t_start),  # INFO
        ("failsafe", "servo read failed", "failsafe: servo 2 read failed", 2, t_servo),  # CRITICAL
        ("failsafe", "telemetry stale", "failsafe: telemetry stale", 2, t_cut),
    ):
        ev = first_event(log, kind, reason, t_after)
        t_ev = run_to_mono(log, ev["t"])
        fw = [f for f in ap.gcs_texts() if f.text == text and f.t_monotonic >= t_ev - 0.005]
        assert fw, (text, [f.text for f in ap.gcs_texts()])
        f = fw[0]
        heard = [x for x in gcs.texts() if x[2] == text and x[0] >= t_ev - 0.005]
        assert heard, text
        rows.append((text, fw[0].t_monotonic - t_ev, heard[0][0] - t_ev))
        assert f.src == COMPANION and f.link == "onboard" and "gcs" in f.to
        assert f.severity == severity and heard[0][1] == severity
        assert len(text) <= 50
        # the transition in the companion -> the text at the ground station: within 0.5 s
        assert heard[0][0] - t_ev <= LATENCY_MAX_S, (text, heard[0][0] - t_ev)
    print()
    for text, at_ap, at_gcs in rows:
        print(f"{text:32s} transition -> autopilot {at_ap * 1e3:6.1f} ms, -> ground station {at_gcs * 1e3:6.1f} ms")
    # how soon after the fault itself (detection included): servo after 2 failed reads, telemetry after 0.2 s
    t_servo_text = next(t for t, _, x in gcs.texts() if x == "failsafe: servo 2 read failed")
    t_tel_text = next(t for t, _, x in gcs.texts() if x == "failsafe: telemetry stale")
    print(
        f"fault -> ground station: servo silent {(t_servo_text - t_servo) * 1e3:.0f} ms, "
        f"telemetry cut {(t_tel_text - t_cut) * 1e3:.0f} ms"
    )
    assert t_servo_text - t_servo <= LATENCY_MAX_S
    assert t_tel_text - t_cut <= tracking.cfg.timeouts.telemetry_max_age_s + LATENCY_MAX_S
    # the values at a low rate, from the companion's component too
    vals = gcs.values()
    names = {n for _, n, _ in vals}
    assert {"ee_err", "lateness"} <= names, names
    t_late = np.array([t for t, n, _ in vals if n == "lateness"])
    assert 1.0 <= 1.0 / np.median(np.diff(t_late)) <= 2.5
    ee = [v for _, n, v in vals if n == "ee_err"]
    assert all(0.0 <= v < 10.0 for v in ee)
    # the autopilot's own texts still come from the autopilot; only the companion's from 191
    assert all(f.src == COMPANION for f in ap.gcs_texts(COMPANION))


def test_a_condition_flapping_at_10_hz_yields_at_most_two_messages_a_second(world, gcs, ready_flap):  # noqa: F811
    """Servo 2 silent for 50 ms, answering for 50 ms, for 3 s, on the ground: failsafe, cleared (disarmed on
    the ground), failsafe again, ~30 times. Every text: at most 2 in any second, its counts adding up to
    the events behind it; the servo's merged with a count."""
    onboard = ready_flap
    t0 = time.monotonic()
    for _ in range(30):
        world.bus.silence(2)
        time.sleep(0.05)
        world.bus.silence(2, False)
        time.sleep(0.05)
    t1 = time.monotonic()
    time.sleep(1.5)  # the last merged message follows within the window
    t_stop = time.monotonic()
    onboard.stop(signal.SIGTERM)
    log = onboard.log()
    # what the companion's own rules make of each event of the run (texts), all and those that were due
    # (a repeat in the last window before the stop may still have been held back)
    every: dict[str, int] = {}
    due: dict[str, int] = {}
    flap: dict[str, int] = {}
    for e in log.events:
        st = event_text(EventRecord.from_dict(e))
        if st is None:
            continue
        t = run_to_mono(log, e["t"])
        key = merge_key(st[1])  # one condition, whichever servo its text names (servo 1 or 2)
        every[key] = every.get(key, 0) + 1
        if t < t_stop - WINDOW_S - 0.1:
            due[key] = due.get(key, 0) + 1
        if t0 <= t <= t1 + 0.1:
            flap[st[1]] = flap.get(st[1], 0) + 1
    got = [(t, x) for t, _, x in gcs.texts()]
    print(f"\nflapping servo 2 at 10 Hz for {t1 - t0:.1f} s: events by text {flap}; STATUSTEXTs from then:")
    for t, x in got:
        if t >= t0:
            print(f"  {t - t0:6.3f} s  {x}")
    text = "failsafe: servo 2 read failed"
    assert flap.get(text, 0) >= 15, flap  # it did flap
    counted: dict[str, int] = {}

    def count_of(x: str) -> tuple[str, int]:
        """``"failsafe x3: servo 1/2 read failed"`` -> (its condition, 3); a text without a count: 1."""
        head, _, rest = x.partition(": ")
        state, _, n = head.partition(" x")
        return merge_key(f"{state}: {rest}"), int(n) if n else 1

    for key in every:
        mine = [(t, x) for t, x in got if count_of(x)[0] == key]
        times = np.array([t for t, _ in mine])
        per_s = max((int(np.sum((times >= a) & (times < a + 1.0))) for a in times), default=0)
        assert per_s <= 2, (key, [x for _, x in mine])
        counted[key] = sum(count_of(x)[1] for _, x in mine)
        # every occurrence counted once, none lost but those possibly held back at the stop
        assert due.get(key, 0) <= counted[key] <= every[key], (key, due.get(key, 0), counted[key], every[key])
    servo = [x for _, x in got if merge_key(x).endswith("servo read failed")]
    assert servo[0] == text  # the first one at once, without a count
    assert any(x != text for x in servo)  # then merged with a count
