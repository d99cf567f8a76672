"""The operational wrapper of a trajectory (DESIGN.md, "Operational decisions").

Timeline, in absolute time (the clock of ``start``)::

    t0 ---- approach ---- t_track ---- track ---- t_station ---- station ---- t_end ---- done ...

- approach: a straight line from where the end-effector is to
  ``trajectory.sample(0).xi_d``, minimum-jerk rest to rest, its peak speed
  equal to ``approach_speed``. Zero length if already there, skipped
  altogether with ``approach=False`` (``compare`` and the closed-loop tests).
- track: ``trajectory.sample(s(t - t_track))``: with ``ramp_time`` T > 0 the figure's clock ``s``
  starts and ends at rest, ds/dt rising 0 -> 1 over the first T seconds and falling 1 -> 0 over
  the last T (minimum-jerk profile, the same path, velocity and acceleration continuous at
  both ends); the phase then lasts ``duration + T``. T = 0: ``s = t - t_track``.
- station: hold the trajectory's last point for ``station_time``.
- done: keep holding it (the runtime switches to ``holding``).

Re-entering tracking restarts the mission: call ``start`` again.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from companion.arrays import FloatArray
from companion.trajectory.base import Reference, ReferenceTable, Trajectory, finite, non_negative, positive, vec3

_MIN_DISTANCE = 1e-6
"""Below this distance [m] the approach segment has zero length."""

_PEAK = 1.875
"""Peak of ds/dtau of the minimum-jerk profile, at tau = 1/2."""


def _ramp(u: float) -> tuple[float, float, float]:
    """The clock's ramp at ``u`` in [0, 1]: ``P(u)`` (with ``P(1) = 1/2``), its rate ``S = P'`` and ``S'``.

    ``S(u) = 10 u^3 - 15 u^4 + 6 u^5`` (minimum jerk, 0 -> 1 with S' = 0 at both ends).
    """
    u2 = u * u
    return u2 * u2 * (2.5 - 3.0 * u + u2), u2 * u * (10.0 - 15.0 * u + 6.0 * u2), 30.0 * u2 * (1.0 - u) * (1.0 - u)


class Mission:
    """Approach, track, station-keeping, done.

    Parameters
    ----------
    trajectory : Trajectory
        What to track; an endless one (``duration = inf``) never reaches station.
    approach_speed : float
        Peak speed of the approach segment [m/s], > 0.
    station_time : float
        Station-keeping time at the trajectory's last point [s], >= 0.
    approach : bool
        False: no approach segment, tracking starts at ``t0``.
    ramp_time : float
        T [s], >= 0: the trajectory's clock accelerates from rest over its first T seconds and
        decelerates to rest over its last T (capped at its duration), so the reference's velocity
        does not jump where the approach ends (at rest) and where station keeping begins (at
        rest). 0: the trajectory is sampled as it is (its own velocity at both ends).
    """

    def __init__(
        self,
        trajectory: Trajectory,
        approach_speed: float = 0.5,
        station_time: float = 10.0,
        approach: bool = True,
        ramp_time: float = 0.0,
    ) -> None:
        if not isinstance(approach, bool):
            raise ValueError(f"approach: must be true or false, got {approach!r}")
        self.trajectory = trajectory
        self.approach_speed = positive("approach_speed", approach_speed)
        self.station_time = non_negative("station_time", station_time)
        self.approach = approach
        self.ramp_time = non_negative("ramp_time", ramp_time)
        self._first = trajectory.sample(0.0).xi_d
        end = trajectory.duration
        self._T = min(self.ramp_time, end)  # the ramps' length [s]; 0 for none
        self._last = trajectory.sample(end).xi_d if math.isfinite(end) else None
        self._t0: float | None = None

    def start(self, t0: float, xi_start: FloatArray | None = None) -> None:
        """Plan the mission from time ``t0`` [s].

        Parameters
        ----------
        t0 : float
            Start time [s], on the clock later given to ``sample``.
        xi_start : ndarray, shape (3,), optional
            End-effector position at ``t0`` [m]; required when ``approach`` is True.
        """
        self._t0 = finite("t0", t0)
        self._from = self._first
        self._t_approach = 0.0
        if self.approach:
            if xi_start is None:
                raise ValueError("xi_start: required when approach is true")
            self._from = np.array(vec3("xi_start", xi_start))
            distance = float(np.linalg.norm(self._first - self._from))
            if distance >= _MIN_DISTANCE:
                self._t_approach = _PEAK * distance / self.approach_speed
        # the approach line's start and direction, as Python floats for `_approach_sample`
        self._line = (self._from.tolist(), (self._first - self._from).tolist())

    @property
    def phase_times(self) -> tuple[float, float, float]:
        """Absolute start of track, start of station, end of station [s] (inf if endless)."""
        if self._t0 is None:
            raise RuntimeError("Mission: call start(t0, xi_start) before sample() or phase_times")
        t_track = self._t0 + self._t_approach
        t_station = t_track + self.track_time
        return t_track, t_station, t_station + self.station_time

    @property
    def track_time(self) -> float:
        """How long the track phase lasts [s]: the trajectory's duration plus the ramps' ``ramp_time``."""
        return self.trajectory.duration + self._T

    def _clock(self, t_rel: float) -> tuple[float, float, float]:
        """The figure's time ``s`` [s] at ``t_rel`` [s] into the track phase, ``ds/dt`` [-] and ``d2s/dt2`` [1/s]."""
        T, D = self._T, self.trajectory.duration
        if t_rel < T:  # ramp up: s = T P(t/T)
            p, sd, sdd = _ramp(t_rel / T)
            return T * p, sd, sdd / T
        if t_rel <= D:
            return t_rel - 0.5 * T, 1.0, 0.0
        p, sd, sdd = _ramp((D + T - t_rel) / T)  # ramp down, mirrored: s reaches D at rest
        return D - T * p, sd, -sdd / T

    def sample(self, t: float) -> Reference:
        """Reference at absolute time ``t``; times before ``t0`` are taken as ``t0``.

        Parameters
        ----------
        t : float
            Absolute time, on the clock of ``start(t0, ...)`` [s].

        Returns
        -------
        Reference
            Position [m], velocity [m/s], acceleration [m/s^2], shape (3,) each, and the phase.
        """
        t_track, t_station, t_end = self.phase_times
        assert self._t0 is not None  # phase_times raises before start()
        t = max(t, self._t0)
        if t < t_track:
            return self._approach_sample(t)
        if t < t_station:
            if self._T == 0.0:
                ref = self.trajectory.sample(t - t_track)
                return ref if ref.phase == "track" else Reference(ref.xi_d, ref.xi_d_dot, ref.xi_d_ddot, "track")
            s, sd, sdd = self._clock(t - t_track)
            ref = self.trajectory.sample(s)
            if sd == 1.0 and sdd == 0.0:
                return ref if ref.phase == "track" else Reference(ref.xi_d, ref.xi_d_dot, ref.xi_d_ddot, "track")
            # chain rule: d/dt xi(s) = xi' sd, d2/dt2 xi(s) = xi'' sd^2 + xi' sdd
            v, a = ref.xi_d_dot, ref.xi_d_ddot
            return Reference.owning(ref.xi_d, v * sd, a * (sd * sd) + v * sdd, "track")
        zero = np.zeros(3)
        assert self._last is not None  # only an endless trajectory has none, and it never ends
        return Reference(self._last, zero, zero, "station" if t < t_end else "done")

    def sample_many(self, t: ArrayLike) -> ReferenceTable:
        """``sample`` at every absolute time of ``t`` (N,), as one table; row ``k`` equals ``sample(t[k])``.

        The tracking rows come from the trajectory's own ``sample_many`` (vectorised where it
        has a closed form), the approach rows from ``sample``, the station rows are the last point.

        Parameters
        ----------
        t : array_like, shape (N,)
            Absolute times, on the clock of ``start(t0, ...)`` [s].

        Returns
        -------
        ReferenceTable
        """
        t_track, t_station, t_end = self.phase_times
        assert self._t0 is not None  # phase_times raises before start()
        tt = np.asarray(t, dtype=float).reshape(-1)
        tc = np.maximum(tt, self._t0)
        pos, vel, acc = np.zeros((len(tt), 3)), np.zeros((len(tt), 3)), np.zeros((len(tt), 3))
        phase = np.full(len(tt), "track", dtype=object)
        approach = tc < t_track
        track = ~approach & (tc < t_station)
        after = ~approach & ~track
        for k in np.flatnonzero(approach):
            ref = self._approach_sample(float(tc[k]))
            pos[k], vel[k], acc[k] = ref.xi_d, ref.xi_d_dot, ref.xi_d_ddot
        phase[approach] = "approach"
        if track.any() and self._T == 0.0:
            tab = self.trajectory.sample_many(tc[track] - t_track)
            pos[track], vel[track], acc[track] = tab.xi_d, tab.xi_d_dot, tab.xi_d_ddot
        elif track.any():
            clock = np.array([self._clock(float(x)) for x in tc[track] - t_track]).reshape(-1, 3)
            s, sd, sdd = clock[:, 0], clock[:, 1:2], clock[:, 2:3]
            tab = self.trajectory.sample_many(s)
            pos[track], vel[track], acc[track] = (
                tab.xi_d,
                tab.xi_d_dot * sd,
                tab.xi_d_ddot * (sd * sd) + tab.xi_d_dot * sdd,
            )
        if after.any():
            assert self._last is not None  # only an endless trajectory has none, and it never ends
            pos[after] = self._last
            phase[after] = np.where(tc[after] < t_end, "station", "done")
        return ReferenceTable(tt, pos, vel, acc, tuple(phase))

    def _approach_sample(self, t: float) -> Reference:
        # Minimum jerk: s = 10 tau^3 - 15 tau^4 + 6 tau^5, s' = 30 tau^2 (1 - tau)^2 (peak 1.875).
        T = self._t_approach
        assert self._t0 is not None  # called from sample(), after start()
        tau = (t - self._t0) / T
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
        dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / T**2
        # self._from + s d, ds d, dds d on floats (the same bits as the element-wise numpy products)
        (fx, fy, fz), (dx, dy, dz) = self._line
        return Reference.owning(
            np.array([fx + s * dx, fy + s * dy, fz + s * dz]),
            np.array([ds * dx, ds * dy, ds * dz]),
            np.array([dds * dx, dds * dy, dds * dz]),
            "approach",
        )
