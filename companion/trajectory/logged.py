"""A reference replayed from a log: cubic Hermite through the logged (t, xi_d, xi_d_dot).

What ``companion replay --rerun`` flies when the log is a flight's (not a
lockstep run's, which names its trajectory): the reference the flown
controller tracked, rebuilt from the cycle records of the first tracking
segment. Pure numpy, like the other trajectories; reading the log is the
caller's (``companion.replay``).
"""

from __future__ import annotations

import numpy as np

from companion.trajectory.base import Reference, Trajectory


class LoggedReference(Trajectory):
    """A reference rebuilt from logged samples: cubic Hermite through (t, xi_d, xi_d_dot).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times [s] from the start of tracking, increasing.
    xi_d, xi_d_dot : ndarray, shape (N, 3)
        Logged desired position [m] and velocity [m/s]; a non-finite velocity
        sample is taken as 0.

    Raises
    ------
    ValueError
        Fewer than 2 samples, times not increasing, or a non-finite ``xi_d``.

    Notes
    -----
    At the sample times it returns the logged values exactly; in between,
    position, velocity and acceleration are those of the Hermite cubic.
    Before the first / after the last sample it holds the end point.
    """

    def __init__(self, t: np.ndarray, xi_d: np.ndarray, xi_d_dot: np.ndarray) -> None:
        self.t = np.asarray(t, dtype=float)
        self.p = np.asarray(xi_d, dtype=float)
        self.v = np.asarray(xi_d_dot, dtype=float)
        if len(self.t) < 2 or np.any(np.diff(self.t) <= 0) or not np.all(np.isfinite(self.p)):
            raise ValueError("the logged reference needs >= 2 increasing samples with a finite xi_d")
        self.v = np.where(np.isfinite(self.v), self.v, 0.0)
        self.duration = float(self.t[-1] - self.t[0])

    def sample(self, t: float) -> Reference:
        """The reference ``t`` seconds after the first sample.

        Parameters
        ----------
        t : float
            Time since the first sample [s].

        Returns
        -------
        Reference
            Position [m], velocity [m/s] and acceleration [m/s^2], phase ``track``.
        """
        tt = self.t[0] + t
        if tt < self.t[0] or tt >= self.t[-1]:
            k = 0 if tt < self.t[0] else -1
            return Reference(self.p[k], self.v[k] if tt == self.t[k] else np.zeros(3), np.zeros(3))
        k = int(np.searchsorted(self.t, tt, side="right")) - 1
        h = self.t[k + 1] - self.t[k]
        s = (tt - self.t[k]) / h
        p0, p1, m0, m1 = self.p[k], self.p[k + 1], h * self.v[k], h * self.v[k + 1]
        pos = (
            (2 * s**3 - 3 * s**2 + 1) * p0
            + (s**3 - 2 * s**2 + s) * m0
            + (-2 * s**3 + 3 * s**2) * p1
            + (s**3 - s**2) * m1
        )
        vel = (
            (6 * s**2 - 6 * s) * p0 + (3 * s**2 - 4 * s + 1) * m0 + (6 * s - 6 * s**2) * p1 + (3 * s**2 - 2 * s) * m1
        ) / h
        acc = ((12 * s - 6) * p0 + (6 * s - 4) * m0 + (6 - 12 * s) * p1 + (6 * s - 2) * m1) / h**2
        return Reference(pos, vel, acc)
