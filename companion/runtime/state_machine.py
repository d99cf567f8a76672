"""The operational state machine (pure: no I/O, no clock; the caller passes ``t``).

States and their precedence, from DESIGN.md ("Operational decisions"); a higher
row wins when several apply:

============  ==========================================================  =================  ======================
state         entered when                                                streamed           arm
============  ==========================================================  =================  ======================
``failsafe``  a trigger fired (``companion.runtime.safety``)              hold               Goal Velocity 0
``holding``   the pilot left offboard, the mission ended ("done"),       hold               Goal Velocity 0
              tracking conditions were lost, shutdown was requested, or
              a plausibility gate holds (a jump waiting for a reset
              counter, an announced estimator reset)
``tracking``  armed, in air, in offboard, no trigger, and a *fresh*       controller output  controller output
              entry into offboard was observed (see below)
``landed``    on the ground after having been in the air                  hold               stow, torque off once
                                                                                             disarmed
``ready``     links healthy, not tracking, not landed after a flight      hold               stow
``standby``   links not yet healthy (start-up)                            nothing            untouched
============  ==========================================================  =================  ======================

Rules the table does not spell out (decisions, tested in
``tests/test_runtime_state_machine.py``):

- Failsafe latches. It is left only (a) to ``tracking``, when no trigger is
  active, the tracking conditions hold and the pilot (or the SITL policy)
  entered offboard *after* the failsafe began; or (b) to ``landed`` /
  ``ready`` when the vehicle is disarmed on the ground and no trigger is
  active (the only safe place to let the arm move again). A trigger that
  stays active (a servo hardware error clears only on reboot) keeps it.
- No automatic resume: ``holding`` and ``failsafe`` return to ``tracking``
  only on a fresh transition into offboard observed after the hold began
  (the mode seen as something else, then as ``offboard``). A vehicle that
  is already in offboard when the process starts does not count: the
  previous mode must have been seen by this process.
- **The one exception: an announced estimator reset** (``Inputs.gate_hold``,
  ``companion.runtime.gates``). In ``tracking``, a jump in the telemetry
  holds (cause ``"plausibility"``) for at most ``[safety] reset_wait_s``
  while the gate waits for the estimator's reset counter; announced, the
  cause becomes ``"estimator_reset"`` and, once the gate reports the
  estimate stable for ``reset_stable_s`` (the home point re-anchored by the
  reset's delta), the machine returns to ``tracking`` by itself if the
  tracking conditions still hold (the mission restarts from its approach
  segment: never a step towards the jump). Unannounced, the gate fires the
  ``glitch`` trigger: ``failsafe``. While a gate holds, no state enters
  ``tracking`` (a pending offboard entry waits for it). If the conditions
  were lost meanwhile, the hold stays, with cause ``"pilot"`` or
  ``"conditions"`` (no automatic resume then).
- Entering ``tracking`` sets `StateMachine.entered_tracking`: the loop then
  restarts the mission from its approach segment and resets the controller.
- ``holding`` ends on the ground (-> ``landed``): holding in the air is
  meaningless once landed, and ``landed`` is what stows the arm.
- ``ready`` also covers "in the air before offboard" (the SITL policy's
  take-off, the pilot's manual climb) and a second take-off after
  ``landed``: the vehicle is flown by PX4, the companion streams hold (the
  pre-stream PX4 needs to accept offboard) and keeps the arm stowed.
- Once out of ``standby`` the machine never returns there: a link that goes
  quiet is a trigger (stale telemetry, servo read failures), not "not yet
  healthy".
- Shutdown (``Inputs.shutdown``): ``tracking`` -> ``holding``, no entry into
  ``tracking`` any more; the other states are unchanged.

Every transition yields one ``EventRecord`` (kind ``"failsafe"`` into
failsafe, else ``"state"``) with the reason; a trigger that fires while
already in failsafe yields a ``"failsafe"`` event of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.record import STATES, EventRecord
from companion.runtime.gates import HOLD_CAUSES, HOLD_PLAUSIBILITY
from companion.runtime.safety import Trigger
from companion.states import FlightMode, LandedState, OpState

__all__ = ["STATES", "Inputs", "StateMachine"]


@dataclass(slots=True)
class Inputs:
    """What the state machine needs from one cycle (built once a cycle; nothing writes to it afterwards:
    not frozen, because a frozen dataclass's ``__init__`` costs several times a plain one's).

    Attributes
    ----------
    t : float
        Time of the cycle [s] (run clock); only copied into the events.
    links_healthy : bool
        Telemetry fresh and the arm answering (decides the exit from ``standby``).
    armed : bool
    flight_mode : str
        One of ``companion.links.MODES`` (as last reported: up to 1 s late).
    landed_state : str
        One of ``companion.links.LANDED_STATES``.
    phase : str
        Phase of the running mission (``"approach"``, ``"track"``, ``"station"``,
        ``"done"``), "" when none runs.
    triggers : tuple of Trigger
        Failsafe triggers active in this cycle (``companion.runtime.safety.check``).
    shutdown : bool
        Shutdown requested (SIGINT/SIGTERM).
    gate_hold : str
        The plausibility gates' hold cause (``companion.runtime.gates.HOLD_CAUSES``), "" when
        they do not hold.
    """

    t: float
    links_healthy: bool
    armed: bool = False
    flight_mode: str = FlightMode.UNKNOWN
    landed_state: str = LandedState.UNKNOWN
    phase: str = ""
    triggers: tuple[Trigger, ...] = ()
    shutdown: bool = False
    gate_hold: str = ""


_NONE: frozenset[str] = frozenset()
"""No trigger active."""

_GATE_REASONS = {
    HOLD_PLAUSIBILITY: "implausible telemetry: holding for the estimator's reset counter",
    "estimator_reset": "estimator reset announced: holding until the estimate is stable",
}


class StateMachine:
    """States, transitions and their reasons (see the module docstring).

    Attributes
    ----------
    state : OpState
        Current state, one of `STATES`; starts in ``"standby"``.
    reason : str
        Why the current state was entered.
    hold_cause : str
        In ``holding``: ``"pilot"`` (left offboard), ``"done"`` (mission ended),
        ``"conditions"`` (disarmed / not in air while in offboard),
        ``"shutdown"``, ``"plausibility"`` or ``"estimator_reset"`` (the gates); "" otherwise.
    entered_tracking : bool
        True for the one step that entered ``tracking``.
    has_flown : bool
        ``landed_state == "in_air"`` was seen at least once.
    """

    def __init__(self) -> None:
        self.state: OpState = OpState.STANDBY
        self.reason = "start-up: links not yet healthy"
        self.hold_cause = ""
        self.entered_tracking = False
        self.has_flown = False
        self._prev_mode: str | None = None  # last mode seen once healthy (None: none seen yet)
        self._entry_pending = False  # fresh entry into offboard seen since tracking was last left
        self._active: frozenset[str] = frozenset()  # names of the triggers active in the last step

    def step(self, inp: Inputs) -> tuple[OpState, list[EventRecord]]:
        """Advance one cycle.

        Parameters
        ----------
        inp : Inputs

        Returns
        -------
        state : OpState
            The state for this cycle.
        events : list of EventRecord
            The transition (if any) and newly fired triggers, with reasons.
        """
        events: list[EventRecord] = []
        self.entered_tracking = False
        if self.state == OpState.STANDBY and not inp.links_healthy:
            return self.state, events

        mode = inp.flight_mode
        if mode != FlightMode.OFFBOARD:
            self._entry_pending = False
        elif self._prev_mode is not None and self._prev_mode != FlightMode.OFFBOARD:
            self._entry_pending = True  # a fresh transition into offboard
        self._prev_mode = mode
        if inp.landed_state == LandedState.IN_AIR:
            self.has_flown = True

        new, reason, cause = self._decide(inp)
        names = frozenset(tr.name for tr in inp.triggers) if inp.triggers else _NONE
        if new == OpState.FAILSAFE and self.state == OpState.FAILSAFE:
            for tr in inp.triggers:
                if tr.name not in self._active:
                    events.append(EventRecord(inp.t, "failsafe", OpState.FAILSAFE, tr.reason, {"trigger": tr.name}))
        self._active = names
        if new != self.state:
            detail: dict = {"from": self.state}
            if new == OpState.FAILSAFE:
                detail["triggers"] = [tr.name for tr in inp.triggers]
            kind = "failsafe" if new == OpState.FAILSAFE else "state"
            events.append(EventRecord(inp.t, kind, new, reason, detail))
            if new == OpState.TRACKING:
                self.entered_tracking = True
            if self.state == OpState.TRACKING or new in (OpState.HOLDING, OpState.FAILSAFE):
                self._entry_pending = False  # a re-entry must come after this
            self.state, self.reason = new, reason
        elif new == OpState.HOLDING and cause != self.hold_cause and cause in HOLD_CAUSES:
            events.append(EventRecord(inp.t, "state", new, reason, {"from": self.hold_cause}))
            self.reason = reason
        self.hold_cause = cause if new == OpState.HOLDING else ""
        return self.state, events

    # ------------------------------------------------------------------ the rules

    def _decide(self, inp: Inputs) -> tuple[OpState, str, str]:
        """(new state, reason, hold cause) by precedence; the state stays if nothing applies."""
        s = self.state
        if inp.triggers:
            return OpState.FAILSAFE, inp.triggers[0].reason, ""
        on_ground = inp.landed_state == LandedState.ON_GROUND
        in_air = inp.landed_state == LandedState.IN_AIR
        offboard = inp.flight_mode == FlightMode.OFFBOARD
        can_track = inp.links_healthy and inp.armed and in_air and offboard and not inp.shutdown
        re_entry = can_track and self._entry_pending and not inp.gate_hold
        track_reason = "armed, in air, offboard entered, no failsafe condition: tracking (mission restarts)"

        if s == OpState.FAILSAFE:
            if re_entry:
                return OpState.TRACKING, "offboard re-entered after failsafe, no trigger active: " + track_reason, ""
            if on_ground and not inp.armed:
                after = OpState.LANDED if self.has_flown else OpState.READY
                return after, "failsafe cleared: disarmed on the ground, no trigger active", ""
            return s, self.reason, ""

        if s == OpState.TRACKING:
            if inp.shutdown:
                return OpState.HOLDING, "shutdown requested", "shutdown"
            if not offboard:
                return OpState.HOLDING, f"pilot left offboard (flight mode {inp.flight_mode})", "pilot"
            if inp.phase == "done":
                return OpState.HOLDING, "mission done (station keeping ended)", "done"
            if not (inp.armed and in_air):
                why = "disarmed" if not inp.armed else f"landed state {inp.landed_state}"
                return OpState.HOLDING, f"tracking conditions lost: {why}", "conditions"
            if inp.gate_hold:
                return OpState.HOLDING, _GATE_REASONS[inp.gate_hold], inp.gate_hold
            return s, self.reason, ""

        if s == OpState.HOLDING:
            if on_ground:
                return OpState.LANDED, "on the ground after a flight", ""
            if re_entry:
                return OpState.TRACKING, "offboard re-entered after hold: " + track_reason, ""
            if self.hold_cause in HOLD_CAUSES:
                if inp.gate_hold:
                    return s, _GATE_REASONS[inp.gate_hold], inp.gate_hold
                if can_track:  # the documented exception to "no automatic resume"
                    why = "estimate stable after the estimator reset, home point re-anchored: tracking resumes"
                    return OpState.TRACKING, why + " (mission restarts)", ""
                return s, self.reason, "pilot" if not offboard else "conditions"
            return s, self.reason, self.hold_cause

        # standby (now healthy), ready, landed
        if re_entry:
            return OpState.TRACKING, track_reason, ""
        if self.has_flown and on_ground:
            if s == OpState.LANDED:
                return s, self.reason, ""
            return OpState.LANDED, "on the ground after a flight", ""
        if s == OpState.READY:
            return s, self.reason, ""
        if s == OpState.LANDED:
            return OpState.READY, f"airborne again (landed state {inp.landed_state}): ready for offboard", ""
        return OpState.READY, "links healthy: ready (streaming hold, arm stowed)", ""
