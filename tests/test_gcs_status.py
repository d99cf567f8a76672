"""The ground-station status: texts a pilot reads, their severity, and the merger of repeats (fake clock)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.record import EventRecord
from companion.runtime import gcs_status as gs
from companion.runtime.gcs_status import GcsReporter, StatusMerger, event_text, reporter_for, with_count


class FakeClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


def failsafe(reason: str, trigger: str, into: bool = True) -> EventRecord:
    detail = {"from": "tracking", "triggers": [trigger]} if into else {"trigger": trigger}
    return EventRecord(0.0, "failsafe", "failsafe", reason, detail)


def state(to: str, reason: str) -> EventRecord:
    return EventRecord(0.0, "state", to, reason, {"from": "tracking"})


# ------------------------------------------------------------------ texts and severities


@pytest.mark.parametrize(
    ("ev", "severity", "text"),
    [
        (
            failsafe("telemetry stale: position 0.213 s old (limit 0.2 s)", "stale_telemetry"),
            gs.CRITICAL,
            "failsafe: telemetry stale",
        ),
        (
            failsafe("servo read failed 2 times in a row (limit 2): servo 2: no status packet", "servo_read"),
            gs.CRITICAL,
            "failsafe: servo 2 read failed",
        ),
        (
            failsafe("joint limit: joint 3 at 2.700 rad, allowed -2.600..2.600 rad", "joint_limit", into=False),
            gs.CRITICAL,
            "failsafe: joint 3 limit",
        ),
        (
            failsafe("stalled loop: no cycle for 0.130 s (limit 0.05 s)", "stalled_loop"),
            gs.CRITICAL,
            "failsafe: loop stalled",
        ),
        (state("holding", "pilot left offboard (flight mode position)"), gs.NOTICE, "holding: pilot left offboard"),
        (state("holding", "mission done (station keeping ended)"), gs.NOTICE, "holding: mission done"),
        (state("holding", "tracking conditions lost: disarmed"), gs.WARNING, "holding: disarmed"),
        (state("holding", "shutdown requested"), gs.WARNING, "holding: companion shutting down"),
        (
            state("tracking", "armed, in air, offboard entered, no failsafe condition: tracking (mission restarts)"),
            gs.INFO,
            "tracking: offboard entered",
        ),
        (state("ready", "links healthy: ready (streaming hold, arm stowed)"), gs.INFO, "ready: links healthy"),
        (state("landed", "on the ground after a flight"), gs.INFO, "landed: on the ground"),
        (
            EventRecord(0.0, "error", "ready", "sitl policy: could not arm within 30 s"),
            gs.ERROR,
            "error: sitl policy: could not arm within 30 s",
        ),
    ],
)
def test_event_text_and_severity(ev, severity, text):
    assert event_text(ev) == (severity, text)


def test_failsafe_more_severe_than_hold_more_severe_than_tracking():
    sev = {
        k: event_text(e)[0]
        for k, e in {
            "failsafe": failsafe("telemetry stale: x", "stale_telemetry"),
            "hold_own": state("holding", "tracking conditions lost: disarmed"),
            "hold_pilot": state("holding", "pilot left offboard (flight mode position)"),
            "tracking": state("tracking", "offboard re-entered after hold: armed"),
        }.items()
    }
    # MAV_SEVERITY: lower is more severe
    assert sev["failsafe"] in (gs.CRITICAL, gs.WARNING) and sev["failsafe"] < sev["hold_own"]
    assert sev["hold_own"] in (gs.WARNING, gs.NOTICE) and sev["hold_pilot"] in (gs.WARNING, gs.NOTICE)
    assert sev["tracking"] == gs.INFO


def test_info_events_are_not_sent():
    assert event_text(EventRecord(0.0, "info", "tracking", "flight mode offboard -> position (...)")) is None


def test_every_text_fits_statustext():
    long_reason = "x" * 300
    for ev in (
        failsafe(long_reason, "stale_telemetry"),
        state("holding", long_reason),
        EventRecord(0.0, "error", "ready", long_reason),
        EventRecord(0.0, "failsafe", "failsafe", long_reason, {"triggers": ["servo_read", "geofence", "nonfinite"]}),
    ):
        _, text = event_text(ev)
        assert len(text) <= gs.TEXT_MAX and text.isascii()
    merged = with_count("holding: " + "y" * 60, 12345)
    assert len(merged) == gs.TEXT_MAX and merged.startswith("holding x12345: ")


def test_several_triggers_name_the_first_and_count_the_rest():
    ev = EventRecord(0.0, "failsafe", "failsafe", "telemetry stale: ...", {"triggers": ["stale_telemetry", "geofence"]})
    assert event_text(ev) == (gs.CRITICAL, "failsafe: telemetry stale +1")


# ------------------------------------------------------------------ the merger


def test_first_occurrence_at_once_repeats_merged_with_count():
    clock = FakeClock(0.0)  # steps of 1/16 s: exact in binary, so "1 s later" is exactly 1 s
    m = StatusMerger(window_s=1.0)
    assert m.offer(clock(), gs.WARNING, "holding: telemetry stale") == [(gs.WARNING, "holding: telemetry stale")]
    for _ in range(12):
        clock.advance(0.0625)
        assert m.offer(clock(), gs.WARNING, "holding: telemetry stale") == []
    assert m.pending == 12
    clock.advance(0.125)  # 0.875 s after the first
    assert m.poll(clock()) == []
    clock.advance(0.125)
    assert m.poll(clock()) == [(gs.WARNING, "holding x12: telemetry stale")]
    assert m.pending == 0
    clock.advance(1.0)
    assert m.poll(clock()) == []  # nothing repeated since: nothing sent, the text forgotten
    assert not m.active
    assert m.offer(clock(), gs.WARNING, "holding: telemetry stale") == [(gs.WARNING, "holding: telemetry stale")]


def test_different_texts_are_not_merged():
    m = StatusMerger()
    assert m.offer(0.0, gs.CRITICAL, "failsafe: telemetry stale") == [(gs.CRITICAL, "failsafe: telemetry stale")]
    assert m.offer(0.01, gs.INFO, "tracking: offboard entered") == [(gs.INFO, "tracking: offboard entered")]


def test_a_merged_repeat_keeps_the_most_severe_severity():
    m = StatusMerger()
    m.offer(0.0, gs.NOTICE, "holding: x")
    m.offer(0.5, gs.WARNING, "holding: x")
    assert m.poll(1.0) == [(gs.WARNING, "holding x1: x")]


@pytest.mark.parametrize("hz", [10.0, 100.0, 3.0])
def test_a_flapping_condition_yields_at_most_two_messages_per_second(hz):
    """Flapping at ``hz`` for 10 s, polled at 100 Hz (the loop): every occurrence counted, <= 2 a second."""
    m = StatusMerger(window_s=1.0)
    sent: list[tuple[float, str]] = []
    occurrences = 0
    period = 1.0 / hz
    t_next = 0.0
    for k in range(1200):  # 12 s of 10 ms cycles
        t = k * 0.01
        msgs = m.poll(t)
        if t < 10.0 and t >= t_next - 1e-9:
            t_next += period
            occurrences += 1
            msgs += m.offer(t, gs.CRITICAL, "failsafe: servo 2 read failed")
        sent += [(t, text) for _, text in msgs]
    times = np.array([t for t, _ in sent])
    per_s = max(int(np.sum((times >= t0) & (times < t0 + 1.0))) for t0 in np.arange(0.0, 12.0, 0.01))
    assert per_s <= 2, sent
    counted = sum(1 if " x" not in text else int(text.split(" x")[1].split(":")[0]) for _, text in sent)
    assert counted == occurrences  # nothing lost, nothing counted twice
    assert sent[0] == (0.0, "failsafe: servo 2 read failed")
    if hz > 1.0:
        assert any(" x" in text for _, text in sent)


# ------------------------------------------------------------------ the reporter


class RecordingLink:
    def __init__(self) -> None:
        self.texts: list[tuple[int, str]] = []
        self.values: list[tuple[str, float]] = []

    def send_status(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))

    def send_named_value(self, name: str, value: float) -> None:
        self.values.append((name, value))


def test_reporter_sends_events_merges_and_values_at_low_rate():
    link = RecordingLink()
    rep = reporter_for(link)
    assert isinstance(rep, GcsReporter)
    ev = failsafe("telemetry stale: position 0.3 s old (limit 0.2 s)", "stale_telemetry", into=False)
    worst = 0.0
    for k in range(300):  # 3 s at 100 Hz; the trigger re-fires every 10th cycle
        t = k * 0.01
        if k % 10 == 0:
            rep.on_event(t, ev)
        late = 0.004 if k == 57 else 0.0001
        worst = max(worst, late)
        rep.on_cycle(t, 0.02 if k < 150 else math.nan, late)
    texts = [text for _, text in link.texts]
    # t = 0 at once; 0.1..0.9 s merged and sent at 1.0 s; 1.0..1.9 s sent at 2.0 s; 2.0..2.9 s still held back
    assert texts == ["failsafe: telemetry stale", "failsafe x9: telemetry stale", "failsafe x10: telemetry stale"]
    assert rep.merger.pending == 10
    names = [n for n, _ in link.values]
    # 2 Hz: 6 periods in 3 s; ee_err only while it is finite
    assert names.count("lateness") == 6 and names.count("ee_err") == 3
    lateness = [v for n, v in link.values if n == "lateness"]
    # sent at 0, 0.5, 1.0, ... s, each the worst since the one before: 0.57 s is in the one at 1.0 s
    assert lateness[2] == pytest.approx(0.004)  # the worst of its half second, not the newest
    assert lateness[1] == lateness[3] == pytest.approx(0.0001)


def test_no_reporter_for_a_link_without_send_status():
    assert reporter_for(object()) is None


def test_one_servo_condition_naming_servo_1_or_2_is_one_merged_alarm():
    """A persistent bus fault whose reason names servo 1 at one occurrence and servo 2 at the next is one
    condition: sent once at once, then merged with a count naming both (not two streams of texts)."""
    link = RecordingLink()
    rep = GcsReporter(link.send_status, window_s=1.0)
    for k, first in enumerate((1, 2, 1, 2, 2)):
        reason = f"servo read failed 2 times in a row (limit 2): servo {first}: no status packet"
        rep.on_event(0.1 * k, failsafe(reason, "servo_read", into=False))
    for t in np.arange(0.5, 3.0, 0.01):
        rep.on_cycle(float(t), math.nan, 0.0)
    assert link.texts == [
        (gs.CRITICAL, "failsafe: servo 1 read failed"),
        (gs.CRITICAL, "failsafe x4: servo 1/2 read failed"),
    ]
    # a health alarm of two servos' conditions, first servo 2 then servo 1 (texts of servo_alarms)
    m = StatusMerger()
    assert m.offer(0.0, gs.CRITICAL, "failsafe: servo 2 health alarm") == [
        (gs.CRITICAL, "failsafe: servo 2 health alarm")
    ]
    assert m.offer(0.3, gs.CRITICAL, "failsafe: servo 1 health alarm") == []
    assert m.poll(1.0) == [(gs.CRITICAL, "failsafe x1: servo 1/2 health alarm")]
    assert gs.merge_key("failsafe x3: servo 1/2 read failed") == "failsafe x3: servo read failed"


def test_the_gates_events_read_short_to_the_pilot():
    def ev(kind, state, reason, **detail):
        return EventRecord(1.0, kind, state, reason, detail)

    assert event_text(ev("failsafe", "failsafe", "glitch: position jumped [5.0, 0.0, 0.0] m", triggers=["glitch"])) == (
        2,
        "failsafe: implausible telemetry",
    )
    assert event_text(ev("failsafe", "failsafe", "tracking error 5.20 m", triggers=["tracking_error"]))[1] == (
        "failsafe: tracking error"
    )
    reset = ev("state", "holding", "estimator reset announced: holding until the estimate is stable")
    assert event_text(reset) == (4, "holding: estimator reset")  # WARNING: the companion holds, not the pilot
    resume = "estimate stable after the estimator reset, home point re-anchored: tracking resumes (mission restarts)"
    assert event_text(ev("state", "tracking", resume)) == (6, "tracking: estimate stable, resuming")
