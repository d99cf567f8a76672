"""Wind (Dryden, MIL-F-8785C) and sensors of the simulated plant: statistics, timing,
quantisation, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.plant import Plant, PlantConfig
from hil.sensors import TICK, VELOCITY_UNIT, SensorConfig, StreamConfig
from hil.wind import KNOT, DrydenGusts, Wind, WindConfig

# ----------------------------------------------------------------- wind


def test_mil_f_8785c_light_turbulence_numbers() -> None:
    s = WindConfig(turbulence="light").dryden_scales()  # 2 m, clamped to 10 ft (light: pinned, not the default)
    assert s["h"] == pytest.approx(3.048)
    assert s["sigma_w"] == pytest.approx(0.1 * 15 * KNOT)
    k = 0.177 + 0.000823 * 10.0
    assert s["sigma_u"] == pytest.approx(s["sigma_w"] / k**0.4)
    assert s["L_u"] == pytest.approx(10.0 / k**1.2 * 0.3048)
    assert s["L_w"] == pytest.approx(3.048)
    assert s["V"] == pytest.approx(8.3 / 3.6)
    print(
        f"\nDryden light, h=10 ft: sigma u,v,w = {s['sigma_u']:.3f}, {s['sigma_v']:.3f}, {s['sigma_w']:.3f} m/s; "
        f"L_u = {s['L_u']:.1f} m, L_w = {s['L_w']:.2f} m"
    )


def test_mean_wind_direction() -> None:
    v = 8.3 / 3.6
    np.testing.assert_allclose(WindConfig().mean_enu(), [v, 0, 0], atol=1e-12)  # from the west
    np.testing.assert_allclose(WindConfig(from_heading_deg=0.0).mean_enu(), [0, -v, 0], atol=1e-12)
    np.testing.assert_allclose(WindConfig(from_heading_deg=90.0).mean_enu(), [-v, 0, 0], atol=1e-12)


def test_gust_statistics_match_the_standard() -> None:
    """Long run: std of u, v, w near the standard's sigmas, lag correlation as the Dryden form.

    Tolerances from the run length D and the correlation time T = L / V: the
    relative standard error of a sample std is about 0.5 sqrt(2 T / D) (u: T =
    10 s, D = 1e5 s -> 0.7 %); we allow 4 % (about 5 standard errors).
    """
    cfg = WindConfig()
    g = DrydenGusts(cfg, np.random.default_rng(1))
    dt, D = 0.1, 1.0e5
    u, _ = g.simulate(int(D / dt), dt)
    s = cfg.dryden_scales()
    std = u.std(axis=0)
    np.testing.assert_allclose(std, [s["sigma_u"], s["sigma_v"], s["sigma_w"]], rtol=0.04)
    print(
        f"\ngust std u,v,w over {D:.0f} s: {np.round(std, 3)} m/s (standard: "
        f"{s['sigma_u']:.3f}, {s['sigma_v']:.3f}, {s['sigma_w']:.3f})"
    )
    # first-order u: correlation exp(-V tau / L)
    lag = 10  # 1 s
    rho = np.corrcoef(u[:-lag, 0], u[lag:, 0])[0, 1]
    assert rho == pytest.approx(math.exp(-s["V"] * lag * dt / s["L_u"]), abs=0.02)


def test_mean_of_the_wind_is_the_configured_mean() -> None:
    """Mean of mean + gusts over a long run equals the mean within 5 standard errors.

    Standard error of a time average over D: sqrt(pi Phi(0) / D) with Phi the one-sided
    spectrum: Phi_u(0) = sigma_u^2 2 L_u / (pi V), Phi_v(0) = sigma_v^2 L_v / (pi V), same
    for w with L_w.
    """
    cfg = WindConfig()
    w = Wind(cfg, np.random.default_rng(2), block=4096)
    dt, n = 0.1, 400_000
    vel = np.array([w.step(dt) for _ in range(n)])
    D = n * dt
    s = cfg.dryden_scales()
    se = np.sqrt(
        np.array([2 * s["sigma_u"] ** 2 * s["L_u"], s["sigma_v"] ** 2 * s["L_v"], s["sigma_w"] ** 2 * s["L_w"]])
        / s["V"]
        / D
    )
    err = vel.mean(axis=0) - cfg.mean_enu()  # from the west: x along u, y along v
    assert np.all(np.abs(err) < 5 * se), (err, se)


def test_wind_stepping_equals_block_generation_and_dt_change() -> None:
    a = Wind(WindConfig(), np.random.default_rng(3), block=7)
    b = Wind(WindConfig(), np.random.default_rng(3), block=1000)
    va = np.array([a.step(0.01).copy() for _ in range(50)])
    vb = np.array([b.step(0.01).copy() for _ in range(50)])
    np.testing.assert_allclose(va, vb, atol=1e-12)
    # a change of dt continues from the current gust state
    c = Wind(WindConfig(), np.random.default_rng(4), block=64)
    for _ in range(10):
        c.step(0.01)
    before = c.gusts.state if c._k == 0 else c._states[c._k - 1]
    v = c.step(0.02)
    Ad, Ld = c.gusts._Ad, c.gusts._Ld
    # the new step starts from `before`: its gust lies within a few noise sigmas of Ad @ before
    pred = c.mean + c._R @ (c.gusts._C @ (Ad @ before))
    assert np.all(np.abs(v - pred) < 6 * np.sqrt(np.diag(c.gusts._C @ Ld @ Ld.T @ c.gusts._C.T)) + 1e-12)


def test_calm_wind_is_zero() -> None:
    w = Wind(WindConfig.calm(), np.random.default_rng(0))
    assert np.all(w.velocity == 0.0) and np.all(w.step(0.01) == 0.0)


# ----------------------------------------------------------------- sensors


def _run(seed: int, n: int = 150, every: int = 1, cfg: PlantConfig | None = None):
    cfg = cfg if cfg is not None else PlantConfig(seed=seed)
    plant = Plant(cfg)
    plant.reset(np.zeros(7), np.zeros(7), seed=seed)
    meas, true = {}, []
    for k in range(n):
        t = 0.01 * k
        plant.step(np.array([0.5, 0.2, 0.1, 0.3, 0.4, -0.2, 0.3]), t, 0.01)
        if (k + 1) % every == 0:
            meas[k + 1] = plant.measure()
        true.append(np.concatenate(plant.true_state()))
    return meas, np.array(true)


def test_same_seed_same_run_different_seed_different_run() -> None:
    m1, t1 = _run(7)
    m2, t2 = _run(7)
    m3, t3 = _run(8)
    np.testing.assert_array_equal(t1, t2)
    for k in m1:
        np.testing.assert_array_equal(m1[k].q, m2[k].q)
        np.testing.assert_array_equal(m1[k].mu, m2[k].mu)
        assert m1[k].t_q.tolist() == m2[k].t_q.tolist()
    assert not np.array_equal(t1, t3)  # different gusts
    assert not np.array_equal(m1[150].q[:4], m3[150].q[:4])  # different noise


def test_noise_does_not_depend_on_how_often_the_sensors_are_read() -> None:
    every1, _ = _run(5, n=120, every=1)
    every6, _ = _run(5, n=120, every=6)
    for k, m in every6.items():
        np.testing.assert_array_equal(m.q, every1[k].q)
        np.testing.assert_array_equal(m.mu, every1[k].mu)


def test_sample_times_rates_and_latencies() -> None:
    meas, true = _run(1, n=100)
    for k, m in meas.items():
        t = 0.01 * k
        assert m.t == pytest.approx(t)
        # position 50 Hz, 20 ms latency; attitude 100 Hz, 10 ms; joints 100 Hz, no latency
        assert m.t_position == pytest.approx(0.02 * math.floor((t - 0.02) / 0.02 + 1e-9)) or m.t_position == 0.0
        assert m.t_attitude == pytest.approx(0.01 * math.floor((t - 0.01) / 0.01 + 1e-9))
        assert m.t_joints == pytest.approx(t)
        assert m.t_position == 0.0 or t - m.t_position >= 0.02 - 1e-9  # 0: the initial state
    # values are those of the sample instant: the joints of the last read are the true ones, quantised
    m = meas[100]
    np.testing.assert_allclose(m.q[4:], np.round(true[-1][4:7] / TICK) * TICK, atol=1e-12)
    # the position noise is ~5 mm, yaw ~0.2 deg
    q_at = true[round(m.t_position / 0.01) - 1][:3]
    assert np.all(np.abs(m.q[:3] - q_at) < 5 * 0.005)


def test_noise_levels() -> None:
    cfg = PlantConfig(wind=WindConfig.calm())
    plant = Plant(cfg)
    plant.reset(np.zeros(7), np.zeros(7))
    hold = np.zeros(7)
    pos, yaw = [], []
    for k in range(2000):
        plant.step(hold, 0.01 * k, 0.01)
        m = plant.measure()
        if k % 2 == 1:
            q, _ = plant.true_state()
            pos.append(m.q[:3])
            yaw.append(m.q[3])
    pos, yaw = np.array(pos), np.array(yaw)
    # the true vehicle barely moves at hover: the spread is the noise (plus a slow drift, removed)
    dp = np.diff(pos, axis=0).std(axis=0) / math.sqrt(2)
    dyaw = np.diff(yaw).std() / math.sqrt(2)
    np.testing.assert_allclose(dp, 0.005, rtol=0.15)
    assert dyaw == pytest.approx(math.radians(0.2), rel=0.15)


def test_servo_quantisation() -> None:
    meas, _ = _run(2, n=80)
    for m in meas.values():
        ticks = m.q[4:] / TICK
        np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
        units = m.mu[4:] / VELOCITY_UNIT
        np.testing.assert_allclose(units, np.round(units), atol=1e-9)
    assert TICK == pytest.approx(2 * math.pi / 4096)
    assert VELOCITY_UNIT == pytest.approx(0.229 * 2 * math.pi / 60)


def test_yaw_is_wrapped_and_first_outputs_show_the_initial_state() -> None:
    cfg = PlantConfig(sensors=SensorConfig(position=StreamConfig(50.0, 0.02), noise=False))
    plant = Plant(cfg)
    q0 = np.array([1.0, 2.0, 3.0, 3.0 * math.pi, 0.1, 0.2, 0.3])
    plant.reset(q0, np.zeros(7), t0=5.0)
    m = plant.measure()
    assert m.t_position == m.t_attitude == m.t_joints == 5.0
    assert m.q[3] == pytest.approx(-math.pi) or m.q[3] == pytest.approx(math.pi)
    assert -math.pi <= m.q[3] < math.pi
    np.testing.assert_allclose(m.q[:3], q0[:3])
    with pytest.raises(ValueError):
        plant.measure(5.5)  # the plant is not there yet
