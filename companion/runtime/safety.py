"""Failsafe triggers: the checks the control loop runs on every cycle (pure, no I/O).

DESIGN.md, "Operational decisions" and "Safety rules": a failsafe fires on
stale telemetry, a servo fault or health alarm, NaN/inf, a geofence breach, a
joint limit, or a stalled loop; ``companion.runtime.gates`` adds ``glitch``
(an implausible jump or a sample from the future) and ``tracking_error``. This module turns one cycle's observations
(`Observation`) into the tuple of triggers that are active now
(`check`); the state machine (``state_machine.py``) decides what to do with
them. Every trigger carries a one-line reason for the log.

It also holds `fence_clamp`, the geofence applied to the tracking command.

Frames: positions are ENU relative to the take-off point [m], joint angles in
radians, like the rest of ``companion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.model.kinematics import body_to_world, world_to_body

FENCE_MARGIN_M = 0.3
"""Within this distance of a geofence wall, velocity towards the wall is zeroed (`fence_clamp`) [m]."""

TRIGGERS = (
    "stalled_loop",
    "stale_telemetry",
    "nonfinite",
    "servo_read",
    "servo_health",
    "joint_limit",
    "geofence",
    "glitch",
    "tracking_error",
)
"""Trigger names, in the order their reasons are reported when several fire at once."""


@dataclass(frozen=True)
class Trigger:
    """One active failsafe condition.

    Attributes
    ----------
    name : str
        One of `TRIGGERS`.
    reason : str
        One line for a human, e.g. ``"telemetry stale: position 0.31 s old (limit 0.2 s)"``.
    """

    name: str
    reason: str


@dataclass(frozen=True)
class SafetyLimits:
    """The thresholds of the checks (from the config's ``[timeouts]``, ``[arm]``, ``[geofence]``).

    Attributes
    ----------
    telemetry_max_age_s : float
        Position/velocity or attitude older than this is stale [s].
    servo_read_failures : int
        This many consecutive failed arm reads fire the trigger.
    joint_min, joint_max : tuple of float, shape (3,)
        Software joint limits [rad].
    fence_min, fence_max : tuple of float, shape (3,)
        Geofence box, ENU relative to the take-off point [m].
    max_temperature_c : float
        Servo temperature alarm [deg C].
    min_voltage_v, max_voltage_v : float
        Servo input-voltage window [V].
    loop_stall_s : float
        A cycle later than this (or a watchdog hold) is a stalled loop [s].
    """

    telemetry_max_age_s: float = 0.2
    servo_read_failures: int = 2
    joint_min: tuple[float, float, float] = (-math.pi, -math.pi / 2, -2.6)
    joint_max: tuple[float, float, float] = (math.pi, math.pi / 2, 2.6)
    fence_min: tuple[float, float, float] = (-10.0, -10.0, 0.5)
    fence_max: tuple[float, float, float] = (10.0, 10.0, 8.0)
    max_temperature_c: float = 70.0
    min_voltage_v: float = 10.5
    max_voltage_v: float = 16.0
    loop_stall_s: float = 0.05

    @classmethod
    def from_config(cls, cfg) -> SafetyLimits:
        """The limits of a ``companion.config.Config``."""
        return cls(
            telemetry_max_age_s=cfg.timeouts.telemetry_max_age_s,
            servo_read_failures=cfg.timeouts.servo_read_failures,
            joint_min=tuple(cfg.arm.joint_min_rad),
            joint_max=tuple(cfg.arm.joint_max_rad),
            fence_min=tuple(cfg.geofence.min_m),
            fence_max=tuple(cfg.geofence.max_m),
            max_temperature_c=cfg.arm.max_temperature_c,
            min_voltage_v=cfg.arm.min_voltage_v,
            max_voltage_v=cfg.arm.max_voltage_v,
            loop_stall_s=cfg.timeouts.loop_stall_s,
        )


@dataclass
class Observation:
    """What one cycle saw, as far as the failsafe checks are concerned.

    Attributes
    ----------
    position_age_s, attitude_age_s : float
        Age of the newest position/velocity and attitude samples [s] (inf if never received).
    nonfinite : tuple of str
        Names of telemetry / arm fields that hold NaN or inf (empty when all finite).
    servo_failures : int
        Consecutive failed arm reads, including this cycle's.
    servo_error : str
        The newest read error (names the servo), "" if none.
    health_alarm : str
        The newest servo-health alarm (`health_alarm`), "" if none.
    in_air : bool
        The geofence is checked only in the air (on the ground the vehicle sits below its floor).
    vehicle_position, ee_position : ndarray, shape (3,)
        ENU relative to the take-off point [m].
    joints : ndarray, shape (3,)
        Joint angles [rad].
    stall_s : float
        How long the loop was stalled [s] (0 when it was not).
    """

    position_age_s: float = 0.0
    attitude_age_s: float = 0.0
    nonfinite: tuple[str, ...] = ()
    servo_failures: int = 0
    servo_error: str = ""
    health_alarm: str = ""
    in_air: bool = False
    vehicle_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ee_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    joints: np.ndarray = field(default_factory=lambda: np.zeros(3))
    stall_s: float = 0.0


def check(limits: SafetyLimits, obs: Observation) -> tuple[Trigger, ...]:
    """All failsafe triggers active in ``obs``, in the order of `TRIGGERS`.

    Parameters
    ----------
    limits : SafetyLimits
    obs : Observation

    Returns
    -------
    tuple of Trigger
        Empty when nothing is wrong.
    """
    out: list[Trigger] = []
    if obs.stall_s > 0.0:
        out.append(
            Trigger("stalled_loop", f"stalled loop: no cycle for {obs.stall_s:.3f} s (limit {limits.loop_stall_s:g} s)")
        )
    age = max(obs.position_age_s, obs.attitude_age_s)
    if not age <= limits.telemetry_max_age_s:  # NaN-safe
        which = "position" if obs.position_age_s >= obs.attitude_age_s else "attitude"
        out.append(
            Trigger(
                "stale_telemetry", f"telemetry stale: {which} {_age(age)} old (limit {limits.telemetry_max_age_s:g} s)"
            )
        )
    if obs.nonfinite:
        out.append(Trigger("nonfinite", f"NaN/inf in {', '.join(obs.nonfinite)}"))
    if obs.servo_failures >= limits.servo_read_failures:
        out.append(
            Trigger(
                "servo_read",
                f"servo read failed {obs.servo_failures} times in a row "
                f"(limit {limits.servo_read_failures}): {obs.servo_error or 'no detail'}",
            )
        )
    if obs.health_alarm:
        out.append(Trigger("servo_health", f"servo health alarm: {obs.health_alarm}"))
    if not obs.nonfinite:
        joint = joint_limit_violation(limits, obs.joints)
        if joint:
            out.append(Trigger("joint_limit", joint))
        if obs.in_air:
            fence = geofence_violation(limits, obs.vehicle_position, obs.ee_position)
            if fence:
                out.append(Trigger("geofence", fence))
    return tuple(out)


def merge_triggers(a: tuple[Trigger, ...], b) -> tuple[Trigger, ...]:
    """``a`` and ``b`` (an iterable of Trigger or None) in the order of `TRIGGERS`; ``a`` if ``b`` adds none."""
    extra = [tr for tr in b if tr is not None]
    if not extra:
        return a
    return tuple(sorted(a + tuple(extra), key=lambda tr: TRIGGERS.index(tr.name)))


def _age(age: float) -> str:
    return "never received" if not math.isfinite(age) else f"{age:.3f} s"


def nonfinite_fields(**values) -> tuple[str, ...]:
    """Names of the keyword arguments (floats or arrays) that contain NaN or inf.

    Fast path: the sum of everything is finite when every value is (one pass of
    cheap additions); only then is each value checked on its own.
    """
    total = 0.0
    for v in values.values():
        total += sum(v.tolist()) if isinstance(v, np.ndarray) else v  # Python floats: no numpy warnings
    if math.isfinite(total):
        return ()
    return tuple(name for name, v in values.items() if not np.all(np.isfinite(v)))


def joint_limit_violation(limits: SafetyLimits, q: np.ndarray) -> str:
    """The first joint outside its software limits, as a reason ("" if none)."""
    x = _floats(q)
    for j in range(3):
        if not limits.joint_min[j] <= x[j] <= limits.joint_max[j]:
            return (
                f"joint limit: joint {j + 1} at {x[j]:.3f} rad, allowed "
                f"{limits.joint_min[j]:.3f}..{limits.joint_max[j]:.3f} rad"
            )
    return ""


def geofence_violation(limits: SafetyLimits, vehicle: np.ndarray, ee: np.ndarray) -> str:
    """Vehicle or end-effector outside the geofence box, as a reason ("" if inside)."""
    lo, hi = limits.fence_min, limits.fence_max
    for name, p in (("vehicle", vehicle), ("end-effector", ee)):
        x = _floats(p)
        for i, axis in enumerate("xyz"):
            if not lo[i] <= x[i] <= hi[i]:
                return (
                    f"geofence: {name} {axis} = {x[i]:.2f} m outside "
                    f"{lo[i]:g}..{hi[i]:g} m (position {np.round(p, 2).tolist()} m from take-off)"
                )
    return ""


def _floats(x) -> list[float]:
    """An array (or sequence) as a list of Python floats: the checks compare floats, no numpy call per element."""
    return x.tolist() if isinstance(x, np.ndarray) else [float(c) for c in x]


def fence_clamp(
    cmd: np.ndarray, q: np.ndarray, fence_min: np.ndarray, fence_max: np.ndarray, margin: float = FENCE_MARGIN_M
) -> np.ndarray:
    """Zero the world-frame velocity components that point out of the geofence near a wall.

    Only removes components, so a saturated command stays saturated.

    Parameters
    ----------
    cmd : ndarray, shape (4,)
        ``[forward, left, up, yaw rate]`` in the yaw-rotated body frame [m/s, rad/s].
    q : ndarray, shape (7,)
        The state; ``q[0:3]`` ENU from the take-off point [m], ``q[3]`` the yaw [rad].
    fence_min, fence_max : ndarray, shape (3,)
        The geofence box, ENU from the take-off point [m].
    margin : float
        Distance from a wall within which outward components are zeroed [m].

    Returns
    -------
    ndarray, shape (4,)
        ``cmd`` itself when nothing is clamped, else a new array [m/s, rad/s].
    """
    c, x, lo, hi = _floats(cmd), _floats(q), _floats(fence_min), _floats(fence_max)
    east, north = body_to_world(x[3], c[0], c[1])
    w = [east, north, c[2]]
    clamped = False
    for i in range(3):
        if (x[i] >= hi[i] - margin and w[i] > 0) or (x[i] <= lo[i] + margin and w[i] < 0):
            w[i] = 0.0
            clamped = True
    if not clamped:
        return cmd
    forward, left = world_to_body(x[3], w[0], w[1])
    return np.array([forward, left, w[2], c[3]])


def hardware_error_alarm(ids, hardware_error) -> str:
    """The first servo with Hardware Error Status bits set, as a reason ("" if none)."""
    for sid, bits in zip(ids, hardware_error, strict=True):
        if bits:
            return f"servo {sid}: hardware error status 0x{int(bits):02x} (clears only on reboot)"
    return ""


def health_alarm(limits: SafetyLimits, ids, temperature_c, voltage_v, hardware_error) -> str:
    """The first servo-health alarm of one health sample, as a reason ("" if healthy).

    Parameters
    ----------
    limits : SafetyLimits
    ids : sequence of int
        Servo ids, in the order of the other sequences.
    temperature_c, voltage_v : sequence of float
    hardware_error : sequence of int
        Hardware Error Status bits (0 = none).
    """
    hw = hardware_error_alarm(ids, hardware_error)
    if hw:
        return hw
    for i, sid in enumerate(ids):
        if not temperature_c[i] <= limits.max_temperature_c:
            return f"servo {sid}: temperature {temperature_c[i]:.0f} C above {limits.max_temperature_c:g} C"
        if not limits.min_voltage_v <= voltage_v[i] <= limits.max_voltage_v:
            return (
                f"servo {sid}: input voltage {voltage_v[i]:.1f} V outside "
                f"{limits.min_voltage_v:g}..{limits.max_voltage_v:g} V"
            )
    return ""
