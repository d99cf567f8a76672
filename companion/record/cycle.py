"""The records of a flight log: one per control cycle, events, servo health.

Every record is a dataclass that serialises itself to JSON with orjson
(``to_json_bytes``) and is rebuilt from the decoded dict (``from_dict``). The
flight log writes a cycle as one binary protobuf message instead
(``companion.record.cycle_pb``: the same fields and names, read back as the same
dict), the other records as JSON. The JSON Schemas (draft 2020-12) next to them
are what the MCAP file carries for the JSON messages (and for the cycles of logs
written before the binary cycle), so Foxglove can plot any field (e.g.
``/companion/cycle.xi_tilde[0]``, in either encoding).

Conventions (as in the controller): ENU inertial frame, yaw-rotated body frame
for ``mu``, SI units, radians. ``t`` is seconds since the start of the run on
the control clock (monotonic), not wall time.

JSON has no NaN or infinity: orjson writes both as ``null``, and ``from_dict``
reads ``null`` back as NaN (so +-inf comes back as NaN).

Bump ``SCHEMA_VERSION`` whenever a field is renamed, removed or changes its
meaning, shape or unit; adding an optional field does not need a bump.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import orjson

from companion.links import servo_units as su
from companion.states import OpState

SCHEMA_VERSION = 1
"""Version of the record layout written into every log (channel metadata, meta message)."""

STATES: tuple[str, ...] = tuple(s.value for s in OpState)
"""The operational states (DESIGN.md, "Operational decisions"; ``companion.states.OpState``); every log
uses these names."""

PHASES = ("approach", "track", "station", "done", "")
"""Trajectory phases; ``""`` when no trajectory is running."""

EVENT_KINDS = ("state", "failsafe", "error", "info")

_JSON_OPT = orjson.OPT_SERIALIZE_NUMPY


def _numpy_default(obj: Any) -> Any:
    """orjson fallback: non-contiguous arrays and numpy scalars orjson refuses."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot serialise {type(obj).__name__} in a flight-log record")


def _lenient_default(obj: Any) -> Any:
    """orjson fallback for free-form dicts (config, event detail): anything else as str."""
    try:
        return _numpy_default(obj)
    except TypeError:
        if isinstance(obj, (set, frozenset)):
            return sorted(obj, key=str)
        return str(obj)


def dumps(obj: Any, *, lenient: bool = False) -> bytes:
    """Serialise ``obj`` (dataclass, dict, numpy arrays) to JSON bytes with orjson."""
    return orjson.dumps(obj, default=_lenient_default if lenient else _numpy_default, option=_JSON_OPT)


def _f(x: Any) -> float:
    """JSON number or null -> float (null -> NaN)."""
    return float("nan") if x is None else float(x)


def _arr(x: Any) -> np.ndarray:
    """JSON (nested) list -> float ndarray (null -> NaN)."""
    return np.asarray(x, dtype=float)


def _opt_arr(x: Any) -> np.ndarray | None:
    return None if x is None else _arr(x)


@dataclass(slots=True)
class CycleRecord:
    """What one control cycle saw, computed and sent.

    Attributes
    ----------
    cycle : int
        Cycle counter since the start of the run.
    t : float
        Time of the cycle [s] since the start of the run (control clock).
    state : str
        Operational state, one of `STATES`.
    phase : str
        Trajectory phase, one of `PHASES` (``""`` if none).
    xi_d, xi_d_dot : ndarray, shape (3,)
        Desired end-effector position [m] and velocity [m/s], ENU.
    xi : ndarray, shape (3,)
        End-effector position [m], ENU, from yaw-only forward kinematics.
    xi_tilde : ndarray, shape (3,)
        Position error ``xi_d - xi`` [m].
    q : ndarray, shape (7,)
        ``[x, y, z, psi, q1, q2, q3]`` [m, rad].
    mu : ndarray, shape (7,)
        Measured ``[u_l, u_m, u_n, omega, dq1, dq2, dq3]`` [m/s, rad/s],
        yaw-rotated body frame (forward, left, up).
    mu_c : ndarray, shape (7,)
        Kinematic controller output (eq. 11-12), same layout and units.
    mu_ref : ndarray, shape (7,)
        Saturated velocity reference sent to the low-level loops.
    diag : dict of str -> ndarray
        Controller diagnostics, e.g. ``s``, ``s_dot`` (7,), ``gad`` (7, 25).
    xi_true : ndarray, shape (3,), optional
        The simulator's true end-effector position [m]; None on the airframe.
    xi_tilt : ndarray, shape (3,), optional
        End-effector position [m] with roll and pitch from the attitude.
    lateness_s : float
        How late the cycle started after its deadline [s].
    compute_s : float
        Time spent in reference + control [s].
    io_s : float
        Time spent reading and writing the links [s].
    telemetry_age_s : float
        Age of the vehicle telemetry used in this cycle [s].
    """

    cycle: int
    t: float
    state: str
    phase: str
    xi_d: np.ndarray
    xi_d_dot: np.ndarray
    xi: np.ndarray
    xi_tilde: np.ndarray
    q: np.ndarray
    mu: np.ndarray
    mu_c: np.ndarray
    mu_ref: np.ndarray
    diag: dict[str, np.ndarray] = field(default_factory=dict)
    xi_true: np.ndarray | None = None
    xi_tilt: np.ndarray | None = None
    lateness_s: float = 0.0
    compute_s: float = 0.0
    io_s: float = 0.0
    telemetry_age_s: float = 0.0

    def to_json_bytes(self, *, diag: bool = True) -> bytes:
        """The record as compact JSON (UTF-8 bytes), ~10 us with a (7, 25) diag.

        ``diag=False``: without the ``diag`` key (the flight log writes the diagnostics as binary
        on their own channel, ``companion.record.diag``), ~2 us.
        """
        if diag:
            return orjson.dumps(self, default=_numpy_default, option=_JSON_OPT)
        return orjson.dumps(
            dict(zip(_FLAT_FIELDS, _flat_values(self), strict=True)), default=_numpy_default, option=_JSON_OPT
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CycleRecord:
        """Rebuild a record from its decoded JSON dict (lists -> float ndarrays)."""
        return cls(
            cycle=int(d["cycle"]),
            t=_f(d["t"]),
            state=d["state"],
            phase=d.get("phase", ""),
            xi_d=_arr(d["xi_d"]),
            xi_d_dot=_arr(d["xi_d_dot"]),
            xi=_arr(d["xi"]),
            xi_tilde=_arr(d["xi_tilde"]),
            q=_arr(d["q"]),
            mu=_arr(d["mu"]),
            mu_c=_arr(d["mu_c"]),
            mu_ref=_arr(d["mu_ref"]),
            diag={k: _arr(v) for k, v in (d.get("diag") or {}).items()},
            xi_true=_opt_arr(d.get("xi_true")),
            xi_tilt=_opt_arr(d.get("xi_tilt")),
            lateness_s=_f(d.get("lateness_s", 0.0)),
            compute_s=_f(d.get("compute_s", 0.0)),
            io_s=_f(d.get("io_s", 0.0)),
            telemetry_age_s=_f(d.get("telemetry_age_s", 0.0)),
        )

    def validate(self) -> None:
        """Raise ValueError if the state, phase or an array shape is wrong (not for the hot path)."""
        if self.state not in STATES:
            raise ValueError(f"cycle {self.cycle}: state {self.state!r} is not one of {STATES}")
        if self.phase not in PHASES:
            raise ValueError(f"cycle {self.cycle}: phase {self.phase!r} is not one of {PHASES}")
        shapes = {name: 3 for name in ("xi_d", "xi_d_dot", "xi", "xi_tilde")}
        shapes |= {name: 7 for name in ("q", "mu", "mu_c", "mu_ref")}
        for name, n in shapes.items():
            _check_shape(self, name, (n,))
        for name in ("xi_true", "xi_tilt"):
            if getattr(self, name) is not None:
                _check_shape(self, name, (3,))


@dataclass(slots=True)
class CycleBlock:
    """Consecutive cycles as arrays, one row per cycle: the `CycleRecord` fields of each, stacked.

    What ``FlightLogWriter.write_cycles`` logs in one call (the lockstep loop's blocks of cycles, run in one
    compiled call): the same messages as `CycleRecord` ``record(i)`` written one by one.

    Attributes
    ----------
    cycle : ndarray, shape (m,), int
    t : ndarray, shape (m,)
        [s] since the start of the run (control clock).
    state, phase : str or sequence of m str
        One for every row, or one per row.
    xi_d, xi_d_dot, xi, xi_tilde : ndarray, shape (m, 3)
        [m], [m/s], ENU (`CycleRecord`).
    q, mu, mu_c, mu_ref : ndarray, shape (m, 7)
        [m, rad], [m/s, rad/s].
    diag : dict of str -> ndarray, shape (m, ...)
        Each diagnostic of each row, e.g. ``gad`` (m, 7, 25).
    xi_true, xi_tilt : ndarray, shape (m, 3), optional
        None: absent in every row.
    lateness_s, compute_s, io_s, telemetry_age_s : float or ndarray, shape (m,)
        [s]; a float: the same in every row.
    """

    cycle: np.ndarray
    t: np.ndarray
    state: Any
    phase: Any
    xi_d: np.ndarray
    xi_d_dot: np.ndarray
    xi: np.ndarray
    xi_tilde: np.ndarray
    q: np.ndarray
    mu: np.ndarray
    mu_c: np.ndarray
    mu_ref: np.ndarray
    diag: dict[str, np.ndarray] = field(default_factory=dict)
    xi_true: np.ndarray | None = None
    xi_tilt: np.ndarray | None = None
    lateness_s: Any = 0.0
    compute_s: Any = 0.0
    io_s: Any = 0.0
    telemetry_age_s: Any = 0.0

    def __len__(self) -> int:
        return len(self.cycle)

    def label(self, name: str, i: int) -> str:
        """``state`` or ``phase`` (``name``) of row ``i``."""
        value = getattr(self, name)
        return value if isinstance(value, str) else str(value[i])

    def scalar(self, name: str, i: int) -> float:
        """A timing scalar (``lateness_s`` ...) of row ``i``."""
        value = getattr(self, name)
        return float(value) if np.ndim(value) == 0 else float(value[i])

    def record(self, i: int) -> CycleRecord:
        """Row ``i`` as a `CycleRecord` (views of the block's arrays)."""
        return CycleRecord(
            cycle=int(self.cycle[i]),
            t=float(self.t[i]),
            state=self.label("state", i),
            phase=self.label("phase", i),
            xi_d=self.xi_d[i],
            xi_d_dot=self.xi_d_dot[i],
            xi=self.xi[i],
            xi_tilde=self.xi_tilde[i],
            q=self.q[i],
            mu=self.mu[i],
            mu_c=self.mu_c[i],
            mu_ref=self.mu_ref[i],
            diag={k: v[i] for k, v in self.diag.items()},
            xi_true=None if self.xi_true is None else self.xi_true[i],
            xi_tilt=None if self.xi_tilt is None else self.xi_tilt[i],
            lateness_s=self.scalar("lateness_s", i),
            compute_s=self.scalar("compute_s", i),
            io_s=self.scalar("io_s", i),
            telemetry_age_s=self.scalar("telemetry_age_s", i),
        )


_FLAT_FIELDS = tuple(name for name in CycleRecord.__dataclass_fields__ if name != "diag")
_flat_values = operator.attrgetter(*_FLAT_FIELDS)


def _check_shape(rec: CycleRecord, name: str, shape: tuple[int, ...]) -> None:
    got = np.shape(getattr(rec, name))
    if got != shape:
        raise ValueError(f"cycle {rec.cycle}: {name} has shape {got}, expected {shape}")


@dataclass(slots=True)
class EventRecord:
    """Something that happened: a state change, a failsafe, an error, a note.

    Attributes
    ----------
    t : float
        Time [s] since the start of the run (control clock).
    kind : str
        One of `EVENT_KINDS`: ``"state"``, ``"failsafe"``, ``"error"``, ``"info"``.
    state : str
        Operational state after the event, one of `STATES` (or ``""``).
    reason : str
        One line for a human, e.g. ``"telemetry stale for 0.31 s"``.
    detail : dict
        Free-form JSON-able details (numbers, strings, small arrays).
    """

    t: float
    kind: str
    state: str
    reason: str
    detail: dict[str, Any] = field(default_factory=dict)

    def to_json_bytes(self) -> bytes:
        """The event as compact JSON; unknown objects in ``detail`` become strings."""
        return dumps(self, lenient=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EventRecord:
        """Rebuild an event from its decoded JSON dict (``detail`` stays plain JSON)."""
        return cls(
            t=_f(d["t"]),
            kind=d["kind"],
            state=d.get("state", ""),
            reason=d.get("reason", ""),
            detail=dict(d.get("detail") or {}),
        )


@dataclass(slots=True)
class ServoHealth:
    """A low-rate health sample of the arm's servos, one entry per servo.

    Attributes
    ----------
    t : float
        Time [s] since the start of the run (control clock).
    ids : ndarray of int, shape (n,)
        Dynamixel ids, in the order of the other arrays.
    temperature_c : ndarray, shape (n,)
        Present Temperature [deg C].
    voltage_v : ndarray, shape (n,)
        Present Input Voltage [V].
    current_a : ndarray, shape (n,)
        Present Current (address 126 of the XM430) [A], the servo's own sign (positive counter-clockwise). Logs
        before it was named so carry ``load_pct`` (the register x 0.1): `from_dict` converts it.
    hardware_error : ndarray of int, shape (n,)
        Hardware Error Status bits (address 70); 0 when healthy.
    """

    t: float
    ids: np.ndarray
    temperature_c: np.ndarray
    voltage_v: np.ndarray
    current_a: np.ndarray
    hardware_error: np.ndarray

    def to_json_bytes(self) -> bytes:
        """The sample as compact JSON."""
        return orjson.dumps(self, default=_numpy_default, option=_JSON_OPT)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ServoHealth:
        """Rebuild a sample from its decoded JSON dict (an old log's ``load_pct`` becomes ``current_a``)."""
        return cls(
            t=_f(d["t"]),
            ids=np.asarray(d["ids"], dtype=int),
            temperature_c=_arr(d["temperature_c"]),
            voltage_v=_arr(d["voltage_v"]),
            current_a=_arr(d["current_a"]) if "current_a" in d else su.legacy_load_pct_to_amps(_arr(d["load_pct"])),
            hardware_error=np.asarray(d["hardware_error"], dtype=int),
        )


# --------------------------------------------------------------------------- JSON Schemas

_DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _num(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _vec(n: int, description: str, *, optional: bool = False) -> dict[str, Any]:
    return {
        "type": ["array", "null"] if optional else "array",
        "items": {"type": ["number", "null"]},
        "minItems": n,
        "maxItems": n,
        "description": description,
    }


def _schema(title: str, description: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": _DRAFT,
        "$id": f"urn:aerial-companion:record:{title}:v{SCHEMA_VERSION}",
        "title": title,
        "description": f"{description} (aerial-companion record schema version {SCHEMA_VERSION})",
        "x-schema-version": SCHEMA_VERSION,
        "type": "object",
        "properties": properties,
        "required": required,
    }


_MU = "[u_l, u_m, u_n, omega, dq1, dq2, dq3] in m/s and rad/s, yaw-rotated body frame (forward, left, up)"

CYCLE_JSON_SCHEMA: dict[str, Any] = _schema(
    "companion.Cycle",
    "One control cycle. ENU inertial frame, SI units, radians; t in s since the start of the run",
    {
        "cycle": {"type": "integer", "description": "cycle counter"},
        "t": _num("time since the start of the run [s], control clock"),
        "state": {"type": "string", "enum": list(STATES), "description": "operational state"},
        "phase": {"type": "string", "enum": list(PHASES), "description": "trajectory phase"},
        "xi_d": _vec(3, "desired end-effector position [m], ENU"),
        "xi_d_dot": _vec(3, "desired end-effector velocity [m/s], ENU"),
        "xi": _vec(3, "end-effector position [m], ENU, yaw-only kinematics"),
        "xi_tilde": _vec(3, "position error xi_d - xi [m]"),
        "q": _vec(7, "[x, y, z, psi, q1, q2, q3] in m and rad, ENU"),
        "mu": _vec(7, "measured " + _MU),
        "mu_c": _vec(7, "kinematic controller output " + _MU),
        "mu_ref": _vec(7, "saturated velocity reference " + _MU),
        "diag": {
            "type": "object",
            "description": "controller diagnostics, e.g. s, s_dot (7,), gad (7, 25); since the binary "
            "/companion/diag channel (companion.Diagnostics, protobuf) only in logs written before it",
            "additionalProperties": {"type": ["number", "array", "null"]},
        },
        "xi_true": _vec(3, "simulator's true end-effector position [m], null on the airframe", optional=True),
        "xi_tilt": _vec(3, "end-effector position with roll/pitch from the attitude [m]", optional=True),
        "lateness_s": _num("start lateness of the cycle [s]"),
        "compute_s": _num("reference + control time [s]"),
        "io_s": _num("link read/write time [s]"),
        "telemetry_age_s": _num("age of the vehicle telemetry [s]"),
    },
    ["cycle", "t", "state", "phase", "xi_d", "xi_d_dot", "xi", "xi_tilde", "q", "mu", "mu_c", "mu_ref"],
)

EVENT_JSON_SCHEMA: dict[str, Any] = _schema(
    "companion.Event",
    "A state change, failsafe, error or note; t in s since the start of the run",
    {
        "t": _num("time since the start of the run [s], control clock"),
        "kind": {"type": "string", "enum": list(EVENT_KINDS)},
        "state": {"type": "string", "description": "operational state after the event"},
        "reason": {"type": "string", "description": "one line for a human"},
        "detail": {"type": "object", "description": "free-form details"},
    },
    ["t", "kind", "state", "reason"],
)


def _per_servo(description: str, item_type: str = "number") -> dict[str, Any]:
    return {"type": "array", "items": {"type": [item_type, "null"]}, "description": description}


SERVO_HEALTH_JSON_SCHEMA: dict[str, Any] = _schema(
    "companion.ServoHealth",
    "Health of the arm's Dynamixel servos, one array entry per servo",
    {
        "t": _num("time since the start of the run [s], control clock"),
        "ids": _per_servo("Dynamixel ids", "integer"),
        "temperature_c": _per_servo("present temperature [deg C]"),
        "voltage_v": _per_servo("present input voltage [V]"),
        "current_a": _per_servo("present current (address 126) [A], positive counter-clockwise"),
        "hardware_error": _per_servo("Hardware Error Status bits (address 70)", "integer"),
    },
    ["t", "ids", "temperature_c", "voltage_v", "current_a", "hardware_error"],
)

CONFIG_JSON_SCHEMA: dict[str, Any] = _schema(
    "companion.Config", "The configuration the run used, as a nested dict", {}, []
)

META_JSON_SCHEMA: dict[str, Any] = _schema(
    "companion.Meta",
    "Who wrote the log and when: software and schema version, start wall time, flight-controller time sync",
    {
        "software_version": {"type": "string"},
        "schema_version": {"type": "integer"},
        "start_time_ns": {"type": "integer", "description": "wall time of t = 0 [ns since the Unix epoch]"},
        "start_time_utc": {"type": "string", "description": "the same as ISO 8601"},
    },
    ["software_version", "schema_version", "start_time_ns"],
)
