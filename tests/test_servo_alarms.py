"""Servo-health alarms: raised once when they appear, cleared once when they truly end (issue 12 item 5).

Unit tests of `ServoAlarms` (pure), then the control loop against the in-process simulated arm
(hil.links.SimArmLink) and the flight log read back.
"""

from __future__ import annotations

import time
from dataclasses import replace

from test_runtime_loop import start_tracking

from companion.runtime.safety import SafetyLimits
from companion.runtime.servo_alarms import TEMPERATURE_HYSTERESIS_C, ServoAlarms

IDS = (1, 2, 3)
LIM = SafetyLimits()  # 70 C, 10.5..16 V
OK_T, OK_V, NO_HW = (36.0, 37.0, 35.0), (12.0, 12.0, 12.0), (0, 0, 0)


def _texts(events):
    return [reason for _kind, reason, _detail in events]


def test_a_hardware_error_seen_by_every_read_is_not_cleared_by_a_health_read():
    a = ServoAlarms()
    assert a.on_read(IDS, (0, 4, 0)).startswith("servo 2: hardware error status 0x04")
    assert _texts(a.drain()) == ["servo health alarm: servo 2: hardware error status 0x04 (clears only on reboot)"]
    for _ in range(10):  # 10 health periods: reads every cycle still report the bits
        for _ in range(50):
            a.on_read(IDS, (0, 4, 0))
        # a health sample that shows no bits (its register read said nothing): the reads still do
        assert a.on_health(LIM, IDS, OK_T, OK_V, NO_HW).startswith("servo 2: hardware error")
    assert a.drain() == []
    # truly gone (a reboot): the reads stop reporting and the newest health sample shows none: one "cleared"
    a.on_read(IDS, NO_HW)
    assert a.reason == ""
    assert _texts(a.drain()) == [
        "servo health alarm cleared: servo 2: hardware error status 0x04 (clears only on reboot)"
    ]
    a.on_health(LIM, IDS, OK_T, OK_V, NO_HW)
    assert a.drain() == []


def test_a_hardware_error_the_health_read_reports_stays_until_both_sources_are_clear():
    a = ServoAlarms()
    a.on_health(LIM, IDS, OK_T, OK_V, (0x20, 0, 0))
    assert _texts(a.drain()) == ["servo health alarm: servo 1: hardware error status 0x20 (clears only on reboot)"]
    a.on_read(IDS, (0x20, 0, 0))
    a.on_read(IDS, NO_HW)  # a read shows none: the health read still does
    assert a.reason.startswith("servo 1: hardware error") and a.drain() == []
    a.on_health(LIM, IDS, OK_T, OK_V, NO_HW)
    assert a.reason == "" and len(a.drain()) == 1


def test_a_condition_whose_text_changes_is_one_alarm():
    a = ServoAlarms()
    for temp in (85.0, 86.0, 87.0):
        a.on_health(LIM, IDS, (36.0, temp, 35.0), OK_V, NO_HW)
    assert a.reason == "servo 2: temperature 87 C above 70 C"
    assert _texts(a.drain()) == ["servo health alarm: servo 2: temperature 85 C above 70 C"]
    a.on_read(IDS, (0, 4, 0))  # a second condition of the same servo: its own alarm
    assert (
        a.reason == "servo 2: hardware error status 0x04 (clears only on reboot); servo 2: temperature 87 C above 70 C"
    )
    assert len(a.drain()) == 1


def test_a_temperature_on_its_limit_does_not_flap():
    a = ServoAlarms()
    limit = LIM.max_temperature_c
    for k in range(20):
        a.on_health(LIM, IDS, (36.0, limit + (0.5 if k % 2 == 0 else -0.5), 35.0), OK_V, NO_HW)
    events = a.drain()
    assert _texts(events) == ["servo health alarm: servo 2: temperature 70 C above 70 C"]
    assert events[0][2] == {"servo": 2, "alarm": "temperature"}
    a.on_health(LIM, IDS, (36.0, limit - TEMPERATURE_HYSTERESIS_C + 0.1, 35.0), OK_V, NO_HW)
    assert a.reason and a.drain() == []  # not yet far enough below
    a.on_health(LIM, IDS, (36.0, limit - TEMPERATURE_HYSTERESIS_C, 35.0), OK_V, NO_HW)
    assert a.reason == "" and _texts(a.drain()) == ["servo health alarm cleared: servo 2: temperature 70 C above 70 C"]


def test_voltage_alarms_of_two_servos_are_two_alarms_in_servo_order():
    a = ServoAlarms()
    a.on_health(LIM, IDS, OK_T, (12.0, 9.8, 9.9), NO_HW)
    assert (
        a.reason == "servo 2: input voltage 9.8 V outside 10.5..16 V; servo 3: input voltage 9.9 V outside 10.5..16 V"
    )
    assert len(a.drain()) == 2
    a.on_health(LIM, IDS, OK_T, (12.0, 10.6, 12.0), NO_HW)  # servo 2 back, but inside the hysteresis
    assert a.reason.startswith("servo 2: input voltage") and [d["servo"] for *_, d in a.drain()] == [3]


# ---------------------------------------------------------------------------------- the loop, simulated arm


def _alarm_events(log):
    return [e for e in log.events if e["kind"] == "info" and e["reason"].startswith("servo health alarm")]


def test_loop_a_persistent_hardware_error_raises_one_alarm_and_clears_once(tmp_path):
    run = start_tracking(tmp_path, track_s=0.3)
    run.world.arm.health_alarm(temperature_c=None, hardware_error=0x04)  # reads and health reads report it
    time.sleep(2.6)  # 5 health reads at 2 Hz, ~260 reads with the bits
    run.world.arm.clear_faults()  # the servo rebooted
    time.sleep(1.2)
    assert run.stop() == 0
    log = run.log()
    got = [e["reason"] for e in _alarm_events(log)]
    assert got == [
        "servo health alarm: servo 2: hardware error status 0x04 (clears only on reboot)",
        "servo health alarm cleared: servo 2: hardware error status 0x04 (clears only on reboot)",
    ], got
    assert sum(any(h["hardware_error"]) for h in log.servo_health) >= 3  # the health reads saw it meanwhile
    assert any(e["kind"] == "failsafe" for e in log.events)


def test_loop_a_temperature_wandering_around_its_limit_is_one_alarm(tmp_path):
    run = start_tracking(tmp_path, track_s=0.3)
    run.world.arm.health_alarm(temperature_c=(70.4, 69.6))  # above, below, above, ... at each health read
    time.sleep(3.2)
    assert run.stop() == 0
    log = run.log()
    temps = [h["temperature_c"][1] for h in log.servo_health]
    assert 69.6 in temps and 70.4 in temps and len(temps) >= 4
    got = [e["reason"] for e in _alarm_events(log)]
    assert got == ["servo health alarm: servo 2: temperature 70 C above 70 C"], got


class _HealthWithoutBits:
    """The simulated arm, except that its health samples show no Hardware Error Status bits while its
    reads do (the two sources disagree: what made today's loop log "cleared" every health period)."""

    def __init__(self, inner) -> None:
        self._inner = inner

    def read_health(self):
        h = self._inner.read_health()
        return None if h is None else replace(h, hardware_error=(0,) * len(h.ids))

    def __getattr__(self, name):
        return getattr(self._inner, name)


def test_loop_a_hardware_error_only_the_reads_report_is_not_cleared_every_health_period(tmp_path):
    run = start_tracking(tmp_path, track_s=0.3)
    run.arm._inner = _HealthWithoutBits(run.world.arm)  # the loop's arm link is run.arm (a wrapper)
    run.world.arm.health_alarm(temperature_c=None, hardware_error=0x04)
    time.sleep(2.6)
    assert run.stop() == 0
    log = run.log()
    assert len(log.servo_health) >= 4 and not any(any(h["hardware_error"]) for h in log.servo_health)
    got = [e["reason"] for e in _alarm_events(log)]
    assert got == ["servo health alarm: servo 2: hardware error status 0x04 (clears only on reboot)"], got
