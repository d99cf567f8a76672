"""The plausibility gates and the tracking-error monitor (companion.runtime.gates), by hand-worked cases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.links.base import ArmSample, VehicleSample
from companion.runtime.gates import (
    HOLD_PLAUSIBILITY,
    HOLD_RESET,
    ArmGate,
    GateLimits,
    TrackingErrorMonitor,
    VehicleGate,
    joint_check,
    position_bound,
    position_innovation,
    segment_distance,
    yaw_bound,
    yaw_innovation,
)

LIM = GateLimits(
    yaw_accel_max_rad_s2=10.0
)  # accel 10 m/s^2, margins 0.5 m / 0.5 m/s, yaw 10 rad/s^2, 0.2 rad / 0.5 rad/s
DT = 0.02


def sample(t, p=(0.0, 0.0, 2.0), v=(0.0, 0.0, 0.0), yaw=0.0, r=0.0, counter=None, t_att=None):
    return VehicleSample(
        position=np.array(p, dtype=float),
        velocity=np.array(v, dtype=float),
        t_position=t,
        yaw=yaw,
        yaw_rate=r,
        t_attitude=t if t_att is None else t_att,
        reset_counter=counter,
        t_reset_counter=t if counter is not None else -math.inf,
    )


def test_bounds_by_hand():
    # 0.5 * 10 * 0.02^2 + 0.5 = 0.502 m; 0.5 * 10 * 0.02^2 + 0.2 = 0.202 rad
    assert position_bound(LIM, DT) == pytest.approx(0.502)
    assert yaw_bound(LIM, DT) == pytest.approx(0.202)
    # flying at 2 m/s east for 0.02 s: 0.04 m further; the measured velocity predicts it exactly
    p0, p1 = np.array([0.0, 0.0, 2.0]), np.array([0.04, 0.0, 2.0])
    assert position_innovation(p0, (np.array([2.0, 0, 0]),), p1, DT) == pytest.approx(0.0)
    # stopped, but commanded 2 m/s: the commanded prediction is the nearer one
    assert position_innovation(p0, (np.zeros(3), np.array([2.0, 0, 0])), p1, DT) == pytest.approx(0.0)
    # no finite velocity: the distance itself
    assert position_innovation(p0, (np.full(3, np.nan), None), p1, DT) == pytest.approx(0.04)


def test_yaw_innovation_wraps_at_pi():
    # from 179 deg to -179 deg is 2 deg, not 358
    a, b = math.radians(179.0), math.radians(-179.0)
    assert yaw_innovation(a, (0.0,), b, DT) == pytest.approx(math.radians(2.0))
    # turning at 1 rad/s for 0.02 s across the wrap: innovation 0
    assert yaw_innovation(math.pi - 0.01, (1.0,), -math.pi + 0.01, DT) == pytest.approx(0.0, abs=1e-12)
    assert yaw_innovation(0.0, (0.0,), math.pi / 2, DT) == pytest.approx(math.pi / 2)


def test_a_smooth_flight_passes_and_a_5m_step_is_a_glitch_without_counters():
    g = VehicleGate(LIM)
    t = 100.0
    for k in range(50):  # 2 m/s east, 1 s
        r = g.step(sample(t + k * DT, (2.0 * k * DT, 0, 2), (2.0, 0, 0)), t + k * DT + 0.001)
        assert not r.triggers and not r.hold_cause and r.sample.t_position == t + k * DT
    k = 50
    jumped = sample(t + k * DT, (2.0 * k * DT + 5.0, 0, 2), (2.0, 0, 0))
    r = g.step(jumped, t + k * DT + 0.001)
    assert [tr.name for tr in r.triggers] == ["glitch"]
    assert "position jumped" in r.triggers[0].reason and "no reset counter" in r.triggers[0].reason
    # the new estimate is the reference from now on: the next consistent sample passes
    r = g.step(sample(t + 51 * DT, (2.0 * 51 * DT + 5.0, 0, 2), (2.0, 0, 0)), t + 51 * DT + 0.001)
    assert not r.triggers and g.glitches == 1


def test_just_inside_and_just_outside_the_bound():
    for extra, fires in ((0.49, False), (0.51, True)):
        g = VehicleGate(LIM)
        g.step(sample(10.0), 10.0)
        r = g.step(sample(10.0 + DT, (extra, 0.0, 2.0)), 10.0 + DT)
        assert bool(r.triggers) == fires, extra


def test_velocity_and_yaw_rate_jumps():
    g = VehicleGate(LIM)
    g.step(sample(10.0), 10.0)
    r = g.step(sample(10.0 + DT, v=(0.8, 0, 0)), 10.0 + DT)  # 0.8 m/s > 10 * 0.02 + 0.5 = 0.7
    assert r.triggers and "velocity jumped 0.80 m/s" in r.triggers[0].reason
    # commanded 1 m/s east: 0.8 m/s is on the way there
    g = VehicleGate(LIM)
    g.step(sample(10.0), 10.0)
    assert not g.step(sample(10.0 + DT, v=(0.8, 0, 0)), 10.0 + DT, np.array([1.0, 0, 0])).triggers
    assert segment_distance(np.array([0.8, 0.3, 0]), np.zeros(3), np.array([1.0, 0, 0])) == pytest.approx(0.3)
    assert segment_distance(1.5, 0.0, 1.0) == pytest.approx(0.5) and segment_distance(-0.2, 0.0, None) == 0.2
    g = VehicleGate(LIM)
    g.step(sample(10.0), 10.0)
    r = g.step(sample(10.0 + DT, r=0.6), 10.0 + DT)  # 0.6 rad/s < 10 * 0.02 + 0.5 = 0.7
    assert not r.triggers
    r = g.step(sample(10.0 + 2 * DT, r=1.4), 10.0 + 2 * DT)
    assert r.triggers and "yaw rate jumped" in r.triggers[0].reason
    # a saturated yaw-rate command reversing: -1 rad/s from +1 is on the way
    g = VehicleGate(LIM)
    g.step(sample(10.0, r=1.0), 10.0)
    assert not g.step(sample(10.0 + DT, r=-0.9), 10.0 + DT, None, -1.0).triggers


def test_a_90_degree_yaw_jump_is_a_glitch():
    g = VehicleGate(LIM)
    g.step(sample(10.0, yaw=3.0), 10.0)
    r = g.step(sample(10.0 + DT, yaw=wrap(3.0 + math.pi / 2)), 10.0 + DT)
    assert r.triggers and "yaw jumped +90.0 deg" in r.triggers[0].reason


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_a_jump_waits_for_the_counter_then_fails_if_none_comes():
    g = VehicleGate(LIM)
    g.step(sample(10.0, counter=3), 10.0)
    g.step(sample(10.02, counter=3), 10.02)
    r = g.step(sample(10.04, (5.0, 0, 2), counter=3), 10.04)
    assert r.hold_cause == HOLD_PLAUSIBILITY and not r.triggers
    assert r.sample.t_position == 10.02 and r.sample.position[0] == 0.0  # the last accepted sample stands in
    r = g.step(sample(10.06, (5.0, 0, 2), counter=3), 10.06)
    assert r.hold_cause == HOLD_PLAUSIBILITY and not r.triggers  # 20 ms < 50 ms
    r = g.step(sample(10.10, (5.0, 0, 2), counter=3), 10.10)
    assert [tr.name for tr in r.triggers] == ["glitch"] and "no reset announced within 50 ms" in r.triggers[0].reason
    assert r.hold_cause == ""


def test_an_announced_reset_holds_shifts_and_resumes_after_the_stable_time():
    g = VehicleGate(LIM)
    g.step(sample(10.0, counter=3), 10.0)
    r = g.step(sample(10.02, (3.0, -4.0, 2.0), counter=3), 10.02)  # LOCAL_POSITION_NED first
    assert r.hold_cause == HOLD_PLAUSIBILITY
    r = g.step(sample(10.04, (3.0, -4.0, 2.0), counter=4), 10.04)  # then ODOMETRY's counter
    assert r.hold_cause == HOLD_RESET and not r.triggers and "estimator reset announced" in r.notes[0][0]
    np.testing.assert_allclose(g.delta, [3.0, -4.0, 0.0])
    np.testing.assert_allclose(r.sample.position, [0.0, 0.0, 2.0])  # the jump taken off: continuous
    t = 10.04
    while t < 10.04 + LIM.reset_stable_s - 1e-9 - DT:
        t += DT
        r = g.step(sample(t, (3.0, -4.0, 2.0), counter=4), t)
        assert r.hold_cause == HOLD_RESET and r.reanchor is None, t
    r = g.step(sample(t + DT, (3.0, -4.0, 2.0), counter=4), t + DT + 0.001)
    assert r.hold_cause == "" and r.reanchor is not None
    np.testing.assert_allclose(r.reanchor, [3.0, -4.0, 0.0])
    np.testing.assert_allclose(r.sample.position, [3.0, -4.0, 2.0])  # raw again: the home point moved instead


def test_a_counter_seen_just_before_the_jump_announces_it_at_once():
    g = VehicleGate(LIM)
    g.step(sample(10.0, counter=7), 10.0)
    g.step(sample(10.02, counter=8), 10.02)  # ODOMETRY overtook LOCAL_POSITION_NED
    r = g.step(sample(10.04, yaw=0.73, counter=8), 10.04)  # the heading reset of the shared flight
    assert r.hold_cause == HOLD_RESET and not r.triggers
    np.testing.assert_allclose(g.delta, 0.0)  # a heading reset shifts nothing
    assert r.sample.yaw == 0.73


def test_an_unannounced_jump_during_a_reset_hold_fails():
    g = VehicleGate(LIM)
    g.step(sample(10.0, counter=1), 10.0)
    g.step(sample(10.02, (2.0, 0, 2), counter=2), 10.02)
    assert g.reset_since is not None
    r = g.step(sample(10.5, (8.0, 0, 2), counter=2), 10.5)
    assert r.hold_cause == HOLD_PLAUSIBILITY
    r = g.step(sample(10.6, (8.0, 0, 2), counter=2), 10.6)
    assert r.triggers and r.hold_cause == "" and r.reanchor is None


def test_samples_from_the_future_are_rejected():
    g = VehicleGate(LIM)
    g.step(sample(10.0), 10.0)
    r = g.step(sample(10.5, (0.01, 0, 2)), 10.02)  # stamped 480 ms ahead of the clock
    assert r.triggers and "480.0 ms in the future" in r.triggers[0].reason
    assert r.sample.t_position == 10.0  # the last accepted one stands in
    r = g.step(sample(10.024, (0.0, 0, 2)), 10.02)  # 4 ms: within the 5 ms tolerance
    assert not r.triggers


def test_nonfinite_samples_are_never_the_reference():
    g = VehicleGate(LIM)
    g.step(sample(10.0), 10.0)
    r = g.step(sample(10.02, yaw=math.inf), 10.02)
    assert not r.triggers  # the nonfinite trigger names it (companion.runtime.safety)
    assert g.att is not None and g.att.yaw == 0.0
    r = g.step(sample(10.04, yaw=0.01), 10.04)
    assert not r.triggers


def test_joint_gate():
    lim = LIM
    # 2 rad/s commanded for 10 ms: 0.02 rad is plausible; 0.2 rad is not (bound 0.5*50*1e-4 + 0.1 = 0.1025)
    assert joint_check(lim, np.zeros(3), np.zeros(3), np.array([2.0, 0, 0]), np.array([0.02, 0, 0]), 0.01) == ""
    why = joint_check(lim, np.zeros(3), np.zeros(3), None, np.array([0.0, 0.0, 0.2]), 0.01)
    assert why.startswith("implausible joint 3")
    # the servo's own limit: 6 rad/s * 0.1 s + 0.1 = 0.7 rad even if "commanded" faster
    assert joint_check(lim, np.zeros(3), np.zeros(3), np.array([9.0, 0, 0]), np.array([0.9, 0, 0]), 0.1)
    gate = ArmGate(lim)
    a0 = ArmSample(np.zeros(3), np.zeros(3), 10.0)
    assert gate.step(a0, 10.0) == (a0, None)
    a1 = ArmSample(np.array([0.0, 0.0, 3.0]), np.zeros(3), 10.01)
    out, tr = gate.step(a1, 10.01)
    assert out is a0 and tr is not None and tr.name == "glitch"
    a2 = dataclasses.replace(a1, t=10.02)
    assert gate.step(a2, 10.02) == (a2, None)  # the jump itself fired; the new read is the reference
    out, tr = gate.step(ArmSample(np.zeros(3) + 3.0, np.zeros(3), 10.5), 10.03)
    assert tr is not None and "in the future" in tr.reason


def test_tracking_error_monitor():
    m = TrackingErrorMonitor(GateLimits(tracking_error_max_m=1.0, tracking_error_time_s=0.5))
    assert m.step(0.0, 1.5) is None
    assert m.step(0.3, 1.5) is None
    assert m.step(0.4, 0.9) is None  # back below: the timer restarts
    assert m.step(0.5, 1.5) is None
    assert m.step(0.99, 1.5) is None
    tr = m.step(1.0, 5.2)
    assert tr is not None and tr.name == "tracking_error" and "5.20 m above 1 m for 0.50 s" in tr.reason
    assert m.step(1.1, None) is None and m.since is None  # not tracking
    assert m.step(2.0, math.nan) is None and m.since == 2.0  # NaN counts as above
