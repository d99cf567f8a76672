"""Dynamic compensators: kinematic (none), inverse dynamics, SMC, LSMC.

Every compensator has the same small interface::

    comp.reset()
    mu_ref, diag = comp.step(state, mu_c, dt)

``state`` is the measured :class:`~companion.control.types.State`, ``mu_c``
(shape (7,)) the kinematic controller's output, ``dt`` [s] the time since the
previous step (measured sample times, used by the filtered derivatives).
``mu_ref`` (shape (7,)) is the velocity reference before saturation and
``diag`` a dict of small numpy arrays for the flight log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.arrays import FloatArray
from companion.control import kernels
from companion.control.controller import Compensator
from companion.control.filters import DirtyDerivative, LowPass
from companion.control.lamda import CENTRES, GAMMA_CONTINUOUS, SIGMA, LamdaContinuous, LamdaDiscontinuous, mad
from companion.control.types import State
from companion.model import VelocityRefModel


def _vec7(x: float | tuple[float, ...], name: str) -> FloatArray:
    a = np.broadcast_to(np.asarray(x, dtype=float), (7,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {x!r}")
    return a


class _SlidingSurface:
    """Sliding surface of eq. 16 and its derivative eq. 17, shared by SMC and LSMC.

    ``s = lambda_p mu_tilde + lambda_i int(mu_tilde) + lambda_d mu_tilde_dot``
    ``s_dot = lambda_p mu_tilde_dot + lambda_i mu_tilde + lambda_d mu_tilde_ddot``

    Derivatives are filtered (``tau_d``) backward differences on sample
    times; the integral is clamped to ``+-i_max`` (anti-windup) and frozen
    while the caller reports saturation.
    """

    def __init__(
        self,
        lambda_p: float | tuple[float, ...],
        lambda_i: float | tuple[float, ...],
        lambda_d: float | tuple[float, ...],
        tau_d: float,
        i_max: float,
    ) -> None:
        self.lp = _vec7(lambda_p, "lambda_p")
        self.li = _vec7(lambda_i, "lambda_i")
        self.ld = _vec7(lambda_d, "lambda_d")
        if np.any(self.lp <= 0):
            raise ValueError("lambda_p: must be > 0")
        self.i_max = float(i_max)
        self._use_dd = bool(np.any(self.ld != 0.0))  # second derivative only if it is weighted
        self._zeros = np.zeros(7)
        self.d1 = DirtyDerivative(tau_d, 7)
        self.d2 = DirtyDerivative(tau_d, 7)
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(7)
        self.d1.reset()
        self.d2.reset()

    def fill_kernel_par(self, par: FloatArray) -> None:
        """Write this surface's parameters into a compiled step's ``par`` (``kernels.pack_surface``).

        Parameters
        ----------
        par : ndarray, shape (kernel_size,)
            The step's parameter vector (``companion.control.kernels`` layout), written in place.
        """
        kernels.pack_surface(par, self.lp, self.li, self.ld, self.d1.tau, self.i_max, self._use_dd)

    def step(self, mu_tilde: FloatArray, dt: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Returns ``s, s_dot, mu_tilde_dot, mu_tilde_ddot`` (each shape (7,))."""
        self.integral = np.minimum(np.maximum(self.integral + mu_tilde * dt, -self.i_max), self.i_max)
        e_d = self.d1.step(mu_tilde, dt)
        e_dd = self.d2.step(e_d, dt) if self._use_dd else self._zeros
        s = self.lp * mu_tilde + self.li * self.integral + self.ld * e_d  # eq. 16
        s_dot = self.lp * e_d + self.li * mu_tilde + self.ld * e_dd  # eq. 17
        return s, s_dot, e_d, e_dd


def _unit_clip(x: FloatArray) -> FloatArray:
    """Clip into [-1, 1] (cheaper than np.clip for small arrays)."""
    return np.minimum(np.maximum(x, -1.0), 1.0)


class KinematicOnly(Compensator):
    """No dynamic compensation: ``mu_ref = mu_c`` (experiment 1)."""

    name = "kinematic"
    kernel_size = kernels.P_COMP

    def reset(self) -> None:
        """Nothing to reset."""

    def fill_kernel_par(self, par: FloatArray) -> None:
        """No parameters of its own (``kernels.step_kinematic``).

        Parameters
        ----------
        par : ndarray, shape (kernel_size,)
            The step's parameter vector (``companion.control.kernels`` layout), written in place.
        """

    def step(self, state: State, mu_c: FloatArray, dt: float) -> tuple[FloatArray, dict[str, FloatArray]]:
        return mu_c.copy(), {}


@dataclass(frozen=True)
class InverseDynamicsGains:
    """Gains of eq. 13-14.

    Attributes
    ----------
    K_D, Q_D : float or tuple of 7 floats
        Diagonals of the calibration matrices (paper: I and 2 I).
    tau_d : float
        Time constant of the filtered derivative of mu_c [s].
    """

    K_D: float | tuple[float, ...] = 1.0
    Q_D: float | tuple[float, ...] = 2.0
    tau_d: float = 0.05


class InverseDynamics(Compensator):
    """Eq. 13-14: ``mu_D = M sigma + C mu + G``, ``sigma = mu_c_dot + Q_D tanh(Q_D^-1 K_D mu_tilde)``.

    Parameters
    ----------
    model : VelocityRefModel
        Nominal model (eq. 8).
    gains : InverseDynamicsGains
    """

    name = "inverse_dynamics"
    kernel_size = kernels.P_ID_SIZE

    def __init__(self, model: VelocityRefModel, gains: InverseDynamicsGains) -> None:
        self.model = model
        self.gains = gains
        self.K_D = _vec7(gains.K_D, "K_D")
        self.Q_D = _vec7(gains.Q_D, "Q_D")
        if np.any(self.Q_D <= 0):
            raise ValueError("Q_D: must be > 0")
        self.d_mu_c = DirtyDerivative(gains.tau_d, 7)

    def reset(self) -> None:
        self.d_mu_c.reset()

    def fill_kernel_par(self, par: FloatArray) -> None:
        """Write the parameters into a compiled step's ``par`` (``kernels.step_inverse_dynamics``).

        Parameters
        ----------
        par : ndarray, shape (kernel_size,)
            The step's parameter vector (``companion.control.kernels`` layout), written in place.
        """
        kernels.pack_inverse_dynamics(par, self.K_D, self.Q_D, self.d_mu_c.tau, self.model.pi, self.model.g)

    def step(self, state: State, mu_c: FloatArray, dt: float) -> tuple[FloatArray, dict[str, FloatArray]]:
        mu_tilde = mu_c - state.mu
        mu_c_dot = self.d_mu_c.step(mu_c, dt)
        sigma = mu_c_dot + self.Q_D * np.tanh(self.K_D * mu_tilde / self.Q_D)  # eq. 14
        t = self.model.terms(state.q, state.mu)
        mu_ref = t.M @ sigma + t.c + t.G  # eq. 13
        return mu_ref, {"mu_tilde": mu_tilde, "sigma": sigma}


@dataclass(frozen=True)
class SMCGains:
    """Gains of eq. 16-26.

    Attributes
    ----------
    lambda_p, lambda_i, lambda_d : float or tuple of 7 floats
        Surface weights (eq. 16).
    k2 : float or tuple of 7
        Gain of the smoothed switching term (eq. 26).
    delta : float
        Boundary of ``s / (|s| + delta)`` (eq. 26), > 0.
    tau_d : float
        Time constant of the filtered derivatives [s].
    i_max : float
        Anti-windup clamp of the integral of mu_tilde [m, rad].
    """

    lambda_p: float | tuple[float, ...] = 1.0
    lambda_i: float | tuple[float, ...] = 1.0
    lambda_d: float | tuple[float, ...] = 1.0
    k2: float | tuple[float, ...] = 1.0
    delta: float = 0.6
    tau_d: float = 0.05
    i_max: float = 1.0


class SlidingMode(Compensator):
    """Eq. 26, the SMC law with the chattering-reducing ``s / (|s| + delta)``::

    u = M mu_c_dot + C mu + G + M lambda_i lambda_p^-1 mu_tilde
        + M lambda_d lambda_p^-1 mu_tilde_ddot + M k2 s / (|s| + delta)
    """

    name = "smc"
    kernel_size = kernels.P_SMC_SIZE

    def __init__(self, model: VelocityRefModel, gains: SMCGains) -> None:
        if gains.delta <= 0:
            raise ValueError(f"delta: must be > 0, got {gains.delta}")
        self.model = model
        self.gains = gains
        self.k2 = _vec7(gains.k2, "k2")
        self.surface = _SlidingSurface(gains.lambda_p, gains.lambda_i, gains.lambda_d, gains.tau_d, gains.i_max)
        self.d_mu_c = DirtyDerivative(gains.tau_d, 7)

    def reset(self) -> None:
        self.surface.reset()
        self.d_mu_c.reset()

    def fill_kernel_par(self, par: FloatArray) -> None:
        """Write the parameters into a compiled step's ``par`` (``kernels.step_smc``).

        Parameters
        ----------
        par : ndarray, shape (kernel_size,)
            The step's parameter vector (``companion.control.kernels`` layout), written in place.
        """
        self.surface.fill_kernel_par(par)
        kernels.pack_smc(par, self.k2, self.gains.delta, self.model.pi, self.model.g)

    def step(self, state: State, mu_c: FloatArray, dt: float) -> tuple[FloatArray, dict[str, FloatArray]]:
        mu_tilde = mu_c - state.mu
        s, s_dot, _, e_dd = self.surface.step(mu_tilde, dt)
        mu_c_dot = self.d_mu_c.step(mu_c, dt)
        sf = self.surface
        accel = (
            mu_c_dot + sf.li / sf.lp * mu_tilde + sf.ld / sf.lp * e_dd + self.k2 * s / (np.abs(s) + self.gains.delta)
        )
        t = self.model.terms(state.q, state.mu)
        mu_ref = t.M @ accel + t.c + t.G  # eq. 26
        return mu_ref, {"s": s, "s_dot": s_dot, "mu_tilde": mu_tilde}


@dataclass(frozen=True)
class LSMCGains:
    """Gains of the LAMDA sliding-mode controller (eq. 16-17, 35, 37-38).

    Attributes
    ----------
    lambda_p, lambda_i, lambda_d : float or tuple of 7
        Surface weights (eq. 16).
    k2 : float or tuple of 7
        Input scaling of s into [-1, 1] (eq. 37).
    k_cL : float or tuple of 7
        Input scaling of s_dot into [-1, 1] (eq. 35).
    k_c, k_d : float or tuple of 7
        Output gains of the continuous and discontinuous parts (eq. 38)
        [m/s or rad/s].
    alpha, p : float
        GAD exigency and Dombi sensitivity (eq. 30).
    mode : str
        ``"correction"``: ``mu_ref = mu_c + u_LSMC`` (DESIGN.md decision);
        ``"bare"``: ``mu_ref = u_LSMC`` (eq. 38 as printed).
    tau_d, i_max : float
        Derivative filter time constant [s] and integral clamp.
    """

    lambda_p: float | tuple[float, ...] = 1.0
    lambda_i: float | tuple[float, ...] = 1.0
    lambda_d: float | tuple[float, ...] = 1.0
    k2: float | tuple[float, ...] = 1.0
    k_cL: float | tuple[float, ...] = 1.0
    k_c: float | tuple[float, ...] = 0.1
    k_d: float | tuple[float, ...] = (10.0, 10.0, 40.0, 20.0, 20.0, 20.0, 20.0)
    alpha: float = 0.8
    p: float = 1.0
    mode: str = "correction"
    tau_d: float = 0.05
    i_max: float = 1.0
    tau_mu: float = 0.0


class LSMC(Compensator):
    """LAMDA sliding-mode controller, eq. 38: ``u = k_c LSMC(s_dot) + k_d LSMC(s, s_dot)``.

    The surface is eq. 16; its inputs are scaled (``k2`` on s, ``k_cL`` on
    s_dot) and clipped into [-1, 1], classified by the LAMDA machinery
    (Tables 1 and 2, eq. 28-33) and the normalised outputs, clipped to
    [-1, 1] (their interior maximum exceeds 1 slightly, see ``docs``), are
    weighted by ``k_c`` and ``k_d``. Model-free: no M, C, G.
    """

    name = "lsmc"
    kernel_size = kernels.P_L_SIZE

    def __init__(self, gains: LSMCGains) -> None:
        if gains.mode not in ("correction", "bare"):
            raise ValueError(f"mode: must be 'correction' or 'bare', got {gains.mode!r}")
        self.gains = gains
        self.k2 = _vec7(gains.k2, "k2")
        self.k_cL = _vec7(gains.k_cL, "k_cL")
        self.k_c = _vec7(gains.k_c, "k_c")
        self.k_d = _vec7(gains.k_d, "k_d")
        self.surface = _SlidingSurface(gains.lambda_p, gains.lambda_i, gains.lambda_d, gains.tau_d, gains.i_max)
        self.cont = LamdaContinuous()
        self.disc = LamdaDiscontinuous(gains.alpha, gains.p)
        self._bare = gains.mode == "bare"
        self.mu_filter = LowPass(gains.tau_mu, 7)

    def reset(self) -> None:
        self.surface.reset()
        self.mu_filter.reset()

    def fill_kernel_par(self, par: FloatArray) -> None:
        """Write the parameters into a compiled step's ``par`` (``kernels.step_lsmc``).

        Parameters
        ----------
        par : ndarray, shape (kernel_size,)
            The step's parameter vector (``companion.control.kernels`` layout), written in place.
        """
        self.surface.fill_kernel_par(par)
        kernels.pack_lsmc(
            par,
            k2=self.k2,
            k_cL=self.k_cL,
            k_c=self.k_c,
            k_d=self.k_d,
            alpha=self.disc.alpha,
            p=self.disc.p,
            bare=self._bare,
            tau_mu=self.mu_filter.tau,
            zeta_c=self.cont.zeta,
            zeta_d=self.disc.zeta,
            gamma_c=GAMMA_CONTINUOUS,
            gamma_d=self.disc._gamma,
            centres=CENTRES,
            sigma=SIGMA,
        )

    def step(self, state: State, mu_c: FloatArray, dt: float) -> tuple[FloatArray, dict[str, FloatArray]]:
        mu_tilde = mu_c - self.mu_filter.step(state.mu, dt)
        s, s_dot, _, _ = self.surface.step(mu_tilde, dt)
        # eq. 27: object O_i = [s_i, s_dot_i], scaled and clipped into [-1, 1]
        o = _unit_clip(np.stack((self.k2 * s, self.k_cL * s_dot)))
        m = mad(o)  # (2, 7, 5), eq. 28
        u_c = _unit_clip(self.cont(o[1], m[1]))  # eq. 35, Table 1
        gads = self.disc.gads_from_mad(m[0], m[1])
        u_d = _unit_clip(self.disc(o[0], o[1], gads))  # eq. 37, Table 2
        u = self.k_c * u_c + self.k_d * u_d  # eq. 38
        mu_ref = u if self._bare else mu_c + u
        return mu_ref, {"s": s, "s_dot": s_dot, "u_c": u_c, "u_d": u_d, "gad": gads}
