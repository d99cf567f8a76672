"""The compiled lockstep cycle (``hil.plant.cycle``) against the step-by-step loop it replaced (issue 14).

The oracle below is ``run_experiment``'s loop as it was before the fusion (``Plant.measure``,
``predict_q``, ``Mission.sample``, ``Controller.step``, ``forward_kinematics``, ``Plant.step`` one
call each); the fused loop must give the same bits, for every compensator, with and without the
latency prediction, across the sensors' noise-block refills (1024 samples: 10.24 s of attitude,
20.48 s of position).
"""

from dataclasses import replace

import numpy as np
import pytest

from companion.control import State, make_controller
from companion.control.estimate import predict_q
from companion.model import forward_kinematics
from companion.trajectory import Mission
from hil.lockstep import Experiment, initial_state, run_experiment
from hil.plant import Plant, nominal_params
from hil.plant.cycle import FusedCycle, predict_into, tip_position


def _oracle(exp: Experiment) -> dict[str, np.ndarray]:
    cfg = exp.plant_config()
    plant = Plant(cfg)
    nominal = nominal_params(cfg.true_params, exp.mismatch)
    ctl = make_controller(exp.compensator, nominal, preset=exp.preset, overrides=exp.overrides or None)
    mission = Mission(exp.trajectory(), approach=False, station_time=0.0)
    mission.start(0.0)
    dt = 1.0 / exp.rate_hz
    n = int(round(exp.duration() * exp.rate_hz))
    plant.reset(initial_state(exp, cfg.true_params), np.zeros(7), t0=0.0, seed=exp.seed)
    ctl.reset()
    rows: dict[str, list] = {}
    for k in range(n):
        t = k * dt
        m = plant.measure(t)
        q_now = predict_q(m.q, m.mu, t - m.t_position, t - m.t_attitude) if exp.predict else m.q
        ref = mission.sample(t)
        out = ctl.step(State(q_now, m.mu, m.t_position), ref, dt)
        q_true, _ = plant.true_state()
        xi_true = forward_kinematics(cfg.true_params, q_true)
        for key, v in (
            ("t", t),
            ("position_age_s", t - m.t_position),
            ("attitude_age_s", t - m.t_attitude),
            ("xi_d", ref.xi_d),
            ("xi", out.xi),
            ("xi_true", xi_true),
            ("xi_tilde", out.xi_tilde),
            ("xi_tilde_true", ref.xi_d - xi_true),
            ("q", m.q),
            ("mu", m.mu),
            ("mu_c", out.mu_c),
            ("mu_ref", out.mu_ref),
        ):
            rows.setdefault(key, []).append(np.copy(v))
        plant.step(out.mu_ref, t, dt)
    return {k: np.array(v) for k, v in rows.items()}


CASES = [
    Experiment(compensator="lsmc", time_scale=5.0, duration_s=21.0, seed=5),
    Experiment(compensator="kinematic", time_scale=5.0, duration_s=3.0, predict=False),
    Experiment(compensator="inverse_dynamics", time_scale=5.0, duration_s=3.0, wind_kmh=20.0),
    Experiment(compensator="smc", time_scale=10.0, duration_s=3.0, noise=False, rate_hz=200.0),
]


@pytest.mark.parametrize("exp", CASES, ids=lambda e: e.compensator)
def test_fused_loop_gives_the_step_by_step_bits(exp):
    expected = _oracle(exp)
    got = run_experiment(exp).arrays
    assert sorted(got) == sorted(expected)
    for key, v in expected.items():
        assert got[key].shape == v.shape, key
        assert np.array_equal(got[key], v), (key, float(np.max(np.abs(got[key] - v))))


def test_the_plant_ends_where_the_step_by_step_plant_does():
    exp = CASES[0]
    cfg = exp.plant_config()
    a, b = Plant(cfg), Plant(cfg)
    q0 = initial_state(exp, cfg.true_params)
    for p in (a, b):
        p.reset(q0, np.zeros(7), seed=1)
    n, dt = 1200, 0.01
    fused = FusedCycle(b, n, dt, predict=True)
    fused.first()
    for k in range(n):
        cmd = np.array([0.3, -0.2, 0.1, 0.2, np.sin(0.01 * k), 0.4, -0.5])
        m = a.measure(k * dt)
        assert np.array_equal(fused.q[k], m.q) and np.array_equal(fused.mu[k], m.mu)
        assert np.array_equal(fused.q_now[k], predict_q(m.q, m.mu, k * dt - m.t_position, k * dt - m.t_attitude))
        a.step(cmd, k * dt, dt)
        fused.finish(k, cmd, cmd, cmd[:3], cmd[:3])
        assert b.t == a.t
    assert np.array_equal(a.true_state()[0], b.true_state()[0]) and np.array_equal(a.wind.velocity, b.wind.velocity)
    assert np.array_equal(a.measure().q, b.measure().q)


def test_bad_command_raises_and_changes_nothing():
    plant = Plant()
    fused = FusedCycle(plant, 3, 0.01, predict=True)
    fused.first()
    x = plant.true_state()[0]
    for bad in (np.array([0.0, np.nan, 0, 0, 0, 0, 0]), np.zeros(6)):
        with pytest.raises(ValueError, match="finite"):
            fused.finish(0, bad, np.zeros(7), np.zeros(3), np.zeros(3))
    assert np.array_equal(plant.true_state()[0], x) and plant.t == 0.0


def test_kernels_equal_their_references_bit_for_bit():
    rng = np.random.default_rng(3)
    p = replace(Experiment().plant_config().true_params)
    out3, out7 = np.empty(3), np.empty(7)
    for _ in range(2000):
        q = rng.uniform(-4, 4, 7)
        mu = rng.uniform(-3, 3, 7)
        tip_position(q, p.l2, p.l3, p.r + p.l1, out3)
        assert np.array_equal(out3, forward_kinematics(p, q))
        ap, aa = rng.uniform(-0.01, 0.05, 2)
        predict_into(q, mu, ap, aa, out7)
        assert np.array_equal(out7, predict_q(q, mu, ap, aa))
