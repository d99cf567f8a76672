"""Every frame, sign and unit conversion between the product and PX4 / MAVSDK.

The product works in ENU (x east, y north, z up), body FLU (forward, left,
up), SI units and radians, yaw counter-clockwise from east. PX4 and MAVSDK
speak NED (x north, y east, z down), body FRD (forward, right, down), yaw
clockwise from north, and often degrees. This module is the only place in
``companion`` where one is turned into the other (DESIGN.md, "Frames and
units"); everything here is a pure function.

Summary of the conventions:

- position / velocity: ``(x_E, y_N, z_U) = (y_NED, x_NED, -z_NED)``
  (the map is its own inverse);
- yaw: ``psi_ENU = wrap(pi/2 - psi_NED)`` (and back, the same formula);
- yaw rate: ``r_ENU = -r_NED`` (a turn to the right, clockwise seen from
  above, is positive in NED and negative in ENU);
- body frame: ``(forward, right, down) = (forward, -left, -up)``;
- roll and pitch: FRD and FLU share the forward axis, and their lateral and
  vertical axes are both flipped, so ``roll_FLU = roll_FRD`` and
  ``pitch_FLU = -pitch_FRD`` (nose up is negative pitch about the left axis,
  positive about the right axis);
- PX4 custom modes: ``custom_mode = main << 16 | sub << 24``.
"""

from __future__ import annotations

import math

import numpy as np

from companion.links.base import LANDED_STATES, MODES

__all__ = [
    "PX4_MAIN_MODES",
    "PX4_AUTO_SUB_MODES",
    "wrap_angle",
    "ned_to_enu",
    "enu_to_ned",
    "yaw_ned_to_enu",
    "yaw_enu_to_ned",
    "yaw_deg_ned_to_enu",
    "yaw_enu_to_deg_ned",
    "yaw_rate_ned_to_enu",
    "yaw_rate_enu_to_ned",
    "yaw_rate_deg_ned_to_enu",
    "yaw_rate_enu_to_deg_ned",
    "roll_pitch_frd_to_flu",
    "body_flu_to_frd",
    "body_flu_to_frd_rad",
    "body_frd_to_flu",
    "frd_to_flu",
    "flu_to_frd",
    "px4_custom_mode",
    "split_px4_custom_mode",
    "decode_px4_mode",
    "mode_to_px4",
    "mavsdk_flight_mode_to_mode",
    "mavsdk_landed_state_to_landed",
    "mav_landed_state_to_landed",
]

_TWO_PI = 2.0 * math.pi

# PX4 main modes (px4_custom_mode.h, PX4_CUSTOM_MAIN_MODE_*).
PX4_MAIN_MODES = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
    "RATTITUDE": 8,
}
# PX4 AUTO sub-modes (PX4_CUSTOM_SUB_MODE_AUTO_*).
PX4_AUTO_SUB_MODES = {
    "READY": 1,
    "TAKEOFF": 2,
    "LOITER": 3,  # what MAVSDK and QGroundControl call "Hold"
    "MISSION": 4,
    "RTL": 5,
    "LAND": 6,
    "FOLLOW_TARGET": 8,
    "PRECLAND": 9,
}

# (main, sub) -> product mode; main modes whose sub-mode does not matter use sub None.
_PX4_TO_MODE = {
    (1, None): "manual",
    (2, None): "altitude",
    (3, None): "position",
    (6, None): "offboard",
    (4, 2): "takeoff",
    (4, 3): "hold",
    (4, 4): "mission",
    (4, 5): "return",
    (4, 6): "land",
    (4, 9): "land",  # precision land is a landing too
}
_MODE_TO_PX4 = {
    "manual": (1, 0),
    "altitude": (2, 0),
    "position": (3, 0),
    "offboard": (6, 0),
    "takeoff": (4, 2),
    "hold": (4, 3),
    "mission": (4, 4),
    "return": (4, 5),
    "land": (4, 6),
}


def wrap_angle(angle: float) -> float:
    """Wrap an angle into [-pi, pi).

    Parameters
    ----------
    angle : float
        Angle [rad], any value (NaN and inf give NaN).

    Returns
    -------
    float
        The same direction in [-pi, pi) [rad]; +pi maps to -pi.
    """
    a = math.fmod(float(angle) + math.pi, _TWO_PI)
    if a < 0.0:
        a += _TWO_PI
    a -= math.pi
    # fmod can round a value just below +pi up to +pi.
    return -math.pi if a >= math.pi else a


def ned_to_enu(v) -> np.ndarray:
    """A NED vector (position, velocity) in ENU.

    Parameters
    ----------
    v : array_like, shape (3,)
        (north, east, down) [any unit].

    Returns
    -------
    ndarray, shape (3,)
        (east, north, up) = (v[1], v[0], -v[2]).
    """
    n, e, d = (float(x) for x in v)
    return np.array([e, n, -d])


def enu_to_ned(v) -> np.ndarray:
    """An ENU vector in NED (the inverse of :func:`ned_to_enu`, the same swap).

    Parameters
    ----------
    v : array_like, shape (3,)
        (east, north, up).

    Returns
    -------
    ndarray, shape (3,)
        (north, east, down) = (v[1], v[0], -v[2]).
    """
    e, n, u = (float(x) for x in v)
    return np.array([n, e, -u])


def yaw_ned_to_enu(psi_ned: float) -> float:
    """Heading from NED (clockwise from north) to ENU (counter-clockwise from east).

    Parameters
    ----------
    psi_ned : float
        NED yaw [rad].

    Returns
    -------
    float
        ENU yaw ``wrap(pi/2 - psi_ned)`` in [-pi, pi) [rad].
    """
    return wrap_angle(0.5 * math.pi - float(psi_ned))


def yaw_enu_to_ned(psi_enu: float) -> float:
    """Heading from ENU to NED (the same reflection as :func:`yaw_ned_to_enu`).

    Parameters
    ----------
    psi_enu : float
        ENU yaw [rad].

    Returns
    -------
    float
        NED yaw ``wrap(pi/2 - psi_enu)`` in [-pi, pi) [rad].
    """
    return wrap_angle(0.5 * math.pi - float(psi_enu))


def yaw_deg_ned_to_enu(psi_ned_deg: float) -> float:
    """NED yaw in degrees (as MAVSDK's ``attitude_euler``) to ENU yaw in radians.

    Parameters
    ----------
    psi_ned_deg : float
        NED yaw [deg].

    Returns
    -------
    float
        ENU yaw in [-pi, pi) [rad].
    """
    return yaw_ned_to_enu(math.radians(float(psi_ned_deg)))


def yaw_enu_to_deg_ned(psi_enu: float) -> float:
    """ENU yaw [rad] to NED yaw in degrees, in [-180, 180).

    Parameters
    ----------
    psi_enu : float
        ENU yaw [rad].

    Returns
    -------
    float
        NED yaw [deg].
    """
    return math.degrees(yaw_enu_to_ned(psi_enu))


def yaw_rate_ned_to_enu(r_ned: float) -> float:
    """Yaw rate about NED down (clockwise positive) to ENU up (counter-clockwise positive).

    Parameters
    ----------
    r_ned : float
        Yaw rate, NED sign [rad/s].

    Returns
    -------
    float
        ``-r_ned`` [rad/s].
    """
    return -float(r_ned)


def yaw_rate_enu_to_ned(r_enu: float) -> float:
    """Yaw rate, ENU sign to NED sign (``-r``), both rad/s.

    Parameters
    ----------
    r_enu : float
        Yaw rate, ENU sign [rad/s].

    Returns
    -------
    float
        ``-r_enu`` [rad/s].
    """
    return -float(r_enu)


def yaw_rate_deg_ned_to_enu(r_ned_deg: float) -> float:
    """Yaw rate in deg/s with NED sign to rad/s with ENU sign.

    Parameters
    ----------
    r_ned_deg : float
        Yaw rate, NED sign [deg/s].

    Returns
    -------
    float
        ``-radians(r_ned_deg)`` [rad/s].
    """
    return -math.radians(float(r_ned_deg))


def yaw_rate_enu_to_deg_ned(r_enu: float) -> float:
    """Yaw rate in rad/s with ENU sign to deg/s with NED sign (MAVSDK's ``yawspeed_deg_s``).

    Parameters
    ----------
    r_enu : float
        Yaw rate, ENU sign [rad/s].

    Returns
    -------
    float
        ``-degrees(r_enu)`` [deg/s].
    """
    return -math.degrees(float(r_enu))


def roll_pitch_frd_to_flu(roll_frd: float, pitch_frd: float) -> tuple[float, float]:
    """Roll and pitch of PX4's FRD body axes expressed about the FLU body axes.

    Parameters
    ----------
    roll_frd, pitch_frd : float
        Roll about forward, pitch about right (nose up positive) [rad].

    Returns
    -------
    tuple of float
        ``(roll_flu, pitch_flu) = (roll_frd, -pitch_frd)`` [rad]: roll is about
        the shared forward axis (right wing down positive in both, since
        rotating about +forward by the right-hand rule moves +right down and
        +left up); pitch about +left is nose down, so its sign flips.
    """
    return float(roll_frd), -float(pitch_frd)


def body_flu_to_frd(forward: float, left: float, up: float, yaw_rate_enu: float) -> tuple[float, float, float, float]:
    """A body velocity command in FLU / rad/s to MAVSDK's FRD / deg/s (VelocityBodyYawspeed).

    Parameters
    ----------
    forward, left, up : float
        Body velocity (FLU, yaw-rotated body frame) [m/s].
    yaw_rate_enu : float
        Yaw rate, counter-clockwise positive [rad/s].

    Returns
    -------
    tuple of float
        ``(forward, right, down, yawspeed_deg_s)`` with ``right = -left``,
        ``down = -up``, ``yawspeed_deg_s = -degrees(yaw_rate_enu)`` (clockwise
        positive, deg/s). Note that SET_POSITION_TARGET_LOCAL_NED wants the yaw
        rate in rad/s: use :func:`body_flu_to_frd_rad` for the wire.
    """
    return float(forward), -float(left), -float(up), -math.degrees(float(yaw_rate_enu))


def body_flu_to_frd_rad(
    forward: float, left: float, up: float, yaw_rate_enu: float
) -> tuple[float, float, float, float]:
    """Like :func:`body_flu_to_frd`, but the yaw rate stays in rad/s (NED sign).

    Parameters
    ----------
    forward, left, up : float
        Body velocity (FLU) [m/s].
    yaw_rate_enu : float
        Yaw rate, counter-clockwise positive [rad/s].

    Returns
    -------
    tuple of float
        ``(forward, -left, -up, -yaw_rate_enu)``: what SET_POSITION_TARGET_LOCAL_NED
        in MAV_FRAME_BODY_NED carries in vx, vy, vz [m/s] and yaw_rate [rad/s].
    """
    return float(forward), -float(left), -float(up), -float(yaw_rate_enu)


def body_frd_to_flu(
    forward: float, right: float, down: float, yawspeed_deg_s: float
) -> tuple[float, float, float, float]:
    """Inverse of :func:`body_flu_to_frd`.

    Parameters
    ----------
    forward, right, down : float
        Body velocity (FRD) [m/s].
    yawspeed_deg_s : float
        Yaw rate, clockwise positive [deg/s].

    Returns
    -------
    tuple of float
        ``(forward, left, up, yaw_rate_enu)`` [m/s, rad/s].
    """
    return float(forward), -float(right), -float(down), -math.radians(float(yawspeed_deg_s))


def flu_to_frd(v) -> np.ndarray:
    """A body-frame vector from FLU to FRD: (x, y, z) -> (x, -y, -z).

    Parameters
    ----------
    v : array_like, shape (3,)
        (forward, left, up).

    Returns
    -------
    ndarray, shape (3,)
        (forward, right, down).
    """
    x, y, z = (float(a) for a in v)
    return np.array([x, -y, -z])


def frd_to_flu(v) -> np.ndarray:
    """A body-frame vector from FRD to FLU (the same flip as :func:`flu_to_frd`).

    Parameters
    ----------
    v : array_like, shape (3,)
        (forward, right, down).

    Returns
    -------
    ndarray, shape (3,)
        (forward, left, up).
    """
    x, y, z = (float(a) for a in v)
    return np.array([x, -y, -z])


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT ``custom_mode`` of a PX4 main / sub mode.

    Parameters
    ----------
    main : int
        PX4 main mode (1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO, 6 OFFBOARD, ...).
    sub : int
        Sub-mode (AUTO: 1 READY, 2 TAKEOFF, 3 LOITER, 4 MISSION, 5 RTL, 6 LAND).

    Returns
    -------
    int
        ``main << 16 | sub << 24`` (byte 2 is the main mode, byte 3 the sub-mode).
    """
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def split_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode``.

    Parameters
    ----------
    custom_mode : int
        HEARTBEAT custom_mode.

    Returns
    -------
    tuple of int
        ``((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)``.
    """
    c = int(custom_mode)
    return (c >> 16) & 0xFF, (c >> 24) & 0xFF


def decode_px4_mode(custom_mode: int) -> str:
    """The product's mode (one of ``MODES``) of a PX4 HEARTBEAT ``custom_mode``.

    Parameters
    ----------
    custom_mode : int
        HEARTBEAT custom_mode (``main << 16 | sub << 24``).

    Returns
    -------
    str
        ``"offboard"``, ``"hold"`` (AUTO.LOITER), ``"position"``, ``"altitude"``,
        ``"manual"``, ``"takeoff"``, ``"land"``, ``"return"``, ``"mission"``;
        ``"other"`` for a known main mode without a product name (ACRO,
        STABILIZED, AUTO.READY, ...), ``"unknown"`` for main mode 0 or anything
        else.
    """
    main, sub = split_px4_custom_mode(custom_mode)
    mode = _PX4_TO_MODE.get((main, None)) or _PX4_TO_MODE.get((main, sub))
    if mode is not None:
        return mode
    if main in PX4_MAIN_MODES.values():
        return "other"
    return "unknown"


def mode_to_px4(mode: str) -> tuple[int, int]:
    """(main, sub) PX4 mode for one of the product's modes, for MAV_CMD_DO_SET_MODE.

    Parameters
    ----------
    mode : str
        One of ``MODES`` that PX4 can be asked for.

    Returns
    -------
    tuple of int
        (main, sub); e.g. ``"offboard"`` -> (6, 0), ``"hold"`` -> (4, 3).

    Raises
    ------
    ValueError
        For ``"other"``, ``"unknown"`` or a name not in ``MODES``.
    """
    try:
        return _MODE_TO_PX4[mode]
    except KeyError:
        raise ValueError(f"no PX4 mode for {mode!r}") from None


# MAVSDK telemetry FlightMode (by name, so this module does not import mavsdk).
_MAVSDK_FLIGHT_MODE = {
    "UNKNOWN": "unknown",
    "READY": "other",
    "TAKEOFF": "takeoff",
    "HOLD": "hold",
    "MISSION": "mission",
    "RETURN_TO_LAUNCH": "return",
    "LAND": "land",
    "OFFBOARD": "offboard",
    "FOLLOW_ME": "other",
    "MANUAL": "manual",
    "ALTCTL": "altitude",
    "POSCTL": "position",
    "ACRO": "other",
    "STABILIZED": "other",
    "RATTITUDE": "other",
}


def mavsdk_flight_mode_to_mode(flight_mode) -> str:
    """MAVSDK's ``telemetry.FlightMode`` to one of ``MODES``.

    Parameters
    ----------
    flight_mode : mavsdk.plugins.telemetry.FlightMode or str
        The enum member (or its name).

    Returns
    -------
    str
        One of ``MODES``; ``"unknown"`` for anything not recognised.
    """
    name = getattr(flight_mode, "name", flight_mode)
    return _MAVSDK_FLIGHT_MODE.get(str(name), "unknown")


_MAVSDK_LANDED = {
    "UNKNOWN": "unknown",
    "ON_GROUND": "on_ground",
    "IN_AIR": "in_air",
    "TAKING_OFF": "taking_off",
    "LANDING": "landing",
}


def mavsdk_landed_state_to_landed(landed_state) -> str:
    """MAVSDK's ``telemetry.LandedState`` to one of ``LANDED_STATES``.

    Parameters
    ----------
    landed_state : mavsdk.plugins.telemetry.LandedState or str
        The enum member (or its name).

    Returns
    -------
    str
        One of ``LANDED_STATES``; ``"unknown"`` for anything not recognised.
    """
    name = getattr(landed_state, "name", landed_state)
    return _MAVSDK_LANDED.get(str(name), "unknown")


# MAVLink MAV_LANDED_STATE: 0 UNDEFINED, 1 ON_GROUND, 2 IN_AIR, 3 TAKEOFF, 4 LANDING.
_MAV_LANDED = {0: "unknown", 1: "on_ground", 2: "in_air", 3: "taking_off", 4: "landing"}


def mav_landed_state_to_landed(value: int) -> str:
    """MAVLink ``MAV_LANDED_STATE`` (EXTENDED_SYS_STATE.landed_state) to one of ``LANDED_STATES``.

    Parameters
    ----------
    value : int
        0 UNDEFINED, 1 ON_GROUND, 2 IN_AIR, 3 TAKEOFF, 4 LANDING.

    Returns
    -------
    str
        One of ``LANDED_STATES``.
    """
    return _MAV_LANDED.get(int(value), "unknown")


assert set(_PX4_TO_MODE.values()) <= set(MODES)
assert set(_MAVSDK_FLIGHT_MODE.values()) <= set(MODES)
assert set(_MAVSDK_LANDED.values()) <= set(LANDED_STATES)
