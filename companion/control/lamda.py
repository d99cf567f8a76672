"""LAMDA machinery of the LSMC controller (paper eq. 27-33, 39).

All functions are vectorised: the first axes index channels (the seven
entries of ``mu``), the last axis indexes classes. Nothing here divides by
zero: membership degrees of exactly 0 and 1 are handled in closed form.

Classes are the five fuzzy sets NB, NS, ZE, PS, PB with centres
-1, -0.5, 0, 0.5, 1 on inputs already scaled and clipped into [-1, 1].
"""

from __future__ import annotations

import numpy as np

from companion.arrays import FloatArray

CENTRES: FloatArray = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
"""Class centres rho_k of NB, NS, ZE, PS, PB (DESIGN.md)."""

SIGMA = 0.25
"""Standard deviation of every class (paper, after eq. 28)."""

NB, NS, ZE, PS, PB = -1.0, -0.5, 0.0, 0.5, 1.0

_TINY = 1e-300

# Table 1: TSK weights gamma_k of the continuous part, classes over s_dot (NB..PB).
GAMMA_CONTINUOUS: FloatArray = np.array([NB, NS, ZE, PS, PB])

# Table 2: TSK weights of the discontinuous part, gamma[i, j] for s in class i
# and s_dot in class j, both ordered NB, NS, ZE, PS, PB (the paper prints the
# s rows from PB down to NB; class C_k = 5 (j) + (4 - row) + 1 in its labels).
GAMMA_DISCONTINUOUS: FloatArray = np.array(
    [
        #  s_dot: NB  NS  ZE  PS  PB
        [NB, NB, NS, ZE, ZE],  # s = NB  (C1, C6, C11, C16, C21)
        [NB, NB, NS, ZE, ZE],  # s = NS  (C2, C7, C12, C17, C22)
        [NB, NS, ZE, PS, PB],  # s = ZE  (C3, C8, C13, C18, C23)
        [ZE, ZE, PS, PB, PB],  # s = PS  (C4, C9, C14, C19, C24)
        [ZE, ZE, PS, PB, PB],  # s = PB  (C5, C10, C15, C20, C25)
    ]
)


def mad(o: FloatArray | float, centres: FloatArray = CENTRES, sigma: float = SIGMA) -> FloatArray:
    """Marginal adequacy degree, Gaussian membership (eq. 28).

    ``MAD_k = exp(-1/2 ((o - rho_k) / sigma)^2)``

    Parameters
    ----------
    o : ndarray, shape (...)
        Descriptor values (scaled inputs).
    centres : ndarray, shape (K,)
        Class centres rho_k (eq. 29 computes them from data; here they are
        the fixed centres of the five fuzzy sets).
    sigma : float
        Standard deviation of every class, in descriptor units [-].

    Returns
    -------
    ndarray, shape (..., K)
        Membership of each value to each class, in (0, 1].
    """
    z = (np.asarray(o, dtype=float)[..., None] - centres) / sigma
    return np.exp(-0.5 * z * z)


def dombi_t(a: FloatArray, b: FloatArray, p: float) -> FloatArray:
    """Dombi T-norm ``1 / (1 + (((1-a)/a)^p + ((1-b)/b)^p)^(1/p))``.

    Evaluated as ``ab / (ab + ((b(1-a))^p + (a(1-b))^p)^(1/p))`` (the same
    expression multiplied through by ``ab``), with ``T = 0`` wherever
    ``a b = 0``: no division by zero for memberships of exactly 0 or 1.

    Parameters
    ----------
    a, b : ndarray, broadcastable, values in [0, 1]
        Memberships [-].
    p : float
        Sensitivity, p >= 1 (paper: "p >= 1 is used to modify the sensitivity") [-].

    Returns
    -------
    ndarray
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ab = a * b
    if p == 1.0:  # Hamacher product: ab (1 - a) + a (1 - b) + ab = a + b - ab
        den = a + b - ab
    else:
        den = ab + ((b * (1.0 - a)) ** p + (a * (1.0 - b)) ** p) ** (1.0 / p)
    # den = 0 only where a = b = 0, and there ab = 0: 0 / tiny = 0 = T(0, 0)
    return ab / np.maximum(den, _TINY)


def dombi_s(a: FloatArray, b: FloatArray, p: float) -> FloatArray:
    """Dombi S-norm, ``1 / (1 + (((1-a)/a)^-p + ((1-b)/b)^-p)^(-1/p))``.

    Computed as the dual ``1 - T(1 - a, 1 - b)``, which is the same function
    and safe at 0 and 1.

    Parameters
    ----------
    a, b : ndarray, broadcastable, values in [0, 1]
        Memberships [-].
    p : float
        Sensitivity, p >= 1 [-].

    Returns
    -------
    ndarray
    """
    return 1.0 - dombi_t(1.0 - np.asarray(a, dtype=float), 1.0 - np.asarray(b, dtype=float), p)


def gad(a: FloatArray, b: FloatArray, alpha: float, p: float) -> FloatArray:
    """Global adequacy degree (eq. 30): ``alpha T(a, b) + (1 - alpha) S(a, b)``.

    Parameters
    ----------
    a, b : ndarray, broadcastable
        MADs of the two descriptors for each class [-].
    alpha : float
        Exigency in [0, 1]: 1 is strict (pure T-norm), 0 permissive (S-norm) [-].
    p : float
        Dombi sensitivity [-].
    """
    if p == 1.0:
        # Dombi with p = 1 is the Hamacher pair: T = ab / (a + b - ab),
        # S = 1 - T(1-a, 1-b) = 1 - (1-a)(1-b) / (1 - ab); evaluated in one pass.
        ab = a * b
        t = ab / np.maximum(a + b - ab, _TINY)
        s = 1.0 - (1.0 - a) * (1.0 - b) / np.maximum(1.0 - ab, _TINY)
        return alpha * t + (1.0 - alpha) * s
    return alpha * dombi_t(a, b, p) + (1.0 - alpha) * dombi_s(a, b, p)


def tsk(gamma: FloatArray, gads: FloatArray) -> FloatArray:
    """First-order TSK crisp output before normalisation (eq. 32 without zeta).

    Parameters
    ----------
    gamma : ndarray, shape (K,) or broadcastable to gads
    gads : ndarray, shape (..., K)

    Returns
    -------
    ndarray, shape (...)
    """
    out: FloatArray = np.sum(gamma * gads, axis=-1)
    return out


class LamdaContinuous:
    """LSMC(s_dot) of eq. 39, Table 1: one descriptor, five classes.

    With a single descriptor the GAD is the MAD itself (T(a) = S(a) = a).
    ``zeta`` (eq. 33) is computed once from the extreme object s_dot = 1, so
    the normalised output is exactly +-1 at s_dot = +-1.
    """

    def __init__(self) -> None:
        self.zeta = float(np.max(GAMMA_CONTINUOUS) / tsk(GAMMA_CONTINUOUS, mad(1.0)))  # eq. 33

    def __call__(self, sd: FloatArray, mad_sd: FloatArray | None = None) -> FloatArray:
        """Normalised continuous action for scaled ``sd`` in [-1, 1], shape (n,).

        ``mad_sd`` (shape (n, 5)), the MADs of ``sd``, may be passed in when
        the caller already has them; with one descriptor they are the GADs.
        """
        if mad_sd is None:
            mad_sd = mad(sd)
        return self.zeta * (mad_sd @ GAMMA_CONTINUOUS)  # eq. 32


class LamdaDiscontinuous:
    """LSMC(s, s_dot) of eq. 39, Table 2: two descriptors, 25 classes.

    Parameters
    ----------
    alpha : float
        Exigency of the GAD (eq. 30).
    p : float
        Dombi sensitivity.
    """

    def __init__(self, alpha: float, p: float) -> None:
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
        if p < 1.0:
            raise ValueError(f"Dombi p must be >= 1, got {p}")
        self.alpha = float(alpha)
        self.p = float(p)
        self._gamma = GAMMA_DISCONTINUOUS.reshape(-1)
        extreme = self.gads(np.array([1.0]), np.array([1.0]))[0]
        self.zeta = float(np.max(self._gamma) / tsk(self._gamma, extreme))  # eq. 33

    def gads(self, s: FloatArray, sd: FloatArray) -> FloatArray:
        """GAD of each channel to each of the 25 classes, shape (n, 25).

        Class index ``5 i + j`` for s in class i and s_dot in class j (NB..PB).

        Parameters
        ----------
        s, sd : ndarray, shape (n,)
            Scaled ``s`` and ``s_dot``, in [-1, 1] [-].
        """
        m = mad(np.stack((s, sd)))  # (2, n, 5): MADs of s and of s_dot
        return self.gads_from_mad(m[0], m[1])

    def gads_from_mad(self, mad_s: FloatArray, mad_sd: FloatArray) -> FloatArray:
        """GADs, shape (n, 25), from the MADs of s and s_dot.

        Parameters
        ----------
        mad_s, mad_sd : ndarray, shape (n, 5)
            MADs of ``s`` and of ``s_dot`` to the five classes [-].
        """
        return gad(mad_s[:, :, None], mad_sd[:, None, :], self.alpha, self.p).reshape(len(mad_s), 25)

    def __call__(self, s: FloatArray, sd: FloatArray, gads: FloatArray | None = None) -> FloatArray:
        """Normalised discontinuous action for scaled ``s``, ``sd`` in [-1, 1], shape (n,)."""
        if gads is None:
            gads = self.gads(s, sd)
        return self.zeta * (gads @ self._gamma)  # eq. 32
