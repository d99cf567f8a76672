"""The control step compiled: one kernel per compensator (numba), the numpy code its readable reference.

Each ``step_*`` kernel runs a whole cycle of ``Controller.step`` for one compensator: forward
kinematics and Jacobian (``companion.model.kernels``), the kinematic controller with its 3x3 solve
and saturation, the compensator, and the final saturation. Every kernel names the readable function
it compiles; the paper's equations are numbered there, once. ``tests/test_kernels.py`` holds the
kernels to the readable path (1e-12 relative) on random states and over a logged closed-loop run.

Data layout (flat float64 vectors, so that a call crosses the Python/numba boundary with few
arguments and no allocation):

- ``par``: parameters, written once by ``pack_*`` from the readable objects (``P_*`` offsets);
- ``st`` (``STATE_SIZE`` long): the filters' and integrators' state, zero after reset (``S_*`` offsets),
  then from ``S_WORK`` the step's temporaries (``WORK_SIZE`` of them, ``W_*``: a step allocates nothing,
  and they stay in the caches between cycles, in the one array a controller keeps);
- the cycle's inputs ``q``, ``mu`` (shape (7,)), ``xi_d``, ``xi_d_dot`` (shape (3,)), ``t``, ``dt``;
- ``out`` (written by the kernel, ``OUT_SIZE[name]`` long): ``[mu_ref (7), mu_c (7), xi (3), xi_tilde (3),
  diagnostics...]`` (``O_*``). ``CompiledStep.step`` passes a new array per call (the ``ControlOutput``
  of a cycle holds views of it); the loop's ``CompiledStep.run`` reuses one buffer.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from companion.arrays import FloatArray
from companion.control.types import ControlOutput, State
from companion.model.jit import HAVE_NUMBA, NUMBA_VERSION, bits_float, float_bits, fma_inline_kernel, fma_kernel
from companion.model.kernels import GEOM_SIZE, forward_kinematics_k, jacobian_k, terms_k

# ---------------------------------------------------------------- layouts
# par, common part: geometry, kinematic gains (eq. 11-12), velocity limits
P_GEOM = 0
P_W = P_GEOM + GEOM_SIZE
P_K = P_W + 3
P_QD = P_K + 3
P_LIM = P_QD + 3
P_COMP = P_LIM + 7
"""First parameter of the compensator."""
# inverse dynamics
P_ID_KD = P_COMP
P_ID_QD = P_ID_KD + 7
P_ID_TAU = P_ID_QD + 7
P_ID_G = P_ID_TAU + 1
P_ID_PI = P_ID_G + 1
P_ID_SIZE = P_ID_PI + 84
# the sliding surface shared by SMC and LSMC
P_LP = P_COMP
P_LI = P_LP + 7
P_LD = P_LI + 7
P_TAU = P_LD + 7
P_IMAX = P_TAU + 1
P_USE_DD = P_IMAX + 1
P_SURF_END = P_USE_DD + 1
# SMC
P_SMC_K2 = P_SURF_END
P_SMC_DELTA = P_SMC_K2 + 7
P_SMC_G = P_SMC_DELTA + 1
P_SMC_PI = P_SMC_G + 1
P_SMC_SIZE = P_SMC_PI + 84
# LSMC
P_L_K2 = P_SURF_END
P_L_KCL = P_L_K2 + 7
P_L_KC = P_L_KCL + 7
P_L_KD = P_L_KC + 7
P_L_ALPHA = P_L_KD + 7
P_L_P = P_L_ALPHA + 1
P_L_BARE = P_L_P + 1
P_L_TAUMU = P_L_BARE + 1
P_L_ZETA_C = P_L_TAUMU + 1
P_L_ZETA_D = P_L_ZETA_C + 1
P_L_GAMMA_C = P_L_ZETA_D + 1
P_L_GAMMA_D = P_L_GAMMA_C + 5
P_L_CENTRES = P_L_GAMMA_D + 25
P_L_SIGMA = P_L_CENTRES + 5
P_L_SIZE = P_L_SIGMA + 1

# st: [have t_prev, t_prev], three filtered derivatives [have x, x (7), y (7)], integral (7), low-pass [have y, y (7)]
S_T = 0
S_D1 = 2
S_D2 = S_D1 + 15
S_DMUC = S_D2 + 15
S_INT = S_DMUC + 15
S_LP = S_INT + 7
S_WORK = S_LP + 8
"""First temporary of a step in ``st`` (``W_*`` count from here)."""

O_MUREF, O_MUC, O_XI, O_XIT, O_DIAG = 0, 7, 14, 17, 20

# work: the kernels' temporaries, ``st[S_WORK:]`` (no allocation inside a step); nothing carries over a cycle
W_J = 0  # Jacobian (3, 7)
W_MU0 = W_J + 21  # mu_0 of the kinematic controller
W_RHS = W_MU0 + 7  # right-hand side of the 3x3 solve
W_A = W_RHS + 3  # J J^T (3, 3)
W_ED = W_A + 9  # mu_tilde_dot of the surface
W_EDD = W_ED + 7  # mu_tilde_ddot
W_X = W_EDD + 7  # filtered mu (LSMC) or the acceleration of the model feed-forward (SMC)
W_MUT = W_X + 7  # mu_tilde (LSMC)
# LSMC: the flat loops of the memberships and the Dombi norms run two or four independent streams per
# iteration (more instructions in flight than one exp-log chain gives), so their lengths are padded:
# 70 to 72 (2 x 36), 175 to 176 (4 x 44); the padding holds harmless values
N_MEM = 72
N_PAIR = 176
W_Z2 = W_MUT + 7  # LSMC: squared distances of the scaled s (35), then s_dot (35), to the class centres
W_MEM = W_Z2 + N_MEM  # their memberships (mad)
W_R = W_MEM + N_MEM  # ((1 - m) / m)^p of each membership, the Dombi norms' shared powers
W_PA = W_R + N_MEM  # the membership of s in each of the 7 x 25 class pairs
W_PB = W_PA + N_PAIR  # that of s_dot
W_SUM = W_PB + N_PAIR  # r_a + r_b of each pair, then its GAD
W_M = W_SUM + N_PAIR  # M (7, 7)
W_C = W_M + 49  # C mu
W_G = W_C + 7  # G
WORK_SIZE = W_G + 7
STATE_SIZE = S_WORK + WORK_SIZE
"""Length of ``st``: the state, then the temporaries."""

DIAGNOSTICS: dict[str, tuple[tuple[str, tuple[int, ...]], ...]] = {
    "kinematic": (),
    "inverse_dynamics": (("mu_tilde", (7,)), ("sigma", (7,))),
    "smc": (("s", (7,)), ("s_dot", (7,)), ("mu_tilde", (7,))),
    "lsmc": (("s", (7,)), ("s_dot", (7,)), ("u_c", (7,)), ("u_d", (7,)), ("gad", (7, 25))),
}
"""Diagnostics of each compensator's step, in the order of ``out`` after ``O_DIAG``: name, shape."""

OUT_SIZE: dict[str, int] = {
    name: O_DIAG + sum(math.prod(shape) for _, shape in diag) for name, diag in DIAGNOSTICS.items()
}
"""Length of each step's ``out``: outputs, then diagnostics."""

_TINY = 1e-300  # as companion.control.lamda


def _put(par: FloatArray, offset: int, value: Any, size: int) -> None:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size != size:
        raise ValueError(f"kernel parameter at {offset}: {size} values expected, got {v.size}")
    par[offset : offset + size] = v


def pack_common(geom: FloatArray, W: Any, K: Any, q_d: Any, limits: FloatArray, size: int) -> FloatArray:
    """A ``par`` vector of ``size`` with the common part written.

    Parameters
    ----------
    geom : ndarray, shape (4,)
        ``[l1, l2, l3, r]`` [m].
    W : array_like, shape (3,)
        Weight of the saturated position error (``KinematicGains.W``) [1/s x m].
    K : array_like, shape (3,)
        Weight of the joint error (``KinematicGains.K``) [rad/s].
    q_d : array_like, shape (3,)
        Desired joint configuration [rad].
    limits : ndarray, shape (7,)
        ``VelocityLimits.as_array()`` [m/s, rad/s].
    size : int
        Length of the compensator's ``par`` (``P_*_SIZE``) [-].
    """
    par = np.zeros(size)
    _put(par, P_GEOM, geom, GEOM_SIZE)
    _put(par, P_W, W, 3)
    _put(par, P_K, K, 3)
    _put(par, P_QD, q_d, 3)
    _put(par, P_LIM, limits, 7)
    return par


def pack_inverse_dynamics(
    par: FloatArray, K_D: FloatArray, Q_D: FloatArray, tau_d: float, pi: FloatArray, g: float
) -> None:
    """Write the parameters of ``InverseDynamics`` into ``par`` (size ``P_ID_SIZE``).

    Parameters
    ----------
    par : ndarray, shape (P_ID_SIZE,)
        Written in place.
    K_D, Q_D : ndarray, shape (7,)
        Diagonals of the calibration matrices of eq. 14 [-].
    tau_d : float
        Time constant of the filtered derivative of mu_c [s].
    pi : ndarray, shape (7, 12)
        Base-parameter table of the model (``VelocityRefModel.pi``).
    g : float
        Gravity [m/s^2].
    """
    _put(par, P_ID_KD, K_D, 7)
    _put(par, P_ID_QD, Q_D, 7)
    par[P_ID_TAU] = tau_d
    par[P_ID_G] = g
    _put(par, P_ID_PI, pi, 84)


def pack_surface(
    par: FloatArray, lp: FloatArray, li: FloatArray, ld: FloatArray, tau_d: float, i_max: float, use_dd: bool
) -> None:
    """Write the parameters of ``_SlidingSurface`` into ``par``.

    Parameters
    ----------
    par : ndarray, shape (P_SMC_SIZE,) or (P_L_SIZE,)
        Written in place.
    lp, li, ld : ndarray, shape (7,)
        Surface weights lambda_p, lambda_i, lambda_d of eq. 16.
    tau_d : float
        Time constant of the filtered derivatives [s].
    i_max : float
        Clamp of the integral of mu_tilde, [m] or [rad] by channel.
    use_dd : bool
        Whether the second derivative is computed (lambda_d weighted).
    """
    _put(par, P_LP, lp, 7)
    _put(par, P_LI, li, 7)
    _put(par, P_LD, ld, 7)
    par[P_TAU] = tau_d
    par[P_IMAX] = i_max
    par[P_USE_DD] = 1.0 if use_dd else 0.0


def pack_smc(par: FloatArray, k2: FloatArray, delta: float, pi: FloatArray, g: float) -> None:
    """Write the parameters of ``SlidingMode`` (beside its surface) into ``par`` (size ``P_SMC_SIZE``).

    Parameters
    ----------
    par : ndarray, shape (P_SMC_SIZE,)
        Written in place.
    k2 : ndarray, shape (7,)
        Gain of the smoothed switching term of eq. 26.
    delta : float
        Boundary of ``s / (|s| + delta)`` [-].
    pi : ndarray, shape (7, 12)
        Base-parameter table of the model.
    g : float
        Gravity [m/s^2].
    """
    _put(par, P_SMC_K2, k2, 7)
    par[P_SMC_DELTA] = delta
    par[P_SMC_G] = g
    _put(par, P_SMC_PI, pi, 84)


def pack_lsmc(
    par: FloatArray,
    *,
    k2: FloatArray,
    k_cL: FloatArray,
    k_c: FloatArray,
    k_d: FloatArray,
    alpha: float,
    p: float,
    bare: bool,
    tau_mu: float,
    zeta_c: float,
    zeta_d: float,
    gamma_c: FloatArray,
    gamma_d: FloatArray,
    centres: FloatArray,
    sigma: float,
) -> None:
    """Write the parameters of ``LSMC`` (beside its surface) into ``par`` (size ``P_L_SIZE``).

    Parameters
    ----------
    par : ndarray, shape (P_L_SIZE,)
        Written in place.
    k2, k_cL : ndarray, shape (7,)
        Input scalings of s and s_dot (eq. 37, 35).
    k_c, k_d : ndarray, shape (7,)
        Output gains of the continuous and discontinuous parts (eq. 38), [m/s] or [rad/s].
    alpha : float
        GAD exigency [-].
    p : float
        Dombi sensitivity [-].
    bare : bool
        ``mu_ref = u_LSMC`` instead of ``mu_c + u_LSMC``.
    tau_mu : float
        Time constant of the low-pass on the measured mu [s].
    zeta_c, zeta_d : float
        Normalisations of eq. 33 [-].
    gamma_c : ndarray, shape (5,)
        Table 1.
    gamma_d : ndarray, shape (25,)
        Table 2, row-major (s class, s_dot class).
    centres : ndarray, shape (5,)
        Class centres rho_k [-].
    sigma : float
        Class standard deviation [-].
    """
    _put(par, P_L_K2, k2, 7)
    _put(par, P_L_KCL, k_cL, 7)
    _put(par, P_L_KC, k_c, 7)
    _put(par, P_L_KD, k_d, 7)
    par[P_L_ALPHA] = alpha
    par[P_L_P] = p
    par[P_L_BARE] = 1.0 if bare else 0.0
    par[P_L_TAUMU] = tau_mu
    par[P_L_ZETA_C] = zeta_c
    par[P_L_ZETA_D] = zeta_d
    _put(par, P_L_GAMMA_C, gamma_c, 5)
    _put(par, P_L_GAMMA_D, gamma_d, 25)
    _put(par, P_L_CENTRES, centres, 5)
    par[P_L_SIGMA] = sigma


# ---------------------------------------------------------------- pieces (inlined by LLVM)


# exp and log as fdlibm computes them (e_exp.c, e_log.c: < 1 ulp), written without branches or calls so
# that a loop of them vectorises (libm's are calls, one element at a time): the LSMC's 175 Dombi roots
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_ROUND = 6755399441055744.0  # 1.5 2^52: x + _ROUND - _ROUND rounds x to an integer, kept in its low bits
_ROUND_BITS = 0x4338000000000000  # float_bits(_ROUND)
_TWO52 = 4503599627370496.0
_TWO52_BITS = 0x4330000000000000
_LG = (
    6.666666666666735130e-01,
    3.999999999940941908e-01,
    2.857142874366239149e-01,
    2.222219843214978396e-01,
    1.818357216161805012e-01,
    1.531383769920937332e-01,
    1.479819860511658591e-01,
)
_P = (
    1.66666666666666019037e-01,
    -2.77777777770155933842e-03,
    6.61375632143793436117e-05,
    -1.65339022054652515390e-06,
    4.13813679705723846039e-08,
)


@fma_kernel
def log_k(x: float) -> float:
    """``math.log(x)`` for x >= 0 (fdlibm's e_log.c, without its branches): -inf at 0, nan below 0 or at nan."""
    small = x < 2.2250738585072014e-308  # subnormal (or 0): scaled by 2^54 first
    xs = x * 18014398509481984.0 if small else x
    bits = float_bits(xs)
    m = bits_float((bits & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)  # the mantissa, in [1, 2)
    big = m > 1.4142135623730951
    m = 0.5 * m if big else m
    k = bits_float(_TWO52_BITS | ((bits >> 52) & 0x7FF)) - (_TWO52 + 1023.0)
    k = k + (1.0 if big else 0.0) - (54.0 if small else 0.0)
    f = m - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG[1] + w * (_LG[3] + w * _LG[5]))
    t2 = z * (_LG[0] + w * (_LG[2] + w * (_LG[4] + w * _LG[6])))
    y = k * _LN2_HI - ((hfsq - (s * (hfsq + t2 + t1) + k * _LN2_LO)) - f)
    y = -math.inf if x == 0.0 else y
    y = math.inf if x == math.inf else y
    return y if x >= 0.0 else math.nan


@fma_kernel
def exp_k(x: float) -> float:
    """``math.exp(x)`` (fdlibm's e_exp.c, without its branches); 0 below -1100, inf above 709.79, nan at nan."""
    y = min(max(x, -1100.0), 709.79) if x == x else 0.0  # (nan: returned at the end)
    t = y * _INV_LN2 + _ROUND
    kf = t - _ROUND
    k = float_bits(t) - _ROUND_BITS  # kf as an integer
    hi = y - kf * _LN2_HI
    lo = kf * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_P[0] + rr * (_P[1] + rr * (_P[2] + rr * (_P[3] + rr * _P[4]))))
    e = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    h = k >> 1  # 2^k in two normal halves: subnormal results too
    e = e * bits_float((h + 1023) << 52) * bits_float((k - h + 1023) << 52)
    e = math.inf if x > 709.79 else e
    return e if x == x else x


@fma_inline_kernel
def dombi_gad_k(a: float, b: float, r_sum: float, alpha: float, inv_p: float) -> float:
    """``companion.control.lamda.gad`` of one class pair with Dombi norms (p != 1), from ``r_sum = r_a + r_b``.

    ``r_a = ((1 - a) / a)^p`` and ``r_b`` alike; T's and S's roots are both ``ab r_sum^(1/p)``.
    """
    ab = a * b
    ab1 = (1.0 - a) * (1.0 - b)
    root = ab * exp_k(inv_p * log_k(r_sum))
    tn = ab / max(ab + root, _TINY)
    sn = 1.0 - ab1 / max(ab1 + root, _TINY)
    return alpha * tn + (1.0 - alpha) * sn


@fma_kernel
def saturate_k(par: FloatArray, mu: FloatArray) -> None:
    """``companion.control.types.VelocityLimits.saturate`` in place on ``mu`` (shape (7,))."""
    for i in range(7):
        if not math.isfinite(mu[i]):
            mu[i] = 0.0
    hor = par[P_LIM]
    h = math.hypot(mu[0], mu[1])
    if h > hor:
        f = hor / h
        mu[0] *= f
        mu[1] *= f
    for i in range(2, 7):
        lim = par[P_LIM + i]
        mu[i] = min(max(mu[i], -lim), lim)


@fma_kernel
def kinematic_k(
    par: FloatArray,
    q: FloatArray,
    mu: FloatArray,
    xi_d: FloatArray,
    xi_d_dot: FloatArray,
    out: FloatArray,
    work: FloatArray,
) -> None:
    """``companion.control.kinematic.KinematicController.step`` (with ``_solve_spd3`` and saturation).

    Writes ``mu_c``, ``xi`` and ``xi_tilde`` into ``out`` at ``O_MUC``, ``O_XI``, ``O_XIT``, its
    temporaries into ``work`` (``W_J`` to ``W_A``); checks the inputs' lengths first (``mu`` is not
    used here).
    """
    if q.shape[0] != 7 or mu.shape[0] != 7 or xi_d.shape[0] != 3 or xi_d_dot.shape[0] != 3:
        raise ValueError("control step: q and mu must have 7 entries, xi_d and xi_d_dot 3")
    geom = par[P_GEOM : P_GEOM + GEOM_SIZE]
    xi = out[O_XI : O_XI + 3]
    forward_kinematics_k(geom, q, xi)
    J = work[W_J : W_J + 21].reshape((3, 7))
    jacobian_k(geom, q, J)
    mu_0 = work[W_MU0 : W_MU0 + 7]
    for k in range(4):
        mu_0[k] = 0.0
    for i in range(3):
        out[O_XIT + i] = xi_d[i] - xi[i]
        mu_0[4 + i] = par[P_K + i] * math.tanh(par[P_QD + i] - q[4 + i])
    rhs = work[W_RHS : W_RHS + 3]
    for i in range(3):
        acc = 0.0
        for k in range(7):
            acc += J[i, k] * mu_0[k]
        rhs[i] = xi_d_dot[i] + par[P_W + i] * math.tanh(out[O_XIT + i]) - acc
    A = work[W_A : W_A + 9].reshape((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(7):
                acc += J[i, k] * J[j, k]
            A[i, j] = acc
    a, b_, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 1], A[1, 2], A[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b_ * f
    c02 = b_ * e - c * d
    c11 = a * f - c * c
    c12 = b_ * c - a * e
    c22 = a * d - b_ * b_
    det = a * c00 + b_ * c01 + c * c02
    x0 = (c00 * rhs[0] + c01 * rhs[1] + c02 * rhs[2]) / det
    x1 = (c01 * rhs[0] + c11 * rhs[1] + c12 * rhs[2]) / det
    x2 = (c02 * rhs[0] + c12 * rhs[1] + c22 * rhs[2]) / det
    mu_c = out[O_MUC : O_MUC + 7]
    for k in range(7):
        mu_c[k] = J[0, k] * x0 + J[1, k] * x1 + J[2, k] * x2 + mu_0[k]
    saturate_k(par, mu_c)


@fma_kernel
def sample_dt_k(st: FloatArray, t: float, dt: float) -> float:
    """``Controller.step``'s sample time: ``dt`` at the first step, else ``t - t_previous``, >= 0."""
    dt_sample = dt if st[S_T] == 0.0 else t - st[S_T + 1]
    st[S_T] = 1.0
    st[S_T + 1] = t
    return max(dt_sample, 0.0)


@fma_kernel
def dirty_derivative_k(st: FloatArray, off: int, tau: float, x: FloatArray, dt: float, y: FloatArray) -> None:
    """``companion.control.filters.DirtyDerivative.step``; its state at ``st[off : off + 15]``, output into ``y``."""
    if st[off] == 0.0 or dt <= 0.0:
        if st[off] == 0.0:
            st[off] = 1.0
            for i in range(7):
                st[off + 1 + i] = x[i]
        for i in range(7):
            y[i] = st[off + 8 + i]
        return
    for i in range(7):
        yi = (tau * st[off + 8 + i] + (x[i] - st[off + 1 + i])) / (tau + dt)
        st[off + 8 + i] = yi
        st[off + 1 + i] = x[i]
        y[i] = yi


@fma_kernel
def low_pass_k(st: FloatArray, off: int, tau: float, x: FloatArray, dt: float, y: FloatArray) -> None:
    """``companion.control.filters.LowPass.step``; its state at ``st[off : off + 8]``, output into ``y``."""
    if st[off] == 0.0 or tau == 0.0:
        st[off] = 1.0
        for i in range(7):
            st[off + 1 + i] = x[i]
    elif dt > 0.0:
        for i in range(7):
            st[off + 1 + i] = (tau * st[off + 1 + i] + dt * x[i]) / (tau + dt)
    for i in range(7):
        y[i] = st[off + 1 + i]


@fma_kernel
def surface_k(
    par: FloatArray,
    st: FloatArray,
    mu_tilde: FloatArray,
    dt: float,
    s: FloatArray,
    s_dot: FloatArray,
    e_dd: FloatArray,
    e_d: FloatArray,
) -> None:
    """``companion.control.compensators._SlidingSurface.step``: ``s``, ``s_dot``, ``mu_tilde_ddot``, ``mu_tilde_dot``
    into the outputs."""
    i_max = par[P_IMAX]
    for i in range(7):
        st[S_INT + i] = min(max(st[S_INT + i] + mu_tilde[i] * dt, -i_max), i_max)
    dirty_derivative_k(st, S_D1, par[P_TAU], mu_tilde, dt, e_d)
    if par[P_USE_DD] != 0.0:
        dirty_derivative_k(st, S_D2, par[P_TAU], e_d, dt, e_dd)
    else:
        e_dd[:] = 0.0
    for i in range(7):
        lp, li, ld = par[P_LP + i], par[P_LI + i], par[P_LD + i]
        s[i] = lp * mu_tilde[i] + li * st[S_INT + i] + ld * e_d[i]
        s_dot[i] = lp * e_d[i] + li * mu_tilde[i] + ld * e_dd[i]


@fma_kernel
def model_feedforward_k(
    pi: FloatArray, g: float, q: FloatArray, mu: FloatArray, accel: FloatArray, mu_ref: FloatArray, work: FloatArray
) -> None:
    """``mu_ref = M accel + C mu + G`` (``VelocityRefModel.terms``, as eq. 13 and 26 use it); M, C mu, G in
    ``work`` (``W_M``, ``W_C``, ``W_G``)."""
    M = work[W_M : W_M + 49].reshape((7, 7))
    c = work[W_C : W_C + 7]
    G = work[W_G : W_G + 7]
    terms_k(pi.reshape((7, 12)), g, q, mu, M, c, G)
    for i in range(7):
        acc = 0.0
        for k in range(7):
            acc += M[i, k] * accel[k]
        mu_ref[i] = acc + c[i] + G[i]


@fma_kernel
def _work(st: FloatArray, out: FloatArray, n_diag: int) -> FloatArray:
    """The temporaries at the end of ``st``; checks the lengths of ``st`` and ``out`` (``O_DIAG + n_diag``)."""
    if st.shape[0] != STATE_SIZE or out.shape[0] != O_DIAG + n_diag:
        raise ValueError("control step: st must have STATE_SIZE entries, out OUT_SIZE")
    return st[S_WORK:]


# ---------------------------------------------------------------- one compiled step per compensator


@fma_kernel
def step_kinematic(
    par: FloatArray,
    st: FloatArray,
    q: FloatArray,
    mu: FloatArray,
    xi_d: FloatArray,
    xi_d_dot: FloatArray,
    t: float,
    dt: float,
    out: FloatArray,
) -> None:
    """``Controller.step`` with ``companion.control.compensators.KinematicOnly``."""
    work = _work(st, out, 0)
    kinematic_k(par, q, mu, xi_d, xi_d_dot, out, work)
    sample_dt_k(st, t, dt)
    out[O_MUREF : O_MUREF + 7] = out[O_MUC : O_MUC + 7]
    saturate_k(par, out[O_MUREF : O_MUREF + 7])


@fma_kernel
def step_inverse_dynamics(
    par: FloatArray,
    st: FloatArray,
    q: FloatArray,
    mu: FloatArray,
    xi_d: FloatArray,
    xi_d_dot: FloatArray,
    t: float,
    dt: float,
    out: FloatArray,
) -> None:
    """``Controller.step`` with ``companion.control.compensators.InverseDynamics.step``."""
    work = _work(st, out, 14)
    kinematic_k(par, q, mu, xi_d, xi_d_dot, out, work)
    h = sample_dt_k(st, t, dt)
    mu_c = out[O_MUC : O_MUC + 7]
    mu_tilde = out[O_DIAG : O_DIAG + 7]
    sigma = out[O_DIAG + 7 : O_DIAG + 14]
    for i in range(7):
        mu_tilde[i] = mu_c[i] - mu[i]
    dirty_derivative_k(st, S_DMUC, par[P_ID_TAU], mu_c, h, sigma)  # sigma holds mu_c_dot first
    for i in range(7):
        qd = par[P_ID_QD + i]
        sigma[i] = sigma[i] + qd * math.tanh(par[P_ID_KD + i] * mu_tilde[i] / qd)
    mu_ref = out[O_MUREF : O_MUREF + 7]
    model_feedforward_k(par[P_ID_PI : P_ID_PI + 84], par[P_ID_G], q, mu, sigma, mu_ref, work)
    saturate_k(par, mu_ref)


@fma_kernel
def step_smc(
    par: FloatArray,
    st: FloatArray,
    q: FloatArray,
    mu: FloatArray,
    xi_d: FloatArray,
    xi_d_dot: FloatArray,
    t: float,
    dt: float,
    out: FloatArray,
) -> None:
    """``Controller.step`` with ``companion.control.compensators.SlidingMode.step``."""
    work = _work(st, out, 21)
    kinematic_k(par, q, mu, xi_d, xi_d_dot, out, work)
    h = sample_dt_k(st, t, dt)
    mu_c = out[O_MUC : O_MUC + 7]
    s = out[O_DIAG : O_DIAG + 7]
    s_dot = out[O_DIAG + 7 : O_DIAG + 14]
    mu_tilde = out[O_DIAG + 14 : O_DIAG + 21]
    for i in range(7):
        mu_tilde[i] = mu_c[i] - mu[i]
    e_dd = work[W_EDD : W_EDD + 7]
    surface_k(par, st, mu_tilde, h, s, s_dot, e_dd, work[W_ED : W_ED + 7])
    accel = work[W_X : W_X + 7]
    dirty_derivative_k(st, S_DMUC, par[P_TAU], mu_c, h, accel)  # mu_c_dot
    delta = par[P_SMC_DELTA]
    for i in range(7):
        lp = par[P_LP + i]
        accel[i] = (
            accel[i]
            + par[P_LI + i] / lp * mu_tilde[i]
            + par[P_LD + i] / lp * e_dd[i]
            + par[P_SMC_K2 + i] * s[i] / (abs(s[i]) + delta)
        )
    mu_ref = out[O_MUREF : O_MUREF + 7]
    model_feedforward_k(par[P_SMC_PI : P_SMC_PI + 84], par[P_SMC_G], q, mu, accel, mu_ref, work)
    saturate_k(par, mu_ref)


@fma_kernel
def step_lsmc(
    par: FloatArray,
    st: FloatArray,
    q: FloatArray,
    mu: FloatArray,
    xi_d: FloatArray,
    xi_d_dot: FloatArray,
    t: float,
    dt: float,
    out: FloatArray,
) -> None:
    """``Controller.step`` with ``companion.control.compensators.LSMC.step`` (and ``companion.control.lamda``:
    ``mad``, ``gad`` / ``dombi_t`` / ``dombi_s``, ``LamdaContinuous``, ``LamdaDiscontinuous``)."""
    work = _work(st, out, 203)
    kinematic_k(par, q, mu, xi_d, xi_d_dot, out, work)
    h = sample_dt_k(st, t, dt)
    mu_c = out[O_MUC : O_MUC + 7]
    s = out[O_DIAG : O_DIAG + 7]
    s_dot = out[O_DIAG + 7 : O_DIAG + 14]
    u_c = out[O_DIAG + 14 : O_DIAG + 21]
    u_d = out[O_DIAG + 21 : O_DIAG + 28]
    gads = out[O_DIAG + 28 : O_DIAG + 28 + 175]
    mu_f = work[W_X : W_X + 7]
    low_pass_k(st, S_LP, par[P_L_TAUMU], mu, h, mu_f)
    mu_tilde = work[W_MUT : W_MUT + 7]
    for i in range(7):
        mu_tilde[i] = mu_c[i] - mu_f[i]
    surface_k(par, st, mu_tilde, h, s, s_dot, work[W_EDD : W_EDD + 7], work[W_ED : W_ED + 7])
    alpha, p, sigma = par[P_L_ALPHA], par[P_L_P], par[P_L_SIGMA]
    zeta_c, zeta_d = par[P_L_ZETA_C], par[P_L_ZETA_D]
    hamacher = p == 1.0
    inv_p = 1.0 / p
    inv_sigma = 1.0 / sigma  # a product, not 70 divisions (z within an ulp of lamda.mad's)
    # squared distances to the class centres: s of channel i at [5 i + k], s_dot at [35 + 5 i + k]
    z2 = work[W_Z2 : W_Z2 + N_MEM]
    for i in range(7):
        o_s = min(max(par[P_L_K2 + i] * s[i], -1.0), 1.0)
        o_sd = min(max(par[P_L_KCL + i] * s_dot[i], -1.0), 1.0)
        for k in range(5):
            centre = par[P_L_CENTRES + k]
            z = (o_s - centre) * inv_sigma
            z2[5 * i + k] = z * z
            z = (o_sd - centre) * inv_sigma
            z2[35 + 5 * i + k] = z * z
    # memberships (mad), and for Dombi r = ((1 - m) / m)^p with log m = -z^2 / 2: flat loops, vectorised
    z2[70] = z2[71] = 1.0  # padding
    m = work[W_MEM : W_MEM + N_MEM]
    r = work[W_R : W_R + N_MEM]
    h2 = N_MEM // 2
    if hamacher:
        for j in range(h2):
            m[j] = exp_k(-0.5 * z2[j])
            m[j + h2] = exp_k(-0.5 * z2[j + h2])
    else:  # the same loop gives r
        for j in range(h2):
            m_a = exp_k(-0.5 * z2[j])
            m_b = exp_k(-0.5 * z2[j + h2])
            m[j] = m_a
            m[j + h2] = m_b
            r[j] = exp_k(p * (log_k(1.0 - m_a) + 0.5 * z2[j]))
            r[j + h2] = exp_k(p * (log_k(1.0 - m_b) + 0.5 * z2[j + h2]))
    # the pairs, flat: membership of s in a[j], of s_dot in b[j], j = 25 i + 5 (class of s) + (class of s_dot)
    pa = work[W_PA : W_PA + N_PAIR]
    pb = work[W_PB : W_PB + N_PAIR]
    for i in range(7):
        for a_ in range(5):
            for b_ in range(5):
                pa[25 * i + 5 * a_ + b_] = m[5 * i + a_]
                pb[25 * i + 5 * a_ + b_] = m[35 + 5 * i + b_]
    if hamacher:
        for j in range(175):
            a, b = pa[j], pb[j]
            ab = a * b
            tn = ab / max(a + b - ab, _TINY)
            sn = 1.0 - (1.0 - a) * (1.0 - b) / max(1.0 - ab, _TINY)
            gads[j] = alpha * tn + (1.0 - alpha) * sn
    else:
        # dombi_t's (b (1-a))^p + (a (1-b))^p is (ab)^p (r_a + r_b), and dombi_s = 1 - T(1-a, 1-b) has the
        # same sum: one root per class pair, (sum)^(1/p) = ab (r_a + r_b)^(1/p)
        g = work[W_SUM : W_SUM + N_PAIR]
        for i in range(7):
            for a_ in range(5):
                for b_ in range(5):
                    g[25 * i + 5 * a_ + b_] = r[5 * i + a_] + r[35 + 5 * i + b_]
        pa[175] = pb[175] = 0.5  # padding
        g[175] = 1.0
        q4 = N_PAIR // 4
        for j in range(q4):
            g[j] = dombi_gad_k(pa[j], pb[j], g[j], alpha, inv_p)
            g[j + q4] = dombi_gad_k(pa[j + q4], pb[j + q4], g[j + q4], alpha, inv_p)
            g[j + 2 * q4] = dombi_gad_k(pa[j + 2 * q4], pb[j + 2 * q4], g[j + 2 * q4], alpha, inv_p)
            g[j + 3 * q4] = dombi_gad_k(pa[j + 3 * q4], pb[j + 3 * q4], g[j + 3 * q4], alpha, inv_p)
        gads[:] = g[:175]
    for i in range(7):
        acc_c = 0.0
        for k in range(5):
            acc_c += m[35 + 5 * i + k] * par[P_L_GAMMA_C + k]
        u_c[i] = min(max(zeta_c * acc_c, -1.0), 1.0)
        acc_d = 0.0
        for k in range(25):
            acc_d += gads[25 * i + k] * par[P_L_GAMMA_D + k]
        u_d[i] = min(max(zeta_d * acc_d, -1.0), 1.0)
    bare = par[P_L_BARE] != 0.0
    mu_ref = out[O_MUREF : O_MUREF + 7]
    for i in range(7):
        u = par[P_L_KC + i] * u_c[i] + par[P_L_KD + i] * u_d[i]
        mu_ref[i] = u if bare else mu_c[i] + u
    saturate_k(par, mu_ref)


StepKernel = Callable[
    [FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float, float, FloatArray], None
]
"""A compiled step: ``(par, st, q, mu, xi_d, xi_d_dot, t, dt, out) -> None``, ``out`` of ``OUT_SIZE[name]``."""

STEPS: dict[str, StepKernel] = {
    "kinematic": step_kinematic,
    "inverse_dynamics": step_inverse_dynamics,
    "smc": step_smc,
    "lsmc": step_lsmc,
}
"""The compiled step of each compensator name."""


class _RefLike(Protocol):
    @property
    def xi_d(self) -> FloatArray: ...
    @property
    def xi_d_dot(self) -> FloatArray: ...


class CompiledStep:
    """A controller's cycle as one kernel call.

    Two ways to call it:

    - ``step(state, ref, dt)`` returns a ``ControlOutput`` of fresh arrays (``Controller.step``);
    - ``run(q, mu, xi_d, xi_d_dot, t, dt)``, the control loop's fast path: the kernel writes into a
      buffer allocated once (`buf`) and ``run`` returns the saturated ``mu_ref`` as a view of it, with
      no Python object built; ``output()`` then builds that cycle's ``ControlOutput`` (copies), after
      the setpoint is sent. Both give the same numbers (the same kernel).

    Parameters
    ----------
    name : str
        Compensator name (a key of ``STEPS``).
    par : ndarray
        Parameters, from ``pack_common`` and the compensator's ``pack_*``.
    """

    def __init__(self, name: str, par: FloatArray) -> None:
        self.name = name
        self.fn: Callable[..., None] = STEPS[name]
        self.par = par
        self.state = np.zeros(STATE_SIZE)
        self.size = OUT_SIZE[name]
        self.buf = np.zeros(self.size)
        """``run``'s output: ``[mu_ref, mu_c, xi, xi_tilde, diagnostics]`` (``O_*``)."""
        self._mu_ref = self.buf[O_MUREF:O_MUC]
        self._valid = False  # buf holds the newest run's output (warm() overwrites it)
        self._scratch = np.zeros(STATE_SIZE)  # warm()'s copy of the state
        self._last: tuple[Any, ...] | None = None
        self.diagnostics = DIAGNOSTICS[name]
        # where each diagnostic sits in ``out`` (slices made once; a cycle only takes views)
        self._vectors: list[tuple[str, slice]] = []
        self._matrices: list[tuple[str, slice, tuple[int, ...]]] = []
        k = O_DIAG
        for key, shape in self.diagnostics:
            n = math.prod(shape)
            if len(shape) == 1:
                self._vectors.append((key, slice(k, k + n)))
            else:
                self._matrices.append((key, slice(k, k + n), shape))
            k += n
        self._n_out = k  # outputs and diagnostics
        self._heads = (slice(O_MUREF, O_MUC), slice(O_MUC, O_XI), slice(O_XI, O_XIT), slice(O_XIT, O_DIAG))

    def reset(self) -> None:
        """Zero the filters, integrators and the previous sample time."""
        self.state[:] = 0.0

    def warm(self) -> None:
        """Run the kernel once more on the last cycle's inputs, on a copy of the state (no effect on it).

        Brings the kernel's code, its parameters, state and output buffer back into the caches, e.g.
        just before a cycle's deadline after the thread slept (``bench/bench_control_step.py
        --in-loop``). It writes `buf`: ``output()`` is then unavailable until the next ``run``.
        Nothing happens before the first step.
        """
        if self._last is None:
            return
        self._scratch[:] = self.state
        self._valid = False
        self.fn(self.par, self._scratch, *self._last, self.buf)

    def _call(self, args: tuple[Any, ...], out: FloatArray) -> tuple[Any, ...]:
        """The kernel on ``args`` (q, mu, xi_d, xi_d_dot, t, dt) into ``out``; the arguments it took.

        The arrays go to the kernel as they are when their types are those it was compiled for
        (float64, contiguous; writable or read-only references, ``precompile.warm_up`` compiles
        both); anything else (a kernel frozen by ``freeze`` refuses it with TypeError instead of
        compiling) is copied into fresh float64 arrays first.
        """
        try:
            self.fn(self.par, self.state, *args, out)
        except TypeError:
            q, mu, xd, xdd, t, dt = args
            args = (_f64(q, 7), _f64(mu, 7), _f64(xd, 3), _f64(xdd, 3), float(t), float(dt))
            self.fn(self.par, self.state, *args, out)
        return args

    def run(
        self, q: FloatArray, mu: FloatArray, xi_d: FloatArray, xi_d_dot: FloatArray, t: float, dt: float
    ) -> FloatArray:
        """One cycle into `buf` (the loop's fast path); returns ``mu_ref`` (shape (7,)), a view of `buf`.

        The view and ``output()`` hold until the next ``run`` or ``warm``.

        Parameters
        ----------
        q : ndarray, shape (7,)
            Measured configuration ``[x, y, z, psi, q1, q2, q3]`` [m, rad] (``State.q``).
        mu : ndarray, shape (7,)
            Measured velocities ``[u_l, u_m, u_n, omega, dq1, dq2, dq3]`` [m/s, rad/s] (``State.mu``).
        xi_d, xi_d_dot : ndarray, shape (3,)
            Desired end-effector position [m] and velocity [m/s] (the reference).
        t : float
            Sample time of the state [s].
        dt : float
            Control period [s].
        """
        try:  # _call's first attempt, inlined: the loop's call crosses one Python frame less
            self.fn(self.par, self.state, q, mu, xi_d, xi_d_dot, t, dt, self.buf)
            self._last = (q, mu, xi_d, xi_d_dot, t, dt)
        except TypeError:
            self._last = self._call((q, mu, xi_d, xi_d_dot, t, dt), self.buf)
        self._valid = True
        return self._mu_ref

    def output(self) -> ControlOutput:
        """The ``ControlOutput`` of the newest ``run`` (fresh arrays: it stays valid after later cycles)."""
        if not self._valid:
            raise RuntimeError("CompiledStep.output: no run since the last warm() or reset")
        return self._output(self.buf[: self._n_out].copy())

    def _output(self, out: FloatArray) -> ControlOutput:
        diag = {key: out[sl] for key, sl in self._vectors}
        for key, sl, shape in self._matrices:
            diag[key] = out[sl].reshape(shape)
        mu_ref, mu_c, xi, xi_tilde = self._heads
        return ControlOutput(out[mu_ref], out[mu_c], out[xi], out[xi_tilde], diag)

    def step(self, state: State, ref: _RefLike, dt: float) -> ControlOutput:
        """One cycle, as ``Controller.step`` (a new output array per call).

        Parameters
        ----------
        state : State
            Newest measured state.
        ref : object with ``xi_d``, ``xi_d_dot`` (shape (3,) each)
            Desired end-effector position [m] and velocity [m/s].
        dt : float
            Time since the previous step [s] (first step only).
        """
        out = np.empty(self.size)
        args = (state.q, state.mu, ref.xi_d, ref.xi_d_dot, state.t, dt)
        try:  # _call's first attempt, inlined (as in run)
            self.fn(self.par, self.state, *args, out)
        except TypeError:
            args = self._call(args, out)
        self._last = args
        self._valid = False
        return self._output(out)


def _f64(x: Any, n: int) -> FloatArray:
    a = np.array(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"control step: an input of shape {a.shape}, ({n},) expected")
    return a


def freeze(names: Sequence[str]) -> None:
    """Forbid any further compilation of the steps of ``names`` (call after their warm-up).

    A call with argument types not compiled before then raises TypeError (``CompiledStep.step``
    copies the inputs into float64 arrays and calls again) instead of compiling in the loop.

    Parameters
    ----------
    names : sequence of str
        Compensators (keys of ``STEPS``).
    """
    if HAVE_NUMBA:
        for name in names:
            STEPS[name].disable_compile()  # type: ignore[attr-defined]


def describe() -> str:
    """One line: which path ``Controller`` takes in this process (compiled kernels or the readable numpy code)."""
    if HAVE_NUMBA:
        return f"control step: compiled kernels (numba {NUMBA_VERSION})"
    return "control step: readable path: numba not installed"


__all__: Sequence[str] = ["STEPS", "CompiledStep", "describe", "freeze"]
