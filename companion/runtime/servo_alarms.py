"""Servo-health alarms as conditions with a life: raised once when they appear, cleared once when they end.

Two sources report the arm's health (pure, no I/O: the loop feeds them):

- every successful read (`ServoAlarms.on_read`) carries the Hardware Error Status bits of a servo
  whose status packet has the alert bit set (``ArmSample.hardware_error``);
- the low-rate health read (`ServoAlarms.on_health`, ``arm.health_rate_hz``) gives temperature,
  input voltage and the same Hardware Error Status bits.

An alarm is one *condition*: ``(servo id, kind)`` with kind ``"hardware_error"``, ``"temperature"``
or ``"voltage"``. Its text may change while it lasts (85 C, then 86 C; bits 0x04, then 0x24) without
being a new alarm. A condition is raised (one event) the first time a source reports it, and cleared
(one event) only when it has truly ended:

- a hardware error (it clears only on a servo reboot) when the newest successful read *and* the
  newest health read both show no bits for that servo. Before, a persistent hardware error seen by
  the reads every cycle was "cleared" by the next health read and raised again by the next cycle's
  read, and the "cleared" event said so every health period;
- a temperature when a health read finds it `TEMPERATURE_HYSTERESIS_C` below the limit, a voltage
  when it is back `VOLTAGE_HYSTERESIS_V` inside the window: a value sitting on a limit does not
  raise and clear an alarm at every health read. The alarm (and so the ``servo_health`` trigger)
  stays active meanwhile.

`ServoAlarms.reason` is what the ``servo_health`` failsafe trigger reads (``""`` when no condition is
active): the text of every active condition, hardware errors first, each kind by servo id.
The events wait in `ServoAlarms.events` until the loop takes them (`ServoAlarms.drain`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.runtime import safety

TEMPERATURE_HYSTERESIS_C = 2.0
"""A temperature alarm clears only this far below ``arm.max_temperature_c`` [deg C]."""
VOLTAGE_HYSTERESIS_V = 0.2
"""A voltage alarm clears only this far inside ``arm.min_voltage_v .. arm.max_voltage_v`` [V]."""

KINDS = ("hardware_error", "temperature", "voltage")
"""Condition kinds, in the order their texts appear in `ServoAlarms.reason`."""


@dataclass(slots=True)
class ServoAlarms:
    """The active servo-health conditions and the events of their changes (see the module docstring).

    Attributes
    ----------
    active : dict
        ``(servo id, kind) -> text`` of every active condition (the newest text).
    read_bits : dict
        ``servo id -> Hardware Error Status bits`` of the newest successful read, non-zero entries only.
    health_bits : dict
        The same from the newest health read.
    events : list of tuple
        ``(kind, reason, detail)`` of the events not yet taken by `drain` (kind ``"info"``).
    reason : str
        The active conditions' texts joined by ``"; "`` (``""`` if none): the ``servo_health`` trigger's.
    """

    active: dict[tuple[int, str], str] = field(default_factory=dict)
    read_bits: dict[int, int] = field(default_factory=dict)
    health_bits: dict[int, int] = field(default_factory=dict)
    events: list[tuple[str, str, dict]] = field(default_factory=list)
    reason: str = ""
    _order: dict[int, int] = field(default_factory=dict)

    def on_read(self, ids, hardware_error) -> str:
        """A successful read's Hardware Error Status bits (``ArmSample.hardware_error``); returns `reason`.

        Parameters
        ----------
        ids : sequence of int
            Servo ids, in the order of ``hardware_error``.
        hardware_error : sequence of int
            Bits per servo (0 = none).
        """
        bits = {sid: int(b) for sid, b in zip(ids, hardware_error, strict=True) if b}
        if bits == self.read_bits:  # every cycle while a hardware error persists: nothing changes
            return self.reason
        self._ids(ids)
        self.read_bits = bits
        self._hardware(ids)
        return self._update_reason()

    def on_health(self, limits: safety.SafetyLimits, ids, temperature_c, voltage_v, hardware_error) -> str:
        """One health sample; returns `reason`.

        Parameters
        ----------
        limits : safety.SafetyLimits
            ``max_temperature_c``, ``min_voltage_v``, ``max_voltage_v``.
        ids : sequence of int
        temperature_c, voltage_v : sequence of float
            [deg C], [V].
        hardware_error : sequence of int
            Hardware Error Status bits (0 = none).
        """
        self._ids(ids)
        self.health_bits = {sid: int(b) for sid, b in zip(ids, hardware_error, strict=True) if b}
        self._hardware(ids)
        for sid, temp, volt in zip(ids, temperature_c, voltage_v, strict=True):
            key = (sid, "temperature")
            hot = not temp <= limits.max_temperature_c  # NaN-safe: NaN is an alarm
            cool = temp <= limits.max_temperature_c - TEMPERATURE_HYSTERESIS_C
            if hot:
                self._set(key, f"servo {sid}: temperature {temp:.0f} C above {limits.max_temperature_c:g} C")
            elif cool:
                self._set(key, "")
            key = (sid, "voltage")
            bad = not limits.min_voltage_v <= volt <= limits.max_voltage_v
            good = limits.min_voltage_v + VOLTAGE_HYSTERESIS_V <= volt <= limits.max_voltage_v - VOLTAGE_HYSTERESIS_V
            if bad:
                lo, hi = limits.min_voltage_v, limits.max_voltage_v
                self._set(key, f"servo {sid}: input voltage {volt:.1f} V outside {lo:g}..{hi:g} V")
            elif good:
                self._set(key, "")
            # in between (inside the hysteresis): an active alarm keeps its last text, none is raised
        return self._update_reason()

    def drain(self) -> list[tuple[str, str, dict]]:
        """The events since the last call, oldest first (and forget them)."""
        out, self.events = self.events, []
        return out

    # ------------------------------------------------------------------ internals

    def _ids(self, ids) -> None:
        if len(self._order) != len(ids):
            self._order = {sid: k for k, sid in enumerate(ids)}

    def _hardware(self, ids) -> None:
        for sid in ids:
            bits = self.read_bits.get(sid) or self.health_bits.get(sid, 0)
            self._set((sid, "hardware_error"), safety.hardware_error_alarm((sid,), (bits,)) if bits else "")

    def _set(self, key: tuple[int, str], text: str) -> None:
        """Condition ``key`` now has ``text`` ("" = not active): an event when it appears or ends."""
        was = self.active.get(key)
        sid, kind = key
        if text and was is None:
            self.events.append(("info", f"servo health alarm: {text}", {"servo": sid, "alarm": kind}))
        elif not text and was is not None:
            self.events.append(("info", f"servo health alarm cleared: {was}", {"servo": sid, "alarm": kind}))
        if text:
            self.active[key] = text
        elif was is not None:
            del self.active[key]

    def _update_reason(self) -> str:
        order = self._order
        keys = sorted(self.active, key=lambda k: (KINDS.index(k[1]), order.get(k[0], k[0])))
        self.reason = "; ".join(self.active[k] for k in keys)
        return self.reason
