"""The failsafe checks of one cycle (companion.runtime.safety) and the timing histogram."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import parse_config
from companion.runtime.safety import (
    TRIGGERS,
    Observation,
    SafetyLimits,
    check,
    health_alarm,
    nonfinite_fields,
)
from companion.runtime.timing import Histogram

LIM = SafetyLimits()
INSIDE = dict(
    vehicle_position=np.array([0.0, 0.0, 2.0]), ee_position=np.array([0.3, 0.0, 1.5]), joints=np.array([0.0, 0.5, -0.5])
)


def names(obs: Observation) -> list[str]:
    return [t.name for t in check(LIM, obs)]


def test_nothing_wrong():
    assert check(LIM, Observation(position_age_s=0.01, attitude_age_s=0.005, in_air=True, **INSIDE)) == ()


@pytest.mark.parametrize(
    "change, name, fragment",
    [
        ({"position_age_s": 0.25}, "stale_telemetry", "position 0.250 s old"),
        ({"attitude_age_s": 0.3}, "stale_telemetry", "attitude"),
        ({"position_age_s": math.inf}, "stale_telemetry", "never received"),
        ({"position_age_s": math.nan}, "stale_telemetry", ""),
        ({"nonfinite": ("position",)}, "nonfinite", "NaN/inf in position"),
        ({"servo_failures": 2, "servo_error": "servo 2: no status packet"}, "servo_read", "servo 2"),
        ({"health_alarm": "servo 2: temperature 85 C above 70 C"}, "servo_health", "85 C"),
        ({"joints": np.array([0.0, 1.7, 0.0])}, "joint_limit", "joint 2 at 1.700 rad"),
        ({"joints": np.array([0.0, 0.0, -2.7])}, "joint_limit", "joint 3"),
        ({"vehicle_position": np.array([10.5, 0.0, 2.0])}, "geofence", "vehicle x = 10.50 m"),
        ({"ee_position": np.array([0.0, 0.0, 0.4])}, "geofence", "end-effector z = 0.40 m"),
        ({"stall_s": 0.3}, "stalled_loop", "no cycle for 0.300 s"),
    ],
)
def test_each_trigger(change, name, fragment):
    obs = Observation(**{"position_age_s": 0.01, "attitude_age_s": 0.01, "in_air": True, **INSIDE, **change})
    trig = check(LIM, obs)
    assert [t.name for t in trig] == [name]
    assert fragment in trig[0].reason


def test_one_servo_failure_is_tolerated():
    assert names(Observation(servo_failures=1, in_air=True, **INSIDE)) == []


def test_geofence_only_in_the_air():
    obs = Observation(in_air=False, **{**INSIDE, "vehicle_position": np.zeros(3), "ee_position": np.zeros(3)})
    assert names(obs) == []


def test_order_and_nonfinite_skips_geometry():
    obs = Observation(
        position_age_s=1.0,
        nonfinite=("joints",),
        servo_failures=3,
        stall_s=0.1,
        in_air=True,
        vehicle_position=np.full(3, np.nan),
        ee_position=np.full(3, np.nan),
        joints=np.full(3, np.nan),
    )
    assert names(obs) == ["stalled_loop", "stale_telemetry", "nonfinite", "servo_read"]
    assert list(TRIGGERS[:4]) == names(obs)


def test_nonfinite_fields():
    assert nonfinite_fields(a=np.zeros(3), b=1.0) == ()
    assert nonfinite_fields(a=np.array([0.0, np.nan, 1.0]), b=1.0, c=math.inf) == ("a", "c")
    assert nonfinite_fields(a=np.array([math.inf, -math.inf]), b=0.0) == ("a",)
    assert nonfinite_fields(a=np.array([1e308, 1e308])) == ()  # overflow of the fast path is not a NaN


def test_health_alarm():
    ids = (1, 2, 3)
    assert health_alarm(LIM, ids, (40, 41, 42), (12, 12, 12), (0, 0, 0)) == ""
    assert "servo 2: temperature 75 C" in health_alarm(LIM, ids, (40, 75, 42), (12, 12, 12), (0, 0, 0))
    assert "servo 3: input voltage 9.8 V" in health_alarm(LIM, ids, (40, 41, 42), (12, 12, 9.8), (0, 0, 0))
    assert "servo 1: hardware error status 0x20" in health_alarm(LIM, ids, (40, 41, 42), (12, 12, 12), (0x20, 0, 0))


def test_limits_from_config():
    cfg = parse_config(
        {
            "flight_controller": {"url": "udpin://127.0.0.1:9"},
            "timeouts": {"telemetry_max_age_s": 0.3, "servo_read_failures": 4},
            "geofence": {"min_m": [-5, -5, 0.5], "max_m": [5, 5, 6]},
        }
    )
    lim = SafetyLimits.from_config(cfg)
    assert lim.telemetry_max_age_s == 0.3 and lim.servo_read_failures == 4
    assert lim.fence_max == (5.0, 5.0, 6.0) and lim.joint_max == cfg.arm.joint_max_rad


def test_histogram_percentiles():
    h = Histogram()
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(0, 900e3, 9000), rng.uniform(1e6, 5e6, 1000)]).astype(int)  # ns
    for v in x:
        h.add(int(v))
    for p in (50, 90, 99):
        assert h.percentile(p) == pytest.approx(np.percentile(x, p) * 1e-9, abs=2e-5)
    assert h.max_s == pytest.approx(x.max() * 1e-9)
    h.add(-5)
    h.add(5_000_000_000)
    assert h.n == 10002 and h.max_s == 5.0
