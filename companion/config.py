"""The configuration file: one TOML file validated into frozen, typed dataclasses.

One dataclass per TOML table (``[flight_controller]``, ``[arm]``, ``[control]``,
``[limits]``, ``[trajectory]``, ``[geofence]``, ``[timeouts]``, ``[log]``,
``[arming]``, ``[model]``, ``[status]``, ``[safety]``), aggregated in ``Config``. Every table may be left
out except ``[flight_controller]``, whose ``url`` has no safe default. The
annotated examples are package data: ``example_path("airframe")`` and
``example_path("sitl")``.

Each key is declared once, as a field of its section's dataclass: default,
bounds and doc in the field's ``companion.schema.setting``; one generic reader
(``companion.schema.read_section``) reads every section from its table, and the
rules that tie keys together are the small ``_check_*`` functions below. The
links' records (``ArmConfig``, ``FlightControllerConfig``) live in
``companion.links.config``, which loads no controller; they are re-exported here.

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
import dataclasses
import math
import os
import tomllib
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import COMPENSATORS, PRESETS, Controller, KinematicGains, VelocityLimits, make_controller
from companion.control.presets import (
    LSMC_MODES,
    CompensatorGains,
    check_gain_names,
    gain_type,
    gains_for,
)
from companion.links.config import (
    BAUD_RATES,
    TWO_PI,
    URL_SCHEMES,
    WIDEST_CYCLE_BYTES,
    ArmConfig,
    FlightControllerConfig,
    read_arm,
    read_flight_controller,
)
from companion.links.servo_units import RAD_S_PER_VELOCITY_UNIT
from companion.model import ModelParams, VelocityRefModel
from companion.parameter_table import load_table
from companion.schema import Invalid, Table, g, is_union_with_tuple, keys_of, read_section, section, setting, show
from companion.states import ExitCode
from companion.trajectory import Mission, make_mission

__all__ = [
    "ARMING_POLICIES",
    "BAUD_RATES",
    "EXAMPLES",
    "TWO_PI",
    "URL_SCHEMES",
    "ArmConfig",
    "ArmingConfig",
    "Config",
    "ConfigError",
    "ControlConfig",
    "FlightControllerConfig",
    "GeofenceConfig",
    "LimitsConfig",
    "LogConfig",
    "ModelConfig",
    "SafetyConfig",
    "StatusConfig",
    "TimeoutsConfig",
    "TrajectoryConfig",
    "controller_from_config",
    "example_path",
    "load_config",
    "parse_config",
]

EXAMPLES = ("airframe", "sitl")
"""Names of the example configs shipped in ``companion/configs/``."""

ARMING_POLICIES = ("pilot", "sitl")
"""``arming.policy`` values (see ``ArmingConfig``)."""

SERVO_MAX_RATE_RAD_S = round(200 * RAD_S_PER_VELOCITY_UNIT, 3)
"""The X-series' factory Velocity Limit (addr. 44, 200 units) [rad/s]: Goal Velocity beyond it is refused."""

VELOCITY_ERROR_SCALE = (0.01, 0.01, 0.01, 0.01) + (RAD_S_PER_VELOCITY_UNIT,) * 3
"""The smallest error of mu the loop acts on, per channel [m/s, rad/s]: 1 cm/s (0.01 rad/s) of the vehicle's
estimated velocity (PX4's EKF2 in a steady hover), one velocity unit of a servo (0.229 rev/min). A gain whose
correction for this error already reaches the channel's limit saturates the command at every cycle."""

FENCE_HORIZONTAL_M = 500.0
"""Largest |x|, |y| of the geofence [m]: the visual line of sight the pilot needs to take over."""

FENCE_CEILING_M = 120.0
"""Highest geofence ceiling above the take-off point [m]: the 120 m (400 ft) limit of open-category flight."""

TELEMETRY_MAX_PERIODS = 20
"""``timeouts.telemetry_max_age_s`` at most this many telemetry periods (0.4 s at 50 Hz: at most 0.8 m flown blind
at the default 2 m/s): a few lost messages are tolerated, a link that has stopped is not flown on."""

# Bits on the arm bus in the widest control cycle (the one that also reads a servo's health registers,
# `WIDEST_CYCLE_BYTES`: 124 bytes), 10 bits a byte.
_BUS_BITS_PER_CYCLE = 10 * WIDEST_CYCLE_BYTES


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


@section
@dataclass(frozen=True)
class ControlConfig:
    """``[control]``: the loop rate and the controller.

    ``gains`` and ``kinematic`` hold the records the controller is built from: the preset's gains
    with the file's ``[control.gains]`` / ``[control.kinematic]`` applied (left None: the preset's,
    filled in on construction). ``gains_keys`` and ``kinematic_keys`` are the keys the file set, in
    its order: ``Config.to_dict`` writes back only those, as the file said them.
    """

    rate_hz: float = setting(100.0, ge=10, le=500, unit="Hz", doc="Control rate")
    compensator: str = setting("lsmc", choices=COMPENSATORS, doc="The dynamic compensator")
    preset: str = setting(
        "default",
        choices=tuple(sorted(PRESETS)),
        doc='Gain preset: "default" (chosen by closed-loop measurement) or "paper" (section 4)',
    )
    gains: CompensatorGains | None = setting(
        None,
        custom=True,
        doc="[control.gains]: overrides of the compensator's preset gains (field names of its gains dataclass, "
        'e.g. k_d): a number, or 7 numbers over the channels of mu; mode "correction" or "bare". '
        "Each within GAIN_LIMITS; together they may not saturate a channel at every cycle: the LSMC's "
        "correction for the smallest measured error (1 cm/s, one servo velocity unit) stays below the channel's "
        "limit, the inverse-dynamics and SMC error-decay rates x the period stay <= 2 and their acceleration "
        "amplitudes x the period below the limit (_check_gains_do_not_saturate). "
        "None for the kinematic compensator, which has no gains",
    )
    kinematic: KinematicGains = setting(
        None,
        custom=True,
        doc="[control.kinematic]: overrides of W [1/s] (> 0) and K [rad/s] (>= 0) of eq. 11-12, 3 numbers each; "
        "W and K x the period (1 / rate_hz) at most 2, beyond which the sampled loop overshoots by more than "
        "the error at every cycle. Its q_d is not used: q_d is arm.q_d_rad",
    )
    gains_keys: tuple[str, ...] = ()
    kinematic_keys: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.gains is None and self.compensator != "kinematic":
            object.__setattr__(self, "gains", gains_for(self.compensator, self.preset))
        if self.kinematic is None:
            object.__setattr__(self, "kinematic", gains_for("kinematic", self.preset))

    def to_table(self) -> dict[str, Any]:
        """The ``[control]`` table (the overrides as the file set them)."""
        return {
            "rate_hz": self.rate_hz,
            "compensator": self.compensator,
            "preset": self.preset,
            "gains": {k: getattr(self.gains, k) for k in self.gains_keys},
            "kinematic": {k: getattr(self.kinematic, k) for k in self.kinematic_keys},
        }


@section
@dataclass(frozen=True)
class LimitsConfig:
    """``[limits]``: saturation of the velocity reference mu (yaw-rotated body frame)."""

    horizontal_mps: float = setting(
        2.0,
        gt=0,
        le=12,
        unit="m/s",
        doc="Norm of the horizontal velocity (u_l, u_m); at most PX4's MPC_XY_VEL_MAX default, 12 m/s "
        "(PX4 clips faster offboard setpoints itself)",
    )
    vertical_mps: float = setting(
        1.0, gt=0, le=3, unit="m/s", doc="Vertical speed |u_n|; at most PX4's MPC_Z_VEL_MAX_UP default, 3 m/s"
    )
    yaw_rate_rad_s: float = setting(
        1.0,
        gt=0,
        le=round(math.radians(200), 4),
        unit="rad/s",
        doc="Yaw rate |omega|; at most PX4's MC_YAWRATE_MAX default, 200 deg/s",
    )
    joints_rad_s: tuple[float, float, float] = setting(
        (2.0, 2.0, 2.0),
        gt=0,
        le=SERVO_MAX_RATE_RAD_S,
        unit="rad/s",
        doc="Joint rates |dq1|, |dq2|, |dq3|; at most the servos' factory Velocity Limit (addr. 44: 200 x "
        "0.229 rev/min = 4.8 rad/s, about the XM430's no-load speed at 12 V)",
    )

    def velocity_limits_vector(self) -> tuple[float, ...]:
        """The limit of each channel of mu [m/s, rad/s]: (u_l, u_m, u_n, omega, dq1, dq2, dq3)."""
        h = self.horizontal_mps
        return (h, h, self.vertical_mps, self.yaw_rate_rad_s, *self.joints_rad_s)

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
    The keys, their defaults and checks are those of ``companion.trajectory`` (its classes' fields
    and ``MISSION_KEYS``), not fields of this record.

    Attributes
    ----------
    table : dict
        The validated table (a copy of the file's). Do not mutate; use ``mission()``.
    """

    table: dict[str, Any] = field(default_factory=lambda: copy.deepcopy(_DEFAULT_MISSION))

    def mission(self) -> Mission:
        """A new ``Mission`` (missions are stateful: one per flight or re-entry)."""
        return make_mission(copy.deepcopy(self.table), "trajectory")

    def to_table(self) -> dict[str, Any]:
        """The ``[trajectory]`` table."""
        return self.table


@section
@dataclass(frozen=True)
class GeofenceConfig:
    """``[geofence]``: an axis-aligned box relative to the take-off point, ENU (x east, y north, z up)."""

    min_m: tuple[float, float, float] = setting(
        (-10.0, -10.0, 0.5),
        ge=-FENCE_HORIZONTAL_M,
        le=FENCE_HORIZONTAL_M,
        unit="m",
        doc="Lower corner, < max_m; its z (the floor) at or above the take-off point, >= 0",
    )
    max_m: tuple[float, float, float] = setting(
        (10.0, 10.0, 8.0),
        ge=-FENCE_HORIZONTAL_M,
        le=FENCE_HORIZONTAL_M,
        unit="m",
        doc="Upper corner, > min_m; x, y within +-500 m (line of sight), z (the ceiling) at most 120 m",
    )

    def contains(self, p) -> bool:
        """Whether the point ``p`` (shape (3,), ENU [m]) is inside the box (edges included; NaN is not)."""
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= self.min_m) and np.all(p <= self.max_m))


@section
@dataclass(frozen=True)
class TimeoutsConfig:
    """``[timeouts]``: failsafe triggers."""

    telemetry_max_age_s: float = setting(
        0.2,
        gt=0,
        le=2,
        unit="s",
        doc="Vehicle telemetry older than this -> failsafe; at least two and at most 20 periods of "
        "flight_controller.telemetry_rate_hz (at 50 Hz 0.4 s: 0.8 m flown blind at 2 m/s)",
    )
    servo_read_failures: int = setting(
        2,
        ge=1,
        le=100,
        doc="Consecutive failed arm reads -> failsafe; these cycles (x 1 / control.rate_hz) must end before "
        "arm.bus_watchdog_ms stops the servos by itself",
    )
    loop_stall_s: float = setting(
        0.05,
        gt=0,
        le=1,
        unit="s",
        doc="A cycle starting later than this -> hold; shorter than arm.bus_watchdog_ms, which stops the servos first",
    )
    link_lost_s: float = setting(
        1.0, gt=0, le=10, unit="s", doc="No telemetry at all for this long -> link lost; >= telemetry_max_age_s"
    )


@section
@dataclass(frozen=True)
class LogConfig:
    """``[log]``: the MCAP flight log."""

    dir: str = setting("/var/log/aerial-companion", doc="Directory of the log files, not empty")
    queue_size: int = setting(4096, ge=16, le=1_000_000, doc="Records buffered between the loop and the writer")
    flush_interval_s: float = setting(
        1.0, gt=0, le=10, unit="s", doc="MCAP flush period (a crash loses at most this much)"
    )
    min_free_factor: float = setting(
        2.0,
        ge=1,
        le=100,
        unit="1",
        doc="`companion run` refuses to start (exit 2) unless log.dir has this many times the bytes the configured "
        "flight writes: (approach bound + trajectory duration + station_time + log.margin_s) x control.rate_hz x "
        "bytes per cycle (measured per compression and compensator at 100 Hz, companion.record.writer.BYTES_PER_CYCLE"
        "); the approach bound is the geofence diagonal at approach_speed (minimum-jerk peak "
        "1.875), an endless trajectory counts as log.endless_mission_s",
    )
    margin_s: float = setting(
        120.0,
        ge=0,
        le=86400,
        unit="s",
        doc="Logged time besides the mission, for the free-space check: on the ground before take-off, the take-off, "
        "the landing",
    )
    endless_mission_s: float = setting(
        1800.0,
        gt=0,
        le=86400,
        unit="s",
        doc="How long an endless trajectory (kind station without duration) counts for the free-space check",
    )
    foxglove: bool = setting(
        True,
        doc="Write the /tf and /scene mirror for Foxglove's 3-D panel into the log (about a quarter of the "
        "log's CPU); `companion replay --foxglove` adds it to a log afterwards",
    )
    foxglove_hz: float = setting(20.0, gt=0, le=100, unit="Hz", doc="Rate of the Foxglove mirror")
    diag_every: int = setting(
        1, ge=0, le=100_000, unit="cycles", doc="Log the controller diagnostics every this many cycles (0: never)"
    )
    compression: str = setting(
        "lz4", choices=("lz4", "zstd", "none"), doc="Chunk compression (lz4: the least CPU; zstd: fewer bytes)"
    )
    compression_level: int = setting(
        1, ge=-7, le=22, unit="zstd level", doc='zstd level, with compression = "zstd" (bench/bench_log.py)'
    )


@section
@dataclass(frozen=True)
class ArmingConfig:
    """``[arming]``: who arms and takes off.

    ``"pilot"`` (the airframe default): the pilot arms, takes off and switches to offboard; the
    companion only streams. ``"sitl"``: the companion runs arm -> take off -> offboard once per
    process, only when it starts disarmed on the ground.
    """

    policy: str = setting("pilot", choices=ARMING_POLICIES, doc="Who arms and takes off")
    takeoff_alt_m: float = setting(
        2.0,
        gt=0,
        le=100,
        unit="m",
        doc='Take-off altitude above the take-off point; used by "sitl", and must be inside the geofence there',
    )
    land_at_end: bool = setting(
        False, custom=True, doc='Land when the mission has ended. Default false for "pilot", true for "sitl"'
    )
    offboard_retries: int = setting(
        3,
        ge=0,
        le=20,
        unit="requests",
        doc='"sitl": offboard requests repeated after PX4 refused the first (or entered it without tracking); '
        "then the policy lands, saying why",
    )
    offboard_retry_s: float = setting(
        2.0, gt=0, le=30, unit="s", doc='"sitl": wait between two offboard requests (hold streams meanwhile)'
    )


@section
@dataclass(frozen=True)
class ModelConfig:
    """``[model]``: the controllers' nominal model."""

    base_parameter_table: str = setting(
        "",
        doc="Path (relative to the working directory) of a base-parameter table written by `companion identify`; "
        "the inverse-dynamics, SMC and LSMC compensators then use it instead of the model of the physical "
        'defaults of companion.model.ModelParams. Checked when the config is read. "" = the physical defaults',
    )


STATUS_SOCKET = "/run/aerial-companion/status.sock"
"""Default ``status.socket``: in the unit's RuntimeDirectory (systemd/aerial-companion.service)."""


@section
@dataclass(frozen=True)
class StatusConfig:
    """``[status]``: what an operator can see while the process runs."""

    socket: str = setting(
        STATUS_SOCKET,
        doc='Unix socket of `companion status` (mode 0660, the service user\'s group), "" for none; at most '
        "107 bytes (the AF_UNIX limit); relative paths are relative to the working directory",
    )
    live: bool = setting(
        False,
        doc="Serve the live view (Foxglove WebSocket, the `live` extra) from `companion run` "
        "(`companion run --live` does the same)",
    )
    live_host: str = setting(
        "127.0.0.1", doc='Address the live view binds to, not empty; "127.0.0.1" serves this machine only'
    )
    live_port: int = setting(8765, ge=0, le=65535, doc="TCP port of the live view (0: any free port)")


@section
@dataclass(frozen=True)
class SafetyConfig:
    """``[safety]``: plausibility gates on the measured inputs and the tracking-error failsafe.

    Each new sample must be consistent with the last accepted one plus what the vehicle (or a
    servo) could have moved since: ``companion.runtime.gates``. A jump beyond the bound is a
    glitch (``failsafe``) unless the autopilot announces it as an estimator reset (``holding``,
    then tracking resumes once the estimate has been stable for ``reset_stable_s``).
    """

    accel_max_mps2: float = setting(
        10.0, gt=0, le=50, unit="m/s^2", doc="Largest acceleration the vehicle can fly (position and velocity gates)"
    )
    position_margin_m: float = setting(
        0.5, gt=0, le=5, unit="m", doc="Noise margin of the position gate (added to what could have been flown)"
    )
    velocity_margin_mps: float = setting(0.5, gt=0, le=5, unit="m/s", doc="Noise margin of the velocity gate")
    yaw_accel_max_rad_s2: float = setting(
        30.0, gt=0, le=200, unit="rad/s^2", doc="Largest yaw acceleration (yaw and yaw-rate gates)"
    )
    yaw_margin_rad: float = setting(0.2, gt=0, le=1.5, unit="rad", doc="Noise margin of the yaw gate")
    yaw_rate_margin_rad_s: float = setting(0.5, gt=0, le=5, unit="rad/s", doc="Noise margin of the yaw-rate gate")
    joint_accel_max_rad_s2: float = setting(
        50.0, gt=0, le=500, unit="rad/s^2", doc="Largest joint acceleration of the servos (joint gate)"
    )
    joint_rate_max_rad_s: float = setting(
        6.0, gt=0, le=20, unit="rad/s", doc="The servos' own speed limit: no joint moves faster (joint gate)"
    )
    joint_margin_rad: float = setting(0.1, gt=0, le=1, unit="rad", doc="Noise margin of the joint gate")
    future_tolerance_s: float = setting(
        0.005, ge=0, le=0.1, unit="s", doc="A sample stamped later than the monotonic clock plus this is a glitch"
    )
    reset_wait_s: float = setting(
        0.05,
        ge=0,
        le=0.5,
        unit="s",
        doc="A jump on a source without reset counter is held this long for the counter (one ODOMETRY period)",
    )
    reset_stable_s: float = setting(
        1.0, gt=0, le=30, unit="s", doc="After an announced estimator reset, stable this long before tracking resumes"
    )
    tracking_error_max_m: float = setting(
        2.0, gt=0, le=20, unit="m", doc="End-effector tracking error above this for tracking_error_time_s -> failsafe"
    )
    tracking_error_time_s: float = setting(
        1.0, gt=0, le=30, unit="s", doc="How long the tracking error may stay above tracking_error_max_m"
    )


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
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    source: str = "<dict>"

    def to_dict(self) -> dict[str, Any]:
        """The TOML-shaped dict (lists, no ``source``): ``parse_config(cfg.to_dict()) == cfg``."""
        return {name: _plain(_table(getattr(self, name))) for name in SECTIONS}


SECTIONS = tuple(f.name for f in dataclasses.fields(Config) if f.name != "source")
"""The tables of a config file, in ``Config``'s order."""


def _table(sec: Any) -> dict[str, Any]:
    if hasattr(sec, "to_table"):
        return sec.to_table()
    return {k: getattr(sec, k) for k in keys_of(type(sec))}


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
    except IsADirectoryError:
        raise ConfigError(source, "", "cannot read: is a directory, not a file") from None
    except OSError as err:
        raise ConfigError(source, "", f"cannot read: {err.strerror or err}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        problem = f"not valid TOML: not UTF-8 text ({err.reason} at byte {err.start})"
        raise ConfigError(source, "", problem) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(source, "", f"not valid TOML: {err}") from None
    except RecursionError:
        raise ConfigError(source, "", "not valid TOML: arrays or tables nested too deeply") from None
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
    except Invalid as err:
        raise ConfigError(source, err.key, err.problem) from None
    except RecursionError:
        raise ConfigError(source, "", "arrays or tables nested too deeply") from None
    except Exception as err:  # noqa: BLE001  # a value no rule foresaw: still one line, exit 2, never a traceback
        raise ConfigError(source, "", f"cannot be read ({type(err).__name__}: {err})") from None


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
        model = VelocityRefModel.from_table(load_table(cfg.model.base_parameter_table))
    return make_controller(
        c.compensator,
        params,
        gains=c.gains,
        kinematic_gains=dataclasses.replace(c.kinematic, q_d=cfg.arm.q_d_rad),
        limits=cfg.limits.velocity_limits(),
        model=model,
    )


def example_path(name: str) -> Path:
    """Path of a shipped example config, ``"airframe"`` or ``"sitl"`` (``.toml`` optional)."""
    stem = name.removesuffix(".toml")
    if stem not in EXAMPLES:
        raise ValueError(f"no example config {name!r}, available: {', '.join(EXAMPLES)}")
    return Path(str(resources.files("companion") / "configs" / f"{stem}.toml"))


# --------------------------------------------------------------------------- reading the file


def _parse(data: dict[str, Any], source: str) -> Config:
    top = Table(data, "", SECTIONS, what="table")
    fc = read_flight_controller(top)
    arm = read_arm(top)
    control = _control(top)
    limits = _read(top, "limits", LimitsConfig)
    _check_gains_do_not_saturate(control, limits)
    geofence = _read(top, "geofence", GeofenceConfig)
    _check_geofence(geofence)
    _check_fence_floor(geofence)
    _check_fence_ceiling(geofence)
    trajectory = _trajectory(top, geofence, limits)
    timeouts = _read(top, "timeouts", TimeoutsConfig)
    _check_timeouts(timeouts, fc)
    _check_telemetry_age_periods(timeouts, fc)
    _check_servo_reads_within_watchdog(timeouts, arm, control)
    _check_stall_within_watchdog(timeouts, arm)
    log = _read(top, "log", LogConfig)
    _check_log(log)
    arming = _read(top, "arming", ArmingConfig, land_at_end=_land_at_end)
    _check_arming(arming, geofence)
    model = _read(top, "model", ModelConfig)
    paths = {"arm.port": arm.port, "log.dir": log.dir, "model.base_parameter_table": model.base_parameter_table}
    _check_paths_have_no_nul(paths)
    _check_model(model)
    _check_arm_port(arm, arming)
    _check_bus_rate(arm, control)
    status = _read(top, "status", StatusConfig)
    _check_status(status)
    _check_paths_have_no_nul({"status.socket": status.socket})
    safety = _read(top, "safety", SafetyConfig)
    return Config(
        fc,
        arm,
        control,
        limits,
        trajectory,
        geofence,
        timeouts,
        log,
        arming,
        model,
        status,
        safety=safety,
        source=source,
    )


def _read(top: Table, name: str, cls: type, **custom) -> Any:
    return read_section(cls, top.table(name, keys_of(cls)), custom)


def _from_value_error(err: ValueError, fallback: str, prefix: str = "") -> Invalid:
    """``ValueError("<key path>: <problem>")`` of the control/trajectory packages as an ``Invalid``."""
    key, sep, problem = str(err).partition(": ")
    return Invalid(prefix + key, problem) if sep and " " not in key else Invalid(fallback, str(err))


# ------------------------------------------------- [control]: typed gains, checked once


def _control(top: Table) -> ControlConfig:
    t = top.table("control", keys_of(ControlConfig))

    def keys(k: str) -> tuple[str, ...]:
        v = t.get(k, {})
        return tuple(v) if isinstance(v, dict) else ()

    custom = {"gains": _gains, "kinematic": _kinematic}
    return read_section(ControlConfig, t, custom, gains_keys=keys("gains"), kinematic_keys=keys("kinematic"))


def _gains(t: Table, v: dict[str, Any]) -> CompensatorGains | None:
    """``[control.gains]`` into the compensator's gains record (preset + overrides)."""
    name = v["compensator"]
    raw = t.get("gains", {})
    gt = Table(raw, "control.gains", raw if isinstance(raw, dict) else ())  # names: check_gain_names
    if name == "kinematic":
        if gt.data:
            problem = 'compensator "kinematic" has no gains: set W and K in [control.kinematic]'
            raise Invalid("control.gains", problem)
        return None
    try:
        check_gain_names(name, gt.data)
    except ValueError as err:
        raise _from_value_error(err, "control", prefix="control.") from None
    preset_gains = typing.cast(CompensatorGains, gains_for(name, v["preset"]))  # name is not "kinematic"
    return dataclasses.replace(preset_gains, **_gain_values(gt, gain_type(name)))


def _kinematic(t: Table, v: dict[str, Any]) -> KinematicGains:
    """``[control.kinematic]`` into the kinematic controller's gains record (preset + W, K)."""
    raw = t.get("kinematic", {})
    if isinstance(raw, dict) and "q_d" in raw:
        raise Invalid("control.kinematic.q_d", "unknown key, allowed: K, W (q_d comes from arm.q_d_rad)")
    kt = Table(raw, "control.kinematic", ("W", "K"))
    return dataclasses.replace(gains_for("kinematic", v["preset"]), **_gain_values(kt, KinematicGains))


GAIN_LIMITS: dict[str, dict[str, float]] = {
    # eq. 16: the weights of the surface; what they do is set by their ratios and products (checked together
    # with the other gains by _check_gains_do_not_saturate), each alone only within a sane range.
    "lambda_p": {"gt": 0, "le": 100},
    "lambda_i": {"ge": 0, "le": 100},
    "lambda_d": {"ge": 0, "le": 100},
    # SMC: amplitude of the switching acceleration [m/s^2, rad/s^2]; LSMC: input scaling of s [s/m, s/rad]
    "k2": {"ge": 0, "le": 1000},
    "k_cL": {"ge": 0, "le": 1000},  # LSMC input scaling of s_dot
    "k_c": {"ge": 0, "le": 100},  # LSMC output amplitudes [m/s, rad/s]
    "k_d": {"ge": 0, "le": 100},
    "K_D": {"ge": 0, "le": 1000},  # inverse dynamics: rate of the velocity-error decay [1/s]
    "Q_D": {"gt": 0, "le": 1000},  # its acceleration bound [m/s^2, rad/s^2]
    "delta": {"gt": 0, "le": 100},  # SMC boundary layer of s
    "alpha": {"ge": 0, "le": 1},  # GAD exigency
    "p": {"ge": 1, "le": 100},  # Dombi sensitivity
    "tau_d": {"ge": 0, "le": 1},  # derivative filter [s]: slower than 1 s it is no derivative at ~1 Hz motion
    "tau_mu": {"ge": 0, "le": 1},  # LSMC's measured-mu low-pass [s]
    "i_max": {"gt": 0, "le": 100},  # anti-windup clamp of the integral of mu_tilde [m, rad]
    "W": {"gt": 0, "le": 1000},  # eq. 11 position-error rate [1/s]
    "K": {"ge": 0, "le": 1000},  # eq. 12 joint-error rate [1/s]
}
"""Bounds of each gain set in ``[control.gains]`` / ``[control.kinematic]`` (each channel of a vector), by
field name. They only bound each gain to a sane range; the physics (no gain may saturate the command at every
cycle) is ``_check_gains_do_not_saturate``, which weighs the gains together against the limits and the rate."""


def _gain_values(t: Table, cls: type) -> dict[str, Any]:
    """The values of a gains table, each read as its field in ``cls`` is typed, bounded by ``GAIN_LIMITS``."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for k, raw in t.data.items():
        hint, bounds = hints[k], GAIN_LIMITS[k] if k in GAIN_LIMITS else {"ge": 0}
        if hint is str:
            out[k] = t.choice(k, "", LSMC_MODES)
        elif hint is float or (is_union_with_tuple(hint) and not isinstance(raw, list)):
            out[k] = t.number(k, 0, **bounds)
        else:  # float | tuple given as a list: one per channel of mu; tuple[float, ...]: its length
            n = 7 if is_union_with_tuple(hint) else len(typing.get_args(hint))
            out[k] = t.vector(k, None, n, **bounds)
    return out


_CHANNELS = ("u_l", "u_m", "u_n", "omega", "dq1", "dq2", "dq3")


def _check_gains_do_not_saturate(control: ControlConfig, limits: LimitsConfig) -> None:
    """No gain may drive a channel of mu to its limit at every cycle (bang-bang instead of control).

    Per channel, with ``dt = 1 / control.rate_hz``, the limit ``L`` (``limits``) and the error scale ``E``
    (``VELOCITY_ERROR_SCALE``: the smallest error of mu the loop acts on):

    - LSMC (eq. 38; the LAMDA outputs have slope ~1 about 0 in their scaled inputs ``k2 s``,
      ``k_cL s_dot``): the correction per unit error ``G = k_d (k2 lambda_p + k_cL lambda_i) +
      k_c k_cL lambda_i`` must keep ``G E <= L``; past it the smallest measured error already commands
      the limit.
    - Inverse dynamics (eq. 13-14) and SMC (eq. 26) make the error decay as ``d mu_tilde / dt = -K mu_tilde``
      with ``K = K_D`` resp. ``lambda_i / lambda_p + k2 lambda_p / delta`` [1/s]; sampled every ``dt`` that
      needs ``K dt <= 2`` (beyond it each cycle overshoots by more than the error: it grows until the command
      sits at its limit, sign flipping every cycle). Their acceleration amplitudes (``Q_D``, SMC ``k2``) may
      not cross the whole command range in one cycle: ``Q_D dt <= L``.
    - Kinematic (eq. 11-12): ``W dt <= 2`` and ``K dt <= 2`` for the same reason.

    The key named is the first gain of the product that the file set, else the channel's limit.
    """
    dt = 1.0 / control.rate_hz
    lim = np.array(limits.velocity_limits_vector())
    err = np.array(VELOCITY_ERROR_SCALE)
    rate_key = ("control.rate_hz",) * 7
    kin = control.kinematic
    for name, k, channels in (("W", kin.W, ("x", "y", "z")), ("K", kin.K, ("q1", "q2", "q3"))):
        what = f"{name} x dt (1 / control.rate_hz)"
        _refuse_gain(control, ("kinematic", name), np.asarray(k, float) * dt, 2.0, what, channels, rate_key)
    gains = control.gains
    if gains is None:
        return

    def v(name: str) -> np.ndarray:
        return np.broadcast_to(np.asarray(getattr(gains, name), dtype=float), (7,))

    if control.compensator == "lsmc":
        lp, li = v("lambda_p"), v("lambda_i")
        gain = v("k_d") * (v("k2") * lp + v("k_cL") * li) + v("k_c") * v("k_cL") * li
        what = (
            "the correction for the smallest measured error (k_d (k2 lambda_p + k_cL lambda_i) + k_c k_cL lambda_i) E"
        )
        names: tuple[str, ...] = ("gains", "k_d", "k2", "k_cL", "k_c", "lambda_p", "lambda_i")
        _refuse_gain(control, names, gain * err, lim, what, _CHANNELS, _LIMIT_KEYS)
    elif control.compensator == "inverse_dynamics":
        what = "K_D x dt (1 / control.rate_hz)"
        _refuse_gain(control, ("gains", "K_D"), v("K_D") * dt, 2.0, what, _CHANNELS, rate_key)
        what = "Q_D x dt, the change of mu in one cycle"
        _refuse_gain(control, ("gains", "Q_D"), v("Q_D") * dt, lim, what, _CHANNELS, rate_key)
    elif control.compensator == "smc":
        rate = v("lambda_i") / v("lambda_p") + v("k2") * v("lambda_p") / v("delta")
        what = "(lambda_i / lambda_p + k2 lambda_p / delta) x dt (1 / control.rate_hz)"
        names = ("gains", "k2", "lambda_i", "lambda_p", "delta")
        _refuse_gain(control, names, rate * dt, 2.0, what, _CHANNELS, rate_key)
        what = "k2 x dt, the change of mu in one cycle"
        _refuse_gain(control, ("gains", "k2"), v("k2") * dt, lim, what, _CHANNELS, rate_key)


_LIMIT_KEYS = (
    "limits.horizontal_mps",
    "limits.horizontal_mps",
    "limits.vertical_mps",
    "limits.yaw_rate_rad_s",
    "limits.joints_rad_s[0]",
    "limits.joints_rad_s[1]",
    "limits.joints_rad_s[2]",
)


def _refuse_gain(
    control: ControlConfig,
    names: tuple[str, ...],
    value: np.ndarray,
    bound: float | np.ndarray,
    what: str,
    channels: tuple[str, ...],
    fallback: tuple[str, ...],
) -> None:
    """``Invalid`` for the first channel where ``value > bound``, naming the first gain of ``names[1:]`` (in the
    table ``names[0]``, "gains" or "kinematic") that the file set; if it set none of them, the channel's key
    in ``fallback`` (the limit or the rate that the preset's gains cannot work with)."""
    bound = np.broadcast_to(np.asarray(bound, dtype=float), value.shape)
    bad = np.flatnonzero(~(value <= bound * (1.0 + 1e-12)))
    if not bad.size:
        return
    i = int(bad[0])
    table = names[0]
    record, set_keys = (
        (control.gains, control.gains_keys) if table == "gains" else (control.kinematic, control.kinematic_keys)
    )
    problem = (
        f"{what} = {value[i]:.3g} on channel {channels[i]} must be <= {bound[i]:.3g}: "
        "it would saturate the command at every cycle"
    )
    for name in names[1:]:
        if name in set_keys:
            index = f"[{i}]" if isinstance(getattr(record, name), tuple) else ""
            raise Invalid(f"control.{table}.{name}{index}", problem)
    raise Invalid(fallback[i], f"too much for the gains of control.preset: {problem}")


# ------------------------------------------------- the other sections' rules


def _check_geofence(fence: GeofenceConfig) -> None:
    lo, hi = fence.min_m, fence.max_m
    for i, axis in enumerate("xyz"):
        if not lo[i] < hi[i]:
            raise Invalid(
                f"geofence.max_m[{i}]", f"must be > geofence.min_m[{i}] = {g(lo[i])} ({axis}), got {g(hi[i])}"
            )


_FENCE_SAMPLES = 2001
_ENDLESS_CHECK_S = 600.0  # an endless trajectory is checked over its first 10 minutes


def _trajectory(top: Table, fence: GeofenceConfig, limits: LimitsConfig) -> TrajectoryConfig:
    raw = top.data.get("trajectory", _DEFAULT_MISSION)
    try:
        mission = make_mission(copy.deepcopy(raw), "trajectory")
    except ValueError as err:
        raise _from_value_error(err, "trajectory") from None
    _check_approach_speed(mission, limits)
    _check_station_time(mission)
    traj = mission.trajectory
    end = traj.duration if math.isfinite(traj.duration) else _ENDLESS_CHECK_S
    for t in np.linspace(0.0, end, _FENCE_SAMPLES):
        ref = traj.sample(float(t))
        xi = ref.xi_d
        _check_trajectory_speed(float(t), ref.xi_d_dot, limits)
        if not fence.contains(xi):
            raise Invalid(
                "trajectory",
                f"leaves the geofence at t = {t:.1f} s (xi_d = [{', '.join(f'{v:.2f}' for v in xi)}] m, "
                f"allowed geofence.min_m {show(list(fence.min_m))} .. "
                f"geofence.max_m {show(list(fence.max_m))})",
            )
    return TrajectoryConfig(copy.deepcopy(raw))


def _check_approach_speed(mission: Mission, limits: LimitsConfig) -> None:
    """The approach's peak speed within what the vehicle may fly in any direction (min of the speed limits)."""
    top = min(limits.horizontal_mps, limits.vertical_mps)
    if mission.approach_speed > top:
        problem = (
            f"must be <= min(limits.horizontal_mps, limits.vertical_mps) = {g(top)} m/s (the straight approach "
            f"may point in any direction), got {g(mission.approach_speed)}"
        )
        raise Invalid("trajectory.approach_speed", problem)


STATION_TIME_MAX_S = 3600.0
"""Longest ``trajectory.station_time`` [s]: a hexacopter carrying an arm flies well under an hour on a battery."""


def _check_station_time(mission: Mission) -> None:
    """Station keeping no longer than a battery lasts (``STATION_TIME_MAX_S``)."""
    if mission.station_time > STATION_TIME_MAX_S:
        problem = (
            f"must be at most {g(STATION_TIME_MAX_S)} s (longer than a battery lasts), got {g(mission.station_time)}"
        )
        raise Invalid("trajectory.station_time", problem)


_SPEED_TOLERANCE = 1e-9  # relative: a trajectory whose peak speed is the limit itself is accepted


def _check_trajectory_speed(t: float, v: np.ndarray, limits: LimitsConfig) -> None:
    """The end-effector reference speed within the vehicle's limits: faster, it cannot be tracked (the
    arm is the redundancy, not a carrier of the trajectory), and the tracking error only grows."""
    horizontal, vertical = math.hypot(float(v[0]), float(v[1])), abs(float(v[2]))
    for speed, limit, key in (
        (horizontal, limits.horizontal_mps, "horizontal"),
        (vertical, limits.vertical_mps, "vertical"),
    ):
        if speed > limit * (1.0 + _SPEED_TOLERANCE):
            problem = (
                f"its {key} speed reaches {speed:.3g} m/s at t = {t:.1f} s, above limits.{key}_mps = {g(limit)}: "
                "a slower time_scale, or higher limits"
            )
            raise Invalid("trajectory.trajectory", problem)


def _check_timeouts(to: TimeoutsConfig, fc: FlightControllerConfig) -> None:
    age = to.telemetry_max_age_s
    if age < 2.0 / fc.telemetry_rate_hz:
        raise Invalid(
            "timeouts.telemetry_max_age_s",
            f"must be at least two telemetry periods (2 / flight_controller.telemetry_rate_hz = "
            f"{g(2.0 / fc.telemetry_rate_hz)} s), got {g(age)}",
        )
    if to.link_lost_s < age:
        raise Invalid(
            "timeouts.link_lost_s", f"must be >= timeouts.telemetry_max_age_s = {g(age)}, got {g(to.link_lost_s)}"
        )


def _check_telemetry_age_periods(to: TimeoutsConfig, fc: FlightControllerConfig) -> None:
    """``telemetry_max_age_s`` at most ``TELEMETRY_MAX_PERIODS`` telemetry periods: telemetry that old is lost."""
    most = TELEMETRY_MAX_PERIODS / fc.telemetry_rate_hz
    if to.telemetry_max_age_s > most:
        problem = (
            f"must be at most {TELEMETRY_MAX_PERIODS} telemetry periods ({TELEMETRY_MAX_PERIODS} / "
            f"flight_controller.telemetry_rate_hz = {g(most)} s), got {g(to.telemetry_max_age_s)}"
        )
        raise Invalid("timeouts.telemetry_max_age_s", problem)


def _check_servo_reads_within_watchdog(to: TimeoutsConfig, arm: ArmConfig, control: ControlConfig) -> None:
    """The failed-read failsafe fires before the servos' Bus Watchdog stops them by itself:
    ``servo_read_failures / rate_hz < bus_watchdog_ms``."""
    span_ms = 1e3 * to.servo_read_failures / control.rate_hz
    if not span_ms < arm.bus_watchdog_ms:
        problem = (
            f"{to.servo_read_failures} failed reads x {g(1e3 / control.rate_hz)} ms (1 / control.rate_hz) = "
            f"{g(span_ms)} ms must be shorter than arm.bus_watchdog_ms = {arm.bus_watchdog_ms}: the servos would "
            "stop before the failsafe says why"
        )
        raise Invalid("timeouts.servo_read_failures", problem)


def _check_stall_within_watchdog(to: TimeoutsConfig, arm: ArmConfig) -> None:
    """A stalled loop is caught (hold) before the servos' Bus Watchdog stops them: ``loop_stall_s < watchdog``."""
    if not 1e3 * to.loop_stall_s < arm.bus_watchdog_ms:
        problem = f"must be shorter than arm.bus_watchdog_ms = {arm.bus_watchdog_ms} ms, got {g(to.loop_stall_s)} s"
        raise Invalid("timeouts.loop_stall_s", problem)


def _check_fence_floor(fence: GeofenceConfig) -> None:
    """The fence's floor at or above the take-off point (z = 0): a floor below it never stops a descent."""
    if fence.min_m[2] < 0:
        problem = f"the floor must be at or above the take-off point (>= 0), got {g(fence.min_m[2])}"
        raise Invalid("geofence.min_m[2]", problem)


def _check_fence_ceiling(fence: GeofenceConfig) -> None:
    """The fence's ceiling at most ``FENCE_CEILING_M`` above the take-off point."""
    if fence.max_m[2] > FENCE_CEILING_M:
        problem = (
            f"the ceiling must be at most {g(FENCE_CEILING_M)} m above the take-off point, got {g(fence.max_m[2])}"
        )
        raise Invalid("geofence.max_m[2]", problem)


def _check_log(log: LogConfig) -> None:
    if not log.dir.strip():
        raise Invalid("log.dir", 'must not be empty, e.g. "/var/log/aerial-companion"')


def _check_paths_have_no_nul(paths: dict[str, str]) -> None:
    """A path with a NUL character (TOML's ``\\u0000``) cannot name a file: the OS refuses it when it is opened."""
    for key, path in paths.items():
        if "\0" in path:
            shown = show(path.replace("\0", "\\u0000"))
            raise Invalid(key, f"must not contain a NUL character (\\u0000), got {shown}")


def _check_status(status: StatusConfig) -> None:
    n = len(os.fsencode(status.socket))
    if n > 107:
        raise Invalid("status.socket", f"must be at most 107 bytes (the AF_UNIX limit), got {n}")
    if not status.live_host.strip():
        raise Invalid("status.live_host", 'must not be empty, e.g. "127.0.0.1" (this machine only)')


def _land_at_end(t: Table, v: dict[str, Any]) -> bool:
    return t.boolean("land_at_end", v["policy"] == "sitl")


def _check_arming(arming: ArmingConfig, fence: GeofenceConfig) -> None:
    alt = arming.takeoff_alt_m
    if arming.policy == "sitl" and not fence.min_m[2] <= alt <= fence.max_m[2]:
        z_range = f"{g(fence.min_m[2])}..{g(fence.max_m[2])}"
        raise Invalid("arming.takeoff_alt_m", f"must be inside the geofence's z range {z_range}, got {g(alt)}")


def _check_model(model: ModelConfig) -> None:
    if model.base_parameter_table:
        try:
            load_table(model.base_parameter_table)
        except (ValueError, OSError) as e:
            problem = f"{e} (write one with `companion identify LOG -o FILE`)"
            raise Invalid("model.base_parameter_table", problem) from None


def _check_arm_port(arm: ArmConfig, arming: ArmingConfig) -> None:
    if arm.port == "" and arming.policy != "sitl":
        problem = 'empty: name the bus adapter, e.g. "/dev/dynamixel" ("" only with arming.policy "sitl")'
        raise Invalid("arm.port", problem)


def _check_bus_rate(arm: ArmConfig, control: ControlConfig) -> None:
    bus_s, period_s = _BUS_BITS_PER_CYCLE / arm.baud, 1.0 / control.rate_hz
    if bus_s > 0.5 * period_s:
        raise Invalid(
            "arm.baud",
            f"{arm.baud} baud needs ~{bus_s * 1e3:.0f} ms per cycle for 3 servos, more than half the "
            f"{period_s * 1e3:.0f} ms cycle of control.rate_hz = {g(control.rate_hz)}: "
            "use 1000000 or more, or a lower rate",
        )
