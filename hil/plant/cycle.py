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

- the sensors: ``hil.sensors._sense`` (what ``Sensors.measure`` calls);
- in :func:`cycles`, the control steps ``companion.control.kernels.STEPS``.

numba's on-disk cache (``cache=True``) of these kernels is keyed on this file and on the files of the
kernels they compile in (``hil.plant.jitcache.stamp_with``).
"""

from __future__ import annotations

import math

import numpy as np

from companion.control.kernels import (
    DIAGNOSTICS,
    O_DIAG,
    O_MUC,
    O_MUREF,
    O_XI,
    O_XIT,
    CompiledStep,
    step_inverse_dynamics,
    step_kinematic,
    step_lsmc,
    step_smc,
)
from companion.model.kernels import forward_kinematics_k
from hil.jit import njit  # numba if installed (sim extra), else plain Python
from hil.plant.dynamics import N_AERO, N_PAR, push_and_advance
from hil.plant.jitcache import stamp_with
from hil.sensors import _sense

# this module's cached kernels are keyed on the files of the kernels they compile in, too
stamp_with(__name__, lambda: (push_and_advance, _sense, step_lsmc, forward_kinematics_k))

CONTROL_IDS = {"kinematic": 0, "inverse_dynamics": 1, "smc": 2, "lsmc": 3}
"""The number of each compiled control step (``companion.control.kernels.STEPS``) in the kernels that run it."""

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


# Layout of the run's constant vector ``cst`` (FusedCycle packs it: one argument instead of eleven).
C_DELAYS, C_GAINS, C_VLIM, C_QMIN, C_QMAX = 0, 7, 14, 17, 20
C_PAR = 23
C_AERO = C_PAR + N_PAR
C_TIMING = C_AERO + N_AERO  # (3, 3), row-major
C_SIG = C_TIMING + 9
C_QUANT = C_SIG + 4
C_GEOM = C_QUANT + 2  # l2, l3, r + l1
N_CST = C_GEOM + 3

# Columns of the per-cycle output rows (N, N_ROW).
R_MU_REF, R_MU_C, R_XI, R_XI_TILDE, R_XI_TRUE = 0, 7, 14, 17, 20
R_Q, R_MU, R_Q_NOW, R_T = 23, 30, 37, 44  # R_T: sample times of position and attitude
N_ROW = 46
# the rows start as a control step's output (companion.control.kernels' O_* layout): a kernel copies its head
assert (R_MU_REF, R_MU_C, R_XI, R_XI_TILDE) == (O_MUREF, O_MUC, O_XI, O_XIT)


@njit(cache=True, error_model="numpy")
def sense(k, t, predict, cst, k_first, k_last, z_pos, z_att, z_base, need, sq, smu, ts, hist_t, hist_x, hist_ptr, rows):
    """Read the sensors at ``t`` for cycle ``k`` and store what the controller gets in ``rows[k]``.

    Parameters
    ----------
    k : int
        Cycle index (the row written).
    t : float
        Read time [s].
    predict : bool
        Store ``predict_into`` of the measurement as the ``q`` handed to the controller (else the
        measurement itself).
    cst : ndarray, shape (N_CST,)
        The run's constants (``C_*`` layout).
    k_first, k_last, z_pos, z_att, z_base, need, sq, smu, ts
        ``Sensors``' state (see ``hil.sensors._sense``; ``sq``, ``smu`` its outputs ``q``, ``mu``), updated.
    hist_t, hist_x, hist_ptr
        The plant's history of true states.
    rows : ndarray, shape (N, N_ROW)
        Row ``k`` written: measured ``q`` and ``mu``, the ``q`` for the controller, the position and
        attitude sample times (``R_*`` layout).

    Returns
    -------
    int
        0 when done; 1 or 2 when a noise block of that stream must be drawn first (``Sensors._advance_block``,
        then call again: nothing of that stream has changed).
    """
    timing = cst[C_TIMING : C_TIMING + 9].reshape((3, 3))
    sig = cst[C_SIG : C_SIG + 4]
    quant = cst[C_QUANT : C_QUANT + 2]
    code = _sense(
        t, timing, k_first, k_last, sig, quant, z_pos, z_att, z_base, need, hist_t, hist_x, hist_ptr, sq, smu, ts
    )
    if code != 0:
        return code
    for i in range(7):
        rows[k, R_Q + i] = sq[i]
        rows[k, R_MU + i] = smu[i]
    rows[k, R_T] = ts[0]
    rows[k, R_T + 1] = ts[1]
    q_now = rows[k, R_Q_NOW : R_Q_NOW + 7]
    if predict:
        predict_into(sq, smu, t - ts[0], t - ts[1], q_now)
    else:
        for i in range(7):
            q_now[i] = sq[i]
    return 0


@njit(cache=True, error_model="numpy")
def cycle(
    k,
    t_plant,
    dt,
    hstep,
    n_sub,
    scheme,
    predict,
    wind,
    mu_ref,
    mu_c,
    xi,
    xi_tilde,
    cst,
    cmd_t,
    cmd_v,
    cmd_ring,
    x,
    hist_t,
    hist_x,
    hist_ptr,
    ref_eff,
    k_first,
    k_last,
    z_pos,
    z_att,
    z_base,
    need,
    sq,
    smu,
    ts,
    rows,
):
    """Finish cycle ``k`` and prepare cycle ``k + 1``, in one call.

    1. Store the controller's outputs of cycle ``k`` and the true end-effector position
       ``tip_position(q_true)`` before the plant moves (row ``k``);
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
    scheme : int
        ``SCHEME_RK4`` or ``SCHEME_ROS2``.
    predict : bool
        As :func:`sense`.
    wind : ndarray, shape (3,)
        ENU air velocity held over the period [m/s].
    mu_ref, mu_c : ndarray, shape (7,)
    xi, xi_tilde : ndarray, shape (3,)
        The controller's output of cycle ``k``.
    cst : ndarray, shape (N_CST,)
        The run's constants (``C_*`` layout).
    cmd_t, cmd_v, cmd_ring, x, hist_t, hist_x, hist_ptr, ref_eff
        The ``Plant``'s state (as ``push_and_advance``; ``x`` is ``[q, mu, z]``, shape (17,)), updated.
    k_first, k_last, z_pos, z_att, z_base, need, sq, smu, ts
        The ``Sensors``' state (as :func:`sense`), updated.
    rows : ndarray, shape (N, N_ROW)
        Per-cycle outputs (``R_*`` layout).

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
    for i in range(7):
        rows[k, R_MU_REF + i] = mu_ref[i]
        rows[k, R_MU_C + i] = mu_c[i]
    for i in range(3):
        rows[k, R_XI + i] = xi[i]
        rows[k, R_XI_TILDE + i] = xi_tilde[i]
    tip_position(x[:7], cst[C_GEOM], cst[C_GEOM + 1], cst[C_GEOM + 2], rows[k, R_XI_TRUE : R_XI_TRUE + 3])
    push_and_advance(
        mu_ref,
        t_plant,
        hstep,
        n_sub,
        cmd_t,
        cmd_v,
        cmd_ring,
        cst[C_DELAYS : C_DELAYS + 7],
        cst[C_GAINS : C_GAINS + 7],
        cst[C_VLIM : C_VLIM + 3],
        cst[C_QMIN : C_QMIN + 3],
        cst[C_QMAX : C_QMAX + 3],
        wind,
        cst[C_PAR : C_PAR + N_PAR],
        cst[C_AERO : C_AERO + N_AERO],
        scheme,
        x,
        hist_t,
        hist_x,
        hist_ptr,
        ref_eff,
    )
    if k + 1 >= rows.shape[0]:
        return 0
    return sense(
        k + 1,
        (k + 1) * dt,
        predict,
        cst,
        k_first,
        k_last,
        z_pos,
        z_att,
        z_base,
        need,
        sq,
        smu,
        ts,
        hist_t,
        hist_x,
        hist_ptr,
        rows,
    )


@njit(cache=True, error_model="numpy")
def control_step(ctl_id, par, st, q, mu, xi_d, xi_d_dot, t, dt, out):
    """The compiled control step number ``ctl_id`` (:data:`CONTROL_IDS`; ``companion.control.kernels.STEPS``)."""
    if ctl_id == 0:
        step_kinematic(par, st, q, mu, xi_d, xi_d_dot, t, dt, out)
    elif ctl_id == 1:
        step_inverse_dynamics(par, st, q, mu, xi_d, xi_d_dot, t, dt, out)
    elif ctl_id == 2:
        step_smc(par, st, q, mu, xi_d, xi_d_dot, t, dt, out)
    else:
        step_lsmc(par, st, q, mu, xi_d, xi_d_dot, t, dt, out)


@njit(cache=True, error_model="numpy")
def cycles(
    k0, k1, ctl_id, c_par, c_st, c_out, diag, xi_d, xi_d_dot, winds, t_io, dt, hstep, n_sub, scheme, predict, *tail
):
    """Cycles ``k0 .. k1 - 1`` of a lockstep run on the model plant, controller included: for each,
    :func:`control_step` ``ctl_id`` on row ``k`` and the reference, then :func:`cycle`.

    ``c_par``, ``c_st``, ``c_out``: ``CompiledStep.par``, ``.state``, ``.buf``; ``diag`` (k1 - k0, m): each cycle's
    first ``m`` diagnostics (``c_out[O_DIAG:O_DIAG + m]``, for the log; ``m = 0``: none kept); ``xi_d``, ``xi_d_dot``
    (n, 3) the reference table; ``winds`` (k1 - k0, 3) each cycle's ENU wind [m/s]; ``t_io`` (1,) the plant time [s],
    updated; ``dt`` .. ``predict`` and ``tail`` (``cst`` .. ``rows``) as :func:`cycle`.

    Returns
    -------
    (int, int)
        The next cycle to run and 0; or :data:`BAD_COMMAND` at cycle ``k`` (nothing of it changed the plant), or
        :func:`sense`'s code when row ``k`` (the cycle returned) needs a noise block first.
    """
    rows = tail[-1]
    for k in range(k0, k1):
        q = rows[k, R_Q_NOW : R_Q_NOW + 7]
        control_step(ctl_id, c_par, c_st, q, rows[k, R_MU : R_MU + 7], xi_d[k], xi_d_dot[k], rows[k, R_T], dt, c_out)
        for i in range(diag.shape[1]):
            diag[k - k0, i] = c_out[O_DIAG + i]
        code = cycle(
            k,
            t_io[0],
            dt,
            hstep,
            n_sub,
            scheme,
            predict,
            winds[k - k0],
            c_out[O_MUREF : O_MUREF + 7],
            c_out[O_MUC : O_MUC + 7],
            c_out[O_XI : O_XI + 3],
            c_out[O_XIT : O_XIT + 3],
            *tail,
        )
        if code == BAD_COMMAND:
            return k, code
        t_io[0] = k * dt + dt
        if code != 0:
            return k + 1, code
    return k1, 0


def cycle_constants(timing, sig, quant, geometry, cst=None) -> np.ndarray:
    """The run's constant vector (``C_*`` layout) with the sensors' constants and the arm's geometry.

    Parameters
    ----------
    timing : ndarray, shape (3, 3)
        ``Sensors._timing``.
    sig : ndarray, shape (4,)
        ``Sensors._sig``.
    quant : ndarray, shape (2,)
        ``Sensors._quant``.
    geometry : sequence of 3 float
        ``(l2, l3, r + l1)`` [m] of the true arm.
    cst : ndarray, shape (N_CST,), optional
        Filled in place (the plant part already written); default a new vector, the plant part zero.
    """
    cst = np.zeros(N_CST) if cst is None else cst
    for off, a in ((C_TIMING, np.reshape(timing, -1)), (C_SIG, sig), (C_QUANT, quant), (C_GEOM, geometry)):
        cst[off : off + len(a)] = a
    return cst


_NO_DIAG = np.empty((0, 0))  # cycles' diag when no diagnostics are kept


def diagnostics_size(name: str) -> int:
    """Number of diagnostic values of the compiled step ``name`` (``DIAGNOSTICS[name]``, flattened, in order)."""
    return sum(math.prod(shape) for _key, shape in DIAGNOSTICS[name])


class CycleRows:
    """The per-cycle rows of a lockstep run of ``n`` cycles (one ``(n, N_ROW)`` buffer, ``R_*`` layout) and the
    loop over cycles that fills them; :class:`FusedCycle` and ``hil.plant.stepcycle.StepCycle`` add the plant's work.

    Attributes
    ----------
    mu_ref, mu_c, q, mu, q_now : ndarray, shape (n, 7)
        Controller outputs, measured ``q`` and ``mu``, the ``q`` given to the controller (views of one buffer).
    xi, xi_tilde, xi_true : ndarray, shape (n, 3)
        Controller outputs and the true end-effector position before the plant step [m].
    t_sample : ndarray, shape (n, 2)
        Sample times of the position and attitude streams of each cycle's measurement [s].
    """

    def __init__(self, plant, n: int, dt: float, predict: bool) -> None:
        self.plant = plant
        self.n, self.dt, self.predict = int(n), float(dt), bool(predict)
        self._cst = np.zeros(N_CST)  # the subclass writes the sensors' constants (cycle_constants)
        self._rows = np.empty((self.n, N_ROW))
        r = self._rows
        self.mu_ref, self.mu_c, self.q, self.mu, self.q_now = (
            r[:, c : c + 7] for c in (R_MU_REF, R_MU_C, R_Q, R_MU, R_Q_NOW)
        )
        self.xi, self.xi_tilde, self.xi_true = (r[:, c : c + 3] for c in (R_XI, R_XI_TILDE, R_XI_TRUE))
        self.t_sample = r[:, R_T : R_T + 2]

    def _sens_args(self) -> None:
        s = self.plant.sensors
        self._sens = (s._k_first, s._k_last, s._z_pos, s._z_att, s._z_base, s._need, s._q, s._mu, s._ts)

    def _sense(self, k: int) -> None:
        """Read row ``k`` from the plant's history (``plant._hist_*``) through its sensors (``plant.sensors``),
        drawing the noise blocks they ask for (as ``Sensors.measure``)."""
        s, p = self.plant.sensors, self.plant
        while True:
            code = sense(
                k, k * self.dt, self.predict, self._cst, *self._sens, p._hist_t, p._hist_x, p._hist_ptr, self._rows
            )
            if code == 0:
                return
            s._advance_block(code - 1, int(s._need[code - 1]))
            self._sens_args()

    def first(self) -> None:
        """Read the sensors at t = 0 into row 0."""
        self._sense(0)

    def finish(self, k: int, mu_ref, mu_c, xi, xi_tilde) -> None:  # pragma: no cover - the subclasses'
        raise NotImplementedError

    def run(self, ctl, xi_d: np.ndarray, xi_d_dot: np.ndarray, k0: int, k1: int) -> None:
        """Cycles ``k0 .. k1 - 1``: the controller ``ctl`` (``Controller.step``) on row ``k``'s state and the
        reference ``xi_d[k]``, ``xi_d_dot[k]`` (each (n, 3)), then :meth:`finish`. Subclasses may run them compiled
        (same numbers)."""
        from companion.control.types import State

        q_now, mu, t_sample, dt, step, finish = self.q_now, self.mu, self.t_sample, self.dt, ctl.step, self.finish
        for k in range(k0, k1):
            out = step(State(q_now[k], mu[k], float(t_sample[k, 0])), CycleRef(xi_d[k], xi_d_dot[k]), dt)
            finish(k, out.mu_ref, out.mu_c, out.xi, out.xi_tilde)


class CycleRef:
    """The reference of one cycle as the controller reads it (``ReferenceLike``): rows of the run's table."""

    __slots__ = ("xi_d", "xi_d_dot")

    def __init__(self, xi_d: np.ndarray, xi_d_dot: np.ndarray) -> None:
        self.xi_d = xi_d
        self.xi_d_dot = xi_d_dot


class FusedCycle(CycleRows):
    """The lockstep loop's per-cycle plant work on a :class:`~hil.plant.plant.Plant`, one compiled call a cycle.

    Owns the per-cycle output rows of a run of ``n`` cycles of ``dt`` (attributes below, shape (n, .):
    views into one buffer). Use: :meth:`first` once (sensors at t = 0), then for every cycle ``k`` the
    controller on ``State(q_now[k], mu[k], t_sample[k, 0])`` and :meth:`finish` with its output. The
    plant ends where ``Plant.step`` / ``Plant.measure`` called cycle by cycle would have left it (same bits).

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


    The rows (``mu_ref``, ``mu_c``, ``q``, ``mu``, ``q_now``, ``xi``, ``xi_tilde``, ``xi_true``, ``t_sample``):
    :class:`~hil.plant.cycle.CycleRows`.
    """

    def __init__(self, plant, n: int, dt: float, predict: bool) -> None:
        if plant._model is not None:
            raise ValueError("FusedCycle: needs the compiled plant (PlantConfig.backend = 'numba')")
        super().__init__(plant, n, dt, predict)
        self.n_sub = max(1, int(math.ceil(dt * plant.cfg.rate_hz - 1e-9)))
        self.hstep = dt / self.n_sub
        p, s = plant.cfg.true_params, plant.sensors
        cst = np.empty(N_CST)
        for off, a in (
            (C_DELAYS, plant._delays),
            (C_GAINS, plant._gains),
            (C_VLIM, plant._vlim),
            (C_QMIN, plant._qmin),
            (C_QMAX, plant._qmax),
            (C_PAR, plant._par),
            (C_AERO, plant._aero),
        ):
            cst[off : off + len(a)] = a
        self._cst = cycle_constants(s._timing, s._sig, s._quant, (p.l2, p.l3, p.r + p.l1), cst)
        self._plant_args = (
            plant._cmd_t,
            plant._cmd_v,
            plant._cmd_ring,
            plant._x,
            plant._hist_t,
            plant._hist_x,
            plant._hist_ptr,
            plant._ref,
        )
        self._sens_args()

    @staticmethod
    def compiled_step(ctl) -> CompiledStep | None:
        """``ctl``'s compiled step (``Controller._compiled``) if :func:`cycles` can run it, else None."""
        step = getattr(ctl, "_compiled", None)
        return step if step is not None and step.name in CONTROL_IDS else None

    def run(
        self, ctl, xi_d: np.ndarray, xi_d_dot: np.ndarray, k0: int, k1: int, diag: np.ndarray | None = None
    ) -> None:
        """Cycles ``k0 .. k1 - 1`` as :meth:`CycleRows.run`, in one compiled call (:func:`cycles`, the same numbers)
        when ``ctl`` runs a compiled step (:meth:`compiled_step`).

        Parameters
        ----------
        diag : ndarray, shape (k1 - k0, m), optional
            Filled with each cycle's diagnostics: ``CompiledStep.buf[O_DIAG:O_DIAG + m]`` after its step (the
            layout of ``companion.control.kernels.DIAGNOSTICS``); needs a compiled step.
        """
        step = self.compiled_step(ctl)
        if step is None:
            if diag is not None:
                raise ValueError("FusedCycle.run: diag needs a compiled control step")
            super().run(ctl, xi_d, xi_d_dot, k0, k1)
            return
        ctl_id = CONTROL_IDS[step.name]
        if diag is None:
            diag = _NO_DIAG
        elif (
            diag.ndim != 2
            or diag.shape[0] < k1 - k0
            or diag.shape[1] > diagnostics_size(step.name)
            or diag.dtype != np.float64
            or not diag.flags.c_contiguous
        ):
            raise ValueError(
                f"FusedCycle.run: diag must be C-contiguous float64, >= {k1 - k0} rows of <= "
                f"{diagnostics_size(step.name)} values"
            )
        p, dt = self.plant, self.dt
        winds = np.empty((k1 - k0, 3))  # each cycle's wind ahead (nothing else reads the plant's wind meanwhile)
        for j in range(k1 - k0):
            winds[j] = p.wind.velocity
            p.wind.step(dt)
        t_io = np.array([p._t])
        k = k0
        while k < k1:
            k, code = cycles(
                k,
                k1,
                ctl_id,
                step.par,
                step.state,
                step.buf,
                diag[k - k0 :],
                xi_d,
                xi_d_dot,
                winds[k - k0 :],
                t_io,
                dt,
                self.hstep,
                self.n_sub,
                p._scheme_id,
                self.predict,
                self._cst,
                *self._plant_args,
                *self._sens,
                self._rows,
            )
            p._t = float(t_io[0])
            if code == BAD_COMMAND:
                raise ValueError("Plant.step: mu_ref_cmd must be 7 finite numbers (and mu_c 7, xi and xi_tilde 3)")
            if code != 0:
                p.sensors._advance_block(code - 1, int(p.sensors._need[code - 1]))
                self._sens_args()
                self._sense(k)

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
            p._scheme_id,
            self.predict,
            p.wind.velocity,
            mu_ref,
            mu_c,
            xi,
            xi_tilde,
            self._cst,
            *self._plant_args,
            *self._sens,
            self._rows,
        )
        if code == BAD_COMMAND:
            raise ValueError("Plant.step: mu_ref_cmd must be 7 finite numbers (and mu_c 7, xi and xi_tilde 3)")
        p._t = k * self.dt + self.dt
        p.wind.step(self.dt)
        if code != 0:
            self.plant.sensors._advance_block(code - 1, int(self.plant.sensors._need[code - 1]))
            self._sens_args()
            self._sense(k + 1)
