"""Latency compensation of the measured state (pure)."""

from __future__ import annotations

import numpy as np

from companion.model.kinematics import body_to_world


def predict_q(q: np.ndarray, mu: np.ndarray, age_position: float, age_attitude: float) -> np.ndarray:
    """Carry the measured configuration forward to "now" with the measured velocities.

    Telemetry reaches the controller late (PX4's local position at ~50 Hz,
    plus link latency): at 0.5 m/s, 20 ms of age is 1 cm of end-effector
    error that no compensator can remove. The vehicle's position is
    extrapolated by its age with the body velocity rotated into ENU, the yaw
    by its own age; joint angles (read in this cycle) are left as they are.

    Parameters
    ----------
    q : ndarray, shape (7,)
        Measured ``[x, y, z, psi, q1, q2, q3]`` [m, rad].
    mu : ndarray, shape (7,)
        Measured ``[u_l, u_m, u_n, omega, ...]`` [m/s, rad/s].
    age_position, age_attitude : float
        Age of the position/velocity and of the yaw sample [s]; negative
        ages are treated as zero.

    Returns
    -------
    ndarray, shape (7,)
        A new array.
    """
    out = np.array(q, dtype=float)
    ap = max(age_position, 0.0)
    aa = max(age_attitude, 0.0)
    east, north = body_to_world(q[3], mu[0], mu[1])
    out[0] += east * ap
    out[1] += north * ap
    out[2] += mu[2] * ap
    out[3] += mu[3] * aa
    return out
