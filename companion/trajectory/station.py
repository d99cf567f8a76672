"""Station keeping at a fixed point."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.trajectory.base import Reference, ReferenceTable, Trajectory, duration, validate, vec3

_ZERO = np.zeros(3)


@dataclass(frozen=True)
class Station(Trajectory):
    """Hold ``point`` with zero velocity and acceleration.

    Parameters
    ----------
    point : tuple of float, shape (3,)
        Position to hold, ENU [m].
    duration : float
        Length [s]; ``math.inf`` (default) holds for ever.
    """

    point: tuple[float, float, float]
    duration: float = math.inf

    def __post_init__(self) -> None:
        validate(self, point=vec3, duration=duration)

    def sample(self, t: float) -> Reference:
        """Reference at any ``t``: ``point`` [m], zero velocity and acceleration, shape (3,) each.

        Parameters
        ----------
        t : float
            Time since the start [s] (unused: the point does not move).
        """
        return Reference(np.asarray(self.point), _ZERO, _ZERO, "track")

    def sample_many(self, t: ArrayLike) -> ReferenceTable:
        """``sample`` at every time of ``t`` (N,): ``point`` on every row, zero derivatives.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times since the start [s].

        Returns
        -------
        ReferenceTable
        """
        tt = np.asarray(t, dtype=float).reshape(-1)
        zero = np.zeros((len(tt), 3))
        return ReferenceTable(tt, np.broadcast_to(self.point, (len(tt), 3)), zero, zero, ("track",) * len(tt))
