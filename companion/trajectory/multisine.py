"""Multisine excitation for identification flights."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.arrays import FloatArray
from companion.trajectory.base import Reference, Trajectory, duration, non_negative, positive, validate, vec3


@dataclass(frozen=True)
class Multisine(Trajectory):
    """A sum of sines per axis about a centre, for identification flights.

    ``xi_d,k(t) = centre_k + sum_j a_k / sqrt(n) sin(2 pi f_kj t + phi_j)``, with
    ``n`` frequencies per axis spread log-uniformly in ``[f_min, f_max]``,
    interleaved between the axes so no two axes share a frequency, and
    Schroeder phases ``phi_j = -pi j (j - 1) / n`` (a low crest factor). The
    sum starts with a smooth ramp-in over ``ramp`` seconds so the reference
    starts at rest at the centre.

    Parameters
    ----------
    centre : tuple of float, shape (3,)
        ENU [m].
    amplitude : tuple of float, shape (3,)
        RMS-like amplitude per axis [m] (each axis's peak stays below about
        1.5 x amplitude).
    f_min, f_max : float
        Frequency band [Hz].
    n : int
        Sines per axis.
    ramp : float
        Ramp-in time [s].
    duration : float
        Length [s].
    """

    centre: tuple[float, float, float] = (0.0, 0.0, 2.0)
    amplitude: tuple[float, float, float] = (0.6, 0.6, 0.3)
    f_min: float = 0.05
    f_max: float = 0.6
    n: int = 6
    ramp: float = 5.0
    duration: float = 120.0
    # derived in __post_init__ (not constructor arguments): angular frequencies (3, n), phases (n,), amplitudes (3,)
    _w: FloatArray = field(init=False, repr=False, compare=False)
    _phi: FloatArray = field(init=False, repr=False, compare=False)
    _a: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate(
            self, centre=vec3, amplitude=vec3, f_min=positive, f_max=positive, ramp=non_negative, duration=duration
        )
        if not self.f_max > self.f_min:
            raise ValueError(f"f_max: must be > f_min ({self.f_min}), got {self.f_max}")
        if not (isinstance(self.n, int) and 1 <= self.n <= 50):
            raise ValueError(f"n: must be an integer 1..50, got {self.n!r}")
        f = np.geomspace(self.f_min, self.f_max, 3 * self.n).reshape(self.n, 3).T  # (3, n), interleaved
        j = np.arange(1, self.n + 1)
        object.__setattr__(self, "_w", 2.0 * math.pi * f)
        object.__setattr__(self, "_phi", -math.pi * j * (j - 1) / self.n)
        object.__setattr__(self, "_a", np.asarray(self.amplitude, dtype=float) / math.sqrt(self.n))

    def sample(self, t: float) -> Reference:
        arg = self._w * t + self._phi  # (3, n)
        s, c = np.sin(arg), np.cos(arg)
        a = self._a
        x = a * s.sum(axis=1)
        v = a * (self._w * c).sum(axis=1)
        acc = -a * (self._w**2 * s).sum(axis=1)
        # smooth ramp-in g(t) = minimum-jerk 0 -> 1 over [0, ramp]: product rule for the derivatives
        g, gd, gdd = _ramp(t, self.ramp)
        pos = np.asarray(self.centre) + g * x
        vel = g * v + gd * x
        accel = g * acc + 2.0 * gd * v + gdd * x
        return Reference(pos, vel, accel, "track")


def _ramp(t: float, T: float) -> tuple[float, float, float]:
    if T <= 0.0 or t >= T:
        return 1.0, 0.0, 0.0
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    u = t / T
    return (
        10 * u**3 - 15 * u**4 + 6 * u**5,
        (30 * u**2 - 60 * u**3 + 30 * u**4) / T,
        (60 * u - 180 * u**2 + 120 * u**3) / T**2,
    )
