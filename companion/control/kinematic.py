"""Kinematic controller: minimum-norm solution with null-space secondary task."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.arrays import FloatArray
from companion.control import kernels
from companion.control.types import State, VelocityLimits
from companion.model import ModelParams, forward_kinematics, jacobian
from companion.model.kernels import geometry


@dataclass(frozen=True)
class KinematicGains:
    """Gains of eq. 11-12.

    Attributes
    ----------
    W : tuple of float, shape (3,)
        Diagonal of W, weight of the saturated position error [1/s x m].
    K : tuple of float, shape (3,)
        Diagonal of K on the three joints, weight of the joint error [rad/s].
    q_d : tuple of float, shape (3,)
        Desired joint configuration of the secondary task [rad].
    """

    W: tuple[float, float, float] = (1.0, 1.0, 1.0)
    K: tuple[float, float, float] = (1.0, 1.0, 1.0)
    q_d: tuple[float, float, float] = (0.0, 0.0, 0.0)


class KinematicController:
    """Eq. 11-12: ``mu_c = J# (xi_d_dot + W tanh(xi_tilde)) + (I - J# J) mu_0``.

    ``J# = J^T (J J^T)^-1`` (minimum norm), ``mu_0 = [0, 0, 0, 0, K tanh(q_d - q_arm)]``.
    The paper's ``xi_d^-1`` in eq. 11 is the desired velocity ``xi_d_dot``.

    Parameters
    ----------
    params : ModelParams
        Geometry used for xi(q) and J(q).
    gains : KinematicGains
    limits : VelocityLimits or None
        Saturation applied to ``mu_c``; None leaves it unsaturated.
    """

    def __init__(self, params: ModelParams, gains: KinematicGains, limits: VelocityLimits | None = None):
        self.params = params
        self.gains = gains
        self.limits = limits
        self._W = np.asarray(gains.W, dtype=float)
        self._K = np.asarray(gains.K, dtype=float)
        self._q_d = np.asarray(gains.q_d, dtype=float)
        self._mu_0 = np.zeros(7)  # secondary task; the four vehicle entries stay zero

    def kernel_par(self, limits: VelocityLimits, size: int) -> FloatArray:
        """A compiled step's ``par`` of length ``size`` with this controller's part written (``kernels.pack_common``).

        Parameters
        ----------
        limits : VelocityLimits
            Saturation of ``mu_c`` and ``mu_ref``.
        size : int
            Length of the compensator's ``par`` (its ``kernel_size``) [-].
        """
        p = self.params
        return kernels.pack_common(
            geometry(p.l1, p.l2, p.l3, p.r), self._W, self._K, self._q_d, limits.as_array(), size
        )

    def step(self, state: State, xi_d: FloatArray, xi_d_dot: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """One evaluation of eq. 11-12.

        Parameters
        ----------
        state : State
        xi_d, xi_d_dot : ndarray, shape (3,)
            Desired end-effector position [m] and velocity [m/s], ENU.

        Returns
        -------
        mu_c : ndarray, shape (7,)
            Desired maneuverability velocities (saturated if limits are set).
        xi : ndarray, shape (3,)
            End-effector position [m].
        xi_tilde : ndarray, shape (3,)
            Position error [m].
        """
        q = state.q
        xi = forward_kinematics(self.params, q)
        xi_tilde = xi_d - xi
        J = jacobian(self.params, q)
        v = xi_d_dot + self._W * np.tanh(xi_tilde)
        mu_0 = self._mu_0
        mu_0[4:] = self._K * np.tanh(self._q_d - q[4:])  # eq. 12
        # eq. 11, with the null-space projector applied as mu_0 - J# (J mu_0):
        # J# x = J^T (J J^T)^-1 x; J J^T >= I since the vehicle's translation
        # alone has full rank, so the 3x3 solve is always well conditioned.
        mu_c = J.T @ _solve_spd3(J @ J.T, v - J @ mu_0) + mu_0
        if self.limits is not None:
            mu_c = self.limits.saturate(mu_c)
        return mu_c, xi, xi_tilde


def _solve_spd3(A: FloatArray, b: FloatArray) -> FloatArray:
    """Solve a symmetric 3x3 system by its adjugate (~10x faster than np.linalg.solve here)."""
    a, b_, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 1], A[1, 2], A[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b_ * f
    c02 = b_ * e - c * d
    c11 = a * f - c * c
    c12 = b_ * c - a * e
    c22 = a * d - b_ * b_
    det: float = a * c00 + b_ * c01 + c * c02
    adj: FloatArray = np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]])
    return adj @ b / det
