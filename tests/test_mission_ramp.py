"""The mission's clock ramps (``Mission(ramp_time=T)``): the figure starts and ends at rest.

Hand-worked values: with u = t / T, P(u) = u^4 (2.5 - 3 u + u^2), S(u) = P'(u) = 10 u^3 - 15 u^4 + 6 u^5,
S'(u) = 30 u^2 (1 - u)^2; at u = 1/2: P = 0.078125, S = 0.5, S' = 1.875.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_trajectory import assert_derivatives

from companion.config import example_path, load_config
from companion.trajectory import Lemniscate, Mission

K = 5.0  # the SITL example's figure: 5x, its start velocity (0, 0.5, 0.5) m/s
D = 60.0


def mission(T: float = 2.0, approach: bool = False) -> Mission:
    m = Mission(Lemniscate(time_scale=K, duration=D), station_time=5.0, approach=approach, ramp_time=T)
    m.start(10.0, np.array([-1.3, -0.05, 1.7]) if approach else None)
    return m


def test_the_figure_starts_and_ends_at_rest_where_without_ramps_its_velocity_jumps():
    traj = Lemniscate(time_scale=K, duration=D)
    assert np.linalg.norm(traj.sample(0.0).xi_d_dot) == pytest.approx(0.5 * math.sqrt(2.0))  # the jump without
    m = mission()
    t_track, t_station, t_end = m.phase_times
    assert (t_track, t_station, t_end) == (10.0, 10.0 + D + 2.0, 10.0 + D + 2.0 + 5.0)
    start, end = m.sample(t_track), m.sample(t_station - 1e-9)
    np.testing.assert_array_equal(start.xi_d, traj.sample(0.0).xi_d)
    np.testing.assert_array_equal(start.xi_d_dot, np.zeros(3))
    np.testing.assert_array_equal(start.xi_d_ddot, np.zeros(3))
    np.testing.assert_allclose(end.xi_d, traj.sample(D).xi_d, atol=1e-12)
    np.testing.assert_allclose(end.xi_d_dot, np.zeros(3), atol=1e-12)
    station = m.sample(t_station)
    assert station.phase == "station"
    np.testing.assert_array_equal(station.xi_d, traj.sample(D).xi_d)


def test_hand_worked_midpoints_of_both_ramps():
    traj = Lemniscate(time_scale=K, duration=D)
    m = mission()
    up = m.sample(10.0 + 1.0)  # u = 1/2: s = 2 * 0.078125 = 0.15625, ds/dt = 0.5, d2s/dt2 = 1.875 / 2
    f = traj.sample(0.15625)
    np.testing.assert_allclose(up.xi_d, f.xi_d, rtol=0, atol=1e-15)
    np.testing.assert_allclose(up.xi_d_dot, 0.5 * f.xi_d_dot, rtol=0, atol=1e-15)
    np.testing.assert_allclose(up.xi_d_ddot, 0.25 * f.xi_d_ddot + 0.9375 * f.xi_d_dot, rtol=0, atol=1e-15)
    down = m.sample(10.0 + D + 1.0)  # mirrored: s = D - 0.15625, ds/dt = 0.5, d2s/dt2 = -0.9375
    g = traj.sample(D - 0.15625)
    np.testing.assert_allclose(down.xi_d, g.xi_d, rtol=0, atol=1e-13)
    np.testing.assert_allclose(down.xi_d_dot, 0.5 * g.xi_d_dot, rtol=0, atol=1e-13)
    np.testing.assert_allclose(down.xi_d_ddot, 0.25 * g.xi_d_ddot - 0.9375 * g.xi_d_dot, rtol=0, atol=1e-13)


def test_between_the_ramps_the_figure_is_sampled_as_it_is_half_a_ramp_late():
    traj = Lemniscate(time_scale=K, duration=D)
    m = mission()
    for t in (2.0, 7.25, 31.0, D):  # exact in binary: (10 + t) - 10 == t
        a, b = m.sample(10.0 + t), traj.sample(t - 1.0)
        for x, y in ((a.xi_d, b.xi_d), (a.xi_d_dot, b.xi_d_dot), (a.xi_d_ddot, b.xi_d_ddot)):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("approach", [False, True])
def test_derivatives_match_finite_differences_across_the_ramps(approach):
    m = mission(approach=approach)
    t_track, t_station, _ = m.phase_times
    assert_derivatives(m.sample, np.linspace(t_track, t_track + 2.0, 21)[1:-1])
    assert_derivatives(m.sample, np.linspace(t_station - 2.0, t_station, 21)[1:-1])


@pytest.mark.parametrize("approach", [False, True])
def test_velocity_and_acceleration_are_continuous_at_every_phase_switch(approach):
    m = mission(approach=approach)
    t_track, t_station, _ = m.phase_times
    eps = 1e-7
    for t in (t_track, t_track + 2.0, t_station - 2.0, t_station):
        a, b = m.sample(t - eps), m.sample(t + eps)
        assert np.abs(a.xi_d_dot - b.xi_d_dot).max() < 1e-5, t
        assert np.abs(a.xi_d_ddot - b.xi_d_ddot).max() < 1e-4, t


def test_the_ramps_never_exceed_the_figures_own_speed():
    traj = Lemniscate(time_scale=K, duration=D)
    m = mission()
    t = np.linspace(10.0, 10.0 + D + 2.0, 6201)
    peak = max(np.linalg.norm(traj.sample(x).xi_d_dot) for x in np.linspace(0.0, D, 6001))
    assert max(np.linalg.norm(m.sample(x).xi_d_dot) for x in t) <= peak * (1 + 1e-12)


def test_sample_many_equals_sample_row_by_row_with_ramps():
    m = mission(approach=True)
    t_track, t_station, t_end = m.phase_times
    t = np.concatenate([np.linspace(9.0, t_end + 1.0, 777), [t_track, t_track + 2.0, t_station - 2.0, t_station]])
    tab = m.sample_many(t)
    for k, x in enumerate(t):
        ref = m.sample(float(x))
        np.testing.assert_array_equal(tab.xi_d[k], ref.xi_d)
        np.testing.assert_array_equal(tab.xi_d_dot[k], ref.xi_d_dot)
        np.testing.assert_array_equal(tab.xi_d_ddot[k], ref.xi_d_ddot)
        assert tab.phase[k] == ref.phase


def test_a_ramp_longer_than_the_figure_is_capped_at_its_duration():
    m = Mission(Lemniscate(time_scale=K, duration=3.0), station_time=0.0, approach=False, ramp_time=10.0)
    m.start(0.0)
    assert m.track_time == 6.0
    np.testing.assert_allclose(m.sample(6.0 - 1e-9).xi_d, Lemniscate(time_scale=K).sample(3.0).xi_d, atol=1e-9)


def test_no_ramp_is_the_figure_as_it_is():
    traj = Lemniscate(time_scale=K, duration=D)
    m = mission(T=0.0)
    assert m.phase_times[1] == 10.0 + D
    np.testing.assert_array_equal(m.sample(10.0).xi_d_dot, traj.sample(0.0).xi_d_dot)


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_bad_ramp_time_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match="^ramp_time: "):
        Mission(Lemniscate(), ramp_time=bad)


def test_the_examples_ramp_their_figures():
    for name in ("sitl", "airframe"):
        assert load_config(example_path(name)).trajectory.mission().ramp_time == 2.0
