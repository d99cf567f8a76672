"""Forward kinematics and the Jacobian of the end-effector (paper eq. 1-4).

Frames (``docs/model.md``): inertial ENU (x east, y north, z up). Generalised
coordinates ``q = [x, y, z, psi, q1, q2, q3]``: vehicle position [m], yaw
[rad] and the three joint angles [rad]. Maneuverability vector
``mu = [u_l, u_m, u_n, omega, dq1, dq2, dq3]``: forward, lateral (left),
vertical (up) velocity in the yaw-rotated body frame [m/s], yaw rate and
joint rates [rad/s]. ``q_dot = T(q) mu``.

Joint 1 turns the arm about the body vertical axis, joints 2 and 3 pitch
in the arm plane, positive ``q2`` raises the tip; the arm base is ``r``
below the vehicle centre and link 1 hangs down by ``l1``::

    rho = l2 cos q2 + l3 cos(q2 + q3)
    xi  = p + R_z(psi + q1) [rho, 0, 0] + [0, 0, -(r + l1) + l2 sin q2 + l3 sin(q2 + q3)]
"""

from __future__ import annotations

import math

import numpy as np

from companion.model.params import ModelParams


def yaw_rotation(psi: float) -> np.ndarray:
    """R_z(psi), the yaw block of ``T(q)``: body (forward, left) to ENU (east, north).

    The one place the yaw rotation is written; `body_to_world` and `world_to_body`
    apply the same matrix to one vector without building it (the control cycle's path).

    Parameters
    ----------
    psi : float
        Yaw, ENU, counter-clockwise from east [rad].

    Returns
    -------
    ndarray, shape (2, 2)
        ``[[cos psi, -sin psi], [sin psi, cos psi]]`` [-].
    """
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def body_to_world(psi: float, forward: float, left: float) -> tuple[float, float]:
    """``R_z(psi) [forward, left]``: a horizontal body-frame vector in ENU, as `yaw_rotation`.

    Parameters
    ----------
    psi : float
        Yaw [rad] (finite: ``math.cos`` raises on inf).
    forward, left : float
        Components along the yaw-rotated body axes (e.g. [m/s], [m]).

    Returns
    -------
    east, north : float
        The same vector in ENU, same unit. The products are those of
        ``yaw_rotation(psi) @ [forward, left]``, bit for bit.
    """
    c, s = math.cos(psi), math.sin(psi)
    return c * forward - s * left, s * forward + c * left


def world_to_body(psi: float, east: float, north: float) -> tuple[float, float]:
    """``R_z(psi)^T [east, north] = R_z(-psi) [east, north]``: an ENU horizontal vector in the body frame.

    Parameters
    ----------
    psi : float
        Yaw [rad] (finite).
    east, north : float
        ENU components (e.g. [m/s]).

    Returns
    -------
    forward, left : float
        The same vector along the yaw-rotated body axes, same unit (``cos(-psi) = cos psi``
        and ``sin(-psi) = -sin psi`` exactly in IEEE libms, so this is
        ``(c e + s n, -s e + c n)`` bit for bit).
    """
    return body_to_world(-psi, east, north)


def transform(q: np.ndarray) -> np.ndarray:
    """T(q): maps ``mu`` to ``q_dot`` (eq. 3-4).

    Parameters
    ----------
    q : ndarray, shape (7,)

    Returns
    -------
    ndarray, shape (7, 7)
        ``blockdiag(R_z(psi)[2x2], 1, 1, I3)``.
    """
    T = np.eye(7)
    T[0:2, 0:2] = yaw_rotation(q[3])
    return T


def transform_dot(q: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Time derivative of T(q) along ``q_dot = T mu`` (only the yaw block moves).

    Parameters
    ----------
    q : ndarray, shape (7,)
        Generalised coordinates (only the yaw ``q[3]`` [rad] is read).
    mu : ndarray, shape (7,)
        Maneuverability velocities (only the yaw rate ``mu[3]`` [rad/s] is read).

    Returns
    -------
    ndarray, shape (7, 7)
    """
    R = yaw_rotation(q[3])
    w = mu[3]
    Td = np.zeros((7, 7))
    # d R_z / d psi = [R e2, -R e1] (R_z turned by a quarter turn), times psi_dot = omega
    Td[0:2, 0] = w * R[:, 1]
    Td[0:2, 1] = -w * R[:, 0]
    return Td


def forward_kinematics(p: ModelParams, q: np.ndarray) -> np.ndarray:
    """End-effector position xi(q) in the inertial ENU frame (eq. 2).

    Parameters
    ----------
    p : ModelParams
    q : ndarray, shape (7,)

    Returns
    -------
    ndarray, shape (3,)
        [m].
    """
    phi = q[3] + q[4]
    a = q[5]
    b = q[5] + q[6]
    rho = p.l2 * math.cos(a) + p.l3 * math.cos(b)
    return np.array(
        [
            q[0] + rho * math.cos(phi),
            q[1] + rho * math.sin(phi),
            q[2] - (p.r + p.l1) + p.l2 * math.sin(a) + p.l3 * math.sin(b),
        ]
    )


def jacobian(p: ModelParams, q: np.ndarray) -> np.ndarray:
    """J(q) = d xi / d q  T(q): end-effector velocity from ``mu`` (eq. 4).

    Parameters
    ----------
    p : ModelParams
    q : ndarray, shape (7,)

    Returns
    -------
    ndarray, shape (3, 7)
        Columns in the order of ``mu``; xi_dot = J(q) mu.
    """
    psi = q[3]
    phi = psi + q[4]
    a = q[5]
    b = q[5] + q[6]
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    cphi, sphi = math.cos(phi), math.sin(phi)
    rho = p.l2 * ca + p.l3 * cb
    drho_a = -p.l2 * sa - p.l3 * sb  # d rho / d q2
    drho_b = -p.l3 * sb  # d rho / d q3
    J = np.zeros((3, 7))
    # vehicle translation through R_z(psi): x_dot = cos psi u_l - sin psi u_m, ...
    J[0:2, 0:2] = yaw_rotation(psi)
    J[2, 2] = 1.0
    # yaw and joint 1 both turn the arm plane
    J[0, 3] = J[0, 4] = -rho * sphi
    J[1, 3] = J[1, 4] = rho * cphi
    # joints 2 and 3 move the tip in the arm plane
    J[0, 5], J[1, 5], J[2, 5] = drho_a * cphi, drho_a * sphi, p.l2 * ca + p.l3 * cb
    J[0, 6], J[1, 6], J[2, 6] = drho_b * cphi, drho_b * sphi, p.l3 * cb
    return J
