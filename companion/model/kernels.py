"""Compiled kernels of the model: forward kinematics, Jacobian, the terms M, C mu, G of eq. 8.

Each kernel computes what the readable numpy function it names computes (the equations and their
numbers live there, once), on preallocated float64 arrays, in one pass without temporaries of
Python objects. ``tests/test_kernels.py`` holds them to the readable path to 1e-12 relative.
Without numba these are plain Python functions (slow, but the same results).
"""

from __future__ import annotations

import math

import numpy as np

from companion.arrays import FloatArray
from companion.model.jit import kernel

GEOM_SIZE = 4
"""Layout of the geometry vector ``geom``: ``[l1, l2, l3, r]`` [m]."""


def geometry(l1: float, l2: float, l3: float, r: float) -> FloatArray:
    """The geometry vector the kernels take, shape (4,) [m].

    Parameters
    ----------
    l1, l2, l3, r : float
        ``ModelParams`` link lengths and arm-base offset [m].
    """
    return np.array([l1, l2, l3, r], dtype=float)


@kernel
def forward_kinematics_k(geom: FloatArray, q: FloatArray, xi: FloatArray) -> None:
    """``companion.model.kinematics.forward_kinematics`` into ``xi`` (shape (3,), [m]).

    Parameters
    ----------
    geom : ndarray, shape (4,)
        ``[l1, l2, l3, r]`` [m] (``geometry``).
    q : ndarray, shape (7,)
        Generalised coordinates [m, rad].
    xi : ndarray, shape (3,)
        Output: end-effector position, ENU [m].
    """
    l1, l2, l3, r = geom[0], geom[1], geom[2], geom[3]
    phi = q[3] + q[4]
    a = q[5]
    b = q[5] + q[6]
    rho = l2 * math.cos(a) + l3 * math.cos(b)
    xi[0] = q[0] + rho * math.cos(phi)
    xi[1] = q[1] + rho * math.sin(phi)
    xi[2] = q[2] - (r + l1) + l2 * math.sin(a) + l3 * math.sin(b)


@kernel
def jacobian_k(geom: FloatArray, q: FloatArray, J: FloatArray) -> None:
    """``companion.model.kinematics.jacobian`` into ``J`` (shape (3, 7), every entry written).

    Parameters
    ----------
    geom : ndarray, shape (4,)
        ``[l1, l2, l3, r]`` [m].
    q : ndarray, shape (7,)
        Generalised coordinates [m, rad].
    J : ndarray, shape (3, 7)
        Output: ``xi_dot = J mu`` [m/s per unit of mu].
    """
    l2, l3 = geom[1], geom[2]
    psi = q[3]
    phi = psi + q[4]
    a = q[5]
    b = q[5] + q[6]
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    cphi, sphi = math.cos(phi), math.sin(phi)
    rho = l2 * ca + l3 * cb
    drho_a = -l2 * sa - l3 * sb
    drho_b = -l3 * sb
    c, s = math.cos(psi), math.sin(psi)
    J[0, 0], J[0, 1], J[1, 0], J[1, 1] = c, -s, s, c
    J[0, 2] = J[1, 2] = 0.0
    J[2, 0] = J[2, 1] = J[2, 3] = J[2, 4] = 0.0
    J[2, 2] = 1.0
    J[0, 3] = J[0, 4] = -rho * sphi
    J[1, 3] = J[1, 4] = rho * cphi
    J[0, 5], J[1, 5], J[2, 5] = drho_a * cphi, drho_a * sphi, l2 * ca + l3 * cb
    J[0, 6], J[1, 6], J[2, 6] = drho_b * cphi, drho_b * sphi, l3 * cb


@kernel
def _sym(A: FloatArray, i: int, j: int, v: float) -> None:
    A[i, j] = v
    A[j, i] = v


@kernel
def w_basis_k(q: FloatArray, g: float, hover: bool, Mb: FloatArray, Db: FloatArray, Gb: FloatArray) -> None:
    """``companion.model.dynamics._w_basis`` into ``Mb`` (12, 7, 7), ``Db`` (12, 3, 7, 7), ``Gb`` (12, 7).

    The outputs are zeroed here first; the entries are those of the reference, in its order.

    Parameters
    ----------
    q : ndarray, shape (7,)
        Generalised coordinates [m, rad].
    g : float
        Gravity [m/s^2].
    hover : bool
        Remove the total weight on z (the hover-thrust feedforward).
    Mb, Db, Gb : ndarray
        Outputs, shapes as above.
    """
    Mb[:] = 0.0
    Db[:] = 0.0
    Gb[:] = 0.0
    phi = q[3] + q[4]
    a = q[5]
    b = q[5] + q[6]
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    cp, sp = math.cos(phi), math.sin(phi)
    cab, sab = math.cos(a - b), math.sin(a - b)
    Mb[0, 0, 0] = Mb[0, 1, 1] = Mb[0, 2, 2] = 1.0
    if not hover:
        Gb[0, 2] = g
    Mb[1, 3, 3] = 1.0
    Mb[2, 4, 4] = 1.0
    et0, et1 = -sp, cp
    M3, M4, M7 = Mb[3], Mb[4], Mb[7]
    _sym(M3, 0, 4, ca * et0)
    _sym(M3, 1, 4, ca * et1)
    _sym(M3, 0, 5, -sa * cp)
    _sym(M3, 1, 5, -sa * sp)
    _sym(M3, 2, 5, ca)
    Gb[3, 5] = g * ca
    D = Db[3, 0]
    _sym(D, 0, 4, -ca * cp)
    _sym(D, 1, 4, -ca * sp)
    _sym(D, 0, 5, sa * sp)
    _sym(D, 1, 5, -sa * cp)
    D = Db[3, 1]
    _sym(D, 0, 4, -sa * et0)
    _sym(D, 1, 4, -sa * et1)
    _sym(D, 0, 5, -ca * cp)
    _sym(D, 1, 5, -ca * sp)
    _sym(D, 2, 5, -sa)
    _sym(M4, 0, 4, cb * et0)
    _sym(M4, 1, 4, cb * et1)
    _sym(M4, 0, 6, -sb * cp)
    _sym(M4, 1, 6, -sb * sp)
    _sym(M4, 2, 6, cb)
    Gb[4, 6] = g * cb
    D = Db[4, 0]
    _sym(D, 0, 4, -cb * cp)
    _sym(D, 1, 4, -cb * sp)
    _sym(D, 0, 6, sb * sp)
    _sym(D, 1, 6, -sb * cp)
    D = Db[4, 2]
    _sym(D, 0, 4, -sb * et0)
    _sym(D, 1, 4, -sb * et1)
    _sym(D, 0, 6, -cb * cp)
    _sym(D, 1, 6, -cb * sp)
    _sym(D, 2, 6, -sb)
    Mb[5, 5, 5] = 1.0
    Mb[6, 6, 6] = 1.0
    _sym(M7, 5, 6, cab)
    Mb[7, 4, 4] = 2.0 * ca * cb
    _sym(Db[7, 1], 5, 6, -sab)
    Db[7, 1, 4, 4] = -2.0 * sa * cb
    _sym(Db[7, 2], 5, 6, sab)
    Db[7, 2, 4, 4] = -2.0 * ca * sb
    Mb[8, 4, 4] = ca * ca
    Db[8, 1, 4, 4] = -2.0 * ca * sa
    Mb[9, 4, 4] = cb * cb
    Db[9, 2, 4, 4] = -2.0 * cb * sb


@kernel
def terms_k(
    pi: FloatArray, g: float, q: FloatArray, mu: FloatArray, M: FloatArray, c: FloatArray, G: FloatArray
) -> None:
    """``companion.model.dynamics.VelocityRefModel.terms`` (with ``_mu_basis``) into ``M``, ``c``, ``G``.

    ``P = S T(q)`` and ``Pd = S T_dot`` are written out (``S`` adds ``psi`` to ``q1`` and ``q2``
    to ``q3``; only the yaw block of ``T`` moves), the Christoffel matrices of ``_christoffel`` are
    contracted with ``wd`` directly, and each output row ``i`` weights the basis with ``pi[i]``.

    Parameters
    ----------
    pi : ndarray, shape (7, 12)
        Base-parameter table (``VelocityRefModel.pi``).
    g : float
        Gravity [m/s^2].
    q, mu : ndarray, shape (7,)
        Coordinates [m, rad] and maneuverability velocities [m/s, rad/s].
    M : ndarray, shape (7, 7)
        Output [s].
    c, G : ndarray, shape (7,)
        Outputs: ``C(q, q_dot) mu`` (identity included) and ``G(q)`` [m/s, rad/s].
    """
    n = pi.shape[1]
    Mb = np.empty((n, 7, 7))
    Db = np.empty((n, 3, 7, 7))
    Gb = np.empty((n, 7))
    w_basis_k(q, g, True, Mb, Db, Gb)
    cs, ss = math.cos(q[3]), math.sin(q[3])
    P = np.eye(7)
    P[0, 0], P[0, 1], P[1, 0], P[1, 1] = cs, -ss, ss, cs
    P[4, 3] = 1.0
    P[6, 5] = 1.0
    w = mu[3]
    # Pd = S T_dot = T_dot: only its first two rows are non-zero; Pd mu has two entries
    pdm0 = w * (-ss) * mu[0] + (-w * cs) * mu[1]
    pdm1 = w * cs * mu[0] + (-w * ss) * mu[1]
    wd = np.zeros(7)
    for a in range(7):
        acc = 0.0
        for b in range(7):
            acc += P[a, b] * mu[b]
        wd[a] = acc
    # per basis parameter j: Mmu_j = P^T Mb_j P (+ armature), cvec_j = P^T (Mb_j Pd mu + Cw_j wd), gvec_j = P^T Gb_j
    Mmu = np.zeros((n, 7, 7))
    cvec = np.zeros((n, 7))
    gvec = np.zeros((n, 7))
    MbP = np.empty((7, 7))
    Cw = np.empty((7, 7))
    Dw = np.empty((3, 7))
    inner = np.empty(7)
    for j in range(n):
        Mj = Mb[j]
        for a in range(7):
            for b in range(7):
                acc = 0.0
                for k in range(7):
                    acc += Mj[a, k] * P[k, b]
                MbP[a, b] = acc
        for a in range(7):
            for b in range(7):
                acc = 0.0
                for k in range(7):
                    acc += P[k, a] * MbP[k, b]
                Mmu[j, a, b] = acc
        # _christoffel: C = term1; C[:, 4+k] += Dw[k]; C[4+k, :] -= Dw[k]; times 1/2
        for k in range(3):
            for a in range(7):
                acc = 0.0
                for b in range(7):
                    acc += Db[j, k, a, b] * wd[b]
                Dw[k, a] = acc
        for a in range(7):
            for b in range(7):
                Cw[a, b] = Db[j, 0, a, b] * wd[4] + Db[j, 1, a, b] * wd[5] + Db[j, 2, a, b] * wd[6]
        for k in range(3):
            for a in range(7):
                Cw[a, 4 + k] += Dw[k, a]
        for k in range(3):
            for b in range(7):
                Cw[4 + k, b] -= Dw[k, b]
        for a in range(7):
            acc = Mj[a, 0] * pdm0 + Mj[a, 1] * pdm1
            acc2 = 0.0
            for b in range(7):
                acc2 += 0.5 * Cw[a, b] * wd[b]
            inner[a] = acc + acc2
        for b in range(7):
            acc = 0.0
            acc2 = 0.0
            for a in range(7):
                acc += inner[a] * P[a, b]
                acc2 += Gb[j, a] * P[a, b]
            cvec[j, b] = acc
            gvec[j, b] = acc2
    # _ARMATURE_Q: Ia1 on joint 1, Ia3 on joint 3
    Mmu[10, 4, 4] += 1.0
    Mmu[11, 6, 6] += 1.0
    for i in range(7):
        for k in range(7):
            acc = 0.0
            for j in range(n):
                acc += pi[i, j] * Mmu[j, i, k]
            M[i, k] = acc
        acc = 0.0
        acc2 = 0.0
        for j in range(n):
            acc += pi[i, j] * cvec[j, i]
            acc2 += pi[i, j] * gvec[j, i]
        c[i] = acc + mu[i]
        G[i] = acc2
