"""The links' own config records: ``[flight_controller]`` (MAVSDK) and ``[arm]`` (the Dynamixel bus).

A link takes only its record (``DynamixelArmLink(cfg.arm)``), so importing a link loads neither the
controller nor the model. Each record reads itself from its TOML table (``read_flight_controller``,
``read_arm``) through ``companion.schema``; ``companion.config`` aggregates them with the other
sections and adds the rules that span sections (the bus must fit in the control period, an empty
``arm.port`` only for SITL).

Units: SI, radians. Joint convention: ``servo_angle = offset + direction * q``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from companion.schema import Invalid, Table, g, keys_of, read_section, section, setting, show

URL_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp", "serial")
"""MAVSDK connection-URL schemes accepted for ``flight_controller.url``."""

BAUD_RATES = (57600, 115200, 1000000, 2000000, 3000000, 4000000)
"""Dynamixel X-series bus rates accepted for ``arm.baud`` [baud]."""

BUS_BYTES_PER_CYCLE = 29 + 17 + 3 * (11 + 8)
"""Arm bus bytes of a control cycle (103): the Sync Write of Goal Velocity (29), the Sync Read request (17) and three
status packets of Present Velocity + Position (11 + 8 each); 10 bits a byte on the wire."""

WIDEST_CYCLE_BYTES = 29 + 25 + (11 + 21) + 2 * (11 + 8)
"""Arm bus bytes of the widest control cycle (124): the one whose read is a Bulk Read (request 25) that takes one
servo's health registers 126..146 (21 bytes) and the other two's Present Velocity + Position, every
``WIDE_READ_S / 3`` (``companion.links.arm_dynamixel``). The config's rule (the bus time of a cycle at most half its
period) counts this cycle."""

SETPOINT_SEND = ("thread", "inline")
"""``flight_controller.setpoint_send`` values."""

SIGNING = ("off", "on")
"""``flight_controller.signing`` values (MAVLink 2 message signing, companion/links/signing.py)."""

TWO_PI = 2.0 * math.pi

SERVO_TURN_RAD = (0.0, TWO_PI)
"""Servo angles of one turn [rad]: Present Position ticks 0..4095 (4096 wraps to 0), the X-series' position
range and its Min/Max Position Limit registers' (addr. 52/48) widest setting."""

SERVO_TEMPERATURE_LIMIT_C = 80.0
"""X-series Temperature Limit (addr. 31), factory value [deg C]: the servo shuts its torque off above it."""

SERVO_VOLTAGE_LIMITS_V = (9.5, 16.0)
"""XM430's Min/Max Voltage Limit (addr. 34/32), factory values [V]: the servo shuts its torque off outside."""


@section
@dataclass(frozen=True)
class FlightControllerConfig:
    """``[flight_controller]``: the MAVSDK link to PX4.

    ``setpoint_send``: ``"thread"`` (default): the control thread hands each setpoint to a sender
    thread, so a link that blocks (a serial TX buffer full) never holds the loop. ``"inline"``: the
    control thread sends it itself, ~0.3 ms sooner on UDP (bench/bench_fullstack.py: send -> arrival
    p50 0.27 vs 0.54 ms, p99 0.60 vs 1.16 ms); for UDP links (SITL, Ethernet) only.
    """

    url: str = setting(
        doc='MAVSDK connection URL, required (no safe default): "udpin://0.0.0.0:14540" (SITL, the onboard '
        'port), "serial:///dev/ttyAMA0:921600" (a UART, with its baud rate). Scheme one of URL_SCHEMES; UDP/TCP '
        'need an explicit host ("udpin://:14540" is refused by MAVSDK)',
        custom=True,
    )
    connect_retry_s: float = setting(
        2.0, gt=0, le=60, unit="s", doc="Pause between attempts to find the autopilot (retried for ever, standby)"
    )
    telemetry_rate_hz: float = setting(
        50.0, ge=1, le=250, unit="Hz", doc="Rate requested for local position/velocity (PX4 sends ~30 otherwise)"
    )
    command_timeout_s: float = setting(
        3.0, gt=0, le=30, unit="s", doc="Time to wait for a COMMAND_ACK (arm, take-off, mode changes)"
    )
    setpoint_send: str = setting(
        "thread",
        choices=SETPOINT_SEND,
        doc='Who sends the setpoints: a sender thread or the control thread; "inline" only on a UDP url '
        "(a serial or TCP write can block the control loop)",
    )
    signing: str = setting(
        "off",
        choices=SIGNING,
        doc='MAVLink 2 message signing on the autopilot link: "on" signs what the companion sends and drops '
        "every frame from the autopilot that does not verify. Off by default: PX4 1.14 (the shared flights) has "
        "no signing; turn it on for firmware with PX4-Autopilot PR 25284 once the key is provisioned "
        "(docs/airframe.md)",
    )
    signing_key_file: str = setting(
        "/etc/aerial-companion/mavlink-signing.key",
        doc="The 32-byte signing key (32 raw bytes or 64 hex digits), owner-only (mode 0600); read at start "
        'when signing = "on"',
    )


_URL = "flight_controller.url"
_SERIAL_EXAMPLE = "serial:///dev/ttyAMA0:921600"
_URL_EXAMPLE = f'"udpin://0.0.0.0:14540" (SITL) or "{_SERIAL_EXAMPLE}" (airframe UART)'
_HOST_PORT = re.compile(r"^(?P<host>[^:/\s]+):(?P<port>\d+)$")
_SERIAL = re.compile(r"^/[^:\s]+(:(?P<baud>\d+))?$")


def read_flight_controller(top: Table) -> FlightControllerConfig:
    """``[flight_controller]`` of the file ``top``; ``Invalid`` naming the key."""
    t = top.table("flight_controller", keys_of(FlightControllerConfig))
    fc = read_section(FlightControllerConfig, t, {"url": _url})
    check_signing_needs_serial_or_udp(fc)
    check_inline_only_on_udp(fc)
    return fc


def check_signing_needs_serial_or_udp(fc: FlightControllerConfig) -> None:
    """``signing = "on"`` needs a serial or UDP url: the signing proxy (companion/links/signing.py) speaks those."""
    if fc.signing == "on" and fc.url.startswith("tcp"):
        raise Invalid(
            "flight_controller.signing", f'"on" needs a serial or UDP url (the signing proxy), not {show(fc.url)}'
        )


UDP_SCHEMES = ("udpin", "udpout", "udp")
"""The schemes of ``URL_SCHEMES`` whose writes never block (``setpoint_send = "inline"`` is allowed)."""


def check_inline_only_on_udp(fc: FlightControllerConfig) -> None:
    """``setpoint_send = "inline"`` only on a UDP link: a serial or TCP write blocks when its buffer is full,
    and "inline" would then hold the control thread (the sender thread exists for that)."""
    scheme = fc.url.partition("://")[0]
    if fc.setpoint_send == "inline" and scheme not in UDP_SCHEMES:
        problem = f'"inline" is for UDP links only ({", ".join(UDP_SCHEMES)}), the url is {scheme}: use "thread"'
        raise Invalid("flight_controller.setpoint_send", problem)


def _url(t: Table, _: dict) -> str:
    if "url" not in t.data:
        raise Invalid(_URL, f"missing (no safe default: it names the autopilot), e.g. {_URL_EXAMPLE}")
    url = t.string("url", "")
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in URL_SCHEMES:
        raise Invalid(_URL, f"scheme must be one of {', '.join(URL_SCHEMES)}, got {show(url)}; e.g. {_URL_EXAMPLE}")
    if scheme == "serial":
        m = _SERIAL.fullmatch(rest)
        if not m or (m["baud"] is not None and int(m["baud"]) <= 0):
            raise Invalid(_URL, f'must be "serial://<device>[:<baud>]", e.g. "{_SERIAL_EXAMPLE}", got {show(url)}')
    else:
        m = _HOST_PORT.fullmatch(rest)
        if not m or not 1 <= int(m["port"]) <= 65535:
            problem = f'must be "{scheme}://<host>:<port>" (explicit host, port 1..65535), got {show(url)}'
            raise Invalid(_URL, problem)
    return url


@section
@dataclass(frozen=True)
class ArmConfig:
    """``[arm]``: the Dynamixel Protocol 2.0 bus and the three joints.

    Joint convention: ``servo_angle = offset + direction * q``, where ``servo_angle`` is Present
    Position x 2 pi / 4096 [rad] (0 at tick 0, the servo's centre tick 2048 is pi) and ``q`` the
    joint angle of the model [rad] (q1 about the body vertical, counter-clockwise seen from above;
    q2, q3 pitch in the arm plane, positive raises the tip). Vectors are ordered joint 1, 2, 3.
    Position limits (addr. 48/52) are ignored in velocity mode: leaving the software joint limits is
    a failsafe. The Bus Watchdog must exceed the longest pause the process can have (a full garbage
    collection took 73 ms on an x86 machine). The latency timer only helps if the FTDI latency_timer
    is 1 ms too.
    """

    port: str = setting(
        "/dev/dynamixel",
        doc='Serial device of the bus adapter. "" only with arming.policy = "sitl": the SITL runner fills in '
        "its pseudo-terminal",
    )
    baud: int = setting(
        1000000, choices=BAUD_RATES, unit="baud", doc="Bus rate (the factory 57600 cannot carry 100 Hz)"
    )
    ids: tuple[int, int, int] = setting((1, 2, 3), custom=True, doc="Servo IDs of joints 1, 2, 3: distinct, 0..252")
    offsets_rad: tuple[float, float, float] = setting(
        (math.pi, math.pi, math.pi),
        ge=0,
        le=TWO_PI,
        unit="rad",
        doc="Servo angle at joint zero: a position of the servo's one turn, 0..2 pi (ticks 0..4095)",
    )
    directions: tuple[int, int, int] = setting(
        (1, 1, 1), custom=True, doc="+1 or -1 each: sign of the servo angle for a positive joint angle"
    )
    joint_min_rad: tuple[float, float, float] = setting(
        (-math.pi, -math.pi / 2, -2.6),
        ge=-TWO_PI,
        le=TWO_PI,
        unit="rad",
        doc="Software joint limits, min < max; offset + direction x limit within the servo's one turn 0..2 pi",
    )
    joint_max_rad: tuple[float, float, float] = setting(
        (math.pi, math.pi / 2, 2.6),
        ge=-TWO_PI,
        le=TWO_PI,
        unit="rad",
        doc="Software joint limits, min < max; offset + direction x limit within the servo's one turn 0..2 pi",
    )
    stow_rad: tuple[float, float, float] = setting(
        (0.0, 1.4, -2.3), unit="rad", doc="Joint angles for take-off and landing, within the joint limits"
    )
    q_d_rad: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0),
        unit="rad",
        doc="Desired joint configuration of the null-space task (paper eq. 12), within the joint limits",
    )
    bus_watchdog_ms: int = setting(
        200,
        ge=20,
        le=2540,
        unit="ms",
        doc="Bus Watchdog (addr. 98), multiple of 20: the servos stop by themselves after this long without a packet",
    )
    latency_timer_ms: float = setting(
        1.0,
        gt=0,
        le=16,
        unit="ms",
        doc="dynamixel-sdk's port_handler.LATENCY_TIMER (SDK default 16; a silent servo costs ~2 x this + 2 ms)",
    )
    health_rate_hz: float = setting(
        2.0,
        ge=0.1,
        le=10,
        unit="Hz",
        doc="Rate of the servo health reads (temperature, voltage, motor current, errors)",
    )
    max_temperature_c: float = setting(
        70.0,
        ge=20,
        le=SERVO_TEMPERATURE_LIMIT_C,
        unit="deg C",
        doc="Servo temperature above which the health alarm fires; at most the servo's own Temperature Limit "
        "(addr. 31, 80 deg C), where it shuts itself down",
    )
    min_voltage_v: float = setting(
        10.5,
        ge=SERVO_VOLTAGE_LIMITS_V[0],
        le=SERVO_VOLTAGE_LIMITS_V[1],
        unit="V",
        doc="Input-voltage window of the health alarm, min; within the servo's own Min/Max Voltage Limit "
        "(addr. 32/34, 9.5..16 V), outside which it shuts itself down",
    )
    max_voltage_v: float = setting(
        16.0,
        ge=SERVO_VOLTAGE_LIMITS_V[0],
        le=SERVO_VOLTAGE_LIMITS_V[1],
        unit="V",
        doc="Input-voltage window of the health alarm, max (> min_voltage_v); within 9.5..16 V as min_voltage_v",
    )


def read_arm(top: Table) -> ArmConfig:
    """``[arm]`` of the file ``top``, with the rules between its keys; ``Invalid`` naming the key."""
    t = top.table("arm", keys_of(ArmConfig))
    arm = read_section(ArmConfig, t, {"ids": _ids, "directions": _directions})
    check_arm(arm)
    return arm


def _ids(t: Table, _: dict) -> tuple[int, ...]:
    ids = t.get("ids", list(ArmConfig.ids))
    ok = isinstance(ids, list) and len(ids) == 3
    ok = ok and all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i <= 252 for i in ids)
    if not ok or len(set(ids)) != 3:
        raise Invalid("arm.ids", f"must be 3 distinct integers 0..252, got {show(ids)}")
    return tuple(ids)


def _directions(t: Table, _: dict) -> tuple[int, ...]:
    d = t.get("directions", list(ArmConfig.directions))
    if not isinstance(d, list) or len(d) != 3 or not all(_is_int(s) and s in (1, -1) for s in d):
        raise Invalid("arm.directions", f"must be 3 integers, each 1 or -1, got {show(d)}")
    return tuple(d)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_arm(arm: ArmConfig) -> None:
    """The rules between ``[arm]``'s keys: min < max, poses within the limits, watchdog unit, voltages."""
    lo, hi = arm.joint_min_rad, arm.joint_max_rad
    for i in range(3):
        if not lo[i] < hi[i]:
            raise Invalid(f"arm.joint_max_rad[{i}]", f"must be > arm.joint_min_rad[{i}] = {g(lo[i])}, got {g(hi[i])}")
    for k in ("stow_rad", "q_d_rad"):
        q = getattr(arm, k)
        for i in range(3):
            if not lo[i] <= q[i] <= hi[i]:
                problem = f"must be within the joint limits {g(lo[i])}..{g(hi[i])}, got {g(q[i])}"
                raise Invalid(f"arm.{k}[{i}]", problem)
    if arm.bus_watchdog_ms % 20:
        problem = f"must be a multiple of 20 (the register's unit) in 20..2540, got {arm.bus_watchdog_ms}"
        raise Invalid("arm.bus_watchdog_ms", problem)
    check_joints_within_servo_turn(arm)
    if not arm.min_voltage_v < arm.max_voltage_v:
        problem = f"must be > arm.min_voltage_v = {g(arm.min_voltage_v)}, got {g(arm.max_voltage_v)}"
        raise Invalid("arm.max_voltage_v", problem)


def check_joints_within_servo_turn(arm: ArmConfig) -> None:
    """Each joint limit maps to a servo angle ``offset + direction * q`` inside the servo's one turn (0..2 pi).

    Beyond it the servo's position wraps (tick 4095 -> 0): the joint reading jumps by a turn and the software
    limit could never be seen, and the servo's own position limits cannot lie there either.
    """
    lo, hi = SERVO_TURN_RAD
    for k in ("joint_min_rad", "joint_max_rad"):
        for i in range(3):
            servo = arm.offsets_rad[i] + arm.directions[i] * getattr(arm, k)[i]
            if not lo <= servo <= hi:
                problem = (
                    f"servo angle arm.offsets_rad[{i}] + arm.directions[{i}] x this = {g(servo)} rad is outside "
                    f"the servo's one turn {g(lo)}..{g(hi)} rad (ticks 0..4095), got {g(getattr(arm, k)[i])}"
                )
                raise Invalid(f"arm.{k}[{i}]", problem)
