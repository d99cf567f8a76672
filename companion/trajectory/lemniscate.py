"""The paper's lemniscate-like figure (section 4)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from companion.arrays import FloatArray
from companion.trajectory.base import Reference, ReferenceTable, Trajectory, duration, finite, positive, validate, vec3

_COS_X = np.array([True, False, False])
"""Axes whose position is a cosine (x); y and z are sines."""


@dataclass(frozen=True)
class Lemniscate(Trajectory):
    """``xi_d(t) = origin + [ax cos(wx s), ay sin(wy s), az sin(wz s) + z_offset]``, ``s = time_scale t``.

    With the defaults this is the paper's figure, section 4:
    ``[2.5 cos(0.02 t), 2.5 sin(0.04 t), sin(0.1 t) + 0.6]`` m.

    Parameters
    ----------
    amplitude_x, amplitude_y, amplitude_z : float
        Amplitudes [m].
    omega_x, omega_y, omega_z : float
        Angular frequencies at 1x [rad/s], > 0.
    z_offset : float
        Constant added to z [m].
    time_scale : float
        k > 0: the same figure flown k times faster (``t -> k t``; velocity
        scales by k, acceleration by k^2).
    origin : tuple of float, shape (3,)
        Where the figure's frame origin sits in ENU [m]. z_d reaches -0.4 m,
        so the default puts the origin 2.0 m above the take-off point.
    duration : float or None
        Length [s]; None gives one period of the slowest axis,
        ``2 pi / min(omega) / time_scale`` (314.16 s at 1x).
    """

    amplitude_x: float = 2.5
    amplitude_y: float = 2.5
    omega_x: float = 0.02
    omega_y: float = 0.04
    amplitude_z: float = 1.0
    omega_z: float = 0.1
    z_offset: float = 0.6
    time_scale: float = 1.0
    origin: tuple[float, float, float] = (0.0, 0.0, 2.0)
    duration: float | None = None  # type: ignore[assignment]  # a float once __post_init__ has run
    _k: tuple[FloatArray, ...] = field(init=False, repr=False, compare=False)
    """``A``, ``w k``, ``A w k``, ``-(w k)^2``, the origin and ``[0, 0, z_offset]``, formed in `__post_init__`."""
    _k_floats: tuple[list[float], ...] = field(init=False, repr=False, compare=False)
    """``_k`` without ``w k``, as lists of Python floats (for `sample`)."""

    def __post_init__(self) -> None:
        validate(self, amplitude_x=finite, amplitude_y=finite, amplitude_z=finite)
        validate(self, omega_x=positive, omega_y=positive, omega_z=positive)
        validate(self, z_offset=finite, time_scale=positive, origin=vec3)
        if self.duration is None:
            slowest = min(self.omega_x, self.omega_y, self.omega_z)
            object.__setattr__(self, "duration", 2.0 * math.pi / slowest / self.time_scale)
        validate(self, duration=duration)
        # the constant factors of `_eval`, formed in its order of operations (the same bits)
        w, k = np.array([self.omega_x, self.omega_y, self.omega_z]), self.time_scale
        amp = np.array([self.amplitude_x, self.amplitude_y, self.amplitude_z])
        origin = np.asarray(self.origin, dtype=float)
        with np.errstate(over="ignore"):
            factors = (amp, w * k, amp * w * k, -((w * k) ** 2), origin, np.array([0.0, 0.0, self.z_offset]))
        if not all(np.isfinite(f).all() for f in factors[:4]):
            # the acceleration factor -(omega k)^2 (or A omega k) is past the largest float: refused by rule
            raise ValueError(
                f"time_scale: {self.time_scale!r} with omega {w.tolist()} and amplitudes {amp.tolist()} "
                "overflows the figure's velocity or acceleration (A omega k, (omega k)^2); use a smaller time_scale"
            )
        object.__setattr__(self, "_k", factors)
        object.__setattr__(self, "_k_floats", tuple(f.tolist() for i, f in enumerate(factors) if i != 1))

    def sample(self, t: float) -> Reference:
        # `_eval` at one time, its products on Python floats (IEEE products and sums, the same bits as
        # numpy's element-wise ones; the cosines and sines stay numpy's, as in ``sample_many``)
        wkt = self._k[1] * t
        c, s = np.cos(wkt).tolist(), np.sin(wkt).tolist()
        (ax, ay, az), (vx, vy, vz), (kx, ky, kz), (ox, oy, oz), (zx, zy, zz) = self._k_floats
        px, py, pz = ax * c[0], ay * s[1], az * s[2]
        return Reference.owning(
            np.array([px + ox + zx, py + oy + zy, pz + oz + zz]),
            np.array([vx * -s[0], vy * c[1], vz * c[2]]),
            np.array([kx * px, ky * py, kz * pz]),
            "track",
        )

    def sample_many(self, t: ArrayLike) -> ReferenceTable:
        """``sample`` at every time of ``t`` (N,), vectorised; the same bits as ``sample`` per row.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times since the start [s].

        Returns
        -------
        ReferenceTable
        """
        tt = np.asarray(t, dtype=float).reshape(-1)
        pos, vel, acc = self._eval(tt[:, None])
        return ReferenceTable(tt, pos, vel, acc, ("track",) * len(tt))

    def _eval(self, t: float | FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration at ``t``: a float (shape (3,) each) or a column (N, 1) ((N, 3))."""
        # w k t, A, A w k, -(w k)^2, origin and the z offset: formed once in __post_init__
        amp, wk, awk, neg_wk2, origin, z = self._k
        wkt = wk * t
        c, s = np.cos(wkt), np.sin(wkt)
        # Section 4; its printed derivatives are misprinted (DESIGN.md errata): these are the
        # analytic derivatives of the stated positions. x is a cosine, y and z are sines.
        pos = amp * np.where(_COS_X, c, s)
        vel = awk * np.where(_COS_X, -s, c)
        acc = neg_wk2 * pos
        pos = pos + origin + z
        return pos, vel, acc
