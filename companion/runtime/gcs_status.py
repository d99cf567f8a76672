"""What the pilot reads in the ground station: short STATUSTEXTs, merged when they repeat, and two values.

The control loop's events (state changes, failsafes, errors; ``companion.record.EventRecord``) become
STATUSTEXT messages of at most `TEXT_MAX` characters, at the severity a pilot expects
(`severity_of`, ``docs/sitl.md`` "Status to the ground station"), and two NAMED_VALUE_FLOATs at a low
rate: ``ee_err`` (end-effector error [m]) and ``lateness`` (the worst cycle lateness since the last one
[s]).

A condition that repeats must not flood the link: `StatusMerger` sends the first occurrence of a text
at once and merges the repeats that follow within `WINDOW_S` into one message with a count
(``"failsafe x9: servo 2 read failed"``), sent when the window is over. One condition is one text
whichever servo its reason names first (`merge_key`): ``servo 1 read failed`` and ``servo 2 read
failed`` merge into ``"failsafe x9: servo 1/2 read failed"``. Per text that is at most one
message per window after the first, so a condition flapping at 10 Hz yields at most 2 messages in any
second. `StatusMerger` and `event_text` are pure (the caller passes the time); `GcsReporter` glues
them to the flight link's non-blocking ``send_status`` / ``send_named_value`` and is called from the
control thread (a few microseconds a cycle, nothing waits).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.record import EventRecord
from companion.states import OpState

TEXT_MAX = 50
"""STATUSTEXT.text holds 50 characters (longer needs the id/chunk_seq extension: we stay short)."""
WINDOW_S = 1.0
"""Repeats of one text within this long after it was sent are merged into one message [s]."""
VALUE_PERIOD_S = 0.5
"""NAMED_VALUE_FLOAT period: ``ee_err`` and ``lateness`` at 2 Hz [s]."""

# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)

SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")

TRIGGER_LABELS: dict[str, str] = {
    "stalled_loop": "loop stalled",
    "stale_telemetry": "telemetry stale",
    "nonfinite": "NaN/inf in data",
    "servo_read": "servo read failed",
    "servo_health": "servo health alarm",
    "joint_limit": "joint limit",
    "geofence": "geofence",
    "glitch": "implausible telemetry",
    "tracking_error": "tracking error",
}
"""Failsafe trigger (``companion.runtime.safety.TRIGGERS``) -> the words a pilot reads."""

# Reasons of the state machine (companion.runtime.state_machine), by their start -> short text.
_REASON_LABELS: tuple[tuple[str, str], ...] = (
    ("pilot left offboard", "pilot left offboard"),
    ("mission done", "mission done"),
    ("tracking conditions lost: ", ""),  # the rest ("disarmed", "landed state ...") follows
    ("shutdown requested", "companion shutting down"),
    ("offboard re-entered after failsafe", "offboard re-entered"),
    ("offboard re-entered after hold", "offboard re-entered"),
    ("armed, in air, offboard entered", "offboard entered"),
    ("links healthy", "links healthy"),
    ("failsafe cleared", "failsafe cleared, on the ground"),
    ("on the ground after a flight", "on the ground"),
    ("airborne again", "airborne again"),
    ("implausible telemetry", "telemetry jump, waiting"),
    ("estimator reset announced", "estimator reset"),
    ("estimate stable after the estimator reset", "estimate stable, resuming"),
)
_SERVO = re.compile(r"\bservo (\d+)")
_SERVO_IN_TEXT = re.compile(r"\bservo (\d+(?:/\d+)*)")
_JOINT = re.compile(r"\bjoint (\d+)")


def severity_of(ev: EventRecord) -> int | None:
    """The MAV_SEVERITY of an event for the pilot, None if the pilot is not told.

    - into failsafe, or a new trigger while in failsafe: CRITICAL;
    - an ``error`` event (a command refused, the SITL policy giving up): ERROR;
    - into holding: WARNING when the companion decided it (tracking conditions lost, shutdown, a
      plausibility gate),
      NOTICE when the pilot did (left offboard) or the mission ended;
    - into tracking, ready, landed: INFO.

    ``info`` events (mode changes the pilot made, torque on/off, notes) stay in the log.
    QGroundControl reads every message of severity NOTICE or higher aloud.
    """
    if ev.kind == "failsafe":
        return CRITICAL
    if ev.kind == "error":
        return ERROR
    if ev.kind != "state":
        return None
    if ev.state == OpState.HOLDING:
        own = ev.reason.startswith(("tracking conditions lost", "shutdown", "implausible", "estimator reset"))
        return WARNING if own else NOTICE
    if ev.state == OpState.FAILSAFE:  # a "state" event into failsafe does not occur; be safe
        return CRITICAL
    return INFO


def _label(ev: EventRecord) -> str:
    """The short reason of an event (no numbers that change from one repeat to the next)."""
    names = ev.detail.get("triggers") or ([ev.detail["trigger"]] if "trigger" in ev.detail else [])
    if ev.kind == "failsafe" and names:
        name = names[0]
        label = TRIGGER_LABELS.get(name, name.replace("_", " "))
        m = _SERVO.search(ev.reason) if name.startswith("servo") else None
        if m:
            label = label.replace("servo", f"servo {m.group(1)}", 1)
        m = _JOINT.search(ev.reason) if name == "joint_limit" else None
        if m:
            label = f"joint {m.group(1)} limit"
        return label + (f" +{len(names) - 1}" if len(names) > 1 else "")
    for start, short in _REASON_LABELS:
        if ev.reason.startswith(start):
            return short or ev.reason[len(start) :]
    # anything else: the reason up to its first detail
    return re.split(r"[:(]", ev.reason, maxsplit=1)[0].strip()


def event_text(ev: EventRecord) -> tuple[int, str] | None:
    """``(severity, text)`` of the STATUSTEXT for an event (text within `TEXT_MAX`), None if none.

    The text is ``"<state>: <short reason>"``, e.g. ``"failsafe: telemetry stale"``,
    ``"holding: pilot left offboard"``, ``"tracking: offboard entered"``; errors read
    ``"error: <reason>"`` (cut to fit).
    """
    sev = severity_of(ev)
    if sev is None:
        return None
    if ev.kind == "error":  # rare and each different: the reason itself, as far as it fits
        return sev, fit(f"error: {ev.reason}")
    return sev, fit(f"{ev.state or 'companion'}: {_label(ev)}")


def fit(text: str, limit: int = TEXT_MAX) -> str:
    """``text`` cut to ``limit`` characters (ASCII only: STATUSTEXT is a char array), '~' marking a cut."""
    text = text.encode("ascii", "replace").decode("ascii")
    return text if len(text) <= limit else text[: limit - 1] + "~"


def with_count(text: str, count: int) -> str:
    """``"failsafe: telemetry stale"``, 12 -> ``"failsafe x12: telemetry stale"`` (within `TEXT_MAX`)."""
    head, sep, rest = text.partition(": ")
    merged = f"{head} x{count}{sep}{rest}" if sep else f"{text} x{count}"
    return fit(merged)


def merge_key(text: str) -> str:
    """The condition a text stands for: the text without its servo number.

    A servo failure's text names the first servo in the error (``"failsafe: servo 2 read failed"``),
    which can change from one occurrence of the same condition to the next (servo 1, then 2): both
    are one condition, merged as one (`StatusMerger`).
    """
    return _SERVO_IN_TEXT.sub("servo", text)


def _servos(text: str) -> list[str]:
    m = _SERVO_IN_TEXT.search(text)
    return m.group(1).split("/") if m else []


def _with_servos(text: str, servos: list[str]) -> str:
    """``text`` naming every servo of ``servos`` (``"servo 1/2 read failed"``)."""
    if len(servos) < 2:
        return text
    return _SERVO_IN_TEXT.sub("servo " + "/".join(sorted(servos, key=int)), text, count=1)


@dataclass
class _Pending:
    t_sent: float  # when this condition last went out [s]
    severity: int
    text: str  # the text it went out with
    repeats: int = 0  # occurrences since then, not yet sent
    servos: list[str] = field(default_factory=list)  # servo numbers its texts named


@dataclass
class StatusMerger:
    """Merge repeats of one text into one message with a count, at most one per window (pure).

    Parameters
    ----------
    window_s : float
        Repeats within this long after a text was sent are held back and counted [s].

    Each method takes the current time ``now`` [s] (any monotonic clock) and returns the messages to
    send now, as ``(severity, text)`` pairs, oldest first.
    """

    window_s: float = WINDOW_S
    _texts: dict[str, _Pending] = field(default_factory=dict)

    def offer(self, now: float, severity: int, text: str) -> list[tuple[int, str]]:
        """One occurrence of ``text``: sent at once unless the same condition (`merge_key`) went out
        within the window.

        A held-back repeat keeps the most severe severity seen; the merged message names every servo
        the condition's texts named (``"failsafe x3: servo 1/2 read failed"``).
        """
        out = self.poll(now)
        key = merge_key(text)
        p = self._texts.get(key)
        if p is None or now - p.t_sent >= self.window_s:
            self._texts[key] = _Pending(now, severity, text, servos=_servos(text))
            out.append((severity, text))
        else:
            p.repeats += 1
            p.severity = min(p.severity, severity)
            p.servos += [n for n in _servos(text) if n not in p.servos]
        return out

    def poll(self, now: float) -> list[tuple[int, str]]:
        """The merged messages whose window is over (``"<state> xN: ..."``); forgets quiet conditions."""
        out: list[tuple[int, str]] = []
        for key, p in list(self._texts.items()):
            if now - p.t_sent < self.window_s:
                continue
            if p.repeats:
                text = _with_servos(p.text, p.servos)
                out.append((p.severity, with_count(text, p.repeats)))
                self._texts[key] = _Pending(now, p.severity, text, servos=p.servos)
            else:
                del self._texts[key]
        return out

    @property
    def active(self) -> bool:
        """A text was sent within the window (`poll` may have something to send)."""
        return bool(self._texts)

    @property
    def pending(self) -> int:
        """Occurrences held back, not yet sent."""
        return sum(p.repeats for p in self._texts.values())


class GcsReporter:
    """The control loop's side: events -> merged STATUSTEXT, and the two values at `VALUE_PERIOD_S`.

    Parameters
    ----------
    send_status : callable
        ``send_status(severity, text)``: the flight link's, non-blocking.
    send_value : callable, optional
        ``send_value(name, value)``: NAMED_VALUE_FLOAT, non-blocking; None sends no values.
    window_s, value_period_s : float
        See `StatusMerger` and `VALUE_PERIOD_S` [s].

    Attributes
    ----------
    sent : int
        STATUSTEXTs handed to the link.
    """

    def __init__(
        self,
        send_status: Callable[[int, str], None],
        send_value: Callable[[str, float], None] | None = None,
        *,
        window_s: float = WINDOW_S,
        value_period_s: float = VALUE_PERIOD_S,
    ) -> None:
        self._send_status = send_status
        self._send_value = send_value
        self.merger = StatusMerger(window_s)
        self.value_period_s = float(value_period_s)
        self._next_value_t = -math.inf
        self._worst_lateness_s = 0.0
        self.sent = 0

    def on_event(self, t: float, ev: EventRecord) -> None:
        """An event of the loop at run time ``t`` [s]."""
        st = event_text(ev)
        if st is not None:
            self._out(self.merger.offer(t, *st))

    def on_cycle(self, t: float, ee_err_m: float, lateness_s: float) -> None:
        """Once a cycle: due merged messages, and the values when their period is over."""
        if self.merger.active:
            self._out(self.merger.poll(t))
        if lateness_s > self._worst_lateness_s:
            self._worst_lateness_s = lateness_s
        if self._send_value is not None and t >= self._next_value_t:
            self._next_value_t = t + self.value_period_s
            if math.isfinite(ee_err_m):  # NaN outside tracking: nothing to show
                self._send_value("ee_err", ee_err_m)
            self._send_value("lateness", self._worst_lateness_s)
            self._worst_lateness_s = 0.0

    def _out(self, msgs: list[tuple[int, str]]) -> None:
        for sev, text in msgs:
            self._send_status(sev, text)
            self.sent += 1


def reporter_for(flight) -> GcsReporter | None:
    """A `GcsReporter` on ``flight``'s ``send_status`` / ``send_named_value``; None if it has none."""
    send_status = getattr(flight, "send_status", None)
    if send_status is None:
        return None
    return GcsReporter(send_status, getattr(flight, "send_named_value", None))
