"""The operational state machine, by table (companion.runtime.state_machine).

Each row: a start state (reached through a fixed sequence of inputs), one more
input, the state expected after it and the event it must yield (kind and a
fragment of the reason), or no event.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.record import STATES as RECORD_STATES
from companion.runtime.safety import Trigger
from companion.runtime.state_machine import STATES, Inputs, StateMachine

STALE = Trigger("stale_telemetry", "telemetry stale: position 0.300 s old (limit 0.2 s)")
SERVO = Trigger("servo_read", "servo read failed 2 times in a row")
FENCE = Trigger("geofence", "geofence: vehicle x = 10.50 m outside -10..10 m")

# Canonical inputs (t is filled in by the driver)
UNHEALTHY = Inputs(0.0, False)
GROUND = Inputs(0.0, True, False, "hold", "on_ground")
GROUND_ARMED = Inputs(0.0, True, True, "hold", "on_ground")
TAKING_OFF = Inputs(0.0, True, True, "takeoff", "taking_off")
AIR_HOLD = Inputs(0.0, True, True, "hold", "in_air")
AIR_OFF = Inputs(0.0, True, True, "offboard", "in_air")
AIR_OFF_TRACK = replace(AIR_OFF, phase="track")
LANDING = Inputs(0.0, True, True, "land", "landing")


def tr(inp: Inputs, *triggers: Trigger) -> Inputs:
    return replace(inp, triggers=tuple(triggers))


# How to reach each start state from a fresh machine.
PREFIX = {
    "standby": [],
    "ready_ground": [GROUND],
    "ready_air": [GROUND, GROUND_ARMED, TAKING_OFF, AIR_HOLD],
    "tracking": [GROUND, AIR_HOLD, AIR_OFF],
    "holding_pilot": [GROUND, AIR_HOLD, AIR_OFF, AIR_HOLD],
    "holding_done": [GROUND, AIR_HOLD, AIR_OFF, replace(AIR_OFF, phase="done")],
    "failsafe_air": [GROUND, AIR_HOLD, AIR_OFF, tr(AIR_OFF, STALE)],
    "failsafe_ground": [GROUND, tr(GROUND_ARMED, SERVO)],
    "landed": [GROUND, AIR_HOLD, AIR_OFF, AIR_HOLD, GROUND_ARMED],
}
START_STATE = {
    "standby": "standby",
    "ready_ground": "ready",
    "ready_air": "ready",
    "tracking": "tracking",
    "holding_pilot": "holding",
    "holding_done": "holding",
    "failsafe_air": "failsafe",
    "failsafe_ground": "failsafe",
    "landed": "landed",
}


def drive(seq: list[Inputs]) -> tuple[StateMachine, list]:
    sm = StateMachine()
    events = []
    for k, inp in enumerate(seq):
        _, ev = sm.step(replace(inp, t=0.01 * k))
        events += ev
    return sm, events


# (start, input, expected state, expected event kind or None, reason fragment)
TABLE = [
    # standby: leaves only when healthy; triggers are not evaluated before
    ("standby", UNHEALTHY, "standby", None, ""),
    ("standby", tr(UNHEALTHY, STALE), "standby", None, ""),
    ("standby", GROUND, "ready", "state", "links healthy"),
    ("standby", AIR_HOLD, "ready", "state", "links healthy"),
    ("standby", AIR_OFF, "ready", "state", "links healthy"),  # already offboard at start: no fresh entry
    ("standby", tr(GROUND, SERVO), "failsafe", "failsafe", "servo read failed"),
    # ready
    ("ready_ground", GROUND, "ready", None, ""),
    ("ready_ground", UNHEALTHY, "ready", None, ""),  # never back to standby
    ("ready_ground", tr(GROUND, STALE), "failsafe", "failsafe", "telemetry stale"),
    ("ready_ground", replace(GROUND_ARMED, flight_mode="offboard"), "ready", None, ""),  # not in air
    ("ready_air", AIR_OFF, "tracking", "state", "tracking"),
    ("ready_air", replace(AIR_OFF, armed=False), "ready", None, ""),
    ("ready_air", replace(AIR_OFF, links_healthy=False), "ready", None, ""),
    ("ready_air", replace(AIR_OFF, shutdown=True), "ready", None, ""),
    ("ready_air", tr(AIR_OFF, FENCE), "failsafe", "failsafe", "geofence"),
    ("ready_air", AIR_HOLD, "ready", None, ""),
    # tracking
    ("tracking", AIR_OFF_TRACK, "tracking", None, ""),
    ("tracking", AIR_HOLD, "holding", "state", "pilot left offboard (flight mode hold)"),
    ("tracking", replace(AIR_OFF, flight_mode="position"), "holding", "state", "flight mode position"),
    ("tracking", replace(AIR_OFF, phase="done"), "holding", "state", "mission done"),
    ("tracking", replace(AIR_OFF, phase="station"), "tracking", None, ""),
    ("tracking", replace(AIR_OFF, armed=False), "holding", "state", "disarmed"),
    ("tracking", replace(AIR_OFF, landed_state="landing"), "holding", "state", "landed state landing"),
    ("tracking", replace(AIR_OFF, shutdown=True), "holding", "state", "shutdown"),
    ("tracking", tr(AIR_OFF, STALE), "failsafe", "failsafe", "telemetry stale"),
    ("tracking", tr(AIR_HOLD, STALE), "failsafe", "failsafe", "telemetry stale"),  # failsafe beats holding
    ("tracking", tr(replace(AIR_OFF, phase="done"), SERVO), "failsafe", "failsafe", "servo read"),
    ("tracking", replace(AIR_HOLD, phase="done"), "holding", "state", "pilot left offboard"),
    ("tracking", tr(AIR_OFF, STALE, FENCE), "failsafe", "failsafe", "telemetry stale"),  # first trigger's reason
    # holding
    ("holding_pilot", AIR_HOLD, "holding", None, ""),
    ("holding_pilot", AIR_OFF, "tracking", "state", "offboard re-entered after hold"),
    ("holding_pilot", tr(AIR_OFF, STALE), "failsafe", "failsafe", "telemetry stale"),
    ("holding_pilot", replace(AIR_OFF, shutdown=True), "holding", None, ""),
    ("holding_pilot", replace(AIR_OFF, armed=False), "holding", None, ""),
    ("holding_pilot", LANDING, "holding", None, ""),
    ("holding_pilot", GROUND_ARMED, "landed", "state", "on the ground after a flight"),
    ("holding_done", AIR_OFF, "holding", None, ""),  # still offboard, no fresh entry: no automatic resume
    # failsafe: latches, no automatic resume
    ("failsafe_air", tr(AIR_OFF, STALE), "failsafe", None, ""),  # same trigger: no new event
    ("failsafe_air", AIR_OFF, "failsafe", None, ""),  # trigger gone, still offboard: stays
    ("failsafe_air", AIR_HOLD, "failsafe", None, ""),
    ("failsafe_air", tr(AIR_OFF, STALE, SERVO), "failsafe", "failsafe", "servo read failed"),  # new trigger
    ("failsafe_air", GROUND_ARMED, "failsafe", None, ""),  # armed on the ground: stays
    ("failsafe_air", GROUND, "landed", "state", "failsafe cleared"),  # disarmed on the ground after a flight
    ("failsafe_air", tr(GROUND, SERVO), "failsafe", "failsafe", "servo read"),  # ... but not with a trigger
    ("failsafe_ground", GROUND, "ready", "state", "failsafe cleared"),  # never flown: ready
    ("failsafe_ground", replace(GROUND, shutdown=True), "ready", "state", "failsafe cleared"),
    # landed
    ("landed", GROUND_ARMED, "landed", None, ""),
    ("landed", GROUND, "landed", None, ""),
    ("landed", TAKING_OFF, "ready", "state", "airborne again"),
    ("landed", tr(GROUND, SERVO), "failsafe", "failsafe", "servo read"),
]


@pytest.mark.parametrize(
    "start, inp, expected, kind, fragment", TABLE, ids=[f"{r[0]}->{r[2]}-{i}" for i, r in enumerate(TABLE)]
)
def test_transition_table(start, inp, expected, kind, fragment):
    sm, _ = drive(PREFIX[start])
    assert sm.state == START_STATE[start]
    state, events = sm.step(replace(inp, t=9.0))
    assert state == expected == sm.state
    if kind is None:
        assert events == []
    else:
        assert len(events) == 1, events
        ev = events[0]
        assert ev.kind == kind
        assert fragment in ev.reason, ev.reason
        assert ev.state == expected and ev.t == 9.0
        if expected != START_STATE[start]:
            assert ev.detail["from"] == START_STATE[start]


def test_states_are_the_log_states():
    assert STATES == RECORD_STATES


def test_every_state_reached_by_the_table():
    assert {row[2] for row in TABLE} == set(STATES)


def test_entered_tracking_flags_only_the_entry_step():
    sm, _ = drive([GROUND, AIR_HOLD])
    sm.step(AIR_OFF)
    assert sm.entered_tracking and sm.state == "tracking"
    sm.step(AIR_OFF_TRACK)
    assert not sm.entered_tracking
    sm.step(AIR_HOLD)
    sm.step(AIR_OFF)  # re-entry restarts the mission
    assert sm.entered_tracking


def test_failsafe_resumes_only_after_a_fresh_offboard_entry():
    sm, _ = drive(PREFIX["failsafe_air"])
    for _ in range(5):  # trigger gone, pilot does nothing: no resume
        assert sm.step(AIR_OFF)[0] == "failsafe"
    assert sm.step(AIR_HOLD)[0] == "failsafe"  # pilot leaves offboard ...
    state, events = sm.step(AIR_OFF)  # ... and re-enters it
    assert state == "tracking" and sm.entered_tracking
    assert "re-entered after failsafe" in events[0].reason


def test_offboard_entry_during_failsafe_counts_once_the_trigger_clears():
    sm, _ = drive(PREFIX["failsafe_air"])
    sm.step(tr(AIR_HOLD, STALE))
    assert sm.step(tr(AIR_OFF, STALE))[0] == "failsafe"  # entered while the trigger is active
    assert sm.step(AIR_OFF)[0] == "tracking"  # the pilot's entry came after the failsafe began


def test_offboard_entry_must_follow_the_hold():
    # The edge seen before the hold does not survive it.
    sm, _ = drive([GROUND, AIR_HOLD, AIR_OFF, replace(AIR_OFF, phase="done")])
    assert sm.state == "holding" and sm.hold_cause == "done"
    for _ in range(3):
        assert sm.step(AIR_OFF)[0] == "holding"


def test_offboard_seen_at_start_needs_a_toggle():
    sm, _ = drive([AIR_OFF, AIR_OFF, AIR_OFF])
    assert sm.state == "ready"
    sm.step(AIR_HOLD)
    assert sm.step(AIR_OFF)[0] == "tracking"


def test_offboard_before_in_air_starts_tracking_once_in_air():
    sm, _ = drive([GROUND, GROUND_ARMED, replace(TAKING_OFF, flight_mode="offboard")])
    assert sm.state == "ready"
    assert sm.step(AIR_OFF)[0] == "tracking"


def test_shutdown_blocks_tracking():
    sm, _ = drive(PREFIX["holding_pilot"])
    assert sm.step(replace(AIR_OFF, shutdown=True))[0] == "holding"
    assert sm.step(replace(AIR_HOLD, shutdown=True))[0] == "holding"
    assert sm.step(replace(AIR_OFF, shutdown=True))[0] == "holding"


def test_hold_cause():
    for seq, cause in (
        (PREFIX["holding_pilot"], "pilot"),
        (PREFIX["holding_done"], "done"),
        (PREFIX["tracking"] + [replace(AIR_OFF, armed=False)], "conditions"),
        (PREFIX["tracking"] + [replace(AIR_OFF, shutdown=True)], "shutdown"),
    ):
        sm, _ = drive(seq)
        assert (sm.state, sm.hold_cause) == ("holding", cause)
        sm.step(AIR_HOLD)
        assert sm.hold_cause == cause  # kept while holding
    sm, _ = drive(PREFIX["tracking"])
    assert sm.hold_cause == ""


def test_every_transition_has_one_event_with_a_reason():
    seq = PREFIX["landed"] + [TAKING_OFF, AIR_HOLD, AIR_OFF, tr(AIR_OFF, FENCE), AIR_HOLD, AIR_OFF]
    sm = StateMachine()
    prev = sm.state
    for k, inp in enumerate(seq):
        state, events = sm.step(replace(inp, t=float(k)))
        transitions = [e for e in events if e.detail.get("from") is not None]
        assert len(transitions) == (1 if state != prev else 0)
        for e in events:
            assert e.reason and e.kind in ("state", "failsafe")
        prev = state
    assert sm.state == "tracking"


# ---------------------------------------------------------------------------------------- the gates' hold


GLITCH = Trigger("glitch", "glitch: position jumped [5.0, 0.0, 0.0] m in 20 ms (no reset announced within 50 ms)")


def test_gate_hold_then_announced_reset_resumes_by_itself():
    pending = replace(AIR_OFF, gate_hold="plausibility")
    reset = replace(AIR_OFF, gate_hold="estimator_reset")
    sm, evs = drive(PREFIX["tracking"] + [pending, reset, reset, AIR_OFF])
    assert sm.state == "tracking" and sm.entered_tracking  # resumed without a new offboard entry
    kinds = [(e.kind, str(e.state)) for e in evs[-3:]]
    assert kinds == [("state", "holding"), ("state", "holding"), ("state", "tracking")]
    assert "reset counter" in evs[-3].reason and "estimator reset announced" in evs[-2].reason
    assert "tracking resumes" in evs[-1].reason


def test_gate_hold_then_glitch_is_a_latched_failsafe():
    pending = replace(AIR_OFF, gate_hold="plausibility")
    sm, evs = drive(PREFIX["tracking"] + [pending, tr(AIR_OFF, GLITCH), AIR_OFF, AIR_OFF])
    assert sm.state == "failsafe" and evs[-1].kind == "failsafe" and "glitch" in evs[-1].reason


def test_reset_hold_does_not_resume_when_the_pilot_left_offboard():
    reset = replace(AIR_OFF, gate_hold="estimator_reset")
    sm, _ = drive(PREFIX["tracking"] + [reset, replace(AIR_HOLD, gate_hold="estimator_reset"), AIR_HOLD, AIR_OFF])
    # left offboard while holding: the hold stays (cause pilot) and needs a fresh entry, which AIR_OFF after
    # AIR_HOLD is: tracking again through the ordinary rule
    assert sm.state == "tracking"
    sm, _ = drive(PREFIX["tracking"] + [reset, replace(AIR_HOLD, gate_hold="estimator_reset"), AIR_HOLD])
    assert sm.state == "holding" and sm.hold_cause == "pilot"


def test_no_entry_into_tracking_while_a_gate_holds():
    sm, _ = drive([GROUND, AIR_HOLD, replace(AIR_OFF, gate_hold="plausibility")])
    assert sm.state == "ready"
    sm, _ = drive([GROUND, AIR_HOLD, replace(AIR_OFF, gate_hold="plausibility"), AIR_OFF])
    assert sm.state == "tracking"  # the pending entry counts once the gate lets go
