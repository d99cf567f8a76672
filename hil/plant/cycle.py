"""Compiled per-cycle work of the lockstep loop (``hil.lockstep.run_experiment``), outside the controller.

Between two controller steps the lockstep loop records the cycle, advances the plant by one
control period and reads the sensors for the next cycle. Called one by one from Python that is a
dozen small calls (``Plant.step``, ``Plant.measure``, ``predict_q``, ``forward_kinematics``, row
stores), each a few microseconds of interpreter and numpy overhead; here it is one compiled call,
:func:`cycle`, with the same floating-point operations in the same order, so a run gives the same
bits as the step-by-step loop (``tests/test_lockstep_fused.py``).

Kernels compiled from references elsewhere (the reference stays the readable definition):

- :func:`tip_position`: ``companion.model.kinematics.forward_kinematics`` (eq. 2);
- :func:`predict_into`: ``companion.control.estimate.predict_q``;
- the plant period: ``hil.plant.dynamics.push_and_advance`` (what ``Plant.step`` calls);
- the sensors: ``hil.sensors._sense`` (what ``Sensors.measure`` calls).
"""

from __future__ import annotations

import math

import numpy as np

from hil.jit import njit  # numba if installed (sim extra), else plain Python
from hil.plant.dynamics import push_and_advance
from hil.sensors import _sense

BAD_COMMAND = -1
"""Return code of :func:`cycle`: the command is not 7 finite numbers (nothing was changed)."""


@njit(cache=True, error_model="numpy")
def tip_position(q, l2, l3, r_l1, out):
    """End-effector position ``xi(q)`` [m] into ``out`` (3,): ``forward_kinematics`` of eq. 2, bit for bit.

    Parameters
    ----------
    q : ndarray, shape (7,)
    l2, l3 : float
        Link lengths [m].
    r_l1 : float
        ``r + l1`` [m] (computed by the caller as ``p.r + p.l1``).
    out : ndarray, shape (3,)
    """
    phi = q[3] + q[4]
    a = q[5]
    b = q[5] + q[6]
    rho = l2 * math.cos(a) + l3 * math.cos(b)
    out[0] = q[0] + rho * math.cos(phi)
    out[1] = q[1] + rho * math.sin(phi)
    out[2] = q[2] - r_l1 + l2 * math.sin(a) + l3 * math.sin(b)


@njit(cache=True, error_model="numpy")
def predict_into(q, mu, age_position, age_attitude, out):
    """``companion.control.estimate.predict_q`` into ``out`` (7,), bit for bit (``q`` carried forward by its ages)."""
    for i in range(7):
        out[i] = q[i]
    ap = max(age_position, 0.0)
    aa = max(age_attitude, 0.0)
    c, s = math.cos(q[3]), math.sin(q[3])
    east, north = c * mu[0] - s * mu[1], s * mu[0] + c * mu[1]
    out[0] += east * ap
    out[1] += north * ap
    out[2] += mu[2] * ap
    out[3] += mu[3] * aa


@njit(cache=True, error_model="numpy")
def sense(k, t, sens, hist_t, hist_x, hist_ptr, predict, q_out, mu_out, q_now_out, t_out):
    """Read the sensors at ``t`` for cycle ``k`` and store what the controller gets.

    Parameters
    ----------
    k : int
        Cycle index (the row written).
    t : float
        Read time [s].
    sens : tuple
        ``Sensors``' state: ``(timing, k_first, k_last, sig, quant, z_pos, z_att, z_base, need, q, mu, ts)``
        (see ``hil.sensors._sense``); updated.
    hist_t, hist_x, hist_ptr
        The plant's history of true states.
    predict : bool
        Store ``predict_into`` of the measurement in ``q_now_out[k]`` (else the measurement itself).
    q_out, mu_out, q_now_out : ndarray, shape (N, 7)
        Measured ``q``, ``mu`` and the ``q`` handed to the controller, row ``k`` written.
    t_out : ndarray, shape (N, 2)
        Sample times of the position and attitude streams [s], row ``k`` written.

    Returns
    -------
    int
        0 when done; 1 or 2 when a noise block of that stream must be drawn first (``Sensors._advance_block``,
        then call again: nothing of that stream has changed).
    """
    timing, k_first, k_last, sig, quant, z_pos, z_att, z_base, need, sq, smu, ts = sens
    code = _sense(
        t, timing, k_first, k_last, sig, quant, z_pos, z_att, z_base, need, hist_t, hist_x, hist_ptr, sq, smu, ts
    )
    if code != 0:
        return code
    for i in range(7):
        q_out[k, i] = sq[i]
        mu_out[k, i] = smu[i]
    t_out[k, 0] = ts[0]
    t_out[k, 1] = ts[1]
    if predict:
        predict_into(sq, smu, t - ts[0], t - ts[1], q_now_out[k])
    else:
        for i in range(7):
            q_now_out[k, i] = sq[i]
    return 0


@njit(cache=True, error_model="numpy")
def cycle(k, t_plant, dt, hstep, n_sub, wind, mu_ref, mu_c, xi, xi_tilde, plant, geom, sens, predict, rows):
    """Finish cycle ``k`` and prepare cycle ``k + 1``, in one call.

    1. Store the controller's outputs of cycle ``k`` and the true end-effector position
       ``tip_position(q_true)`` before the plant moves (rows ``k``);
    2. advance the plant by one control period with ``mu_ref`` sent at ``t_plant``
       (``push_and_advance``, the work of ``Plant.step``);
    3. read the sensors at ``(k + 1) dt`` (:func:`sense`, row ``k + 1``) unless ``k`` is the last cycle.

    Parameters
    ----------
    k : int
    t_plant : float
        Plant time [s] (the caller's ``Plant.t``; it becomes ``k dt + dt``).
    dt, hstep : float
        Control period and plant step [s]; ``n_sub`` plant steps per period.
    wind : ndarray, shape (3,)
        ENU air velocity held over the period [m/s].
    mu_ref, mu_c : ndarray, shape (7,)
    xi, xi_tilde : ndarray, shape (3,)
        The controller's output of cycle ``k``.
    plant : tuple
        ``(cmd_t, cmd_v, cmd_ring, delays, gains, vlim, qmin, qmax, par, aero, scheme, x, hist_t, hist_x,
        hist_ptr, ref_eff)``: the ``Plant``'s arrays, updated.
    geom : tuple of float
        ``(l2, l3, r + l1)`` of the true geometry [m].
    sens : tuple
        As :func:`sense`.
    predict : bool
    rows : tuple of ndarray
        ``(mu_ref, mu_c, xi, xi_tilde, xi_true, q, mu, q_now, t_sample)`` per-cycle outputs, shapes (N, 7),
        (N, 7), (N, 3), (N, 3), (N, 3), (N, 7), (N, 7), (N, 7), (N, 2).

    Returns
    -------
    int
        0, :data:`BAD_COMMAND` (nothing changed), or the code of :func:`sense` for row ``k + 1`` (the plant
        has moved; draw the noise block and call :func:`sense` again).
    """
    if mu_ref.shape[0] != 7 or mu_c.shape[0] != 7 or xi.shape[0] != 3 or xi_tilde.shape[0] != 3:
        return BAD_COMMAND
    for i in range(7):
        if not math.isfinite(mu_ref[i]):
            return BAD_COMMAND
    (
        cmd_t,
        cmd_v,
        cmd_ring,
        delays,
        gains,
        vlim,
        qmin,
        qmax,
        par,
        aero,
        scheme,
        x,
        hist_t,
        hist_x,
        hist_ptr,
        ref_eff,
    ) = plant
    mu_ref_o, mu_c_o, xi_o, xi_tilde_o, xi_true_o, q_o, mu_o, q_now_o, t_o = rows
    for i in range(7):
        mu_ref_o[k, i] = mu_ref[i]
        mu_c_o[k, i] = mu_c[i]
    for i in range(3):
        xi_o[k, i] = xi[i]
        xi_tilde_o[k, i] = xi_tilde[i]
    tip_position(x[:7], geom[0], geom[1], geom[2], xi_true_o[k])
    push_and_advance(
        mu_ref,
        t_plant,
        hstep,
        n_sub,
        cmd_t,
        cmd_v,
        cmd_ring,
        delays,
        gains,
        vlim,
        qmin,
        qmax,
        wind,
        par,
        aero,
        scheme,
        x,
        hist_t,
        hist_x,
        hist_ptr,
        ref_eff,
    )
    if k + 1 >= q_o.shape[0]:
        return 0
    return sense(k + 1, (k + 1) * dt, sens, hist_t, hist_x, hist_ptr, predict, q_o, mu_o, q_now_o, t_o)


class FusedCycle:
    """The lockstep loop's per-cycle plant work on a :class:`~hil.plant.plant.Plant`, one compiled call a cycle.

    Owns the per-cycle output rows of a run of ``n`` cycles of ``dt`` (attributes below, shape (n, .)).
    Use: :meth:`first` once (sensors at t = 0), then for every cycle ``k`` the controller on
    ``State(q_now[k], mu[k], t_sample[k, 0])`` and :meth:`finish` with its output. The plant ends
    where ``Plant.step`` / ``Plant.measure`` called cycle by cycle would have left it (same bits).

    Parameters
    ----------
    plant : Plant
        Freshly reset, numba backend.
    n : int
        Cycles.
    dt : float
        Control period [s].
    predict : bool
        Hand the controller ``predict_q`` of the measurement (as ``run_experiment``'s ``Experiment.predict``).

    Attributes
    ----------
    mu_ref, mu_c, q, mu, q_now : ndarray, shape (n, 7)
        Controller outputs, measured ``q`` and ``mu``, the ``q`` given to the controller.
    xi, xi_tilde, xi_true : ndarray, shape (n, 3)
        Controller outputs and the true end-effector position before the plant step [m].
    t_sample : ndarray, shape (n, 2)
        Sample times of the position and attitude streams of each cycle's measurement [s].
    """

    def __init__(self, plant, n: int, dt: float, predict: bool) -> None:
        if plant._model is not None:
            raise ValueError("FusedCycle: needs the compiled plant (PlantConfig.backend = 'numba')")
        self.plant = plant
        self.n, self.dt, self.predict = int(n), float(dt), bool(predict)
        self.n_sub = max(1, int(math.ceil(dt * plant.cfg.rate_hz - 1e-9)))
        self.hstep = dt / self.n_sub
        p = plant.cfg.true_params
        self._geom = (float(p.l2), float(p.l3), p.r + p.l1)
        self._plant = (
            plant._cmd_t,
            plant._cmd_v,
            plant._cmd_ring,
            plant._delays,
            plant._gains,
            plant._vlim,
            plant._qmin,
            plant._qmax,
            plant._par,
            plant._aero,
            plant._scheme_id,
            plant._x,
            plant._hist_t,
            plant._hist_x,
            plant._hist_ptr,
            plant._ref,
        )
        self.mu_ref, self.mu_c, self.q, self.mu, self.q_now = (np.empty((n, 7)) for _ in range(5))
        self.xi, self.xi_tilde, self.xi_true = (np.empty((n, 3)) for _ in range(3))
        self.t_sample = np.empty((n, 2))
        self._rows = (
            self.mu_ref,
            self.mu_c,
            self.xi,
            self.xi_tilde,
            self.xi_true,
            self.q,
            self.mu,
            self.q_now,
            self.t_sample,
        )
        self._sens_args()

    def _sens_args(self) -> None:
        s = self.plant.sensors
        self._sens = (
            s._timing,
            s._k_first,
            s._k_last,
            s._sig,
            s._quant,
            s._z_pos,
            s._z_att,
            s._z_base,
            s._need,
            s._q,
            s._mu,
            s._ts,
        )

    def _sense_until_done(self, k: int, code: int) -> None:
        """Draw the noise blocks the sensors ask for (as ``Sensors.measure``) and read row ``k``."""
        s = self.plant.sensors
        p = self.plant
        while code != 0:
            s._advance_block(code - 1, int(s._need[code - 1]))
            self._sens_args()
            code = sense(k, k * self.dt, self._sens, p._hist_t, p._hist_x, p._hist_ptr, self.predict, *self._rows[5:])

    def first(self) -> None:
        """Read the sensors at t = 0 into row 0."""
        p = self.plant
        code = sense(0, 0.0, self._sens, p._hist_t, p._hist_x, p._hist_ptr, self.predict, *self._rows[5:])
        self._sense_until_done(0, code)

    def finish(self, k: int, mu_ref, mu_c, xi, xi_tilde) -> None:
        """Record cycle ``k``'s controller output, step the plant with ``mu_ref``, read row ``k + 1``.

        Raises
        ------
        ValueError
            ``mu_ref`` is not 7 finite numbers (as ``Plant.step``) or the other outputs have the wrong
            length; nothing has changed.
        """
        p = self.plant
        code = cycle(
            k,
            p._t,
            self.dt,
            self.hstep,
            self.n_sub,
            p.wind.velocity,
            mu_ref,
            mu_c,
            xi,
            xi_tilde,
            self._plant,
            self._geom,
            self._sens,
            self.predict,
            self._rows,
        )
        if code == BAD_COMMAND:
            raise ValueError("Plant.step: mu_ref_cmd must be 7 finite numbers (and mu_c 7, xi and xi_tilde 3)")
        p._t = k * self.dt + self.dt
        p.wind.step(self.dt)
        if code != 0:
            self._sense_until_done(k + 1, code)
