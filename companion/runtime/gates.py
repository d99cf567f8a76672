"""Plausibility gates on every measured input, and the tracking-error failsafe (pure: no I/O, no clock).

Like the innovation checks of PX4's own estimator, each *new* sample is compared with the last
accepted one plus what could have happened since (``dt`` = the time between their receive stamps):

- position: innovation ``min_u |p - (p_prev + u dt)|``, ``u`` the last measured and the last
  commanded velocity (ENU); bound ``accel_max dt^2 / 2 + position_margin``;
- velocity: the distance of ``v`` from the segment between ``v_prev`` and the commanded velocity
  (a velocity loop moves from one towards the other) against ``accel_max dt + velocity_margin``;
- yaw: ``min_r |wrap(psi - (psi_prev + r dt))|``, ``r`` the last measured and the last commanded
  yaw rate (wrapped at +-pi, ``companion.links.frames.wrap_angle``); bound
  ``yaw_accel_max dt^2 / 2 + yaw_margin``;
- yaw rate: likewise, from the segment between ``r_prev`` and the commanded yaw rate, against
  ``yaw_accel_max dt + yaw_rate_margin``;
- joints, each: ``min_u |q - (q_prev + u dt)|``, ``u`` the last measured and the last commanded
  joint rate, against ``joint_accel_max dt^2 / 2 + joint_margin``; and ``|q - q_prev|`` against
  ``joint_rate_max dt + joint_margin`` (the servos' own limit).

Also a glitch: a sample stamped in the future (its age below ``-future_tolerance``: the receive
stamps are this process's monotonic clock, so a negative age is a clock step or a broken link),
and nothing non-finite is ever accepted (the ``nonfinite`` trigger of ``companion.runtime.safety``
reports it; the gate keeps the last finite sample as its reference).

Resets (`VehicleGate`): LOCAL_POSITION_NED and ATTITUDE carry no reset counter, ODOMETRY does
(``VehicleSample.reset_counter``; PX4 increments it on every position, velocity or heading reset).
A jump is judged only once a counter could have reported it:

- no counter was ever received (``reset_counter`` None): the jump is a glitch at once;
- the counter changed within ``reset_wait_s`` before the jump's arrival, or changes within
  ``reset_wait_s`` after it: an *announced reset* -> hold cause ``"estimator_reset"``; the gated
  position is the new estimate minus the reset's delta (continuous; the fence is judged on it), and
  once the estimate has been consistent for ``reset_stable_s`` the home point is shifted by that
  delta (`VehicleGateResult.reanchor`: the reference moves with the estimate, so the companion never
  flies towards the jump) and tracking may resume. A heading reset shifts nothing: the setpoints are
  body-frame and PX4 rotates them with its own (new) heading, so the companion must use it too;
- while waiting (hold cause ``"plausibility"``) the last accepted sample stands in for the new one
  (its age grows, so ``measured_state`` carries it forward); no counter change in time: a glitch.

A glitch is a ``"glitch"`` trigger for the cycle it is found in (the state machine latches
``failsafe``); the gate then takes the new sample as its reference, so that only the jump itself is
judged (PX4 flies on the new estimate from then on).

Frames and units: ENU, SI, radians, receive times on ``time.monotonic()`` [s], as
``companion.links.base``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from companion.links.base import ArmSample, VehicleSample
from companion.links.frames import wrap_angle
from companion.runtime.safety import Trigger

HOLD_PLAUSIBILITY = "plausibility"
"""Hold cause while a jump waits for a reset counter (at most ``reset_wait_s``)."""
HOLD_RESET = "estimator_reset"
"""Hold cause after an announced estimator reset, until the estimate has been stable."""
HOLD_CAUSES = (HOLD_PLAUSIBILITY, HOLD_RESET)
"""The hold causes of the gates (``StateMachine.hold_cause``)."""


@dataclass(frozen=True)
class GateLimits:
    """The bounds of the gates (the config's ``[safety]``; defaults as there).

    Attributes
    ----------
    accel_max_mps2 : float
        Largest acceleration the vehicle can fly [m/s^2].
    position_margin_m, velocity_margin_mps : float
        Noise margins [m], [m/s].
    yaw_accel_max_rad_s2 : float
        [rad/s^2].
    yaw_margin_rad, yaw_rate_margin_rad_s : float
        [rad], [rad/s].
    joint_accel_max_rad_s2, joint_rate_max_rad_s, joint_margin_rad : float
        [rad/s^2], [rad/s], [rad].
    future_tolerance_s : float
        A sample more than this ahead of the clock is a glitch [s].
    reset_wait_s : float
        How long a jump waits for a reset counter [s].
    reset_stable_s : float
        How long the estimate must be consistent after an announced reset [s].
    tracking_error_max_m, tracking_error_time_s : float
        The tracking-error failsafe: above [m] for [s].
    """

    accel_max_mps2: float = 10.0
    position_margin_m: float = 0.5
    velocity_margin_mps: float = 0.5
    yaw_accel_max_rad_s2: float = 30.0
    yaw_margin_rad: float = 0.2
    yaw_rate_margin_rad_s: float = 0.5
    joint_accel_max_rad_s2: float = 50.0
    joint_rate_max_rad_s: float = 6.0
    joint_margin_rad: float = 0.1
    future_tolerance_s: float = 0.005
    reset_wait_s: float = 0.05
    reset_stable_s: float = 1.0
    tracking_error_max_m: float = 2.0
    tracking_error_time_s: float = 1.0

    @classmethod
    def from_config(cls, cfg) -> GateLimits:
        """The limits of a ``companion.config.Config`` (its ``[safety]`` table)."""
        s = cfg.safety
        return cls(**{f.name: getattr(s, f.name) for f in dataclasses.fields(cls)})


# ------------------------------------------------------------------------------------ innovations


def _vec(x) -> list[float] | None:
    """A 3-vector as a list of Python floats (the gates compute on floats: no numpy call per cycle)."""
    if x is None:
        return None
    return x.tolist() if isinstance(x, np.ndarray) else [float(c) for c in x]


def _finite3(x: list[float] | None) -> bool:
    return x is not None and math.isfinite(x[0] + x[1] + x[2])


def position_innovation(p_prev, velocities, p, dt: float) -> float:
    """Distance of ``p`` from the nearest of the predictions ``p_prev + u dt`` [m].

    Parameters
    ----------
    p_prev, p : array_like, shape (3,)
        The last accepted and the new position, ENU [m].
    velocities : iterable of array_like, shape (3,), or None
        Velocities the vehicle may have flown since (measured, commanded), ENU [m/s]; non-finite
        ones (and None) are skipped (none finite: ``p_prev`` is the prediction).
    dt : float
        Time between the two samples [s].
    """
    a, x = _vec(p_prev), _vec(p)
    assert a is not None and x is not None
    dx, dy, dz = x[0] - a[0], x[1] - a[1], x[2] - a[2]
    best = math.inf
    for u in velocities:
        w = _vec(u)
        if _finite3(w):
            assert w is not None
            best = min(best, math.hypot(dx - w[0] * dt, dy - w[1] * dt, dz - w[2] * dt))
    return best if best < math.inf else math.hypot(dx, dy, dz)


def segment_distance(x, a, b) -> float:
    """Distance of ``x`` from the segment between ``a`` and ``b`` (scalars or shape (3,)); ``b`` None: from ``a``.

    A velocity (or yaw rate) tracking a commanded value moves from the previous value towards the
    command: anything on the way is consistent with it.
    """
    if isinstance(x, (int, float)):
        lo, hi = (a, b) if b is not None and math.isfinite(b) else (a, a)
        lo, hi = min(lo, hi), max(lo, hi)
        return lo - x if x < lo else (x - hi if x > hi else 0.0)
    xv, av, bv = _vec(x), _vec(a), _vec(b)
    assert xv is not None and av is not None
    ex, ey, ez = xv[0] - av[0], xv[1] - av[1], xv[2] - av[2]
    if not _finite3(bv):
        return math.hypot(ex, ey, ez)
    assert bv is not None
    dx, dy, dz = bv[0] - av[0], bv[1] - av[1], bv[2] - av[2]
    dd = dx * dx + dy * dy + dz * dz
    f = 0.0 if dd == 0.0 else min(1.0, max(0.0, (ex * dx + ey * dy + ez * dz) / dd))
    return math.hypot(ex - f * dx, ey - f * dy, ez - f * dz)


def position_bound(lim: GateLimits, dt: float) -> float:
    """``accel_max dt^2 / 2 + position_margin`` [m]."""
    return 0.5 * lim.accel_max_mps2 * dt * dt + lim.position_margin_m


def velocity_bound(lim: GateLimits, dt: float) -> float:
    """``accel_max dt + velocity_margin`` [m/s]."""
    return lim.accel_max_mps2 * dt + lim.velocity_margin_mps


def yaw_innovation(psi_prev: float, rates, psi: float, dt: float) -> float:
    """``min_r |wrap(psi - (psi_prev + r dt))|`` over the finite ``rates`` [rad] (none: ``r = 0``)."""
    best = math.inf
    for r in rates:
        if r is None or not math.isfinite(r):
            continue
        best = min(best, abs(wrap_angle(psi - psi_prev - r * dt)))
    return best if best < math.inf else abs(wrap_angle(psi - psi_prev))


def yaw_bound(lim: GateLimits, dt: float) -> float:
    """``yaw_accel_max dt^2 / 2 + yaw_margin`` [rad]."""
    return 0.5 * lim.yaw_accel_max_rad_s2 * dt * dt + lim.yaw_margin_rad


def yaw_rate_bound(lim: GateLimits, dt: float) -> float:
    """``yaw_accel_max dt + yaw_rate_margin`` [rad/s]."""
    return lim.yaw_accel_max_rad_s2 * dt + lim.yaw_rate_margin_rad_s


def joint_check(
    lim: GateLimits, q_prev: np.ndarray, dq_prev: np.ndarray, dq_cmd: np.ndarray | None, q: np.ndarray, dt: float
) -> str:
    """The first joint that moved implausibly since the last accepted read, as a reason ("" if none).

    Parameters
    ----------
    lim : GateLimits
    q_prev, dq_prev : ndarray, shape (3,)
        The last accepted read: joint angles [rad] and rates [rad/s].
    dq_cmd : ndarray, shape (3,) or None
        The last commanded joint rates [rad/s].
    q : ndarray, shape (3,)
        The new read [rad].
    dt : float
        [s].
    """
    smooth = 0.5 * lim.joint_accel_max_rad_s2 * dt * dt + lim.joint_margin_rad
    fastest = lim.joint_rate_max_rad_s * dt + lim.joint_margin_rad
    qp, dqp, dqc, qn = _vec(q_prev), _vec(dq_prev), _vec(dq_cmd), _vec(q)
    assert qp is not None and dqp is not None and qn is not None
    isfinite = math.isfinite
    for j in range(3):
        step = qn[j] - qp[j]
        # min over the finite predictions (the measured, then the commanded rate) of |step - u dt|, else |step|
        u = dqp[j]
        innov = abs(step - u * dt) if isfinite(u) else None
        if dqc is not None and isfinite(dqc[j]):
            e = abs(step - dqc[j] * dt)
            innov = e if innov is None or e < innov else innov
        if innov is None:
            innov = abs(step)
        if abs(step) > fastest or innov > smooth:
            bound = min(fastest, smooth + abs(step) - innov)
            return (
                f"implausible joint {j + 1}: moved {step:+.3f} rad in {dt * 1e3:.0f} ms "
                f"(innovation {innov:.3f} rad, bound {smooth:.3f} rad; at most {bound:.3f} rad)"
            )
    return ""


def future_reason(what: str, age_s: float, lim: GateLimits) -> str:
    """A reason if a sample of age ``age_s`` [s] is stamped in the future beyond the tolerance, else ""."""
    if age_s < -lim.future_tolerance_s:
        return (
            f"{what} sample stamped {-age_s * 1e3:.1f} ms in the future "
            f"(tolerance {lim.future_tolerance_s * 1e3:g} ms): not monotonic, rejected"
        )
    return ""


def _finite(*xs) -> bool:
    """Every array in ``xs`` finite (one sum of Python floats each)."""
    for x in xs:
        if not math.isfinite(sum(x.tolist())):
            return False
    return True


# ------------------------------------------------------------------------------------ the vehicle


@dataclass
class VehicleGateResult:
    """What the vehicle gate hands to one cycle.

    Attributes
    ----------
    sample : VehicleSample
        The sample to use for control: the new one, the last accepted one while a jump waits for a
        reset counter (its receive times kept, so its age grows), or with the announced reset's
        delta taken off its position until the home point is re-anchored.
    triggers : tuple of Trigger
        ``"glitch"`` triggers found in this cycle.
    hold_cause : str
        `HOLD_PLAUSIBILITY`, `HOLD_RESET` or "".
    reanchor : ndarray, shape (3,) or None
        Shift the home point by this much in this cycle (ENU [m]): the announced reset's delta, once
        the estimate has been stable.
    notes : list of tuple
        ``(reason, detail)`` info events of this cycle (a reset announced, the re-anchoring).
    """

    sample: VehicleSample
    triggers: tuple[Trigger, ...] = ()
    hold_cause: str = ""
    reanchor: np.ndarray | None = None
    notes: list[tuple[str, dict]] = field(default_factory=list)


@dataclass
class VehicleGate:
    """The position, velocity, yaw and yaw-rate gates with the reset handling (module docstring).

    Call `step` once a cycle with the link's newest sample; new samples are recognised by their
    receive times (``t_position``, ``t_attitude``).

    Attributes
    ----------
    lim : GateLimits
    pos : VehicleSample or None
        The last accepted position/velocity (its ``position``, ``velocity``, ``t_position``).
    att : VehicleSample or None
        The last accepted attitude (its ``yaw``, ``yaw_rate``, ``t_attitude``).
    pending_since : float or None
        Arrival time of a jump waiting for a reset counter [s].
    pending_what : str
        The jump's reason.
    reset_since : float or None
        Arrival time of the newest announced reset while holding for it [s].
    delta : ndarray, shape (3,)
        Position delta of the announced resets not yet re-anchored, ENU [m].
    counter, t_counter_change : int or None, float
        The newest reset counter seen, and when it last changed [s].
    glitches, resets : int
        Counts over the run.
    """

    lim: GateLimits = field(default_factory=GateLimits)
    pos: VehicleSample | None = None
    att: VehicleSample | None = None
    pending_since: float | None = None
    pending_what: str = ""
    pending_delta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    reset_since: float | None = None
    delta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    counter: int | None = None
    t_counter_change: float = -math.inf
    glitches: int = 0
    resets: int = 0

    def step(
        self,
        v: VehicleSample,
        now: float,
        cmd_velocity: np.ndarray | None = None,
        cmd_yaw_rate: float | None = None,
    ) -> VehicleGateResult:
        """Judge ``v`` (the link's newest sample) at ``now``.

        Parameters
        ----------
        v : VehicleSample
        now : float
            ``time.monotonic()`` of this cycle [s] (the clock of ``v``'s receive times).
        cmd_velocity : ndarray, shape (3,) or None
            The last commanded velocity, ENU [m/s].
        cmd_yaw_rate : float or None
            The last commanded yaw rate [rad/s].

        Returns
        -------
        VehicleGateResult
        """
        lim = self.lim
        triggers: list[Trigger] = []
        notes: list[tuple[str, dict]] = []
        reanchor = None
        # the reset counter: note when it changes (wraps at 256: any change counts)
        if v.reset_counter is not None:
            if self.counter is not None and v.reset_counter != self.counter:
                self.t_counter_change = v.t_reset_counter
            self.counter = v.reset_counter
        # monotonic time: a sample from the future is rejected
        future = future_reason("position", now - v.t_position, lim) or future_reason(
            "attitude", now - v.t_attitude, lim
        )
        if future:
            triggers.append(Trigger("glitch", future))
            held = self._held() if self.pos is not None or self.att is not None else v
            return VehicleGateResult(held, tuple(triggers), self._hold_cause(), None, notes)

        new_pos = self.pos is None or v.t_position != self.pos.t_position
        new_att = self.att is None or v.t_attitude != self.att.t_attitude
        pos_ok = new_pos and _finite(v.position, v.velocity)  # a new, finite position/velocity
        att_ok = new_att and math.isfinite(v.yaw) and math.isfinite(v.yaw_rate)
        jump = ""
        if pos_ok:
            jump = self._judge_position(v, cmd_velocity) if self.pos is not None else ""
        if att_ok and not jump:
            jump = self._judge_attitude(v, cmd_yaw_rate) if self.att is not None else ""

        if jump and self.pending_since is None:
            self.pending_since, self.pending_what = now, jump
            self.pending_delta = self._delta(v) if self.pos is not None else np.zeros(3)
        if self.pending_since is not None:
            announced = self.t_counter_change >= self.pending_since - lim.reset_wait_s
            if announced:
                self.resets += 1
                d = self.pending_delta
                self.delta = self.delta + d
                notes.append(
                    (
                        f"estimator reset announced (reset counter {self.counter}): {self.pending_what}; "
                        f"holding until stable for {lim.reset_stable_s:g} s",
                        {"delta_m": np.round(d, 3).tolist(), "reset_counter": self.counter},
                    )
                )
                self.reset_since = now
                self._accept(v)
                self.pending_since = None
            elif self.counter is None or now - self.pending_since >= lim.reset_wait_s:
                self.glitches += 1
                why = "no reset counter on this link" if self.counter is None else "no reset announced"
                wait = "" if self.counter is None else f" within {lim.reset_wait_s * 1e3:.0f} ms"
                triggers.append(Trigger("glitch", f"glitch: {self.pending_what} ({why}{wait})"))
                self._accept(v)
                self.pending_since = None
                self.reset_since = None
                self.delta = np.zeros(3)
            else:
                return VehicleGateResult(self._held(), tuple(triggers), HOLD_PLAUSIBILITY, None, notes)
        else:
            if pos_ok:
                self._accept_position(v)
            if att_ok:
                self._accept_attitude(v)
        if self.reset_since is not None and now - self.reset_since >= lim.reset_stable_s:
            reanchor = self.delta
            notes.append(
                (
                    f"estimate stable for {lim.reset_stable_s:g} s after the estimator reset: home point shifted by "
                    f"{np.round(reanchor, 3).tolist()} m",
                    {"delta_m": np.round(reanchor, 3).tolist()},
                )
            )
            self.delta = np.zeros(3)
            self.reset_since = None
        out = self._gated(v) if reanchor is None else v
        return VehicleGateResult(out, tuple(triggers), self._hold_cause(), reanchor, notes)

    # ------------------------------------------------------------------ internals

    def _hold_cause(self) -> str:
        if self.pending_since is not None:
            return HOLD_PLAUSIBILITY
        return HOLD_RESET if self.reset_since is not None else ""

    def _judge_position(self, v: VehicleSample, cmd_velocity) -> str:
        lim, ref = self.lim, self.pos
        assert ref is not None
        dt = max(v.t_position - ref.t_position, 0.0)
        innov = position_innovation(ref.position, (ref.velocity, cmd_velocity), v.position, dt)
        bound = position_bound(lim, dt)
        if innov > bound:
            step = np.round(v.position - ref.position, 2).tolist()
            return f"position jumped {step} m in {dt * 1e3:.0f} ms (innovation {innov:.2f} m, bound {bound:.2f} m)"
        dv = segment_distance(v.velocity, ref.velocity, cmd_velocity)
        vb = velocity_bound(lim, dt)
        if dv > vb:
            return (
                f"velocity jumped {dv:.2f} m/s (off the way to the command) in {dt * 1e3:.0f} ms (bound {vb:.2f} m/s)"
            )
        return ""

    def _judge_attitude(self, v: VehicleSample, cmd_yaw_rate) -> str:
        lim, ref = self.lim, self.att
        assert ref is not None
        dt = max(v.t_attitude - ref.t_attitude, 0.0)
        innov = yaw_innovation(ref.yaw, (ref.yaw_rate, cmd_yaw_rate), v.yaw, dt)
        bound = yaw_bound(lim, dt)
        if innov > bound:
            step = wrap_angle(v.yaw - ref.yaw)
            return (
                f"yaw jumped {math.degrees(step):+.1f} deg in {dt * 1e3:.0f} ms "
                f"(innovation {innov:.3f} rad, bound {bound:.3f} rad)"
            )
        dr = segment_distance(v.yaw_rate, ref.yaw_rate, cmd_yaw_rate)
        rb = yaw_rate_bound(lim, dt)
        if dr > rb:
            return (
                f"yaw rate jumped {dr:.2f} rad/s (off the way to the command) in {dt * 1e3:.0f} ms "
                f"(bound {rb:.2f} rad/s)"
            )
        return ""

    def _delta(self, v: VehicleSample) -> np.ndarray:
        """The position jump of ``v`` over the prediction from the last accepted sample [m] (0 if not finite)."""
        ref = self.pos
        if ref is None or not _finite(v.position, ref.position, ref.velocity):
            return np.zeros(3)
        dt = max(v.t_position - ref.t_position, 0.0)
        d = v.position - ref.position - ref.velocity * dt
        return d if float(np.linalg.norm(d)) > position_bound(self.lim, dt) else np.zeros(3)

    def _accept_position(self, v: VehicleSample) -> None:
        self.pos = v  # no copy: the links hand out a fresh sample per call and nothing mutates it

    def _accept_attitude(self, v: VehicleSample) -> None:
        self.att = v

    def _accept(self, v: VehicleSample) -> None:
        if _finite(v.position, v.velocity):
            self._accept_position(v)
        if math.isfinite(v.yaw) and math.isfinite(v.yaw_rate):
            self._accept_attitude(v)

    def _held(self) -> VehicleSample:
        """The last accepted position and attitude, with their own receive times (status fields as is)."""
        pos, att = self.pos, self.att
        assert pos is not None or att is not None
        base = pos if pos is not None else att
        assert base is not None
        out = dataclasses.replace(base, position=base.position.copy(), velocity=base.velocity.copy())
        if att is not None:
            out.yaw, out.yaw_rate, out.roll, out.pitch, out.t_attitude = (
                att.yaw,
                att.yaw_rate,
                att.roll,
                att.pitch,
                att.t_attitude,
            )
        return out

    def _gated(self, v: VehicleSample) -> VehicleSample:
        """``v`` with the announced resets' delta taken off its position (``v`` itself when none)."""
        if self.reset_since is None or not np.any(self.delta):
            return v
        return dataclasses.replace(v, position=v.position - self.delta, velocity=v.velocity.copy())


# ------------------------------------------------------------------------------------ the joints


@dataclass
class ArmGate:
    """The joint gate: each new successful read against the last accepted one (module docstring).

    Attributes
    ----------
    lim : GateLimits
    ref : ArmSample or None
        The last accepted read.
    glitches : int
    """

    lim: GateLimits = field(default_factory=GateLimits)
    ref: ArmSample | None = None
    glitches: int = 0

    def step(self, a: ArmSample, now: float, dq_cmd: np.ndarray | None = None) -> tuple[ArmSample, Trigger | None]:
        """Judge the read ``a`` (the one the state is assembled from) at ``now``.

        Parameters
        ----------
        a : ArmSample
        now : float
            ``time.monotonic()`` of this cycle [s].
        dq_cmd : ndarray, shape (3,) or None
            The last commanded joint rates [rad/s].

        Returns
        -------
        sample : ArmSample
            ``a``, or the last accepted read when ``a`` is rejected (from the future, or a jump:
            that read is then the new reference, so only the jump itself fires).
        trigger : Trigger or None
            ``"glitch"`` when ``a`` is rejected.
        """
        if not a.ok:
            return a, None
        future = future_reason("joint", now - a.t, self.lim)
        if future:
            return (self.ref if self.ref is not None else a), Trigger("glitch", future)
        ref = self.ref
        if ref is not None and a.t == ref.t:
            return a, None
        if not _finite(a.q, a.dq):
            return a, None  # the nonfinite trigger reports it; the reference stays finite
        if ref is None:
            self.ref = a
            return a, None
        why = joint_check(self.lim, ref.q, ref.dq, dq_cmd, a.q, max(a.t - ref.t, 0.0))
        self.ref = a
        if why:
            self.glitches += 1
            return ref, Trigger("glitch", f"glitch: {why}")
        return a, None


# ------------------------------------------------------------------------------------ tracking error


@dataclass
class TrackingErrorMonitor:
    """End-effector error above ``tracking_error_max_m`` for ``tracking_error_time_s`` -> a trigger.

    Attributes
    ----------
    lim : GateLimits
    since : float or None
        Run time the error went above the bound [s], None while below (or not tracking).
    """

    lim: GateLimits = field(default_factory=GateLimits)
    since: float | None = None

    def step(self, t: float, error_m: float | None) -> Trigger | None:
        """One cycle: ``error_m`` = ``|xi - xi_d|`` [m] while tracking, None otherwise; ``t`` run time [s].

        A non-finite error counts as above the bound (the nonfinite trigger names the input).
        """
        lim = self.lim
        if error_m is None:
            self.since = None
            return None
        if error_m <= lim.tracking_error_max_m:
            self.since = None
            return None
        if self.since is None:
            self.since = t
        if t - self.since >= lim.tracking_error_time_s:
            return Trigger(
                "tracking_error",
                f"tracking error {error_m:.2f} m above {lim.tracking_error_max_m:g} m for "
                f"{t - self.since:.2f} s (limit {lim.tracking_error_time_s:g} s)",
            )
        return None
