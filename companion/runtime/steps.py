"""The steps of one control cycle (``companion.runtime.loop``), pure wherever they can be.

``ControlLoop._cycle`` is this sequence; every step can be called (and is tested) on its own:

1. read the links (the loop: ``FlightLink.latest()``, one ``ArmLink.read()``);
2. the state: `ArmReads.update` (failed reads, the last good sample, hardware-error alarms),
   `Home.latch` (the take-off point), `measured_state` (`assemble_state`, carried forward by
   the telemetry's age, and the end-effector position);
3. the plausibility gates (``companion.runtime.gates``: the gated vehicle sample and joints,
   ``glitch`` and ``tracking_error`` triggers, the gates' hold), the safety observation (`observe`,
   then ``safety.check``) and `links_healthy`; the state machine (``companion.runtime.state_machine``);
4. the command (`Commander`): in ``tracking`` the mission's reference and ``Controller.step``,
   kept inside the geofence (``safety.fence_clamp``); in ``ready`` and ``landed`` the stow law
   (`stow_command`); hold otherwise;
5. send (the loop);
6. after the send: the torque policy (`ArmPower.decide`, the loop does the bus I/O) and the
   log record (`cycle_record`, with `tilted_tip`).

Frames and units as in ``companion.model`` (ENU, yaw-rotated body frame, SI, radians).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.config import Config, controller_from_config
from companion.control import ControlOutput
from companion.control.estimate import predict_q
from companion.links.base import ArmSample, VehicleSample
from companion.model import ModelParams, body_to_world, forward_kinematics, world_to_body
from companion.record import CycleRecord, EventRecord
from companion.runtime import safety
from companion.runtime.servo_alarms import ServoAlarms
from companion.states import LandedState, OpState
from companion.trajectory import Mission, Reference

STOW_GAIN = 1.5
"""Gain of the stow P law [1/s]."""
STOW_SPEED = 0.5
"""Joint speed limit of the stow P law [rad/s] (also capped by ``limits.joints_rad_s``)."""
STOW_TOLERANCE = 0.05
"""Joints within this of the stow pose count as stowed [rad]."""
STOW_TIMEOUT_S = 5.0
"""In ``landed``, torque goes off this long after landing even if the arm is not stowed [s]."""
GROUND_SPEED_MAX = 0.2
"""The take-off point is latched from positions on the ground slower than this [m/s]."""


@dataclass(slots=True)
class ArmReads:
    """What the loop knows of the arm link's health (written by the control thread only).

    Attributes
    ----------
    consecutive_failures : int
        Failed reads in a row, including the newest (the ``servo_read`` trigger counts these).
    failures : int
        Failed reads over the whole run.
    longest_failures : int
        The longest run of consecutive failed reads.
    last_good : ArmSample or None
        The newest successful read (the joints of the state while a read fails).
    health_alarm : str
        The active servo-health alarms, "" if none: from a read's Hardware Error Status bits or
        from the low-rate health read in idle time (`alarms`).
    alarms : ServoAlarms
        The conditions behind ``health_alarm``, and their raised/cleared events.
    """

    consecutive_failures: int = 0
    failures: int = 0
    longest_failures: int = 0
    last_good: ArmSample | None = None
    health_alarm: str = ""
    alarms: ServoAlarms = field(default_factory=ServoAlarms)

    def update(self, a: ArmSample, ids) -> ArmSample:
        """Count one read ``a`` of servos ``ids``; return the sample the state is assembled from."""
        if a.ok:
            self.consecutive_failures = 0
            self.last_good = a
        else:
            self.consecutive_failures += 1
            self.failures += 1
            self.longest_failures = max(self.longest_failures, self.consecutive_failures)
        if a.ok and (self.alarms.read_bits or any(a.hardware_error)):
            self.health_alarm = self.alarms.on_read(ids, a.hardware_error)
        return self.last_good if self.last_good is not None else a


@dataclass(slots=True)
class Home:
    """The take-off point, the origin of ``q``'s position (ENU, PX4's local frame) [m]."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    latched: bool = False

    def latch(self, v: VehicleSample) -> bool:
        """Latch the position of a vehicle at rest on the ground; True the first time only."""
        if (
            v.landed_state == LandedState.ON_GROUND
            and math.hypot(*v.velocity) < GROUND_SPEED_MAX
            and np.all(np.isfinite(v.position))
        ):
            first = not self.latched
            self.position = v.position.copy()
            self.latched = True
            return first
        return False


@dataclass(slots=True)
class ArmPower:
    """The torque policy on the ground (`decide`): off once disarmed after a flight, on when armed.

    Attributes
    ----------
    torque_on : bool
        The servos' torque as last commanded.
    t_landed : float or None
        Run time the loop entered ``landed`` [s], None outside ``landed``.
    """

    torque_on: bool = True
    t_landed: float | None = None

    def decide(self, state: str, v: VehicleSample, t: float, stowed: bool) -> str:
        """``"off"``, ``"on"`` or ``""`` (nothing to do) for this cycle; updates `t_landed` only."""
        if state != OpState.LANDED:
            self.t_landed = None
            return ""
        if self.t_landed is None:
            self.t_landed = t
        on_ground = v.landed_state == LandedState.ON_GROUND
        if self.torque_on and on_ground and not v.armed and (stowed or t - self.t_landed > STOW_TIMEOUT_S):
            return "off"
        if not self.torque_on and v.armed and on_ground:
            return "on"
        return ""


@dataclass(slots=True)
class CycleStep:
    """What the computing part of one cycle (`ControlLoop._compute`) hands to the send and the record.

    Attributes
    ----------
    state : OpState
    events : list of EventRecord
        The state machine's events of this cycle.
    q, mu : ndarray, shape (7,)
        The state (`measured_state`).
    xi : ndarray, shape (3,)
        End-effector position of ``q`` [m], ENU.
    obs : safety.Observation
    ref : Reference or None
        The mission's reference (tracking only).
    out : ControlOutput or None
        The controller's output (tracking only); None until `output` builds it when the loop
        deferred it past the send (`pending`).
    mu_ref : ndarray, shape (7,)
        The command to send (FLU velocity, yaw rate, joint rates) [m/s, rad/s].
    phase : str
        The mission's phase ("" outside tracking).
    stowed : bool
        The joints are within ``STOW_TOLERANCE`` of the stow pose (set after the send by the loop).
    pending : callable or None
        Builds ``out`` (``Controller.output``) when the loop computed the command on the fast path.
    """

    state: OpState
    events: list[EventRecord]
    q: np.ndarray
    mu: np.ndarray
    xi: np.ndarray
    obs: safety.Observation
    ref: Reference | None
    out: ControlOutput | None
    mu_ref: np.ndarray
    phase: str
    stowed: bool
    pending: Callable[[], ControlOutput] | None = None

    def output(self) -> ControlOutput | None:
        """``out``, built now from `pending` if the loop deferred it (after the send)."""
        if self.out is None and self.pending is not None:
            self.out, self.pending = self.pending(), None
        return self.out


class Commander:
    """Step 3 of a cycle, the command: the mission and the controller in ``tracking``, else stow or hold.

    Owns what carries over from cycle to cycle (the mission, the controller's adaptive state);
    the command is a function of that and of the cycle's inputs.

    Parameters
    ----------
    cfg : Config
    params : ModelParams
        The controller's nominal parameters.
    """

    def __init__(self, cfg: Config, params: ModelParams) -> None:
        self.controller = controller_from_config(cfg, params)
        self.new_mission = cfg.trajectory.mission
        self.mission: Mission | None = None
        self.period_s = 1.0 / cfg.control.rate_hz
        self.stow = np.asarray(cfg.arm.stow_rad, dtype=float)
        self.stow_speed = np.minimum(STOW_SPEED, np.asarray(cfg.limits.joints_rad_s, dtype=float))
        self.fence_min = np.asarray(cfg.geofence.min_m, dtype=float)
        self.fence_max = np.asarray(cfg.geofence.max_m, dtype=float)
        self.last_state = OpState.STANDBY
        """The state of the newest command."""

    def reference(self, state: str, t: float) -> Reference | None:
        """The running mission's reference at ``t``, before the state machine (a "done" phase ends tracking)."""
        if state == OpState.TRACKING and self.mission is not None:
            return self.mission.sample(t)
        return None

    def command(
        self,
        state: OpState,
        entered_tracking: bool,
        t: float,
        q: np.ndarray,
        mu: np.ndarray,
        xi: np.ndarray,
        t_sample: float,
        ref: Reference | None,
        torque_on: bool,
        lazy: bool = False,
    ) -> tuple[np.ndarray, Reference | None, ControlOutput | None]:
        """The command of one cycle in ``state``.

        Parameters
        ----------
        state : OpState
            This cycle's state (after the state machine).
        entered_tracking : bool
            The state machine entered ``tracking`` in this cycle: the mission restarts from ``xi``.
        t : float
            Run time of the cycle [s].
        q, mu : ndarray, shape (7,)
            The state [m, rad; m/s, rad/s].
        xi : ndarray, shape (3,)
            End-effector position [m], ENU.
        t_sample : float
            Run time of the telemetry sample [s] (the controller's ``State.t``).
        ref : Reference or None
            `reference` of this cycle.
        torque_on : bool
            Outside tracking the joints are driven to the stow pose only with torque on.
        lazy : bool
            The loop's fast path: ``Controller.run`` (no Python object built) and ``out`` None even in
            tracking; ``self.controller.output()`` builds it later (after the send).

        Returns
        -------
        mu_ref : ndarray, shape (7,)
            Saturated, inside the geofence, finite (else zero) [m/s, rad/s].
        ref : Reference or None
            The reference tracked (None outside tracking).
        out : ControlOutput or None
            The controller's output (None outside tracking, and with ``lazy``).
        """
        out = None
        if state == OpState.TRACKING:
            if entered_tracking or self.mission is None:
                self.mission = self.new_mission()
                self.mission.start(t, xi)
                self.controller.reset()
                ref = None
            if ref is None:
                ref = self.mission.sample(t)
            mu_ref = self.controller.run(q, mu, t_sample, ref, self.period_s).copy()
            if not lazy:
                out = self.controller.output()
            # only removes components: stays saturated (the same array back when nothing is clamped)
            head = mu_ref[0:4]
            clamped = safety.fence_clamp(head, q, self.fence_min, self.fence_max)
            if clamped is not head:
                mu_ref[0:4] = clamped
        else:
            mu_ref = np.zeros(7)
            if self.last_state == OpState.TRACKING:
                self.controller.reset()
            if state in (OpState.READY, OpState.LANDED) and torque_on:
                mu_ref[4:7] = stow_command(q[4:7], self.stow, self.stow_speed)
        # never send NaN/inf (the controller already guards); the sum of Python floats: no numpy reduction
        if not math.isfinite(sum(mu_ref.tolist())):
            mu_ref = np.zeros(7)
        self.last_state = state
        return mu_ref, ref, out


def assemble_state(v: VehicleSample, a: ArmSample, home: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q = [x, y, z (ENU from the take-off point), psi, q1..q3]; mu = [u_l, u_m, u_n, omega, dq1..dq3].

    The body velocities are the ENU velocity rotated by -psi (``mu = T(q)^-1 q_dot``,
    `companion.model.world_to_body`); a yaw not received yet (NaN) or broken (inf) gives NaN.

    Parameters
    ----------
    v : VehicleSample
    a : ArmSample
    home : ndarray, shape (3,)
        The take-off point, ENU [m].

    Returns
    -------
    q, mu : ndarray, shape (7,)
        [m, rad] and [m/s, rad/s].
    """
    q, mu = _state_lists(v, a, home)
    return np.array(q), np.array(mu)


def _state_lists(v: VehicleSample, a: ArmSample, home: np.ndarray) -> tuple[list[float], list[float]]:
    """`assemble_state` as two lists of 7 Python floats (the same operations, no numpy call per element)."""
    px, py, pz = v.position.tolist()
    hx, hy, hz = home.tolist()
    vx, vy, vz = v.velocity.tolist()
    yaw = float(v.yaw)
    if math.isfinite(yaw):
        u, w = world_to_body(yaw, vx, vy)
    else:
        u = w = math.nan
    q = [px - hx, py - hy, pz - hz, yaw, *a.q.tolist()]
    mu = [u, w, vz, float(v.yaw_rate), *a.dq.tolist()]
    return q, mu


def measured_state(
    p: ModelParams, v: VehicleSample, a: ArmSample, home: np.ndarray, age_position: float, age_attitude: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 2: the state of this cycle, carried forward by the telemetry's age, and its end-effector.

    Position and yaw move forward by their age (`companion.control.estimate.predict_q`, as
    the lockstep simulator does; only the receive age is known here, not the autopilot's own
    latency) when everything is finite.

    Parameters
    ----------
    p : ModelParams
    v : VehicleSample
    a : ArmSample
        The arm sample to use (the last good one while reads fail).
    home : ndarray, shape (3,)
        The take-off point, ENU [m].
    age_position, age_attitude : float
        Ages of the position/velocity and of the attitude [s].

    Returns
    -------
    q, mu : ndarray, shape (7,)
        [m, rad], [m/s, rad/s].
    xi : ndarray, shape (3,)
        ``forward_kinematics(p, q)`` [m], ENU.
    """
    ql, mul = _state_lists(v, a, home)
    mu = np.array(mul)
    if all(map(math.isfinite, ql)) and all(map(math.isfinite, mul)):
        q = predict_q(np.array(ql), mu, age_position, age_attitude)
    elif any(map(math.isinf, ql)):  # math.cos(inf) raises (it killed the control thread): inf counts as NaN
        q = np.array([math.nan if math.isinf(x) else x for x in ql])
    else:
        q = np.array(ql)
    return q, mu, forward_kinematics(p, q)


def command_enu(q: np.ndarray, mu_ref: np.ndarray) -> tuple[np.ndarray | None, float]:
    """The vehicle part of a command in ENU, for the plausibility gates' prediction.

    Parameters
    ----------
    q : ndarray, shape (7,)
        The state the command was computed from (``q[3]`` the yaw) [rad].
    mu_ref : ndarray, shape (7,)
        The command (FLU velocity, yaw rate) [m/s, rad/s].

    Returns
    -------
    velocity : ndarray, shape (3,) or None
        ENU [m/s], None when the yaw is not finite.
    yaw_rate : float
        [rad/s].
    """
    if not math.isfinite(q[3]):
        return None, float(mu_ref[3])
    east, north = body_to_world(q[3], mu_ref[0], mu_ref[1])
    return np.array([east, north, mu_ref[2]]), float(mu_ref[3])


def observe(
    v: VehicleSample,
    a: ArmSample,
    arm: ArmSample,
    q: np.ndarray,
    xi: np.ndarray,
    reads: ArmReads,
    age_position: float,
    age_attitude: float,
    stall_s: float,
) -> safety.Observation:
    """Step 3a: what the failsafe checks see of this cycle.

    Parameters
    ----------
    v : VehicleSample
    a : ArmSample
        This cycle's read (its error names the servo).
    arm : ArmSample
        The sample the state was assembled from (`ArmReads.update`).
    q : ndarray, shape (7,)
    xi : ndarray, shape (3,)
        End-effector position [m].
    reads : ArmReads
    age_position, age_attitude : float
        [s].
    stall_s : float
        [s], 0 when the loop was not stalled.
    """
    return safety.Observation(
        position_age_s=age_position,
        attitude_age_s=age_attitude,
        nonfinite=safety.nonfinite_fields(
            position=v.position,
            velocity=v.velocity,
            yaw=v.yaw,
            yaw_rate=v.yaw_rate,
            roll=v.roll,
            pitch=v.pitch,
            joints=arm.q,
            joint_rates=arm.dq,
        ),
        servo_failures=reads.consecutive_failures,
        servo_error=a.error,
        health_alarm=reads.health_alarm,
        in_air=v.landed_state == LandedState.IN_AIR,
        vehicle_position=q[0:3],
        ee_position=xi,
        joints=q[4:7],
        stall_s=stall_s,
    )


def links_healthy(limits: safety.SafetyLimits, obs: safety.Observation, v: VehicleSample, a: ArmSample) -> bool:
    """Telemetry fresh and complete, the arm answering: what ends ``standby``.

    A field not received yet is NaN: standby waits for it.
    """
    return (
        obs.position_age_s <= limits.telemetry_max_age_s
        and obs.attitude_age_s <= limits.telemetry_max_age_s
        and math.isfinite(v.t_status)
        and a.ok
        and not obs.nonfinite
    )


def stow_command(qj: np.ndarray, stow: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Saturated P law towards the stow pose.

    Parameters
    ----------
    qj, stow : ndarray, shape (3,)
        Joint angles and the stow pose [rad].
    speed : ndarray, shape (3,)
        Per-joint speed limit [rad/s].

    Returns
    -------
    ndarray, shape (3,)
        Joint rates [rad/s], ``STOW_GAIN (stow - qj)`` clipped to ``+-speed``.
    """
    return np.clip(STOW_GAIN * (stow - qj), -speed, speed)


def is_stowed(qj: np.ndarray, stow: np.ndarray) -> bool:
    """Every joint within ``STOW_TOLERANCE`` [rad] of the stow pose (``qj``, ``stow``: shape (3,), [rad])."""
    return bool(np.all(np.abs(qj - stow) <= STOW_TOLERANCE))


def tilted_tip(p: ModelParams, q: np.ndarray, roll: float, pitch: float) -> np.ndarray:
    """End-effector position with the attitude's roll and pitch (FLU, R = Rz(psi) Ry(pitch) Rx(roll)).

    The arm's tip in the yaw-rotated body frame is ``b = R_z(psi)^T (xi - p)`` of the
    yaw-only kinematics; tilting the body rotates ``b`` by ``Ry(pitch) Rx(roll)``.
    Non-finite roll/pitch (not received yet) count as level.

    Parameters
    ----------
    p : ModelParams
    q : ndarray, shape (7,)
        [m, rad].
    roll, pitch : float
        [rad].

    Returns
    -------
    ndarray, shape (3,)
        [m], ENU.
    """
    roll = roll if math.isfinite(roll) else 0.0
    pitch = pitch if math.isfinite(pitch) else 0.0
    qa = q.copy()
    qa[0:4] = 0.0
    b = forward_kinematics(p, qa)  # tip relative to the vehicle, yaw-rotated body frame
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    # Rx(roll) then Ry(pitch)
    y1 = cr * b[1] - sr * b[2]
    z1 = sr * b[1] + cr * b[2]
    x2 = cp * b[0] + sp * z1
    z2 = -sp * b[0] + cp * z1
    east, north = body_to_world(q[3], x2, y1)
    return np.array([q[0] + east, q[1] + north, q[2] + z2])


def cycle_record(
    cycle: int, t: float, s: CycleStep, xi_tilt: np.ndarray, lateness_ns: int, compute_ns: int, io_ns: int
) -> CycleRecord:
    """Step 6: the log record of a cycle, built after its commands are out.

    Parameters
    ----------
    cycle : int
    t : float
        Run time of the cycle [s].
    s : CycleStep
    xi_tilt : ndarray, shape (3,)
        `tilted_tip` [m].
    lateness_ns, compute_ns, io_ns : int
        Start lateness, compute and link time [ns].
    """
    out, ref = s.output(), s.ref
    nan3 = np.full(3, np.nan)
    if out is not None and ref is not None:  # tracking
        xi_d, xi_d_dot, xi, xi_tilde = ref.xi_d.copy(), ref.xi_d_dot.copy(), out.xi.copy(), out.xi_tilde.copy()
        mu_c, diag = out.mu_c.copy(), {k_: np.array(d) for k_, d in out.diagnostics.items()}
    else:
        xi_d, xi_d_dot, xi, xi_tilde = nan3, nan3.copy(), s.xi, nan3.copy()
        mu_c, diag = np.full(7, np.nan), {}
    return CycleRecord(
        cycle=cycle,
        t=t,
        state=s.state,
        phase=s.phase,
        xi_d=xi_d,
        xi_d_dot=xi_d_dot,
        xi=xi,
        xi_tilde=xi_tilde,
        q=s.q,
        mu=s.mu,
        mu_c=mu_c,
        mu_ref=s.mu_ref,
        diag=diag,
        xi_tilt=xi_tilt,
        lateness_s=lateness_ns * 1e-9,
        compute_s=compute_ns * 1e-9,
        io_s=io_ns * 1e-9,
        telemetry_age_s=s.obs.position_age_s,
    )
