"""Dynamixel X-series units <-> SI: every servo unit conversion of the product, in one place.

Pure functions (no I/O), scalar or numpy-array in, same shape out. The register conventions are
those of the X-series control table (XM430-W350 e-manual, Protocol 2.0):

=====================  ====  =====  =========================================================
item                   addr  bytes  unit
=====================  ====  =====  =========================================================
Return Delay Time         9      1  2 us
Velocity Limit           44      4  0.229 rpm (unsigned, 0..1023)
Bus Watchdog             98      1  20 ms (signed: 0 off, 1..127 on, -1 = expired, latched)
Goal Velocity           104      4  0.229 rpm, signed 32-bit (two's complement)
Present Current         126      2  about 2.69 mA, signed 16-bit (positive: the servo's positive,
                                    counter-clockwise direction)
Present Velocity        128      4  0.229 rpm, signed 32-bit
Present Position        132      4  tick = 2 pi / 4096 rad, signed 32-bit (multi-turn in
                                    velocity and extended-position modes)
Present Input Voltage   144      2  0.1 V
Present Temperature     146      1  1 deg C
=====================  ====  =====  =========================================================

Joint convention (``companion.config.ArmConfig``)::

    servo_angle = offset + direction * q        servo_angle = ticks * 2 pi / 4096

with ``direction`` +1 or -1, so ``q = direction * (servo_angle - offset)``. Joint *rates*
carry the direction but no offset: ``servo_rate = direction * dq``.

Registers travel as unsigned little-endian bytes; ``dynamixel_sdk`` hands back unsigned
integers (``GroupSyncRead.getData``, ``read4ByteTxRx``), so every signed item goes through
``to_signed`` before it means anything (Present Velocity -1 arrives as 4294967295).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

TICKS_PER_REV = 4096
"""Position ticks per servo revolution."""

RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
"""Servo angle of one position tick [rad] (~1.534 mrad, 0.088 deg)."""

VELOCITY_UNIT_RPM = 0.229
"""One Goal/Present Velocity unit [rev/min]."""

RAD_S_PER_VELOCITY_UNIT = VELOCITY_UNIT_RPM * 2.0 * math.pi / 60.0
"""One Goal/Present Velocity unit [rad/s] (~0.02398)."""

CURRENT_UNIT_A = 2.69e-3
"""One Goal/Present Current unit [A] (XM430-W350 e-manual: "about 2.69 mA"; Current Limit 1193 = 3.21 A)."""

LEGACY_LOAD_UNIT_PCT = 0.1
"""The unit logs before the rename applied to address 126 (``ServoHealth.load_pct``): 0.1 "%" a register unit.

126 is Present Current on the XM430 (Present Load, 0.1 % of the maximum torque, is the XL430 / XC430 / MX-28
name of that address); the old logged "percent" is the raw register value times 0.1 (`legacy_load_pct_to_amps`).
"""

VOLTAGE_UNIT_V = 0.1
"""One Present Input Voltage unit [V]."""

TEMPERATURE_UNIT_C = 1.0
"""One Present Temperature unit [deg C]."""

RETURN_DELAY_UNIT_US = 2.0
"""One Return Delay Time unit [us] (factory value 250 = 500 us)."""

BUS_WATCHDOG_UNIT_MS = 20
"""One Bus Watchdog unit [ms]; register range 1..127 (20..2540 ms), 0 = off."""

BUS_WATCHDOG_EXPIRED = -1
"""Bus Watchdog value after it expired (the register byte reads 0xFF): latched until 0 is written."""

VELOCITY_LIMIT_MAX_UNITS = 1023
"""Largest Velocity Limit (addr. 44) the X-series accept [units]."""


# --------------------------------------------------------------------------- two's complement


def to_signed(value, bits: int = 32):
    """Interpret an unsigned register value as a two's-complement signed integer.

    Parameters
    ----------
    value : int or array_like of int
        Register content as the SDK returns it, 0 .. 2**bits - 1 (higher bits are ignored).
    bits : int
        Width of the item: 8, 16 or 32.

    Returns
    -------
    int or ndarray of int64
        The signed value, -2**(bits-1) .. 2**(bits-1) - 1. E.g. ``to_signed(0xFFFFFFFF) == -1``,
        ``to_signed(0xFF, 8) == -1``.
    """
    mask, half = (1 << bits) - 1, 1 << (bits - 1)
    if np.ndim(value) == 0:
        v = int(value) & mask
        return v - (1 << bits) if v >= half else v
    arr = np.asarray(value, dtype=np.int64) & mask
    return np.where(arr >= half, arr - (1 << bits), arr)


def to_unsigned(value, bits: int = 32):
    """Encode a signed integer as the unsigned register value (two's complement).

    Parameters
    ----------
    value : int or array_like of int
        -2**(bits-1) .. 2**bits - 1 (an already unsigned value passes unchanged).
    bits : int
        Width of the item: 8, 16 or 32.

    Returns
    -------
    int or ndarray of int64
        0 .. 2**bits - 1. E.g. ``to_unsigned(-42) == 0xFFFFFFD6``.

    Raises
    ------
    ValueError
        If the value does not fit in ``bits`` bits.
    """
    lo, hi = -(1 << (bits - 1)), (1 << bits) - 1
    if np.ndim(value) == 0:
        v = int(value)
        if not lo <= v <= hi:
            raise ValueError(f"{v} does not fit in {bits} bits")
        return v & hi
    arr = np.asarray(value, dtype=np.int64)
    if np.any((arr < lo) | (arr > hi)):
        raise ValueError(f"{arr} does not fit in {bits} bits")
    return arr & hi


def int32_to_bytes(value: int) -> list[int]:
    """The four little-endian bytes of a signed or unsigned 32-bit value (as GroupSyncWrite wants).

    Parameters
    ----------
    value : int
        -2**31 .. 2**32 - 1.

    Returns
    -------
    list of int, length 4
        E.g. ``int32_to_bytes(-42) == [0xD6, 0xFF, 0xFF, 0xFF]``.
    """
    u = to_unsigned(int(value), 32)
    return [u & 0xFF, (u >> 8) & 0xFF, (u >> 16) & 0xFF, (u >> 24) & 0xFF]


def int32_from_bytes(data, signed: bool = True) -> int:
    """A 32-bit value from four little-endian bytes.

    Parameters
    ----------
    data : sequence of int, length >= 4
        The bytes (only the first four are used).
    signed : bool
        Two's complement (True) or unsigned.

    Returns
    -------
    int
    """
    u = data[0] | (data[1] << 8) | (data[2] << 16) | (data[3] << 24)
    return to_signed(u, 32) if signed else u


# --------------------------------------------------------------------------- position


def ticks_to_servo_angle(ticks):
    """Servo angle of a position in ticks.

    Parameters
    ----------
    ticks : int, float or array_like
        Signed position [ticks]; may exceed one turn (multi-turn modes). Use
        ``present_position_to_ticks`` first on a raw register value.

    Returns
    -------
    float or ndarray
        Servo angle [rad]: ``ticks * 2 pi / 4096`` (2048 ticks = pi).
    """
    return np.asarray(ticks, dtype=float) * RAD_PER_TICK if np.ndim(ticks) else float(ticks) * RAD_PER_TICK


def servo_angle_to_ticks(angle):
    """Nearest position in ticks of a servo angle.

    Parameters
    ----------
    angle : float or array_like
        Servo angle [rad].

    Returns
    -------
    int or ndarray of int64
        ``round(angle * 4096 / (2 pi))`` [ticks] (not wrapped into one turn).
    """
    t = np.rint(np.asarray(angle, dtype=float) / RAD_PER_TICK).astype(np.int64)
    return t if np.ndim(angle) else int(t)


def present_position_to_ticks(raw):
    """Signed ticks of a raw Present Position register value (unsigned 32-bit as the SDK returns it).

    Parameters
    ----------
    raw : int or array_like of int
        0 .. 2**32 - 1. Within one turn in position mode (0..4095); any signed 32-bit value in
        velocity mode (the servo counts turns; it restarts within one turn after power-up or
        reboot).

    Returns
    -------
    int or ndarray of int64
        E.g. ``present_position_to_ticks(0xFFFFF000) == -4096`` (minus one turn).
    """
    return to_signed(raw, 32)


def joint_to_servo_angle(q, offset, direction):
    """Servo angle of a joint angle: ``offset + direction * q``.

    Parameters
    ----------
    q : float or array_like
        Joint angle [rad].
    offset : float or array_like
        Servo angle at joint zero [rad].
    direction : int or array_like of int
        +1 or -1.

    Returns
    -------
    float or ndarray
        Servo angle [rad].
    """
    return np.add(offset, np.multiply(direction, q))


def servo_angle_to_joint(angle, offset, direction):
    """Joint angle of a servo angle: ``direction * (angle - offset)`` (direction is its own inverse).

    Parameters
    ----------
    angle : float or array_like
        Servo angle [rad].
    offset : float or array_like
        Servo angle at joint zero [rad].
    direction : int or array_like of int
        +1 or -1.

    Returns
    -------
    float or ndarray
        Joint angle [rad].
    """
    return np.multiply(direction, np.subtract(angle, offset))


def ticks_to_joint(ticks, offset, direction):
    """Joint angle [rad] of a signed position in ticks (``servo_angle_to_joint`` of ``ticks_to_servo_angle``)."""
    return servo_angle_to_joint(ticks_to_servo_angle(ticks), offset, direction)


def joint_to_ticks(q, offset, direction):
    """Nearest position in ticks of a joint angle [rad] (``servo_angle_to_ticks`` of ``joint_to_servo_angle``)."""
    return servo_angle_to_ticks(joint_to_servo_angle(q, offset, direction))


# --------------------------------------------------------------------------- velocity


def velocity_units_to_rad_s(units, direction=1):
    """Joint rate of a Goal/Present Velocity value.

    Parameters
    ----------
    units : int or array_like of int
        Velocity [0.229 rpm]: signed, or the raw unsigned 32-bit register value (two's
        complement is undone here: 4294967295 is -1).
    direction : int or array_like of int
        +1 or -1 (the joint's direction).

    Returns
    -------
    float or ndarray
        Joint rate [rad/s]: ``direction * units * 0.229 * 2 pi / 60``.
    """
    return np.multiply(direction, np.multiply(to_signed(units, 32), RAD_S_PER_VELOCITY_UNIT))


def rad_s_to_velocity_units(dq, direction=1, limit_units=None):
    """Goal Velocity command of a joint rate, rounded to the nearest unit and clamped.

    Parameters
    ----------
    dq : float or array_like
        Joint rate [rad/s]; NaN or +-inf give 0 (never send a non-finite command).
    direction : int or array_like of int
        +1 or -1 (the joint's direction).
    limit_units : int or array_like of int, optional
        Velocity Limit (addr. 44) [units]: the result is clamped to +-limit (a servo rejects a
        larger Goal Velocity with a data-range error, or silently in a Sync Write).

    Returns
    -------
    int or ndarray of int64
        Signed Goal Velocity [0.229 rpm] (encode with ``int32_to_bytes``). E.g. 2 pi rad/s
        (1 rev/s = 60 rpm) -> 262; -1 rad/s -> -42.
    """
    x = np.multiply(direction, np.asarray(dq, dtype=float)) / RAD_S_PER_VELOCITY_UNIT
    x = np.where(np.isfinite(x), x, 0.0)
    u = np.rint(np.clip(x, -(2.0**31), 2.0**31 - 1))
    if limit_units is not None:
        lim = np.abs(np.asarray(limit_units, dtype=float))
        u = np.clip(u, -lim, lim)
    u = u.astype(np.int64)
    return u if np.ndim(u) else int(u)


def goal_velocity_unit(dq: float, direction: int, limit_units: int) -> int:
    """`rad_s_to_velocity_units` of one joint on Python numbers: the same value, without numpy.

    The arm link's per-cycle Sync Write uses it (three numpy calls on 3-element arrays cost ~40 us
    a cycle; this ~1 us a joint).

    Parameters
    ----------
    dq : float
        Joint rate [rad/s]; NaN or +-inf give 0.
    direction : int
        +1 or -1 (the joint's direction).
    limit_units : int
        Velocity Limit (addr. 44) [units]: the result is clamped to +-limit.

    Returns
    -------
    int
        Signed Goal Velocity [0.229 rpm], rounded half to even as ``np.rint``.
    """
    x = direction * float(dq) / RAD_S_PER_VELOCITY_UNIT
    if not math.isfinite(x):
        return 0
    u = round(min(max(x, -(2.0**31)), 2.0**31 - 1))
    lim = abs(int(limit_units))
    return -lim if u < -lim else lim if u > lim else u


def present_to_joint(position_ticks: int, velocity_units: int, offset: float, direction: int) -> tuple[float, float]:
    """`ticks_to_joint` and `velocity_units_to_rad_s` of one servo on Python numbers (bit for bit the same).

    Parameters
    ----------
    position_ticks : int
        Signed Present Position [ticks].
    velocity_units : int
        Signed Present Velocity [0.229 rpm].
    offset : float
        Servo angle at joint zero [rad].
    direction : int
        +1 or -1.

    Returns
    -------
    tuple of float
        Joint angle [rad] and joint rate [rad/s].
    """
    q = direction * (float(position_ticks) * RAD_PER_TICK - offset)
    return q, direction * (velocity_units * RAD_S_PER_VELOCITY_UNIT)


# --------------------------------------------------------------------------- health items


def current_units_to_amps(raw, direction=1):
    """Present Current [A] of a raw 16-bit register value (address 126, signed, about 2.69 mA).

    Parameters
    ----------
    raw : int or array_like of int
        The register as read (unsigned 0..65535, or already signed).
    direction : int or array_like of int, optional
        +1 (default): the servo's own sign (positive = counter-clockwise, the direction of a positive Goal
        Current); the joint's ``direction`` gives the current in the joint's positive sense.

    Returns
    -------
    float or ndarray
        Motor current [A]. E.g. 0xFFF6 (-10) -> -0.0269 A; 1193 (the factory Current Limit) -> 3.209 A.
    """
    return np.multiply(direction, np.multiply(to_signed(raw, 16), CURRENT_UNIT_A))


def legacy_load_pct_to_amps(load_pct: ArrayLike) -> np.ndarray:
    """Present Current [A] of a ``load_pct`` logged before the rename (register value x 0.1): ``-1.0 -> -0.0269``.

    Servo sign, as logged (the old field carried no joint direction).
    """
    return np.asarray(load_pct, dtype=float) / LEGACY_LOAD_UNIT_PCT * CURRENT_UNIT_A


def voltage_to_volts(raw):
    """Present Input Voltage [V] of its register value (0.1 V): ``121 -> 12.1``."""
    return np.multiply(raw, VOLTAGE_UNIT_V)


def temperature_to_celsius(raw):
    """Present Temperature [deg C] of its register value (1 deg C)."""
    return np.multiply(raw, TEMPERATURE_UNIT_C)


def return_delay_us(raw):
    """Return Delay Time [us] of its register value (2 us): factory 250 -> 500 us."""
    return np.multiply(raw, RETURN_DELAY_UNIT_US)


def bus_watchdog_units(ms: int) -> int:
    """Bus Watchdog register value of a period in ms (units of 20 ms, 1..127; 0 switches it off).

    Raises
    ------
    ValueError
        If ``ms`` is not a multiple of 20 in 0..2540.
    """
    ms = int(ms)
    if ms % BUS_WATCHDOG_UNIT_MS or not 0 <= ms <= 127 * BUS_WATCHDOG_UNIT_MS:
        raise ValueError(f"bus watchdog must be a multiple of 20 ms in 0..2540, got {ms}")
    return ms // BUS_WATCHDOG_UNIT_MS


def bus_watchdog_ms(raw: int) -> int:
    """Bus Watchdog period [ms] of its register byte; -1 (byte 0xFF) means expired and latched."""
    v = to_signed(int(raw), 8)
    return BUS_WATCHDOG_EXPIRED if v < 0 else v * BUS_WATCHDOG_UNIT_MS


def rpm_to_velocity_units(rpm: float) -> float:
    """Velocity [0.229 rpm units] of a speed in rev/min (not rounded): 60 rpm -> 262.0."""
    return rpm / VELOCITY_UNIT_RPM
