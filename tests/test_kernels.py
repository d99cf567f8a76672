"""The compiled control step (companion.control.kernels) against the readable numpy path it compiles.

- random states: 10,000 per compensator (and per LSMC variant), fed as one stream so the filters'
  and integrators' state is exercised too; every output and diagnostic within 1e-12 of the readable
  path's, relative to the largest magnitude of that signal in the cycle;
- a whole 60 s lockstep run per compensator: the states the readable closed loop saw are recorded
  and fed, cycle by cycle, to a compiled controller (not two closed loops, which part after one
  rounding difference);
- the model kernels (forward kinematics, Jacobian, M, C mu, G) on random states;
- no compilation after READY=1: the runtime with numba's cache cleared compiles before READY and
  never in its loop (numba's own "numba:compile" events);
- without numba the readable path runs and says so.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.control import COMPENSATORS, Controller, LSMCGains, State, gains_for, make_controller
from companion.control.compensators import LSMC
from companion.control.kinematic import KinematicController
from companion.control.types import ControlOutput, VelocityLimits
from companion.model import ModelParams, VelocityRefModel, forward_kinematics, jacobian
from companion.model import kernels as mk
from companion.model.jit import HAVE_NUMBA

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-12
N_RANDOM = 10_000

needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed: only the readable path exists")


class Ref:
    def __init__(self, xi_d: np.ndarray, xi_d_dot: np.ndarray) -> None:
        self.xi_d = xi_d
        self.xi_d_dot = xi_d_dot


def random_inputs(n: int, seed: int) -> list[tuple[State, Ref]]:
    """States inside the valid domain, as the loop sees them.

    Vehicle within a few metres, any yaw, joints within their travel (q1 any heading, q2 and q3
    within +-1.6 rad), velocities up to a few m/s and rad/s (some beyond the limits, so every
    saturation branch runs), references around the end effector; the sample time advances by
    10 ms with one in ten samples repeated (telemetry not refreshed: dt = 0, the filters hold).
    """
    rng = np.random.default_rng(seed)
    out = []
    t = 0.0
    for _ in range(n):
        q = np.concatenate(
            [
                rng.uniform(-5.0, 5.0, 2),
                rng.uniform(0.5, 10.0, 1),
                rng.uniform(-np.pi, np.pi, 2),
                rng.uniform(-1.6, 1.6, 2),
            ]
        )
        mu = rng.normal(0.0, 1.0, 7) * rng.choice([0.1, 1.0, 3.0])
        xi = forward_kinematics(ModelParams(), q)
        ref = Ref(xi + rng.normal(0.0, 0.3, 3) * rng.choice([0.1, 1.0, 5.0]), rng.normal(0.0, 0.5, 3))
        if rng.random() > 0.1:
            t += 0.01
        out.append((State(q, mu, t), ref))
    return out


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    """``max |a - b| / max |b|`` (0 when both are zero)."""
    scale = float(np.max(np.abs(b))) if np.size(b) else 0.0
    diff = float(np.max(np.abs(a - b))) if np.size(b) else 0.0
    return 0.0 if diff == 0.0 else diff / max(scale, 1e-300)


def compare(a: ControlOutput, b: ControlOutput) -> dict[str, float]:
    """Relative error of every signal of ``a`` (compiled) against ``b`` (readable)."""
    errs = {k: rel_err(getattr(a, k), getattr(b, k)) for k in ("mu_ref", "mu_c", "xi", "xi_tilde")}
    assert set(a.diagnostics) == set(b.diagnostics)
    for k, v in b.diagnostics.items():
        assert a.diagnostics[k].shape == v.shape, k
        errs[k] = rel_err(a.diagnostics[k], v)
    return errs


def pair(name: str, gains=None) -> tuple[Controller, Controller]:
    """(compiled, readable) controllers of the same construction."""
    p = ModelParams()

    def build(compiled: bool) -> Controller:
        c = make_controller(name, p, gains=gains)
        return Controller(c.kinematic, c.compensator, c.limits, compiled=compiled)

    a, b = build(True), build(False)
    assert (a.path, b.path) == ("compiled", "readable")
    return a, b


VARIANTS = {
    **{name: (name, None) for name in COMPENSATORS},
    "lsmc-paper": ("lsmc", gains_for("lsmc", "paper")),  # lambda_d != 0: the second derivative runs
    "lsmc-dombi-bare": ("lsmc", replace(gains_for("lsmc"), p=2.5, alpha=0.3, mode="bare")),
    "smc-paper": ("smc", gains_for("smc", "paper")),
}


@needs_numba
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_kernels_equal_the_readable_path_on_random_states(variant):
    name, gains = VARIANTS[variant]
    a, b = pair(name, gains)
    worst: dict[str, float] = {}
    saturated = 0
    for k, (state, ref) in enumerate(random_inputs(N_RANDOM, seed=list(VARIANTS).index(variant))):
        oa, ob = a.step(state, ref, 0.01), b.step(state, ref, 0.01)
        for key, e in compare(oa, ob).items():
            worst[key] = max(worst.get(key, 0.0), e)
        saturated += bool(np.any(np.abs(ob.mu_ref[2:]) == b.limits.as_array()[2:]))
        if k == N_RANDOM // 2:  # a reset in the middle: both forget the same way
            a.reset()
            b.reset()
    print(f"\n{variant}: worst relative error", {k: f"{v:.1e}" for k, v in worst.items()})
    assert saturated > 100  # the saturation branches ran
    assert max(worst.values()) <= RTOL, worst


@pytest.mark.parametrize("compiled", [True, False] if HAVE_NUMBA else [False])
@pytest.mark.parametrize("name", list(COMPENSATORS))
def test_the_loops_fast_path_gives_what_step_gives(name, compiled):
    # Controller.run (the loop's path: the kernel into one reused buffer) and output() (built after the
    # send) against Controller.step of a twin, bit for bit, cycle after cycle, across a reset
    p = ModelParams()
    c = make_controller(name, p)
    fast = Controller(c.kinematic, c.compensator, c.limits, compiled=compiled)
    c2 = make_controller(name, p)
    ref_ctl = Controller(c2.kinematic, c2.compensator, c2.limits, compiled=compiled)
    kept: list[tuple[ControlOutput, ControlOutput]] = []
    for k, (state, ref) in enumerate(random_inputs(600, seed=21)):
        if k % 2:  # read-only references, as a mission's table gives them
            ref = Ref(ref.xi_d.copy(), ref.xi_d_dot.copy())
            ref.xi_d.flags.writeable = ref.xi_d_dot.flags.writeable = False
        mu_ref = fast.run(state.q, state.mu, state.t, ref, 0.01)
        sent = mu_ref.copy()
        out, want = fast.output(), ref_ctl.step(state, ref, 0.01)
        assert np.array_equal(sent, want.mu_ref) and np.array_equal(out.mu_ref, want.mu_ref), k
        assert max(compare(out, want).values()) == 0.0, k
        if k % 50 == 0:
            kept.append(
                (
                    out,
                    ControlOutput(
                        out.mu_ref.copy(),
                        out.mu_c.copy(),
                        out.xi.copy(),
                        out.xi_tilde.copy(),
                        {key: v.copy() for key, v in out.diagnostics.items()},
                    ),
                )
            )
        if k == 300:
            fast.reset()
            ref_ctl.reset()
    for out, copy in kept:  # each cycle's output has its own arrays: later cycles did not change them
        assert max(compare(out, copy).values()) == 0.0


@needs_numba
@pytest.mark.parametrize("variant", ["kinematic", "inverse_dynamics", "smc", "lsmc", "lsmc-paper", "lsmc-dombi-bare"])
def test_a_step_reads_none_of_the_last_steps_temporaries(variant):
    # the temporaries (and the padding of the LSMC's flat loops) live at the end of st, kept between cycles:
    # a step must write each before reading it. With them set to NaN before every step, bit for bit the same
    from companion.control import kernels as ck

    name, gains = VARIANTS[variant]
    a, _ = pair(name, gains)
    b, _ = pair(name, gains)
    assert a._compiled is not None and b._compiled is not None
    for k, (state, ref) in enumerate(random_inputs(300, seed=13)):
        b._compiled.state[ck.S_WORK :] = np.nan
        oa, ob = a.step(state, ref, 0.01), b.step(state, ref, 0.01)
        assert max(compare(ob, oa).values()) == 0.0, k
        assert np.all(np.isfinite(oa.mu_ref)), k
    assert np.isnan(a._compiled.state[ck.S_WORK :]).sum() == 0


@needs_numba
def test_warm_leaves_the_fast_path_state_alone_but_spends_its_output():
    a, b = make_controller("lsmc"), make_controller("lsmc")
    for k, (state, ref) in enumerate(random_inputs(100, seed=5)):
        mu_ref = a.run(state.q, state.mu, state.t, ref, 0.01).copy()
        assert np.array_equal(mu_ref, b.step(state, ref, 0.01).mu_ref), k
        a.output()
        a.warm()
        with pytest.raises(RuntimeError):
            a.output()  # the buffer now holds the warm-up's numbers, not this cycle's


@needs_numba
def test_the_check_can_fail_a_wrong_parameter_is_seen():
    # the comparison above is not vacuous: one gain off by 1e-9 relative is caught
    from companion.control import kernels as ck

    a, b = pair("lsmc")
    a._compiled.par[ck.P_L_KD] *= 1.0 + 1e-9  # k_d of the first channel
    errs = [max(compare(a.step(s, r, 0.01), b.step(s, r, 0.01)).values()) for s, r in random_inputs(200, seed=3)]
    assert max(errs) > RTOL


def test_model_kernels_equal_the_readable_model_on_random_states():
    p = ModelParams(m0=2.9, armature=(0.012, 0.009, 0.004))
    model = VelocityRefModel.from_params(p)
    rng = np.random.default_rng(7)
    pi = model.pi * rng.uniform(0.5, 1.5, model.pi.shape)  # an identified table: rows differ
    model = VelocityRefModel(pi, p.g)
    geom = mk.geometry(p.l1, p.l2, p.l3, p.r)
    xi, J, M, c, G = np.empty(3), np.empty((3, 7)), np.empty((7, 7)), np.empty(7), np.empty(7)
    worst = 0.0
    for _ in range(N_RANDOM if HAVE_NUMBA else 500):
        q = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-np.pi, np.pi, 4)])
        mu = rng.normal(0.0, 2.0, 7)
        mk.forward_kinematics_k(geom, q, xi)
        mk.jacobian_k(geom, q, J)
        mk.terms_k(model.pi, model.g, q, mu, M, c, G)
        t = model.terms(q, mu)
        worst = max(
            worst,
            rel_err(xi, forward_kinematics(p, q)),
            rel_err(J, jacobian(p, q)),
            rel_err(M, t.M),
            rel_err(c, t.c),
            rel_err(G, t.G),
        )
    assert worst <= RTOL, worst


@needs_numba
@pytest.mark.parametrize("name", ["lsmc", "smc", "inverse_dynamics"])
def test_kernels_follow_a_whole_60_s_lockstep_run_cycle_by_cycle(name, monkeypatch):
    from hil.lockstep import Experiment, run_experiment

    seen: list[tuple[Controller, State, Ref, float, ControlOutput]] = []
    readable_step = Controller.step

    def record(self, state, ref, dt):
        out = readable_step(self, state, ref, dt)
        st = State(np.array(state.q, dtype=float), np.array(state.mu, dtype=float), float(state.t))
        seen.append((self, st, Ref(np.array(ref.xi_d, dtype=float), np.array(ref.xi_d_dot, dtype=float)), dt, out))
        return out

    # the closed loop runs the readable path (its Controllers are built without the kernels)
    monkeypatch.setattr("companion.control.controller.HAVE_NUMBA", False)
    monkeypatch.setattr(Controller, "step", record)
    run_experiment(Experiment(compensator=name, time_scale=5.0, duration_s=60.0, seed=1))
    monkeypatch.undo()
    assert len(seen) == 6000 and all(c.path == "readable" for c, *_ in seen)
    loop = seen[0][0]
    twin = Controller(loop.kinematic, loop.compensator, loop.limits, compiled=True)
    assert twin.path == "compiled"
    worst: dict[str, float] = {}
    for _, state, ref, dt, out in seen:
        for key, e in compare(twin.step(state, ref, dt), out).items():
            worst[key] = max(worst.get(key, 0.0), e)
    print(f"\n{name}, 60 s lockstep: worst relative error", {k: f"{v:.1e}" for k, v in worst.items()})
    assert max(worst.values()) <= RTOL, worst


_READY_PROBE = r"""
import json, sys, threading, time
sys.path.insert(0, {tests!r})
from numba.core import event as ev

compiles = []


class Listener(ev.Listener):
    def on_start(self, event):
        f = event.data["dispatcher"].py_func
        compiles.append((time.monotonic(), f.__module__ + "." + f.__name__))

    def on_end(self, event):
        pass


ev.register("numba:compile", Listener())
from pathlib import Path
from companion.notify import Notifier
from companion.control.controller import Controller
from test_runtime_loop import Run, make_cfg
from hil.links import SimWorld

ready = []
notifier_ready = Notifier.ready
def on_ready(self, status=None):
    ready.append(time.monotonic())
    return notifier_ready(self, status)
Notifier.ready = on_ready
steps = []
controller_run = Controller.run  # the loop's call of the step
def on_run(self, q, mu, t, ref, dt):
    steps.append((time.monotonic(), self.path))
    return controller_run(self, q, mu, t, ref, dt)
Controller.run = on_run

cfg = make_cfg(Path({tmp!r}))
world = SimWorld(cfg, start_in_air=True, joints0=(0.0, 0.3, -0.3))
run = Run(cfg, world)
run.wait(lambda s: s.state == "ready", 600, "ready")
time.sleep(0.1)
assert world.flight.pilot_set_mode("offboard")
run.wait(lambda s: s.state == "tracking", 10, "tracking")
time.sleep(2.0)
code = run.stop()
ours = [(t, f) for t, f in compiles if f.startswith("companion.")]
print(json.dumps({{"code": code, "ready": ready, "compiles": ours, "steps": steps}}))
"""


@needs_numba
@pytest.mark.slow
def test_no_compilation_after_ready(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), PYTHONPATH=str(ROOT))
    p = subprocess.run(
        [sys.executable, "-c", _READY_PROBE.format(tests=str(ROOT / "tests"), tmp=str(tmp_path))],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.splitlines()[-1])
    assert res["code"] == 0 and len(res["ready"]) == 1
    t_ready = res["ready"][0]
    compiled = [f for _, f in res["compiles"]]
    # the cache was empty: the configured compensator's step was compiled, before READY=1 ...
    assert "companion.control.kernels.step_lsmc" in compiled, compiled
    assert all(t < t_ready for t, _ in res["compiles"]), [(t - t_ready, f) for t, f in res["compiles"]]
    # ... and the loop then ran the compiled step for seconds without compiling anything
    after = [path for t, path in res["steps"] if t > t_ready]
    assert len(after) >= 100 and set(after) == {"compiled"}, (len(after), set(after))
    print(f"\n{len(compiled)} kernels compiled before READY=1, none after; {len(after)} compiled steps after it")


_NO_NUMBA = r"""
import contextlib, io, json, logging, sys
sys.modules["numba"] = None
logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
import numpy as np
from companion.control import State, make_controller
from companion.cli import main
ctl = make_controller("lsmc")
class Ref:
    xi_d = np.array([0.5, 0.0, -0.5]); xi_d_dot = np.zeros(3)
out = ctl.step(State(np.zeros(7), np.zeros(7)), Ref(), 0.01)
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    code = main(["precompile"])
print(json.dumps({"path": ctl.path, "finite": bool(np.all(np.isfinite(out.mu_ref))), "code": code,
                  "precompile": buf.getvalue()}))
"""


def test_without_numba_the_readable_path_runs_and_says_so(tmp_path):
    p = subprocess.run(
        [sys.executable, "-c", _NO_NUMBA],
        cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.splitlines()
    res = json.loads(lines[-1])
    assert "control step: readable path: numba not installed" in lines
    assert res["path"] == "readable" and res["finite"] and res["code"] == 0
    assert "readable path: numba not installed" in res["precompile"] and "0 kernels" in res["precompile"]


def test_a_compensator_without_a_kernel_takes_the_readable_path():
    class Fake:
        name = "fake"

        def reset(self) -> None:
            pass

        def step(self, state, mu_c, dt):
            return mu_c.copy(), {}

    p = ModelParams()
    ctl = Controller(KinematicController(p, gains_for("kinematic")), Fake(), VelocityLimits())
    assert ctl.path == "readable"
    out = ctl.step(State(np.zeros(7), np.zeros(7)), Ref(np.array([0.5, 0.0, -0.5]), np.zeros(3)), 0.01)
    assert np.all(np.isfinite(out.mu_ref))


def test_compiled_outputs_of_successive_cycles_are_independent_arrays():
    # a ControlOutput holds views of the kernel's output; the next cycle must not overwrite it
    ctl = make_controller("lsmc", gains=LSMCGains())
    assert isinstance(ctl.compensator, LSMC)
    s = State(np.zeros(7), np.zeros(7), 0.0)
    first = ctl.step(s, Ref(np.array([0.5, 0.0, -0.5]), np.zeros(3)), 0.01)
    kept = first.mu_ref.copy(), first.diagnostics["gad"].copy()
    ctl.step(State(np.ones(7), np.ones(7), 0.01), Ref(np.array([1.5, 1.0, 0.5]), np.ones(3)), 0.01)
    assert np.array_equal(first.mu_ref, kept[0]) and np.array_equal(first.diagnostics["gad"], kept[1])


@needs_numba
def test_warm_changes_nothing():
    # Controller.warm (run by the loop in its spin) re-runs the kernel on a copy of the state
    a, b = pair("lsmc")
    c = make_controller("lsmc")
    c.warm()  # before any step: nothing to do
    for k, (s, r) in enumerate(random_inputs(300, seed=11)):
        oc = c.step(s, r, 0.01)
        oa = a.step(s, r, 0.01)
        if k % 3 == 0:
            c.warm()
            c.warm()
        assert np.array_equal(oc.mu_ref, oa.mu_ref) and np.array_equal(oc.diagnostics["s"], oa.diagnostics["s"])
    b.warm()  # the readable path: a no-op


_FROZEN = r"""
import json
import math
import numpy as np
from companion.control import State, make_controller
from companion.control.kernels import step_lsmc
from companion.control.precompile import warm_up
warm_up(["lsmc"], freeze=True)
n = len(step_lsmc.signatures)
ctl, ref_ctl = make_controller("lsmc"), make_controller("lsmc")
class Ref:
    xi_d = np.array([0.5, 0.0, -0.5]); xi_d_dot = np.zeros(3)
q = np.linspace(0.1, 0.7, 7); q.flags.writeable = False            # read-only: another numba type
mu = np.arange(7)                                                   # int64
a = ctl.step(State(q, mu, 1), Ref(), 0.01)                          # int t
b = ref_ctl.step(State(q.copy(), mu.astype(float), 1.0), Ref(), 0.01)
try:
    ctl.step(State(np.zeros(3), np.zeros(7)), Ref(), 0.01)
    short = "accepted"
except ValueError as err:
    short = str(err)
print(json.dumps({"before": n, "after": len(step_lsmc.signatures), "equal": bool(np.array_equal(a.mu_ref, b.mu_ref)),
                  "short": short}))
"""


@needs_numba
def test_a_frozen_kernel_copies_odd_inputs_instead_of_compiling(tmp_path):
    p = subprocess.run(
        [sys.executable, "-c", _FROZEN],
        cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.splitlines()[-1])
    # one signature per reference type the loop passes (writable, and a mission table's read-only rows)
    assert res["before"] == res["after"] == 2 and res["equal"], res
    assert "must have 7 entries" in res["short"], res


@pytest.mark.parametrize("compiled", [True, False] if HAVE_NUMBA else [False])
def test_the_kernels_exp_and_log_are_libms_to_one_ulp(compiled):
    """``exp_k``/``log_k`` (the vectorisable fdlibm exp and log of the LSMC's Dombi roots) against ``math``."""
    from companion.control.kernels import exp_k, log_k

    ex = exp_k if compiled else getattr(exp_k, "py_func", exp_k)
    lg = log_k if compiled else getattr(log_k, "py_func", log_k)
    rng = np.random.default_rng(7)
    n = 5_000 if compiled else 500
    xs = np.concatenate([10.0 ** rng.uniform(-320, 308, n), rng.uniform(0.0, 3.0, n)])
    for x in xs:
        want = math.log(x)
        assert abs(lg(float(x)) - want) <= np.spacing(abs(want)), x
    assert lg(0.0) == -math.inf and lg(math.inf) == math.inf
    assert math.isnan(lg(-1.0)) and math.isnan(lg(math.nan))
    ys = np.concatenate([rng.uniform(-745.0, 709.7, n), rng.uniform(-1.0, 1.0, n)])
    for y in ys:
        want = math.exp(y)
        assert abs(ex(float(y)) - want) <= np.spacing(want), y  # subnormal results too
    assert ex(-math.inf) == 0.0 and ex(-1000.0) == 0.0 and ex(math.inf) == math.inf and ex(710.0) == math.inf
    assert math.isnan(ex(math.nan))


DOMBI_PS = (1.0000001, 1.0001, 1.01, 1.402, 2.0, 2.5, 5.0, 10.0, 33.0, 100.0, 1000.0)
"""Dombi sensitivities the roots' polynomial is checked at: the config allows 1 <= p <= 100 (1 is Hamacher)."""
H_ULP = 2.5
"""Bound of the roots' polynomial against the exact ``(1 + r_lo / r_hi)^(1/p)``, in spacings of the result."""


@pytest.mark.parametrize("compiled", [True, False] if HAVE_NUMBA else [False])
def test_the_dombi_roots_polynomial_is_the_power_to_2_5_ulp(compiled):
    """``dombi_h_k`` with ``dombi_root_poly(p)`` over w = r_lo / r_hi in [0, 1], against the exact value.

    The exact value, of the exact ratio of the two floats, is computed in 40-digit decimal arithmetic
    (``math.pow(1 + r_lo / r_hi, 1 / p)`` rounds twice on the way: up to 3 spacings off at p ~ 1).
    """
    from decimal import Decimal, localcontext

    from companion.control.kernels import dombi_h_k, dombi_root_poly

    h_k = dombi_h_k if compiled else getattr(dombi_h_k, "py_func", dombi_h_k)
    n = 2_001 if compiled else 201
    w = np.concatenate([np.linspace(0.0, 1.0, n), 10.0 ** np.linspace(-300.0, 0.0, n // 5), [5e-324, 1.0 - 2**-53]])
    worst = 0.0
    with localcontext() as ctx:
        ctx.prec = 40
        for p in DOMBI_PS:
            h = tuple(float(c) for c in dombi_root_poly(p))
            e = 1 / Decimal(p)
            for r_hi in (1.0, 3.7e-200, 2.9e250):  # the same ratios at other magnitudes of r
                for x in w:
                    r_lo = float(x * r_hi)
                    want = ((1 + Decimal(r_lo) / Decimal(r_hi)).ln() * e).exp()
                    err = float(abs(Decimal(h_k(r_lo, r_hi, h)) - want)) / np.spacing(float(want))
                    worst = max(worst, err)
                    assert err <= H_ULP, (p, r_lo, r_hi, err)
            if not compiled:  # (Python raises at 0 / 0 where the kernel gives nan)
                continue
            # the edges: both r 0 (memberships 1), both infinite, r_lo 0 or r_hi infinite: w = 0
            assert h_k(0.0, 0.0, h) == h_k(math.inf, math.inf, h) == h_k(0.0, math.inf, h) == h_k(0.0, 1.0, h)
            assert abs(h_k(0.0, 1.0, h) - 1.0) <= H_ULP * np.spacing(1.0)
    print(f"\nworst {worst:.2f} spacings")
    # the bound can fail: a polynomial of degree 10 is ~1e-10 off
    h10 = tuple(float(c) for c in dombi_root_poly(1.402, deg=10)) + (0.0,) * 6
    assert max(abs(h_k(x, 1.0, h10) - math.pow(1.0 + x, 1 / 1.402)) for x in w[:: n // 100]) > 1e-12


# s and s_dot at the edges: 0, the class centres and half-way between, +-1 and just inside, the tiniest
# magnitudes, beyond the clip (and infinite: clipped to +-1)
_EDGES = [0.0, 0.25, 0.5, 0.75, 1.0, 1.0 - 2**-53, 0.5 + 1e-9, 1e-8, 1e-300, 5e-324, 1.0 + 1e-15, 2.0, 1e300, math.inf]
EDGES = np.array([-x for x in _EDGES if x] + _EDGES)


@needs_numba
@pytest.mark.parametrize("p", [1.0, 1.402, 2.5, 10.0])
@pytest.mark.parametrize("alpha", [0.8, 0.3])
def test_the_lamda_kernel_equals_the_readable_lamda_at_the_edges(p, alpha):
    """``kernels.lamda_k`` (memberships, GADs with the roots' polynomial, both tables) against ``LSMC.step``'s
    LAMDA (``lamda.mad``, ``LamdaContinuous``, ``LamdaDiscontinuous``) on every pair of edge values."""
    from companion.control import kernels as ck
    from companion.control.lamda import mad

    comp = LSMC(LSMCGains(p=p, alpha=alpha))  # k2 = k_cL = 1: s and s_dot are the LAMDA's objects
    par = np.zeros(comp.kernel_size)
    comp.fill_kernel_par(par)
    work = np.full(ck.WORK_SIZE, np.nan)
    pairs = np.array([(a, b) for a in EDGES for b in EDGES])
    pairs = np.concatenate([pairs, np.zeros((-len(pairs) % 7, 2))])
    worst = 0.0
    for rows in pairs.reshape(-1, 7, 2):
        s, s_dot = rows[:, 0].copy(), rows[:, 1].copy()
        u_c, u_d, gads = np.zeros(7), np.zeros(7), np.zeros(175)
        ck.lamda_k(par, s, s_dot, work, u_c, u_d, gads)
        o = np.clip(np.stack((comp.k2 * s, comp.k_cL * s_dot)), -1.0, 1.0)
        m = mad(o)
        want_gads = comp.disc.gads_from_mad(m[0], m[1])
        want_uc = np.clip(comp.cont(o[1], m[1]), -1.0, 1.0)
        want_ud = np.clip(comp.disc(o[0], o[1], want_gads), -1.0, 1.0)
        for got, want in ((u_c, want_uc), (u_d, want_ud), (gads.reshape(7, 25), want_gads)):
            assert np.all(np.isfinite(got))
            err = rel_err(got, want)
            worst = max(worst, err)
            assert err <= RTOL, (s, s_dot, got, want)
        # each GAD on its own, not only against the largest of its array
        assert np.all(np.abs(gads.reshape(7, 25) - want_gads) <= RTOL * np.maximum(np.abs(want_gads), 1e-3))
    print(f"\np={p} alpha={alpha}: worst relative error {worst:.1e} over {len(pairs)} pairs")
