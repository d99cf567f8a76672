"""A helix about a vertical axis."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.trajectory.base import (
    Reference,
    ReferenceTable,
    Trajectory,
    duration,
    finite,
    non_negative,
    validate,
    vec3,
)


@dataclass(frozen=True)
class Helix(Trajectory):
    """``xi_d(t) = centre + [R cos(w t + phase), R sin(w t + phase), climb_rate t]``.

    Parameters
    ----------
    centre : tuple of float, shape (3,)
        Point on the axis at t = 0, ENU [m].
    radius : float
        R >= 0 [m].
    omega : float
        Angular rate w [rad/s]; > 0 turns counter-clockwise seen from above.
    climb_rate : float
        Vertical speed [m/s]; < 0 descends.
    phase : float
        Initial angle from east [rad].
    duration : float
        Length [s] (inf allowed). Default: one turn at the default rate.
    """

    centre: tuple[float, float, float] = (0.0, 0.0, 2.0)
    radius: float = 1.0
    omega: float = 0.2
    climb_rate: float = 0.02
    phase: float = 0.0
    duration: float = 2.0 * math.pi / 0.2

    def __post_init__(self) -> None:
        validate(self, centre=vec3, radius=non_negative, omega=finite, climb_rate=finite)
        validate(self, phase=finite, duration=duration)

    def sample(self, t: float) -> Reference:
        r, w = self.radius, self.omega
        c, s = math.cos(w * t + self.phase), math.sin(w * t + self.phase)
        pos = np.asarray(self.centre) + [r * c, r * s, self.climb_rate * t]
        vel = np.array([-r * w * s, r * w * c, self.climb_rate])
        acc = np.array([-r * w * w * c, -r * w * w * s, 0.0])
        return Reference(pos, vel, acc, "track")

    def sample_many(self, t: ArrayLike) -> ReferenceTable:
        """``sample`` at every time of ``t`` (N,), vectorised (the same operations per row).

        Parameters
        ----------
        t : array_like, shape (N,)
            Times since the start [s].

        Returns
        -------
        ReferenceTable
        """
        tt = np.asarray(t, dtype=float).reshape(-1)
        r, w = self.radius, self.omega
        c, s = np.cos(w * tt + self.phase), np.sin(w * tt + self.phase)
        zero, climb = np.zeros_like(tt), np.full_like(tt, self.climb_rate)
        pos = np.asarray(self.centre) + np.stack([r * c, r * s, self.climb_rate * tt], axis=1)
        vel = np.stack([-r * w * s, r * w * c, climb], axis=1)
        acc = np.stack([-r * w * w * c, -r * w * w * s, zero], axis=1)
        return ReferenceTable(tt, pos, vel, acc, ("track",) * len(tt))
