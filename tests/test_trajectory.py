"""Reference trajectories: analytic derivatives, the paper's figure, the mission, config errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.trajectory import (
    Helix,
    Lemniscate,
    Mission,
    Reference,
    Station,
    make_mission,
    make_trajectory,
)

H = 1e-5  # finite-difference step [s]
FD_TOL = 1e-7  # truncation ~ H^2/6 |f'''| <= 3e-9 here, rounding ~ 1e-10


def central_difference(f, t: float) -> np.ndarray:
    return (f(t + H) - f(t - H)) / (2.0 * H)


def assert_derivatives(sample, times) -> None:
    """xi_d_dot and xi_d_ddot of ``sample(t)`` match central differences of xi_d and xi_d_dot."""
    for t in times:
        ref = sample(t)
        velocity = central_difference(lambda s: sample(s).xi_d, t)
        acceleration = central_difference(lambda s: sample(s).xi_d_dot, t)
        np.testing.assert_allclose(ref.xi_d_dot, velocity, rtol=0, atol=FD_TOL)
        np.testing.assert_allclose(ref.xi_d_ddot, acceleration, rtol=0, atol=FD_TOL)


TIMES = np.linspace(0.0, 320.0, 97) + 0.123  # avoids landing only on special angles


# ------------------------------------------------------------ derivatives


@pytest.mark.parametrize("k", [1.0, 5.0, 10.0])
def test_lemniscate_derivatives_match_finite_differences(k):
    traj = Lemniscate(time_scale=k)
    assert_derivatives(traj.sample, TIMES / k)


@pytest.mark.parametrize("k", [1.0, 5.0, 10.0])
def test_helix_derivatives_match_finite_differences(k):
    traj = Helix(centre=(1.0, -2.0, 3.0), radius=1.5, omega=0.3 * k, climb_rate=-0.05 * k, phase=0.7)
    assert_derivatives(traj.sample, TIMES / k)


def test_station_has_zero_velocity_and_acceleration():
    traj = Station(point=(1.0, 2.0, 3.0))
    assert_derivatives(traj.sample, TIMES)
    ref = traj.sample(12.3)
    np.testing.assert_array_equal(ref.xi_d, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ref.xi_d_dot, np.zeros(3))
    np.testing.assert_array_equal(ref.xi_d_ddot, np.zeros(3))
    assert traj.duration == math.inf


@pytest.mark.parametrize("k", [1.0, 5.0, 10.0])
def test_mission_derivatives_match_finite_differences_in_every_segment(k):
    mission = Mission(Lemniscate(time_scale=k), approach_speed=0.7, station_time=5.0)
    mission.start(3.0, np.array([-1.3, -0.05, 1.7]))
    t_track, t_station, t_end = mission.phase_times
    for a, b in [(3.0, t_track), (t_track, t_station), (t_station, t_end), (t_end, t_end + 5.0)]:
        assert_derivatives(mission.sample, np.linspace(a, b, 41)[1:-1])


# ------------------------------------------------------------ the paper's figure


def test_lemniscate_defaults_are_the_paper_figure():
    traj = Lemniscate(origin=(0.0, 0.0, 0.0))
    for t in TIMES:
        expected = [2.5 * math.cos(0.02 * t), 2.5 * math.sin(0.04 * t), math.sin(0.1 * t) + 0.6]
        np.testing.assert_allclose(traj.sample(t).xi_d, expected, rtol=0, atol=1e-12)


# Hand-worked with the default origin (0, 0, 2):
#   t = 0:       angles (0, 0, 0)                 -> xi = [2.5, 0, 0.6 + 2]
#                v = [0, 2.5*0.04, 0.1]           a = [-2.5*0.02^2, 0, 0]
#   t = 12.5 pi: angles (pi/4, pi/2, 5pi/4)      -> xi = [2.5/sqrt2, 2.5, 0.6 - 1/sqrt2 + 2]
#   t = 25 pi:   angles (pi/2, pi, 5pi/2)        -> xi = [0, 0, 1.6 + 2]
#                v = [-0.05, -0.1, 0]             a = [0, 0, -0.01]
#   t = 50 pi:   angles (pi, 2pi, 5pi)           -> xi = [-2.5, 0, 2.6]
#                v = [0, 0.1, -0.1]               a = [0.001, 0, 0]
HAND_WORKED = [
    (0.0, [2.5, 0.0, 2.6], [0.0, 0.1, 0.1], [-0.001, 0.0, 0.0]),
    (12.5 * math.pi, [2.5 / math.sqrt(2), 2.5, 2.6 - 1 / math.sqrt(2)], None, None),
    (25 * math.pi, [0.0, 0.0, 3.6], [-0.05, -0.1, 0.0], [0.0, 0.0, -0.01]),
    (50 * math.pi, [-2.5, 0.0, 2.6], [0.0, 0.1, -0.1], [0.001, 0.0, 0.0]),
]


@pytest.mark.parametrize("t, xi, v, a", HAND_WORKED)
def test_lemniscate_hand_worked_points(t, xi, v, a):
    ref = Lemniscate().sample(t)
    np.testing.assert_allclose(ref.xi_d, xi, rtol=0, atol=1e-12)
    if v is not None:
        np.testing.assert_allclose(ref.xi_d_dot, v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ref.xi_d_ddot, a, rtol=0, atol=1e-12)
    assert ref.phase == "track"


def test_lemniscate_lowest_point_is_below_the_frame_origin():
    # z_d = sin(0.1 t) + 0.6 = -0.4 at t = 15 pi: the reason for the 2 m origin.
    assert Lemniscate(origin=(0.0, 0.0, 0.0)).sample(15 * math.pi).xi_d[2] == pytest.approx(-0.4, abs=1e-12)
    assert Lemniscate().sample(15 * math.pi).xi_d[2] == pytest.approx(1.6, abs=1e-12)


def test_lemniscate_duration_is_one_period_of_the_slowest_axis():
    assert Lemniscate().duration == pytest.approx(2 * math.pi / 0.02)
    assert Lemniscate().duration == pytest.approx(314.159, abs=1e-3)
    assert Lemniscate(time_scale=5.0).duration == pytest.approx(2 * math.pi / 0.02 / 5.0)
    assert Lemniscate(duration=60.0).duration == 60.0
    # One period closes the figure (all three axes are periodic in 2 pi / 0.02).
    traj = Lemniscate()
    np.testing.assert_allclose(traj.sample(traj.duration).xi_d, traj.sample(0.0).xi_d, atol=1e-12)


@pytest.mark.parametrize("k", [5.0, 10.0])
def test_lemniscate_time_scale_flies_the_same_figure_faster(k):
    slow, fast = Lemniscate(), Lemniscate(time_scale=k)
    for t in TIMES / k:
        a, b = slow.sample(k * t), fast.sample(t)
        np.testing.assert_allclose(b.xi_d, a.xi_d, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.xi_d_dot, k * a.xi_d_dot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.xi_d_ddot, k * k * a.xi_d_ddot, rtol=0, atol=1e-12)


def test_helix_hand_worked_points():
    traj = Helix(centre=(1.0, 2.0, 3.0), radius=2.0, omega=0.5, climb_rate=0.1, phase=0.0)
    ref = traj.sample(0.0)
    np.testing.assert_allclose(ref.xi_d, [3.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(ref.xi_d_dot, [0.0, 1.0, 0.1], atol=1e-12)  # r w = 1
    np.testing.assert_allclose(ref.xi_d_ddot, [-0.5, 0.0, 0.0], atol=1e-12)  # -r w^2
    ref = traj.sample(math.pi)  # a quarter turn: angle pi/2
    np.testing.assert_allclose(ref.xi_d, [1.0, 4.0, 3.0 + 0.1 * math.pi], atol=1e-12)
    np.testing.assert_allclose(ref.xi_d_dot, [-1.0, 0.0, 0.1], atol=1e-12)


def test_reference_arrays_are_read_only_and_checked():
    ref = Lemniscate().sample(1.0)
    with pytest.raises(ValueError):
        ref.xi_d[0] = 0.0
    with pytest.raises(ValueError, match="xi_d_dot: must have shape"):
        Reference(np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="phase: unknown 'flying'"):
        Reference(np.zeros(3), np.zeros(3), np.zeros(3), "flying")


def test_reference_owning_takes_fresh_arrays_read_only_and_checks_like_the_constructor():
    p, v, a = np.array([1.0, 2.0, 3.0]), np.zeros(3), np.ones(3)
    ref = Reference.owning(p, v, a, "approach")
    assert ref.xi_d is p and ref.phase == "approach"  # no copy of a fresh float64 array
    for name in ("xi_d", "xi_d_dot", "xi_d_ddot"):
        assert np.array_equal(getattr(ref, name), getattr(Reference(p, v, a, "approach"), name))
    with pytest.raises(ValueError):
        ref.xi_d_ddot[0] = 0.0
    base = np.arange(6.0)
    kept = Reference.owning(base[:3], v, a, "track")  # a view is copied: its base stays writeable, the copy apart
    base[0] = 5.0
    assert kept.xi_d[0] == 0.0 and not kept.xi_d.flags.writeable
    assert Reference.owning(np.array([1, 2, 3]), v, a, "track").xi_d.dtype == np.float64
    with pytest.raises(ValueError, match="xi_d_dot: must have shape"):
        Reference.owning(np.zeros(3), np.zeros(2), np.zeros(3), "track")
    with pytest.raises(ValueError, match="phase: unknown 'flying'"):
        Reference.owning(np.zeros(3), np.zeros(3), np.zeros(3), "flying")


def test_lemniscate_sample_is_sample_many_bit_for_bit():
    rng = np.random.default_rng(7)
    for traj in (
        Lemniscate(time_scale=5.0),
        Lemniscate(amplitude_x=-1.3, omega_z=0.7, z_offset=-0.2, origin=(1, -2, 3)),
    ):
        t = rng.uniform(-50.0, 500.0, 300)
        tab = traj.sample_many(t)
        for k in range(len(t)):
            r = traj.sample(float(t[k]))
            for name in ("xi_d", "xi_d_dot", "xi_d_ddot"):
                assert np.array_equal(getattr(r, name), getattr(tab, name)[k]), (name, t[k])


# ------------------------------------------------------------ mission

XI_START = np.array([-1.3, -0.05, 1.7])  # the paper's initial end-effector position


def started(traj=None, approach_speed=0.5, station_time=10.0, t0=100.0, xi_start=XI_START, approach=True):
    mission = Mission(traj or Lemniscate(time_scale=5.0), approach_speed, station_time, approach=approach)
    mission.start(t0, xi_start)
    return mission


def test_mission_before_start_raises():
    mission = Mission(Lemniscate())
    with pytest.raises(RuntimeError, match="start"):
        mission.sample(0.0)
    with pytest.raises(RuntimeError, match="start"):
        _ = mission.phase_times


def test_approach_is_rest_to_rest_from_xi_start_to_xi_d0():
    mission = started()
    xi_d0 = Lemniscate(time_scale=5.0).sample(0.0).xi_d
    t_track = mission.phase_times[0]
    first, last = mission.sample(100.0), mission.sample(np.nextafter(t_track, 0.0))
    assert first.phase == "approach" and last.phase == "approach"
    np.testing.assert_allclose(first.xi_d, XI_START, rtol=0, atol=1e-12)
    np.testing.assert_allclose(first.xi_d_dot, np.zeros(3), rtol=0, atol=1e-12)
    np.testing.assert_allclose(last.xi_d, xi_d0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(last.xi_d_dot, np.zeros(3), rtol=0, atol=1e-9)
    at_track = mission.sample(t_track)
    assert at_track.phase == "track"
    np.testing.assert_allclose(at_track.xi_d, xi_d0, rtol=0, atol=1e-12)


def test_approach_is_a_straight_line():
    mission = started()
    xi_d0 = Lemniscate(time_scale=5.0).sample(0.0).xi_d
    direction = (xi_d0 - XI_START) / np.linalg.norm(xi_d0 - XI_START)
    for t in np.linspace(100.0, mission.phase_times[0], 50, endpoint=False):
        offset = mission.sample(t).xi_d - XI_START
        np.testing.assert_allclose(np.cross(offset, direction), np.zeros(3), atol=1e-12)
        assert np.dot(offset, direction) >= -1e-12


@pytest.mark.parametrize("speed", [0.2, 0.5, 1.3])
def test_approach_peak_speed_equals_approach_speed(speed):
    mission = started(approach_speed=speed)
    distance = np.linalg.norm(Lemniscate(time_scale=5.0).sample(0.0).xi_d - XI_START)
    t_track = mission.phase_times[0]
    assert t_track - 100.0 == pytest.approx(1.875 * distance / speed, rel=1e-12)
    speeds = [np.linalg.norm(mission.sample(t).xi_d_dot) for t in np.linspace(100.0, t_track, 20001)[:-1]]
    assert max(speeds) == pytest.approx(speed, abs=1e-6)
    assert max(speeds) <= speed + 1e-12


def test_phases_in_order_station_at_last_point_then_done():
    traj = Lemniscate(time_scale=10.0)
    mission = started(traj, station_time=10.0)
    t_track, t_station, t_end = mission.phase_times
    assert t_station - t_track == pytest.approx(traj.duration)
    assert t_end - t_station == pytest.approx(10.0)
    times = np.linspace(90.0, t_end + 20.0, 3001)
    phases = [mission.sample(t).phase for t in times]
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == ["approach", "track", "station", "done"]
    last = traj.sample(traj.duration).xi_d
    for t in (t_station, 0.5 * (t_station + t_end), t_end, t_end + 1e3):
        ref = mission.sample(t)
        assert ref.phase == ("station" if t < t_end else "done")
        np.testing.assert_array_equal(ref.xi_d, last)
        np.testing.assert_array_equal(ref.xi_d_dot, np.zeros(3))
        np.testing.assert_array_equal(ref.xi_d_ddot, np.zeros(3))


def test_track_segment_is_the_trajectory_shifted_to_t_track():
    traj = Helix()
    mission = started(traj)
    t_track = mission.phase_times[0]
    for s in np.linspace(0.0, traj.duration, 30, endpoint=False):
        a, b = mission.sample(t_track + s), traj.sample(s)
        assert a.phase == "track"
        np.testing.assert_allclose(a.xi_d, b.xi_d, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.xi_d_dot, b.xi_d_dot, rtol=0, atol=1e-12)


def test_skip_approach_starts_tracking_at_t0():
    traj = Lemniscate()
    mission = started(traj, approach=False, xi_start=None, t0=7.0)
    assert mission.phase_times[0] == 7.0
    ref = mission.sample(7.0)
    assert ref.phase == "track"
    np.testing.assert_array_equal(ref.xi_d, traj.sample(0.0).xi_d)
    assert mission.sample(0.0).phase == "track"  # before t0 counts as t0


def test_zero_length_approach_when_already_there():
    traj = Lemniscate()
    mission = started(traj, xi_start=traj.sample(0.0).xi_d + 1e-8, t0=5.0)
    assert mission.phase_times[0] == 5.0
    assert mission.sample(5.0).phase == "track"


def test_approach_needs_xi_start():
    with pytest.raises(ValueError, match="xi_start"):
        Mission(Lemniscate()).start(0.0)


def test_restart_plans_a_new_approach():
    mission = started(t0=100.0)
    mission.start(500.0, np.array([0.0, 0.0, 1.0]))
    ref = mission.sample(500.0)
    assert ref.phase == "approach"
    np.testing.assert_array_equal(ref.xi_d, [0.0, 0.0, 1.0])


def test_endless_trajectory_never_reaches_station():
    mission = started(Station(point=(1.0, 1.0, 2.0)))
    t_track, t_station, t_end = mission.phase_times
    assert math.isfinite(t_track) and t_station == math.inf and t_end == math.inf
    assert mission.sample(1e9).phase == "track"


# ------------------------------------------------------------ config


def test_make_trajectory_builds_each_kind():
    lem = make_trajectory({"kind": "lemniscate", "time_scale": 5.0, "origin": [0, 0, 2]})
    assert lem == Lemniscate(time_scale=5.0)
    helix = make_trajectory({"kind": "helix", "centre": [1, 2, 3], "radius": 0.5, "omega": -0.1, "duration": 20})
    assert helix == Helix(centre=(1.0, 2.0, 3.0), radius=0.5, omega=-0.1, duration=20.0)
    station = make_trajectory({"kind": "station", "point": [1, 2, 3], "duration": 4.0})
    assert station == Station(point=(1.0, 2.0, 3.0), duration=4.0)
    assert make_trajectory({"kind": "station", "point": [0, 0, 1], "duration": math.inf}).duration == math.inf


def test_make_mission_builds_and_defaults():
    cfg = {"trajectory": {"kind": "lemniscate"}, "approach_speed": 0.3, "station_time": 4, "approach": False}
    mission = make_mission(cfg)
    assert isinstance(mission.trajectory, Lemniscate)
    assert (mission.approach_speed, mission.station_time, mission.approach) == (0.3, 4.0, False)
    mission = make_mission({"trajectory": {"kind": "helix"}})
    assert (mission.approach_speed, mission.station_time, mission.approach) == (0.5, 10.0, True)


TRAJECTORY_ERRORS = [
    ({"kind": "foo"}, "trajectory.kind: unknown 'foo', allowed: helix, lemniscate, multisine, station"),
    ({"time_scale": 2.0}, "trajectory.kind: missing, allowed: helix, lemniscate, multisine, station"),
    ({"kind": "lemniscate", "speed": 2.0}, "trajectory.speed: unknown key, allowed: amplitude_x,"),
    ({"kind": "lemniscate", "time_scale": "fast"}, "trajectory.time_scale: must be a number, got str 'fast'"),
    ({"kind": "lemniscate", "time_scale": True}, "trajectory.time_scale: must be a number, got bool"),
    ({"kind": "lemniscate", "time_scale": -1}, "trajectory.time_scale: must be > 0, got -1"),
    ({"kind": "lemniscate", "time_scale": 0.0}, "trajectory.time_scale: must be > 0, got 0.0"),
    ({"kind": "lemniscate", "omega_y": math.nan}, "trajectory.omega_y: must be a number, got nan"),
    ({"kind": "lemniscate", "origin": [0, 0]}, "trajectory.origin: must be a list of 3 numbers, got 2 items"),
    ({"kind": "lemniscate", "origin": 2.0}, "trajectory.origin: must be a list of 3 numbers, got float"),
    ({"kind": "lemniscate", "origin": [0, "a", 2]}, "trajectory.origin[1]: must be a number, got str 'a'"),
    ({"kind": "lemniscate", "origin": [0, 0, math.inf]}, "trajectory.origin[2]: must be finite, got inf"),
    ({"kind": "lemniscate", "duration": -3}, "trajectory.duration: must be > 0 (inf allowed), got -3"),
    ({"kind": "helix", "radius": -0.5}, "trajectory.radius: must be >= 0, got -0.5"),
    ({"kind": "helix", "centre": [1, 2, 3, 4]}, "trajectory.centre: must be a list of 3 numbers, got 4 items"),
    ({"kind": "station"}, "trajectory.point: missing (required for kind 'station')"),
    (
        {"kind": "station", "point": [1, 2, 3], "radius": 1},
        "trajectory.radius: unknown key, allowed: duration, kind, point",
    ),
]


@pytest.mark.parametrize("cfg, message", TRAJECTORY_ERRORS)
def test_make_trajectory_errors_name_the_key_path(cfg, message):
    with pytest.raises(ValueError) as err:
        make_trajectory(cfg)
    assert str(err.value).startswith(message)


def test_make_trajectory_error_uses_the_given_path():
    with pytest.raises(ValueError, match=r"^mission\.trajectory\.time_scale: must be > 0, got -1$"):
        make_trajectory({"kind": "lemniscate", "time_scale": -1}, path="mission.trajectory")
    with pytest.raises(ValueError, match=r"^trajectory: must be a table \(dict\), got list$"):
        make_trajectory([1, 2, 3])


MISSION_ERRORS = [
    ({}, "trajectory: missing (required)"),
    ({"trajectory": {"kind": "foo"}}, "trajectory.kind: unknown 'foo', allowed: helix, lemniscate, multisine, station"),
    ({"trajectory": {"kind": "lemniscate", "time_scale": -1}}, "trajectory.time_scale: must be > 0, got -1"),
    (
        {"trajectory": {"kind": "helix"}, "speed": 1},
        "speed: unknown key, allowed: approach, approach_speed, ramp_time, station_time, trajectory",
    ),
    ({"trajectory": {"kind": "helix"}, "approach_speed": 0}, "approach_speed: must be > 0, got 0"),
    ({"trajectory": {"kind": "helix"}, "approach_speed": "1"}, "approach_speed: must be a number, got str '1'"),
    ({"trajectory": {"kind": "helix"}, "station_time": -1.0}, "station_time: must be >= 0, got -1.0"),
    ({"trajectory": {"kind": "helix"}, "approach": 1}, "approach: must be true or false, got 1"),
    ({"trajectory": "helix"}, "trajectory: must be a table (dict), got str"),
]


@pytest.mark.parametrize("cfg, message", MISSION_ERRORS)
def test_make_mission_errors_name_the_key_path(cfg, message):
    with pytest.raises(ValueError) as err:
        make_mission(cfg)
    assert str(err.value) == message
    with pytest.raises(ValueError) as err:
        make_mission(cfg, path="mission")
    assert str(err.value) == f"mission.{message}"


def test_multisine_derivatives_ramp_and_distinct_frequencies():
    from companion.trajectory import Multisine

    m = Multisine(centre=(1.0, 2.0, 3.0), duration=60.0)
    r0 = m.sample(0.0)
    assert np.allclose(r0.xi_d, [1.0, 2.0, 3.0]) and np.allclose(r0.xi_d_dot, 0.0)  # starts at rest
    h = 1e-5
    for t in (0.7, 2.5, 4.99, 5.01, 17.3, 55.0):
        a, b, c = m.sample(t - h), m.sample(t), m.sample(t + h)
        assert np.allclose((c.xi_d - a.xi_d) / (2 * h), b.xi_d_dot, atol=1e-8)
        assert np.allclose((c.xi_d_dot - a.xi_d_dot) / (2 * h), b.xi_d_ddot, atol=1e-7)
    w = m._w.ravel()
    assert len(set(np.round(w, 12))) == w.size  # no two axes share a frequency
    with pytest.raises(ValueError, match="f_max"):
        Multisine(f_min=0.5, f_max=0.1)


@pytest.mark.parametrize("kwargs", [{"time_scale": 1e308}, {"omega_x": 1e200}, {"amplitude_y": 1e308, "omega_y": 10.0}])
def test_lemniscate_refuses_factors_past_the_largest_float_naming_time_scale(kwargs):
    # (omega k)^2 = (0.02 * 1e308)^2 and (1e200)^2 overflow; A omega k = 1e308 * 10 overflows
    with pytest.raises(ValueError, match=r"^time_scale: .*overflows"):
        Lemniscate(**kwargs)


def test_lemniscate_just_below_the_overflow_still_builds():
    # omega_z k = 0.1 * 1e150 = 1e149: squared 1e298, finite
    traj = Lemniscate(time_scale=1e150)
    assert math.isfinite(traj._k[3].min())
