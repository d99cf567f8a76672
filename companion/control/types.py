"""Small value types shared by the controllers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.arrays import FloatArray


@dataclass
class State:
    """Measured state of the aerial manipulator, in the controller's frames.

    Attributes
    ----------
    q : ndarray, shape (7,)
        ``[x, y, z, psi, q1, q2, q3]``: vehicle position in ENU [m], yaw from
        east, counter-clockwise [rad], joint angles [rad].
    mu : ndarray, shape (7,)
        ``[u_l, u_m, u_n, omega, dq1, dq2, dq3]``: forward, left, up velocity
        in the yaw-rotated body frame [m/s], yaw rate and joint rates [rad/s].
    t : float
        Time of the sample [s] (any monotonic origin).
    """

    q: FloatArray
    mu: FloatArray
    t: float = 0.0


@dataclass(frozen=True)
class VelocityLimits:
    """Saturation of a velocity reference ``mu``.

    Attributes
    ----------
    horizontal : float
        Limit on the norm of (u_l, u_m) [m/s]; the direction is kept.
    vertical : float
        Limit on |u_n| [m/s].
    yaw_rate : float
        Limit on |omega| [rad/s].
    joints : tuple of float, shape (3,)
        Limits on |dq1|, |dq2|, |dq3| [rad/s].
    """

    horizontal: float = 2.0
    vertical: float = 1.0
    yaw_rate: float = 1.0
    joints: tuple[float, float, float] = (2.0, 2.0, 2.0)
    # bounds of mu[2:], derived in __post_init__ (not constructor arguments)
    _upper: FloatArray = field(init=False, repr=False, compare=False)
    _lower: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lim = self.as_array()
        if lim.shape != (7,) or not np.all(lim > 0):
            raise ValueError(f"velocity limits must be 7 positive numbers, got {lim.tolist()}")
        object.__setattr__(self, "_upper", lim[2:].copy())
        object.__setattr__(self, "_lower", -lim[2:])

    def as_array(self) -> FloatArray:
        """Per-channel bound, shape (7,) (horizontal bound on both u_l and u_m)."""
        return np.array([self.horizontal, self.horizontal, self.vertical, self.yaw_rate, *self.joints], dtype=float)

    def saturate(self, mu: FloatArray) -> FloatArray:
        """Clamp ``mu`` to the limits; NaN/inf become 0.

        Parameters
        ----------
        mu : ndarray, shape (7,)
            Velocity reference, [m/s] (0-2) and [rad/s] (3-6).

        Returns
        -------
        ndarray, shape (7,)
            A new array, never NaN, within the limits.
        """
        out = np.array(mu, dtype=float)
        out[~np.isfinite(out)] = 0.0
        h = math.hypot(out[0], out[1])
        if h > self.horizontal:
            out[0:2] *= self.horizontal / h
        np.clip(out[2:], self._lower, self._upper, out=out[2:])
        return out


@dataclass
class ControlOutput:
    """What one control step produced.

    Attributes
    ----------
    mu_ref : ndarray, shape (7,)
        Saturated velocity reference sent to the low-level loops.
    mu_c : ndarray, shape (7,)
        Kinematic controller output (eq. 11), saturated.
    xi : ndarray, shape (3,)
        End-effector position [m] (forward kinematics, yaw only).
    xi_tilde : ndarray, shape (3,)
        Position error ``xi_d - xi`` [m].
    diagnostics : dict of str -> ndarray
        Per-compensator internals (e.g. ``s``, ``s_dot``, ``gad``).
    """

    mu_ref: FloatArray
    mu_c: FloatArray
    xi: FloatArray
    xi_tilde: FloatArray
    diagnostics: dict[str, FloatArray] = field(default_factory=dict)
