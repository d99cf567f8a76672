"""Time one full control step for each compensator: compiled kernel vs the readable numpy path.

A step is what the onboard loop runs per cycle: forward kinematics, Jacobian, kinematic
controller (eq. 11-12), the compensator and saturation. States and references are drawn around
the paper's lemniscate so every branch runs. Both paths, and a naive scalar LAMDA, are timed
interleaved in one process, so machine noise hits all alike; the ratios are the figures (absolute
times vary from machine to machine).

Ratios printed (issue 14):

- the compiled LSMC step against a naive scalar reference of eq. 28-33 over the 7 channels (one
  plain Python loop over the channels, no numpy: memberships, both tables, the GAD of eq. 30 and
  the normalisation zeta of eq. 33 computed each call as the equations read): target <= 1 %;
- the same for the loop's fast path, ``Controller.run`` (the kernel on buffers allocated once, only
  ``mu_ref`` back, what the loop runs before the send), and separately its ``Controller.output()``
  (the cycle's ``ControlOutput``, built after the send);
- each compiled step (LSMC, inverse dynamics, SMC, kinematic) against its readable numpy step:
  target <= 10 %.

And what ``lsmc/run`` is made of, in the same rounds: the LSMC kernel alone (called from a numba
loop, no Python in between), the exp and log it computes alone (the same counts on a step's own
values: 72 exp for the memberships, 72 exp + log for the Dombi powers; the 175 Dombi roots are a
polynomial, ``kernels.dombi_root_poly``), the call of an empty compiled function with the step's 9
arguments (crossing from Python into numba), and the kernel called from Python without the
``Controller``/``CompiledStep`` layers.

With ``--in-loop S`` (``--no-warm``: without the loop's ``Controller.warm`` in its spin): also
``Controller.run`` (the loop's call of the step) inside the real 100 Hz loop (the App against the
simulated links, tracking with LSMC, as ``bench/bench_loop.py`` runs it) for S seconds, p50 and p99,
against the same calls replayed in a tight loop: target p50 in the loop within 2x of the tight loop.
A "why" line tells the causes apart: the thread's CPU time inside the call (wall minus CPU is time
off the CPU: load, the GIL), the kernel called again right after the loop's call (hot, in the loop),
and the tight replay with 4 MB read between calls (cold data) or with the numpy step run between
calls (cold code and predictors, as the cycle's reads and gates leave them). A "machine" line replays
the same calls with the loop's idle between them and none of its work: sleep to ``spin_s`` before a
10 ms deadline, the loop's warm, spin to the deadline, the call (``idle``); and the same with the
10 ms spun instead of slept (``spun``: a spin-wait that keeps the core, at a whole core's CPU). When
``idle`` is close to the loop's figure, the gap to the tight loop is the thread leaving the core for
its sleep (the machine: other processes, other guests, idle states), not the cycle's code. It also
prints how long the cycle runs before its call of the step (its reads, gates and checks). A "cause" line
replays the idle again four ways, blocks interleaved: as above, counting the sleeps after which the thread
woke on another CPU; pinned to its CPU; without the warm, an empty compiled call of the step's arguments and
then the step (what each code path pays by itself once the thread has left the core); and both back to back.

Usage: python bench/bench_control_step.py [--steps N] [--in-loop S [--no-warm] [--touch]]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import time
from typing import Any

import numpy as np

from companion.control import COMPENSATORS, Controller, State, make_controller
from companion.control.lamda import GAMMA_CONTINUOUS, GAMMA_DISCONTINUOUS
from companion.model import ModelParams
from companion.model.jit import HAVE_NUMBA, NUMBA_VERSION
from companion.trajectory import Lemniscate

if HAVE_NUMBA:
    import numba

    from companion.control import kernels as ck

    # not cached (cache=True would keep a copy of step_lsmc that an edit of the kernels does not refresh)
    @numba.njit
    def _empty_step(par, st, q, mu, xi_d, xi_d_dot, t, dt, out):
        """A compiled step with nothing inside: the cost of the call from Python (9 arguments)."""

    @numba.njit
    def _steps_in_numba(par, st, qs, mus, xds, xdds, ts, dt, out):
        """``step_lsmc`` on each row, from a numba loop: the kernel without any call from Python."""
        for i in range(qs.shape[0]):
            ck.step_lsmc(par, st, qs[i], mus[i], xds[i], xdds[i], ts[i], dt, out)

    @numba.njit(fastmath={"contract"})
    def _lsmc_exp_log(st, p, reps, y):
        """The LSMC step's exp and log alone (``st`` after a Dombi step: its z2 and m), ``reps`` times."""
        w = st[ck.S_WORK :]
        z2 = w[ck.W_Z2 : ck.W_Z2 + ck.N_MEM]
        m = w[ck.W_MEM : ck.W_MEM + ck.N_MEM]
        for _ in range(reps):
            for j in range(ck.N_MEM):
                y[j] = ck.exp_k(-0.5 * z2[j])
            for j in range(ck.N_MEM):
                y[ck.N_MEM + j] = ck.exp_k(p * (ck.log_k(1.0 - m[j]) + 0.5 * z2[j]))


BUDGET_S = 0.010  # one cycle at 100 Hz
NAIVE_TARGET = 0.01
NUMPY_TARGET = 0.10

# the tables as plain lists (the naive reference uses no numpy)
_CENTRES = [-1.0, -0.5, 0.0, 0.5, 1.0]
_SIGMA = 0.25
_G_CONT = [float(x) for x in GAMMA_CONTINUOUS]
_G_DISC = [[float(x) for x in row] for row in GAMMA_DISCONTINUOUS]


def _mad(o: float, rho: float) -> float:
    """eq. 28: Gaussian marginal adequacy degree."""
    return math.exp(-0.5 * ((o - rho) / _SIGMA) ** 2)


def _dombi_t(a: float, b: float, p: float) -> float:
    """Dombi T-norm as printed, 1 / (1 + (((1-a)/a)^p + ((1-b)/b)^p)^(1/p)); 0 if a or b is 0."""
    if a == 0.0 or b == 0.0:
        return 0.0
    return 1.0 / (1.0 + (((1.0 - a) / a) ** p + ((1.0 - b) / b) ** p) ** (1.0 / p))


def _gad(a: float, b: float, alpha: float, p: float) -> float:
    """eq. 30: alpha T(a, b) + (1 - alpha) S(a, b), S the dual of T."""
    return alpha * _dombi_t(a, b, p) + (1.0 - alpha) * (1.0 - _dombi_t(1.0 - a, 1.0 - b, p))


def naive_lamda(s, s_dot, k2, k_cL, k_c, k_d, alpha: float, p: float) -> list[float]:
    """The LAMDA part of the LSMC (eq. 28-33, 35, 37-38) over 7 channels, scalar Python.

    Returns ``u = k_c LSMC(s_dot) + k_d LSMC(s, s_dot)`` per channel [m/s, rad/s].
    """
    # eq. 33, each call: zeta = max(gamma) / crisp output of the extreme object (1, 1)
    ext = [_mad(1.0, r) for r in _CENTRES]
    zeta_c = max(_G_CONT) / sum(g * m for g, m in zip(_G_CONT, ext, strict=True))
    den = 0.0
    for i in range(5):
        for j in range(5):
            den += _G_DISC[i][j] * _gad(ext[i], ext[j], alpha, p)
    zeta_d = max(max(row) for row in _G_DISC) / den
    u = []
    for c in range(7):
        o_s = min(max(k2[c] * s[c], -1.0), 1.0)  # eq. 27 scaled into [-1, 1]
        o_sd = min(max(k_cL[c] * s_dot[c], -1.0), 1.0)
        m_s = [_mad(o_s, r) for r in _CENTRES]  # eq. 28
        m_sd = [_mad(o_sd, r) for r in _CENTRES]
        u_c = zeta_c * sum(g * m for g, m in zip(_G_CONT, m_sd, strict=True))  # eq. 32, Table 1
        acc = 0.0
        for i in range(5):
            for j in range(5):
                acc += _G_DISC[i][j] * _gad(m_s[i], m_sd[j], alpha, p)  # eq. 30-31, Table 2
        u_d = zeta_d * acc
        u.append(k_c[c] * min(max(u_c, -1.0), 1.0) + k_d[c] * min(max(u_d, -1.0), 1.0))
    return u


def inputs(n: int, seed: int = 0):
    """States scattered around the 5x lemniscate and its references."""
    rng = np.random.default_rng(seed)
    traj = Lemniscate(time_scale=5.0)
    refs = [traj.sample(0.01 * i) for i in range(n)]
    states = [
        State(
            np.concatenate([r.xi_d + rng.normal(0, 0.1, 3) - [0.38, 0, -0.52], rng.normal(0, 0.3, 4)]),
            rng.normal(0, 0.2, 7),
            0.01 * i,
        )
        for i, r in enumerate(refs)
    ]
    return states, refs


def _clock_each(fn, args_list) -> list[int]:
    clock = time.perf_counter_ns
    out = []
    for args in args_list:
        t0 = clock()
        fn(*args)
        out.append(clock() - t0)
    return out


def bench(n: int, rounds: int = 10) -> dict[str, np.ndarray]:
    """Median-ready samples [s]: ``<name>/numpy``, ``<name>/compiled`` and ``lsmc/naive``, interleaved in rounds."""
    p = ModelParams()
    states, refs = inputs(n)
    ctls: dict[str, Controller] = {}
    for name in COMPENSATORS:
        c = make_controller(name, p)
        ctls[f"{name}/numpy"] = Controller(c.kinematic, c.compensator, c.limits, compiled=False)
        ctls[f"{name}/compiled"] = Controller(c.kinematic, c.compensator, c.limits, compiled=HAVE_NUMBA)
    for ctl in ctls.values():  # warm-up (compiles the kernels)
        for s, r in zip(states[:200], refs[:200], strict=True):
            ctl.step(s, r, 0.01)
        ctl.reset()
    # the naive LAMDA on the surface values the LSMC sees along these inputs
    lsmc = ctls["lsmc/numpy"].compensator
    g = lsmc.gains
    gains = (list(lsmc.k2), list(lsmc.k_cL), list(lsmc.k_c), list(lsmc.k_d), float(g.alpha), float(g.p))
    naive_args = []
    ref_ctl = make_controller("lsmc", p)
    for s, r in zip(states, refs, strict=True):
        out = ref_ctl.step(s, r, 0.01)
        sv, sdv = out.diagnostics["s"], out.diagnostics["s_dot"]
        args = ([float(x) for x in sv], [float(x) for x in sdv], *gains)
        want = ref_ctl.compensator.k_c * out.diagnostics["u_c"] + ref_ctl.compensator.k_d * out.diagnostics["u_d"]
        got = np.array(naive_lamda(*args))
        if not np.allclose(got, want, rtol=1e-9, atol=1e-12):  # the reference computes what the LSMC computes
            raise AssertionError(f"naive LAMDA differs from the LSMC: {got} vs {want}")
        naive_args.append(args)
    fast = Controller(ctls["lsmc/compiled"].kinematic, lsmc, ctls["lsmc/compiled"].limits, compiled=HAVE_NUMBA)
    for s, r in zip(states[:200], refs[:200], strict=True):
        fast.run(s.q, s.mu, s.t, r, 0.01)
    fast.reset()
    floor = ("floor/numba", "floor/exp_log", "floor/empty_call", "floor/kernel")
    out_ns: dict[str, list[int]] = {k: [] for k in [*ctls, "lsmc/naive", "lsmc/run", "lsmc/output", *floor]}
    k_st = np.zeros(0)
    if HAVE_NUMBA:  # the floor's arrays: the kernel's own par, a state and an output of its own
        fk = fast._compiled
        assert fk is not None
        k_par, k_st, k_out = fk.par, np.zeros_like(fk.state), np.zeros_like(fk.buf)
        rows = [
            np.array(col)
            for col in zip(*[(s.q, s.mu, r.xi_d, r.xi_d_dot) for s, r in zip(states, refs, strict=True)], strict=True)
        ]
        ts = np.array([s.t for s in states])
        _steps_in_numba(k_par, k_st, *(a[:10] for a in rows), ts[:10], 0.01, k_out)
        y = np.zeros(2 * ck.N_MEM)
        _lsmc_exp_log(k_st, float(g.p), 1, y)
        _empty_step(k_par, k_st, states[0].q, states[0].mu, refs[0].xi_d, refs[0].xi_d_dot, 0.0, 0.01, k_out)
        k_st[:] = 0.0
    per_round = max(1, n // rounds)
    gc.disable()
    try:
        for k in range(rounds):
            chunk = range(k * per_round, (k + 1) * per_round)
            for key, ctl in ctls.items():
                out_ns[key] += _clock_each(ctl.step, [(states[i], refs[i], 0.01) for i in chunk])
            out_ns["lsmc/naive"] += _clock_each(naive_lamda, [naive_args[i] for i in chunk])
            clock = time.perf_counter_ns
            for i in chunk:  # the loop's fast path: run before the send, output after it
                s, r = states[i], refs[i]
                t0 = clock()
                fast.run(s.q, s.mu, s.t, r, 0.01)
                t1 = clock()
                fast.output()
                t2 = clock()
                out_ns["lsmc/run"].append(t1 - t0)
                out_ns["lsmc/output"].append(t2 - t1)
            if HAVE_NUMBA:
                sl = slice(chunk.start, chunk.stop)
                st0 = k_st.copy()
                best_k = best_e = 1 << 62  # each the best of 3 passes over the round's inputs (a mean each)
                for _ in range(3):
                    k_st[:] = st0
                    t0 = clock()
                    _steps_in_numba(k_par, k_st, *(a[sl] for a in rows), ts[sl], 0.01, k_out)
                    best_k = min(best_k, clock() - t0)
                    t0 = clock()
                    _lsmc_exp_log(k_st, float(g.p), len(chunk), y)
                    best_e = min(best_e, clock() - t0)
                out_ns["floor/numba"].append(best_k // len(chunk))
                out_ns["floor/exp_log"].append(best_e // len(chunk))
                k_st[:] = st0  # the same states again, called from Python
                for i in chunk:
                    s, r = states[i], refs[i]
                    t0 = clock()
                    _empty_step(k_par, k_st, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01, k_out)
                    t1 = clock()
                    ck.step_lsmc(k_par, k_st, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01, k_out)
                    t2 = clock()
                    out_ns["floor/empty_call"].append(t1 - t0)
                    out_ns["floor/kernel"].append(t2 - t1)
    finally:
        gc.enable()
    return {k: np.array(v) * 1e-9 for k, v in out_ns.items() if v}


def in_loop(seconds: float, warm_up: bool = True, touch: bool = False, warm_mode: str = "wake") -> dict[str, Any]:
    """``Controller.run`` timed inside the 100 Hz loop, then the same calls in a tight loop [s].

    The loop runs ``Controller.warm`` when its thread wakes, ``LoopOptions.spin_s`` (300 us)
    before the deadline; ``warm_up=False`` turns that into a no-op, for comparison. ``touch``: also
    ``Controller.warm`` right before each call, timed apart (``touch_p50``), to see whether a pre-send
    touch pays for itself (``touch_p50 + loop_p50`` against the call without it). ``warm_mode``:
    ``LoopOptions.warm`` (when in the spin the warm runs). Every other call in the loop is timed between
    two reads of the thread's CPU clock (``loop_cpu_p50``, ``loop_wall_cpu_p50``); the loop's figures
    (``loop_p50``, ``loop_p99``) come from the calls without them.
    """
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_loop import _run_once

    from companion.runtime.loop import SPIN_S, ControlLoop, LoopOptions

    calls: list[tuple[Controller, np.ndarray, np.ndarray, float, Any, float]] = []
    times: list[int] = []
    times_cpu: list[int] = []  # the calls timed with the CPU clock around them
    before: list[int] = []  # cycle start -> the call of the step [ns]
    cycle_t0 = [0]
    cpu: list[int] = []  # the control thread's CPU time inside each call: wall - cpu is time off the CPU
    again: list[int] = []  # the kernel called once more right after, on copies (code and par hot)
    run = Controller.run
    clock = time.perf_counter_ns
    cpu_clock = time.thread_time_ns

    touches: list[int] = []

    def timed(self, q, mu, t, ref, dt):
        if touch:
            t0 = clock()
            self.warm()
            touches.append(clock() - t0)
        if len(calls) % 2:  # every other call: as the loop makes it, no system call next to it
            t0 = clock()
            out = run(self, q, mu, t, ref, dt)
            t1 = clock()
            times.append(t1 - t0)
        else:  # the others between two reads of the thread's CPU clock (a system call each)
            c0 = cpu_clock()
            t0 = clock()
            out = run(self, q, mu, t, ref, dt)
            t1 = clock()
            cpu.append(cpu_clock() - c0)
            times_cpu.append(t1 - t0)
        before.append(t0 - cycle_t0[0])
        k = self._compiled
        if k is not None:
            st, buf = k.state.copy(), k.buf.copy()
            args = (q, mu, ref.xi_d, ref.xi_d_dot, t, dt)
            t2 = clock()
            k.fn(k.par, st, *args, buf)
            again.append(clock() - t2)
        calls.append((self, q.copy(), mu.copy(), t, ref, dt))
        return out

    cycle = ControlLoop._cycle

    def timed_cycle(self, *args):
        cycle_t0[0] = clock()
        return cycle(self, *args)

    Controller.run = timed  # type: ignore[method-assign]
    ControlLoop._cycle = timed_cycle  # type: ignore[method-assign]
    warm = Controller.warm
    if not warm_up:
        Controller.warm = lambda self: None  # type: ignore[method-assign]
    try:
        summary = _run_once(100.0, seconds, LoopOptions(warm=warm_mode))
    finally:
        Controller.run = run  # type: ignore[method-assign]
        Controller.warm = warm  # type: ignore[method-assign]
        ControlLoop._cycle = cycle  # type: ignore[method-assign]
    if not calls:
        raise RuntimeError(f"the loop never stepped the controller: {summary}")
    loop_ctl = calls[0][0]
    twin = Controller(loop_ctl.kinematic, loop_ctl.compensator, loop_ctl.limits)
    tight: list[int] = []
    tight_cpu: list[int] = []
    cold: list[int] = []  # tight, but 4 MB of other memory read between calls (evicts L1, L2 and most of L3)
    junk = np.ones(1 << 19)
    busy: list[int] = []
    gc.disable()
    try:
        for _ in range(3):
            twin.reset()
            for _, q, mu, t, ref, dt in calls:
                c0 = cpu_clock()
                t0 = clock()
                twin.run(q, mu, t, ref, dt)
                t1 = clock()
                tight_cpu.append(cpu_clock() - c0)
                tight.append(t1 - t0)
        twin.reset()
        for _, q, mu, t, ref, dt in calls:
            junk.sum()
            t0 = clock()
            twin.run(q, mu, t, ref, dt)
            cold.append(clock() - t0)
        # tight, but the readable numpy LSMC step between calls (~0.3 ms of other Python and numpy code, as the
        # cycle's reads and gates run between the loop's warm-up and its call: code caches and predictors cold)
        other = Controller(loop_ctl.kinematic, loop_ctl.compensator, loop_ctl.limits, compiled=False)
        twin.reset()
        for _, q, mu, t, ref, dt in calls:
            other.step(State(q, mu, t), ref, dt)
            t0 = clock()
            twin.run(q, mu, t, ref, dt)
            busy.append(clock() - t0)
        idle = _replay_idle(twin, calls[:IDLE_CALLS], int(SPIN_S * 1e9), warm_up, sleep=True)
        spun = _replay_idle(twin, calls[:IDLE_CALLS], int(SPIN_S * 1e9), warm_up, sleep=False)
        cause = _replay_cause(twin, calls[:CAUSE_CALLS], int(SPIN_S * 1e9))
    finally:
        gc.enable()
    a, b = np.array(times) * 1e-9, np.array(tight) * 1e-9
    return {
        "path": loop_ctl.path,
        "n": len(a),
        "loop_p50": float(np.median(a)),
        "loop_p99": float(np.percentile(a, 99)),
        "loop_wall_cpu_p50": float(np.median(times_cpu)) * 1e-9,
        "loop_cpu_p50": float(np.median(cpu)) * 1e-9,
        "loop_again_p50": float(np.median(again)) * 1e-9 if again else math.nan,
        "tight_p50": float(np.median(b)),
        "tight_p99": float(np.percentile(b, 99)),
        "tight_cpu_p50": float(np.median(tight_cpu)) * 1e-9,
        "cold_p50": float(np.median(cold)) * 1e-9,
        "busy_p50": float(np.median(busy)) * 1e-9,
        "idle_p50": float(np.median(idle)) * 1e-9,
        "idle_p99": float(np.percentile(idle, 99)) * 1e-9,
        "spun_p50": float(np.median(spun)) * 1e-9,
        "n_idle": len(idle),
        "before_p50": float(np.median(before)) * 1e-9,
        "touch_p50": float(np.median(touches)) * 1e-9 if touches else math.nan,
        "overruns": summary.get("overruns", -1),
        "cause": cause,
    }


IDLE_CALLS = 1000
"""Calls replayed with the loop's idle between them (10 ms each)."""


def _replay_idle(ctl: Controller, calls: list[tuple[Any, ...]], spin_ns: int, warm_up: bool, sleep: bool) -> list[int]:
    """``ctl.run`` on ``calls`` at 100 Hz, with the loop's idle between them and none of its work [ns].

    Each call waits for its 10 ms deadline as the loop does: ``time.sleep`` to ``spin_ns`` before it
    (or, ``sleep=False``, a spin through the whole period), ``Controller.warm`` there (``warm_up``),
    a spin to the deadline, the call.
    """
    clock = time.perf_counter_ns
    period = 10_000_000
    out: list[int] = []
    ctl.reset()
    deadline = clock() + period
    for _, q, mu, t, ref, dt in calls:
        if sleep:
            time.sleep(max(0, deadline - spin_ns - clock()) * 1e-9)
        else:
            while clock() < deadline - spin_ns:
                pass
        if warm_up:
            ctl.warm()
        while clock() < deadline:
            pass
        t0 = clock()
        ctl.run(q, mu, t, ref, dt)
        out.append(clock() - t0)
        deadline = max(deadline + period, clock() + spin_ns)
    return out


CAUSE_CALLS = 400
"""Calls replayed by `_replay_cause` per variant (blocks of ``CAUSE_BLOCK``, the variants interleaved)."""
CAUSE_BLOCK = 20


def _cpu_getter() -> Any:
    """``sched_getcpu`` of the C library (the CPU the calling thread is on), or None where there is none."""
    try:
        import ctypes

        return ctypes.CDLL(None).sched_getcpu
    except (OSError, AttributeError):
        return None


def _replay_cause(ctl: Controller, calls: list[tuple[Any, ...]], spin_ns: int) -> dict[str, float]:
    """What the call pays for after the loop's sleep: ``ctl.run`` on ``calls``, four ways, blocks interleaved [s].

    - ``idle``: as `_replay_idle` (sleep to ``spin_ns`` before a 10 ms deadline, ``Controller.warm``, spin,
      the call), counting the sleeps after which the thread woke on another CPU (``migrations``);
    - ``pinned``: the same with the thread bound to the CPU it is on (``os.sched_setaffinity``);
    - ``cold``: the sleep and the spin without the warm, and right before the step an empty compiled call
      of the step's 9 arguments (``cold_empty``, then ``cold_step``): what the crossing pays by itself once
      the thread has left the core, and what the kernel pays after it;
    - ``tight``: the same empty call and step back to back (``tight_empty``, ``tight_step``).
    """
    clock = time.perf_counter_ns
    period = 10_000_000
    getcpu = _cpu_getter()
    k = ctl._compiled
    empty = _empty_step if HAVE_NUMBA and k is not None else None
    can_pin = hasattr(os, "sched_setaffinity") and getcpu is not None
    out: dict[str, list[int]] = {
        n: [] for n in ("idle", "pinned", "cold_empty", "cold_step", "tight_empty", "tight_step")
    }
    moved = woke = 0
    modes = ["idle", "pinned", "cold", "tight"] if can_pin else ["idle", "cold", "tight"]
    ctl.reset()
    st_copy = np.zeros_like(k.state) if k is not None else None
    allowed = os.sched_getaffinity(0) if can_pin else set()
    for b in range(0, len(calls), CAUSE_BLOCK):
        block = calls[b : b + CAUSE_BLOCK]
        j = (b // CAUSE_BLOCK) % len(modes)
        for mode in modes[j:] + modes[:j]:
            if mode == "pinned":
                os.sched_setaffinity(0, {getcpu()})
            try:
                deadline = clock() + period
                for _, q, mu, t, ref, dt in block:
                    if mode != "tight":
                        c0 = getcpu() if getcpu is not None else 0
                        time.sleep(max(0, deadline - spin_ns - clock()) * 1e-9)
                        if getcpu is not None and mode == "idle":
                            woke += 1
                            moved += getcpu() != c0
                        if mode in ("idle", "pinned"):
                            ctl.warm()
                        while clock() < deadline:
                            pass
                    if mode in ("cold", "tight") and empty is not None and k is not None:
                        t0 = clock()
                        empty(k.par, st_copy, q, mu, ref.xi_d, ref.xi_d_dot, t, dt, k.buf)
                        out[f"{mode}_empty"].append(clock() - t0)
                    t0 = clock()
                    ctl.run(q, mu, t, ref, dt)
                    out[f"{mode}_step" if mode in ("cold", "tight") else mode].append(clock() - t0)
                    deadline = max(deadline + period, clock() + spin_ns)
            finally:
                if mode == "pinned":
                    os.sched_setaffinity(0, allowed)
    res = {n: float(np.median(v)) * 1e-9 if v else math.nan for n, v in out.items()}
    res["n"] = float(len(calls))
    res["migrations"] = float(moved) if getcpu is not None else math.nan
    res["sleeps"] = float(woke)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000, help="steps timed per compensator and path (default 5000)")
    ap.add_argument("--in-loop", type=float, default=0.0, metavar="S", help="also time the step in the loop for S s")
    ap.add_argument("--no-warm", action="store_true", help="with --in-loop: the loop's Controller.warm() a no-op")
    ap.add_argument(
        "--warm", default="wake", choices=("wake", "late", "spin", "off"), help="with --in-loop: LoopOptions.warm"
    )
    ap.add_argument("--touch", action="store_true", help="with --in-loop: also Controller.warm() right before each run")
    args = ap.parse_args()
    print(
        f"control step, {args.steps} steps each, {platform.python_implementation()} {platform.python_version()}, "
        f"numpy {np.__version__}, numba {NUMBA_VERSION or 'not installed'}, {platform.machine()}, "
        f"{platform.node()}"
    )
    results = bench(args.steps)
    med = {k: float(np.median(v)) for k, v in results.items()}
    p99 = {k: float(np.percentile(v, 99)) for k, v in results.items()}
    print(f"{'step':28s} {'median':>10s} {'p99':>10s} {'median/10ms':>12s}")
    labels = {"lsmc/naive": "lsmc/naive LAMDA eq. 28-33", "lsmc/run": "lsmc/run (loop, pre-send)"}
    labels["lsmc/output"] = "lsmc/output (loop, post-send)"
    for key in [*(f"{n}/{w}" for n in COMPENSATORS for w in ("numpy", "compiled")), *labels]:
        label = labels.get(key, key)
        print(f"{label:28s} {med[key] * 1e6:8.1f}us {p99[key] * 1e6:8.1f}us {med[key] / BUDGET_S:12.4f}")
    print("ratios (median of the compiled step / median of the other):")
    r = med["lsmc/compiled"] / med["lsmc/naive"]
    print(f"  lsmc compiled / naive scalar LAMDA  {r:7.4f}  target <= {NAIVE_TARGET:.2f}: {_verdict(r, NAIVE_TARGET)}")
    r = med["lsmc/run"] / med["lsmc/naive"]
    print(f"  lsmc run (fast) / naive LAMDA       {r:7.4f}  target <= {NAIVE_TARGET:.2f}: {_verdict(r, NAIVE_TARGET)}")
    r = (med["lsmc/run"] + med["lsmc/output"]) / med["lsmc/naive"]
    print(f"  lsmc run + output / naive LAMDA     {r:7.4f}")
    for name in COMPENSATORS:
        r = med[f"{name}/compiled"] / med[f"{name}/numpy"]
        print(f"  {name:17s} compiled / numpy  {r:7.4f}  target <= {NUMPY_TARGET:.2f}: {_verdict(r, NUMPY_TARGET)}")
    if "floor/numba" in med:
        naive = med["lsmc/naive"]
        print(f"what lsmc/run is made of (medians, us; / naive LAMDA; the 1 % target is {naive * 1e4:.2f} us here):")
        parts = [
            ("lsmc kernel alone (numba loop, best of 3)", med["floor/numba"]),
            ("  its exp and log alone (best of 3)", med["floor/exp_log"]),
            ("empty 9-argument compiled call", med["floor/empty_call"]),
            ("lsmc kernel called from Python", med["floor/kernel"]),
            ("lsmc/run (Controller.run)", med["lsmc/run"]),
        ]
        for label, v in parts:
            print(f"  {label:40s} {v * 1e6:7.2f} us  {v / naive:7.4f}")
        print(f"  load {_loadavg()}")
    if args.in_loop > 0:
        lp = in_loop(args.in_loop, not args.no_warm, args.touch, args.warm)
        ratio = lp["loop_p50"] / lp["tight_p50"]
        print(
            f"Controller.run ({lp['path']}, lsmc, warm {'off' if args.no_warm else args.warm}) in the 100 Hz loop, "
            f"{lp['n']} calls (every other call, those without the CPU clock): "
            f"p50 {lp['loop_p50'] * 1e6:.1f} us, "
            f"p99 {lp['loop_p99'] * 1e6:.1f} us; the same calls in a tight loop: p50 {lp['tight_p50'] * 1e6:.1f} us, "
            f"p99 {lp['tight_p99'] * 1e6:.1f} us"
        )
        print(f"  loop p50 / tight p50 {ratio:6.2f}  target <= 2: {_verdict(ratio, 2.0)}")
        if args.touch:
            print(
                f"  with a touch (Controller.warm) right before each call: touch p50 {lp['touch_p50'] * 1e6:.1f} us, "
                f"touch + call {(lp['touch_p50'] + lp['loop_p50']) * 1e6:.1f} us"
            )
        print(
            f"  why: thread CPU time in the call p50 {lp['loop_cpu_p50'] * 1e6:.1f} us in the loop (wall "
            f"{lp['loop_wall_cpu_p50'] * 1e6:.1f} us for those calls), "
            f"{lp['tight_cpu_p50'] * 1e6:.1f} us tight (wall - CPU = off the CPU: load, GIL); the kernel again right "
            f"after the loop's call {lp['loop_again_p50'] * 1e6:.1f} us; tight with 4 MB read between calls (cold "
            f"caches) {lp['cold_p50'] * 1e6:.1f} us, with the numpy step between calls (cold code) "
            f"{lp['busy_p50'] * 1e6:.1f} us; load {_loadavg()}"
        )
        idle_r, tight_p50 = lp["idle_p50"] / lp["tight_p50"], lp["tight_p50"]
        print(
            f"  machine: the same calls at 100 Hz with the loop's sleep, warm and spin between them and none of its "
            f"work ({lp['n_idle']} calls): p50 {lp['idle_p50'] * 1e6:.1f} us, p99 {lp['idle_p99'] * 1e6:.1f} us "
            f"= {idle_r:.2f}x tight; spun instead of slept (a whole core) p50 {lp['spun_p50'] * 1e6:.1f} us "
            f"= {lp['spun_p50'] / tight_p50:.2f}x; loop / idle replay {lp['loop_p50'] / lp['idle_p50']:.2f}; "
            f"the cycle runs {lp['before_p50'] * 1e6:.0f} us (p50) before its call of the step"
        )
        c = lp["cause"]
        us = {key: v * 1e6 for key, v in c.items() if key not in ("n", "migrations", "sleeps")}
        t_step = us["tight_step"]
        print(
            f"  cause ({c['n']:.0f} calls each way, blocks of {CAUSE_BLOCK} interleaved): the replay above "
            f"p50 {us['idle']:.1f} us = {us['idle'] / t_step:.2f}x the step back to back ({t_step:.1f} us); "
            f"the thread woke on another CPU after {c['migrations']:.0f} of {c['sleeps']:.0f} sleeps, and "
            f"pinned to its CPU the replay takes {us['pinned']:.1f} us = {us['pinned'] / t_step:.2f}x; "
            f"after the sleep without the warm, an empty compiled call of the step's 9 arguments takes "
            f"{us['cold_empty']:.1f} us ({us['tight_empty']:.1f} back to back) and the step after it "
            f"{us['cold_step']:.1f} us: every code path of the call (the crossing, then the kernel) pays again "
            f"once the thread has left the core, the warm-up takes most of it back, not all. This VM exposes no "
            f"hardware counters (perf: cycles not supported), so cache and TLB misses are not told apart here"
        )


def _loadavg() -> str:
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "unknown"


def _verdict(ratio: float, target: float) -> str:
    return "met" if ratio <= target else "NOT met"


if __name__ == "__main__":
    main()
