"""The configuration file: one TOML file validated into frozen, typed dataclasses.

One dataclass per TOML table (``[flight_controller]``, ``[arm]``, ``[control]``,
``[limits]``, ``[trajectory]``, ``[geofence]``, ``[timeouts]``, ``[log]``, ``[status]``,
``[arming]``, ``[model]``), aggregated in ``Config``. Every table may be left
out except ``[flight_controller]``, whose ``url`` has no safe default. The
annotated examples are package data: ``example_path("airframe")`` and
``example_path("sitl")``.

A bad file is refused before anything starts (DESIGN.md, "Safety rules"):
``load_config`` raises ``ConfigError`` whose message is one line,
``"<file>: <key path>: <what is wrong and what is allowed>"``, e.g.
``sitl.toml: control.rate_hz: must be between 10 and 500, got 1000``; the CLI
prints it to stderr and exits with ``ConfigError.exit_code`` (2).

Units and frames are those of the rest of ``companion``: SI, radians, ENU
relative to the take-off point (x east, y north, z up). Relative paths are
relative to the working directory. Integers are accepted where a number is
expected; booleans are never numbers.
"""

from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import COMPENSATORS, PRESETS, Controller, VelocityLimits, gains_for, make_controller
from companion.model import ModelParams, VelocityRefModel
from companion.states import ExitCode
from companion.trajectory import Mission, make_mission

EXAMPLES = ("airframe", "sitl")
"""Names of the example configs shipped in ``companion/configs/``."""

URL_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp", "serial")
"""MAVSDK connection-URL schemes accepted for ``flight_controller.url``."""

BAUD_RATES = (57600, 115200, 1000000, 2000000, 3000000, 4000000)
"""Dynamixel X-series bus rates accepted for ``arm.baud`` [baud]."""

ARMING_POLICIES = ("pilot", "sitl")
"""``arming.policy`` values (see ``ArmingConfig``)."""

TWO_PI = 2.0 * math.pi

# Bits on the arm bus per control cycle: GroupSyncWrite of Goal Velocity (29 bytes) + GroupSyncRead
# request (17) + three status packets of position and velocity (3 x 19), 10 bits a byte, rounded up.
_BUS_BITS_PER_CYCLE = 1100


class ConfigError(ValueError):
    """A config file that must not be flown: one line naming the file, the key and the fix.

    Attributes
    ----------
    source : str
        The file (as given) or ``"<dict>"``.
    key : str
        Dotted key path (``"arm.ids"``, ``"control.gains.k_d[2]"``); "" for file-level problems.
    problem : str
        What is wrong and what is allowed.
    exit_code : int
        2: the process exit code the CLI uses.
    """

    exit_code = ExitCode.CONFIG

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source, self.key, self.problem = source, key, problem
        text = f"{source}: {key}: {problem}" if key else f"{source}: {problem}"
        super().__init__(" ".join(text.split("\n")))


# --------------------------------------------------------------------------- the tables


@dataclass(frozen=True)
class FlightControllerConfig:
    """``[flight_controller]``: the MAVSDK link to PX4.

    Attributes
    ----------
    url : str
        MAVSDK connection URL, required (no safe default): ``"udpin://0.0.0.0:14540"`` (SITL, the
        onboard port), ``"serial:///dev/ttyAMA0:921600"`` (a UART, with its baud rate). Scheme one
        of ``URL_SCHEMES``; UDP/TCP need an explicit host (``udpin://:14540`` is refused by MAVSDK).
    connect_retry_s : float
        Pause between attempts to find the autopilot [s], > 0 (retried for ever, state ``standby``).
    telemetry_rate_hz : float
        Rate requested for local position/velocity [Hz], 1..250 (PX4 sends ~30 otherwise).
    command_timeout_s : float
        Time to wait for a COMMAND_ACK (arm, take-off, mode changes) [s], > 0.
    setpoint_send : str
        ``"thread"`` (default): the control thread hands each setpoint to a sender thread, so a
        link that blocks (a serial TX buffer full) never holds the loop. ``"inline"``: the control
        thread sends it itself, ~0.3 ms sooner on UDP (bench/bench_fullstack.py: send -> arrival
        p50 0.27 vs 0.54 ms, p99 0.60 vs 1.16 ms); for UDP links (SITL, Ethernet) only.
    """

    url: str
    connect_retry_s: float = 2.0
    telemetry_rate_hz: float = 50.0
    command_timeout_s: float = 3.0
    setpoint_send: str = "thread"


@dataclass(frozen=True)
class ArmConfig:
    """``[arm]``: the Dynamixel Protocol 2.0 bus and the three joints.

    Joint convention: ``servo_angle = offset + direction * q``, where ``servo_angle`` is Present
    Position x 2 pi / 4096 [rad] (0 at tick 0, the servo's centre tick 2048 is pi) and ``q`` the
    joint angle of the model [rad] (q1 about the body vertical, counter-clockwise seen from above;
    q2, q3 pitch in the arm plane, positive raises the tip). Vectors are ordered joint 1, 2, 3.

    Attributes
    ----------
    port : str
        Serial device of the bus adapter. "" only with ``arming.policy = "sitl"``: the SITL
        runner fills in its pseudo-terminal.
    baud : int
        Bus rate [baud], one of ``BAUD_RATES`` (the factory 57600 cannot carry 100 Hz).
    ids : tuple of int, shape (3,)
        Servo IDs of joints 1, 2, 3: distinct, 0..252.
    offsets_rad : tuple of float, shape (3,)
        Servo angle at joint zero [rad], within +-2 pi.
    directions : tuple of int, shape (3,)
        +1 or -1 each: sign of the servo angle for a positive joint angle.
    joint_min_rad, joint_max_rad : tuple of float, shape (3,)
        Software joint limits [rad], min < max, within +-2 pi. Position limits (addr. 48/52) are
        ignored in velocity mode: leaving these is a failsafe.
    stow_rad : tuple of float, shape (3,)
        Joint angles for take-off and landing [rad], within the limits.
    q_d_rad : tuple of float, shape (3,)
        Desired joint configuration of the null-space task (paper eq. 12) [rad], within the limits.
    bus_watchdog_ms : int
        Bus Watchdog (addr. 98) [ms], multiple of 20 in 20..2540: the servos stop by themselves
        after this long without a packet. Must exceed the longest pause the process can have
        (a full garbage collection took 73 ms on an x86 machine).
    latency_timer_ms : float
        dynamixel-sdk's ``port_handler.LATENCY_TIMER`` [ms], 0..16 (SDK default 16; a silent
        servo costs ~2 x this + 2 ms). Only helps if the FTDI latency_timer is 1 ms too.
    health_rate_hz : float
        Rate of the servo health reads (temperature, voltage, load, hardware error) [Hz], 0.1..10.
    max_temperature_c : float
        Servo temperature above which the health alarm fires [deg C], 20..100.
    min_voltage_v, max_voltage_v : float
        Input-voltage window of the health alarm [V], 5..30, min < max.
    """

    port: str = "/dev/dynamixel"
    baud: int = 1000000
    ids: tuple[int, int, int] = (1, 2, 3)
    offsets_rad: tuple[float, float, float] = (math.pi, math.pi, math.pi)
    directions: tuple[int, int, int] = (1, 1, 1)
    joint_min_rad: tuple[float, float, float] = (-math.pi, -math.pi / 2, -2.6)
    joint_max_rad: tuple[float, float, float] = (math.pi, math.pi / 2, 2.6)
    stow_rad: tuple[float, float, float] = (0.0, 1.4, -2.3)
    q_d_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bus_watchdog_ms: int = 200
    latency_timer_ms: float = 1.0
    health_rate_hz: float = 2.0
    max_temperature_c: float = 70.0
    min_voltage_v: float = 10.5
    max_voltage_v: float = 16.0


@dataclass(frozen=True)
class ControlConfig:
    """``[control]``: the loop rate and the controller.

    Attributes
    ----------
    rate_hz : float
        Control rate [Hz], 10..500.
    compensator : str
        One of ``companion.control.COMPENSATORS``.
    preset : str
        Gain preset, one of ``companion.control.PRESETS`` (``"default"``, ``"paper"``).
    gains : dict of str -> float, str or tuple of 7 floats
        ``[control.gains]``: overrides of the compensator's preset gains (field names of its
        gains dataclass, e.g. ``k_d``); vectors over the 7 channels of mu. Do not mutate.
    kinematic : dict of str -> tuple of 3 floats
        ``[control.kinematic]``: overrides of ``W`` [1/s] and ``K`` [rad/s] of eq. 11-12
        (q_d comes from ``arm.q_d_rad``). Do not mutate.
    """

    rate_hz: float = 100.0
    compensator: str = "lsmc"
    preset: str = "default"
    gains: dict[str, Any] = field(default_factory=dict)
    kinematic: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LimitsConfig:
    """``[limits]``: saturation of the velocity reference mu (yaw-rotated body frame).

    Attributes
    ----------
    horizontal_mps : float
        Norm of the horizontal velocity (u_l, u_m) [m/s], 0 < x <= 20.
    vertical_mps : float
        |u_n| [m/s], 0 < x <= 10.
    yaw_rate_rad_s : float
        |omega| [rad/s], 0 < x <= 2 pi.
    joints_rad_s : tuple of float, shape (3,)
        |dq1|, |dq2|, |dq3| [rad/s], 0 < x <= 10 each.
    """

    horizontal_mps: float = 2.0
    vertical_mps: float = 1.0
    yaw_rate_rad_s: float = 1.0
    joints_rad_s: tuple[float, float, float] = (2.0, 2.0, 2.0)

    def velocity_limits(self) -> VelocityLimits:
        """The same limits as ``companion.control.VelocityLimits``."""
        return VelocityLimits(self.horizontal_mps, self.vertical_mps, self.yaw_rate_rad_s, self.joints_rad_s)


_DEFAULT_MISSION = {"trajectory": {"kind": "lemniscate"}}


@dataclass(frozen=True)
class TrajectoryConfig:
    """``[trajectory]``: the mission, as accepted by ``companion.trajectory.make_mission``.

    Keys of the table: ``approach`` (bool), ``approach_speed`` [m/s], ``station_time`` [s] and the
    sub-table ``[trajectory.trajectory]`` with ``kind`` (lemniscate, helix, station) and the
    class's fields (ENU, relative to the take-off point). Default: the paper's lemniscate at 1x,
    origin 2 m above the take-off point, with the approach segment and 10 s of station keeping.

    Attributes
    ----------
    table : dict
        The validated table (a copy of the file's). Do not mutate; use ``mission()``.
    """

    table: dict[str, Any] = field(default_factory=lambda: copy.deepcopy(_DEFAULT_MISSION))

    def mission(self) -> Mission:
        """A new ``Mission`` (missions are stateful: one per flight or re-entry)."""
        return make_mission(copy.deepcopy(self.table), "trajectory")


@dataclass(frozen=True)
class GeofenceConfig:
    """``[geofence]``: an axis-aligned box relative to the take-off point, ENU.

    Attributes
    ----------
    min_m, max_m : tuple of float, shape (3,)
        Lower and upper corners (x east, y north, z up) [m], min < max on every axis.
    """

    min_m: tuple[float, float, float] = (-10.0, -10.0, 0.5)
    max_m: tuple[float, float, float] = (10.0, 10.0, 8.0)

    def contains(self, p) -> bool:
        """Whether the point ``p`` (shape (3,), ENU [m]) is inside the box (edges included; NaN is not)."""
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= self.min_m) and np.all(p <= self.max_m))


@dataclass(frozen=True)
class TimeoutsConfig:
    """``[timeouts]``: failsafe triggers.

    Attributes
    ----------
    telemetry_max_age_s : float
        Vehicle telemetry older than this -> failsafe [s], 0 < x <= 5, at least two periods of
        ``flight_controller.telemetry_rate_hz``.
    servo_read_failures : int
        Consecutive failed arm reads -> failsafe, 1..100.
    loop_stall_s : float
        A cycle starting later than this -> hold [s], 0 < x <= 1.
    link_lost_s : float
        No telemetry at all for this long -> link lost [s], 0 < x <= 10, >= telemetry_max_age_s.
    """

    telemetry_max_age_s: float = 0.2
    servo_read_failures: int = 2
    loop_stall_s: float = 0.05
    link_lost_s: float = 1.0


@dataclass(frozen=True)
class LogConfig:
    """``[log]``: the MCAP flight log.

    Attributes
    ----------
    dir : str
        Directory of the log files, not empty.
    queue_size : int
        Records buffered between the loop and the writer, 16..1000000.
    flush_interval_s : float
        MCAP flush period [s], 0 < x <= 10 (a crash loses at most this much).
    """

    dir: str = "/var/log/aerial-companion"
    queue_size: int = 4096
    flush_interval_s: float = 1.0


@dataclass(frozen=True)
class ArmingConfig:
    """``[arming]``: who arms and takes off.

    Attributes
    ----------
    policy : str
        ``"pilot"`` (the airframe default): the pilot arms, takes off and switches to offboard;
        the companion only streams. ``"sitl"``: the companion runs arm -> take off -> offboard
        once per process, only when it starts disarmed on the ground.
    takeoff_alt_m : float
        Take-off altitude above the take-off point [m], 0 < x <= 100; used by ``sitl`` and must be
        inside the geofence there.
    land_at_end : bool
        Land when the mission has ended. Default false for ``pilot``, true for ``sitl``.
    """

    policy: str = "pilot"
    takeoff_alt_m: float = 2.0
    land_at_end: bool = False


@dataclass(frozen=True)
class ModelConfig:
    """``[model]``: the controllers' nominal model.

    Attributes
    ----------
    base_parameter_table : str
        Path (relative to the working directory) of a base-parameter table written by
        ``companion identify``; the inverse-dynamics, SMC and LSMC compensators then use it
        instead of the model of the physical defaults of ``companion.model.ModelParams``.
        Checked when the config is read. "" = the physical defaults.
    """

    base_parameter_table: str = ""


STATUS_SOCKET = "/run/aerial-companion/status.sock"
"""Default ``status.socket``: in the unit's RuntimeDirectory (systemd/aerial-companion.service)."""


@dataclass(frozen=True)
class StatusConfig:
    """``[status]``: what an operator can see while the process runs.

    Attributes
    ----------
    socket : str
        Unix socket of ``companion status`` (mode 0660, the service user's group), "" for none.
        At most 107 bytes (the AF_UNIX limit); relative paths are relative to the working directory.
    live : bool
        Serve the live view (Foxglove WebSocket, the ``live`` extra) from ``companion run``
        (``companion run --live`` does the same).
    live_host : str
        Address the live view binds to; not empty. ``"127.0.0.1"`` (default) serves this machine only.
    live_port : int
        TCP port of the live view, 0..65535 (0: any free port).
    """

    socket: str = STATUS_SOCKET
    live: bool = False
    live_host: str = "127.0.0.1"
    live_port: int = 8765


@dataclass(frozen=True)
class Config:
    """The whole file. ``source`` is the file it came from (``"<dict>"`` for ``parse_config`` data)."""

    flight_controller: FlightControllerConfig
    arm: ArmConfig = field(default_factory=ArmConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    geofence: GeofenceConfig = field(default_factory=GeofenceConfig)
    timeouts: TimeoutsConfig = field(default_factory=TimeoutsConfig)
    log: LogConfig = field(default_factory=LogConfig)
    arming: ArmingConfig = field(default_factory=ArmingConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    status: StatusConfig = field(default_factory=StatusConfig)
    source: str = "<dict>"

    def to_dict(self) -> dict[str, Any]:
        """The TOML-shaped dict (lists, no ``source``): ``parse_config(cfg.to_dict()) == cfg``."""
        d = asdict(self)
        del d["source"]
        d["trajectory"] = d["trajectory"]["table"]
        return _plain(d)


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


# --------------------------------------------------------------------------- entry points


def load_config(path: str | os.PathLike) -> Config:
    """Read and validate a config file.

    Raises
    ------
    ConfigError
        ``"<file>: no such file"``, ``"<file>: not valid TOML: ..."`` or
        ``"<file>: <key path>: ..."``.
    """
    source = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise ConfigError(source, "", "no such file") from None
    except OSError as err:
        raise ConfigError(source, "", f"cannot read: {err.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        problem = f"not valid TOML: not UTF-8 text ({err.reason} at byte {err.start})"
        raise ConfigError(source, "", problem) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(source, "", f"not valid TOML: {err}") from None
    return parse_config(data, source)


def parse_config(data: dict[str, Any], source: str = "<dict>") -> Config:
    """Validate ``data`` (a parsed TOML document) into a ``Config``.

    Raises
    ------
    ConfigError
        ``"<source>: <key path>: <what is wrong and what is allowed>"``.
    """
    try:
        return _parse(data, source)
    except _Invalid as err:
        raise ConfigError(source, err.key, err.problem) from None


def controller_from_config(
    cfg: Config, params: ModelParams | None = None, model: VelocityRefModel | None = None
) -> Controller:
    """The configured controller (``companion.control.make_controller``).

    ``params``: nominal parameters (default ``ModelParams()``: geometry and the kinematic part).
    ``model``: the model-based compensators' velocity-reference model; default the base-parameter
    table of ``[model] base_parameter_table`` if one is configured, else the one of ``params``.
    """
    c = cfg.control
    if model is None and cfg.model.base_parameter_table:
        from companion.identification import load_table

        model = VelocityRefModel.from_table(load_table(cfg.model.base_parameter_table))
    return make_controller(
        c.compensator,
        params,
        preset=c.preset,
        overrides=dict(c.gains) or None,
        kinematic_overrides={**c.kinematic, "q_d": cfg.arm.q_d_rad},
        limits=cfg.limits.velocity_limits(),
        model=model,
    )


def example_path(name: str) -> Path:
    """Path of a shipped example config, ``"airframe"`` or ``"sitl"`` (``.toml`` optional)."""
    stem = name.removesuffix(".toml")
    if stem not in EXAMPLES:
        raise ValueError(f"no example config {name!r}, available: {', '.join(EXAMPLES)}")
    return Path(str(resources.files("companion") / "configs" / f"{stem}.toml"))


# --------------------------------------------------------------------------- field helpers


class _Invalid(Exception):
    def __init__(self, key: str, problem: str) -> None:
        super().__init__(key, problem)
        self.key, self.problem = key, problem


def _show(v: Any) -> str:
    """A value as the user wrote it in TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    if isinstance(v, dict):
        return "a table"
    return repr(v)


def _kind(v: Any) -> str:
    names = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}
    return names.get(type(v), type(v).__name__)


def _got(v: Any) -> str:
    return f"got {_kind(v)} {_show(v)}" if not isinstance(v, dict) else "got a table"


def _g(x: float) -> str:
    return f"{x:g}"


def _range_text(gt=None, ge=None, le=None) -> str:
    if ge is not None and le is not None:
        return f"between {_g(ge)} and {_g(le)}"
    parts = [f"> {_g(gt)}" if gt is not None else "", f">= {_g(ge)}" if ge is not None else ""]
    parts.append(f"<= {_g(le)}" if le is not None else "")
    return " and ".join(p for p in parts if p)


def _check_range(key: str, x: float, raw: Any, gt=None, ge=None, le=None) -> None:
    if (gt is not None and not x > gt) or (ge is not None and not x >= ge) or (le is not None and not x <= le):
        raise _Invalid(key, f"must be {_range_text(gt, ge, le)}, got {_show(raw)}")


def _from_value_error(err: ValueError, fallback: str, prefix: str = "") -> _Invalid:
    """``ValueError("<key path>: <problem>")`` of the control/trajectory packages as an ``_Invalid``."""
    key, sep, problem = str(err).partition(": ")
    return _Invalid(prefix + key, problem) if sep and " " not in key else _Invalid(fallback, str(err))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Table:
    """One TOML table being read: typed getters with key paths; unknown keys are refused up front."""

    def __init__(self, data: Any, path: str, allowed, what: str = "key") -> None:
        if not isinstance(data, dict):
            raise _Invalid(path, f"must be a table, {_got(data)}")
        self.data, self.path = data, path
        for k in data:
            if k not in allowed:
                raise _Invalid(self.key(k), f"unknown {what}, allowed: {', '.join(sorted(allowed))}")

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def _get(self, k: str, default: Any) -> Any:
        return self.data.get(k, default)

    def table(self, k: str, allowed) -> _Table:
        return _Table(self.data.get(k, {}), self.key(k), allowed)

    def number(self, k: str, default: float, *, gt=None, ge=None, le=None) -> float:
        return _number(self.key(k), self._get(k, default), gt=gt, ge=ge, le=le)

    def integer(self, k: str, default: int, *, ge=None, le=None) -> int:
        v = self._get(k, default)
        if not isinstance(v, int) or isinstance(v, bool):
            raise _Invalid(self.key(k), f"must be an integer, {_got(v)}")
        _check_range(self.key(k), v, v, ge=ge, le=le)
        return v

    def string(self, k: str, default: str) -> str:
        v = self._get(k, default)
        if not isinstance(v, str):
            raise _Invalid(self.key(k), f"must be a string, {_got(v)}")
        return v

    def choice(self, k: str, default: str, choices) -> str:
        v = self._get(k, default)
        if v not in choices or not isinstance(v, str):
            raise _Invalid(self.key(k), f"must be one of {', '.join(_show(c) for c in choices)}, got {_show(v)}")
        return v

    def boolean(self, k: str, default: bool) -> bool:
        v = self._get(k, default)
        if not isinstance(v, bool):
            raise _Invalid(self.key(k), f"must be true or false, {_got(v)}")
        return v

    def vector(self, k: str, default, n: int = 3, *, gt=None, ge=None, le=None) -> tuple[float, ...]:
        return _vector(self.key(k), self._get(k, default), n, gt=gt, ge=ge, le=le)


def _number(key: str, v: Any, *, gt=None, ge=None, le=None) -> float:
    if not _is_number(v):
        raise _Invalid(key, f"must be a number, {_got(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise _Invalid(key, f"must be a finite number, got {_show(v)}")
    _check_range(key, x, v, gt=gt, ge=ge, le=le)
    return x


def _vector(key: str, v: Any, n: int, *, gt=None, ge=None, le=None) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        got = f"got {len(v)} items {_show(v)}" if isinstance(v, (list, tuple)) else _got(v)
        raise _Invalid(key, f"must be a list of {n} numbers, {got}")
    return tuple(_number(f"{key}[{i}]", x, gt=gt, ge=ge, le=le) for i, x in enumerate(v))


# --------------------------------------------------------------------------- the tables' rules

_TABLES = (
    "arm",
    "arming",
    "control",
    "flight_controller",
    "geofence",
    "limits",
    "log",
    "model",
    "status",
    "timeouts",
    "trajectory",
)
_URL = "flight_controller.url"
_SERIAL_EXAMPLE = "serial:///dev/ttyAMA0:921600"
_URL_EXAMPLE = f'"udpin://0.0.0.0:14540" (SITL) or "{_SERIAL_EXAMPLE}" (airframe UART)'
_HOST_PORT = re.compile(r"^(?P<host>[^:/\s]+):(?P<port>\d+)$")
_SERIAL = re.compile(r"^/[^:\s]+(:(?P<baud>\d+))?$")


def _parse(data: dict[str, Any], source: str) -> Config:
    top = _Table(data, "", _TABLES, what="table")
    fc = _flight_controller(top)
    arm = _arm(top)
    control = _control(top)
    limits = _limits(top)
    geofence = _geofence(top)
    trajectory = _trajectory(top, geofence)
    timeouts = _timeouts(top, fc)
    log = _log(top)
    arming = _arming(top, geofence)
    model = _model(top)
    status = _status(top)
    if arm.port == "" and arming.policy != "sitl":
        problem = 'empty: name the bus adapter, e.g. "/dev/dynamixel" ("" only with arming.policy "sitl")'
        raise _Invalid("arm.port", problem)
    bus_s, period_s = _BUS_BITS_PER_CYCLE / arm.baud, 1.0 / control.rate_hz
    if bus_s > 0.5 * period_s:
        raise _Invalid(
            "arm.baud",
            f"{arm.baud} baud needs ~{bus_s * 1e3:.0f} ms per cycle for 3 servos, more than half the "
            f"{period_s * 1e3:.0f} ms cycle of control.rate_hz = {_g(control.rate_hz)}: "
            "use 1000000 or more, or a lower rate",
        )
    cfg = Config(fc, arm, control, limits, trajectory, geofence, timeouts, log, arming, model, status, source)
    _check_controller(cfg)
    return cfg


def _model(top: _Table) -> ModelConfig:
    path = top.table("model", ("base_parameter_table",)).string("base_parameter_table", "")
    if path:
        from companion.identification import load_table

        try:
            load_table(path)
        except ValueError as e:
            raise _Invalid(
                "model.base_parameter_table", f"{e} (write one with `companion identify LOG -o FILE`)"
            ) from None
    return ModelConfig(path)


def _flight_controller(top: _Table) -> FlightControllerConfig:
    t = top.table(
        "flight_controller", ("url", "connect_retry_s", "telemetry_rate_hz", "command_timeout_s", "setpoint_send")
    )
    if "url" not in t.data:
        raise _Invalid(_URL, f"missing (no safe default: it names the autopilot), e.g. {_URL_EXAMPLE}")
    url = t.string("url", "")
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in URL_SCHEMES:
        raise _Invalid(_URL, f"scheme must be one of {', '.join(URL_SCHEMES)}, got {_show(url)}; e.g. {_URL_EXAMPLE}")
    if scheme == "serial":
        m = _SERIAL.match(rest)
        if not m or (m["baud"] is not None and int(m["baud"]) <= 0):
            problem = f'must be "serial://<device>[:<baud>]", e.g. "{_SERIAL_EXAMPLE}", got {_show(url)}'
            raise _Invalid(_URL, problem)
    else:
        m = _HOST_PORT.match(rest)
        if not m or not 1 <= int(m["port"]) <= 65535:
            problem = f'must be "{scheme}://<host>:<port>" (explicit host, port 1..65535), got {_show(url)}'
            raise _Invalid(_URL, problem)
    return FlightControllerConfig(
        url=url,
        connect_retry_s=t.number("connect_retry_s", 2.0, gt=0, le=60),
        telemetry_rate_hz=t.number("telemetry_rate_hz", 50.0, ge=1, le=250),
        command_timeout_s=t.number("command_timeout_s", 3.0, gt=0, le=30),
        setpoint_send=t.choice("setpoint_send", "thread", ("thread", "inline")),
    )


def _arm(top: _Table) -> ArmConfig:
    d = ArmConfig()
    t = top.table("arm", tuple(asdict(d)))
    baud = t.integer("baud", d.baud)
    if baud not in BAUD_RATES:
        raise _Invalid("arm.baud", f"must be one of {', '.join(map(str, BAUD_RATES))}, got {baud}")
    ids = t._get("ids", list(d.ids))
    ok = isinstance(ids, list) and len(ids) == 3
    ok = ok and all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i <= 252 for i in ids)
    if not ok or len(set(ids)) != 3:
        raise _Invalid("arm.ids", f"must be 3 distinct integers 0..252, got {_show(ids)}")
    directions = t._get("directions", list(d.directions))
    if (
        not isinstance(directions, list)
        or len(directions) != 3
        or not all(isinstance(s, int) and not isinstance(s, bool) and s in (1, -1) for s in directions)
    ):
        raise _Invalid("arm.directions", f"must be 3 integers, each 1 or -1, got {_show(directions)}")
    lo = t.vector("joint_min_rad", d.joint_min_rad, ge=-TWO_PI, le=TWO_PI)
    hi = t.vector("joint_max_rad", d.joint_max_rad, ge=-TWO_PI, le=TWO_PI)
    for i in range(3):
        if not lo[i] < hi[i]:
            problem = f"must be > arm.joint_min_rad[{i}] = {_g(lo[i])}, got {_g(hi[i])}"
            raise _Invalid(f"arm.joint_max_rad[{i}]", problem)

    def pose(k: str, default) -> tuple[float, ...]:
        q = t.vector(k, default)
        for i in range(3):
            if not lo[i] <= q[i] <= hi[i]:
                problem = f"must be within the joint limits {_g(lo[i])}..{_g(hi[i])}, got {_g(q[i])}"
                raise _Invalid(f"arm.{k}[{i}]", problem)
        return q

    watchdog = t.integer("bus_watchdog_ms", d.bus_watchdog_ms, ge=20, le=2540)
    if watchdog % 20:
        problem = f"must be a multiple of 20 (the register's unit) in 20..2540, got {watchdog}"
        raise _Invalid("arm.bus_watchdog_ms", problem)
    v_min = t.number("min_voltage_v", d.min_voltage_v, ge=5, le=30)
    v_max = t.number("max_voltage_v", d.max_voltage_v, ge=5, le=30)
    if not v_min < v_max:
        raise _Invalid("arm.max_voltage_v", f"must be > arm.min_voltage_v = {_g(v_min)}, got {_g(v_max)}")
    return ArmConfig(
        port=t.string("port", d.port),
        baud=baud,
        ids=tuple(ids),
        offsets_rad=t.vector("offsets_rad", d.offsets_rad, ge=-TWO_PI, le=TWO_PI),
        directions=tuple(directions),
        joint_min_rad=lo,
        joint_max_rad=hi,
        stow_rad=pose("stow_rad", d.stow_rad),
        q_d_rad=pose("q_d_rad", d.q_d_rad),
        bus_watchdog_ms=watchdog,
        latency_timer_ms=t.number("latency_timer_ms", d.latency_timer_ms, gt=0, le=16),
        health_rate_hz=t.number("health_rate_hz", d.health_rate_hz, ge=0.1, le=10),
        max_temperature_c=t.number("max_temperature_c", d.max_temperature_c, ge=20, le=100),
        min_voltage_v=v_min,
        max_voltage_v=v_max,
    )


# Bounds of the compensators' gains (all others: >= 0); scalar-only gains; the one string gain.
_GAIN_BOUNDS = {
    "lambda_p": {"gt": 0},
    "Q_D": {"gt": 0},
    "delta": {"gt": 0},
    "i_max": {"gt": 0},
    "alpha": {"ge": 0, "le": 1},
    "p": {"ge": 1},
}
_SCALAR_GAINS = ("delta", "tau_d", "i_max", "alpha", "p")
_LSMC_MODES = ("correction", "bare")


def _control(top: _Table) -> ControlConfig:
    t = top.table("control", ("rate_hz", "compensator", "preset", "gains", "kinematic"))
    rate = t.number("rate_hz", 100.0, ge=10, le=500)
    name = t.choice("compensator", "lsmc", COMPENSATORS)
    preset = t.choice("preset", "default", tuple(sorted(PRESETS)))
    raw_gains = t._get("gains", {})
    # Any name passes here (a type check only): gains_for knows the compensator's gain names.
    g = _Table(raw_gains, "control.gains", raw_gains if isinstance(raw_gains, dict) else ())
    if name == "kinematic" and g.data:
        problem = 'compensator "kinematic" has no gains: set W and K in [control.kinematic]'
        raise _Invalid("control.gains", problem)
    try:
        gains_for(name, preset, g.data)  # refuses unknown gain names
    except ValueError as err:
        raise _from_value_error(err, "control", prefix="control.") from None
    gains: dict[str, Any] = {}
    for k, v in g.data.items():
        if k == "mode":
            gains[k] = g.choice(k, "", _LSMC_MODES)
        elif k in _SCALAR_GAINS or not isinstance(v, list):
            gains[k] = g.number(k, 0, **_GAIN_BOUNDS.get(k, {"ge": 0}))
        else:
            gains[k] = g.vector(k, None, 7, **_GAIN_BOUNDS.get(k, {"ge": 0}))
    raw_kin = t._get("kinematic", {})
    if isinstance(raw_kin, dict) and "q_d" in raw_kin:
        raise _Invalid("control.kinematic.q_d", "unknown key, allowed: K, W (q_d comes from arm.q_d_rad)")
    k = _Table(raw_kin, "control.kinematic", ("W", "K"))
    bounds = {"W": {"gt": 0}, "K": {"ge": 0}}
    kinematic = {key: k.vector(key, None, **bounds[key]) for key in k.data}
    return ControlConfig(rate_hz=rate, compensator=name, preset=preset, gains=gains, kinematic=kinematic)


def _check_controller(cfg: Config) -> None:
    """Build the controller once, so that a gain the compensator refuses is refused here."""
    try:
        controller_from_config(cfg)
    except ValueError as err:
        raise _from_value_error(err, "control.gains", prefix="control.gains.") from None


def _limits(top: _Table) -> LimitsConfig:
    t = top.table("limits", ("horizontal_mps", "vertical_mps", "yaw_rate_rad_s", "joints_rad_s"))
    return LimitsConfig(
        horizontal_mps=t.number("horizontal_mps", 2.0, gt=0, le=20),
        vertical_mps=t.number("vertical_mps", 1.0, gt=0, le=10),
        yaw_rate_rad_s=t.number("yaw_rate_rad_s", 1.0, gt=0, le=TWO_PI),
        joints_rad_s=t.vector("joints_rad_s", (2.0, 2.0, 2.0), gt=0, le=10),
    )


def _geofence(top: _Table) -> GeofenceConfig:
    t = top.table("geofence", ("min_m", "max_m"))
    lo = t.vector("min_m", GeofenceConfig.min_m)
    hi = t.vector("max_m", GeofenceConfig.max_m)
    for i, axis in enumerate("xyz"):
        if not lo[i] < hi[i]:
            problem = f"must be > geofence.min_m[{i}] = {_g(lo[i])} ({axis}), got {_g(hi[i])}"
            raise _Invalid(f"geofence.max_m[{i}]", problem)
    return GeofenceConfig(lo, hi)


_FENCE_SAMPLES = 2001
_ENDLESS_CHECK_S = 600.0  # an endless trajectory is checked over its first 10 minutes


def _trajectory(top: _Table, fence: GeofenceConfig) -> TrajectoryConfig:
    raw = top.data.get("trajectory", _DEFAULT_MISSION)
    try:
        mission = make_mission(copy.deepcopy(raw), "trajectory")
    except ValueError as err:
        raise _from_value_error(err, "trajectory") from None
    traj = mission.trajectory
    end = traj.duration if math.isfinite(traj.duration) else _ENDLESS_CHECK_S
    for t in np.linspace(0.0, end, _FENCE_SAMPLES):
        xi = traj.sample(float(t)).xi_d
        if not fence.contains(xi):
            raise _Invalid(
                "trajectory",
                f"leaves the geofence at t = {t:.1f} s (xi_d = [{', '.join(f'{v:.2f}' for v in xi)}] m, "
                f"allowed geofence.min_m {_show(list(fence.min_m))} .. "
                f"geofence.max_m {_show(list(fence.max_m))})",
            )
    return TrajectoryConfig(copy.deepcopy(raw))


def _timeouts(top: _Table, fc: FlightControllerConfig) -> TimeoutsConfig:
    t = top.table("timeouts", ("telemetry_max_age_s", "servo_read_failures", "loop_stall_s", "link_lost_s"))
    age = t.number("telemetry_max_age_s", 0.2, gt=0, le=5)
    if age < 2.0 / fc.telemetry_rate_hz:
        raise _Invalid(
            "timeouts.telemetry_max_age_s",
            f"must be at least two telemetry periods (2 / flight_controller.telemetry_rate_hz = "
            f"{_g(2.0 / fc.telemetry_rate_hz)} s), got {_g(age)}",
        )
    lost = t.number("link_lost_s", 1.0, gt=0, le=10)
    if lost < age:
        problem = f"must be >= timeouts.telemetry_max_age_s = {_g(age)}, got {_g(lost)}"
        raise _Invalid("timeouts.link_lost_s", problem)
    return TimeoutsConfig(
        telemetry_max_age_s=age,
        servo_read_failures=t.integer("servo_read_failures", 2, ge=1, le=100),
        loop_stall_s=t.number("loop_stall_s", 0.05, gt=0, le=1),
        link_lost_s=lost,
    )


def _log(top: _Table) -> LogConfig:
    t = top.table("log", ("dir", "queue_size", "flush_interval_s"))
    directory = t.string("dir", LogConfig.dir)
    if not directory.strip():
        raise _Invalid("log.dir", 'must not be empty, e.g. "/var/log/aerial-companion"')
    return LogConfig(
        dir=directory,
        queue_size=t.integer("queue_size", 4096, ge=16, le=1_000_000),
        flush_interval_s=t.number("flush_interval_s", 1.0, gt=0, le=10),
    )


def _arming(top: _Table, fence: GeofenceConfig) -> ArmingConfig:
    t = top.table("arming", ("policy", "takeoff_alt_m", "land_at_end"))
    policy = t.choice("policy", "pilot", ARMING_POLICIES)
    alt = t.number("takeoff_alt_m", 2.0, gt=0, le=100)
    if policy == "sitl" and not fence.min_m[2] <= alt <= fence.max_m[2]:
        z_range = f"{_g(fence.min_m[2])}..{_g(fence.max_m[2])}"
        problem = f"must be inside the geofence's z range {z_range}, got {_g(alt)}"
        raise _Invalid("arming.takeoff_alt_m", problem)
    return ArmingConfig(policy=policy, takeoff_alt_m=alt, land_at_end=t.boolean("land_at_end", policy == "sitl"))


def _status(top: _Table) -> StatusConfig:
    d = StatusConfig()
    t = top.table("status", tuple(asdict(d)))
    sock = t.string("socket", d.socket)
    if len(os.fsencode(sock)) > 107:
        raise _Invalid("status.socket", f"must be at most 107 bytes (the AF_UNIX limit), got {len(os.fsencode(sock))}")
    host = t.string("live_host", d.live_host)
    if not host.strip():
        raise _Invalid("status.live_host", 'must not be empty, e.g. "127.0.0.1" (this machine only)')
    return StatusConfig(
        socket=sock,
        live=t.boolean("live", d.live),
        live_host=host,
        live_port=t.integer("live_port", d.live_port, ge=0, le=65535),
    )
