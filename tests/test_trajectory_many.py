"""``Trajectory.sample_many`` / ``Mission.sample_many``: the whole reference ahead of a run, row by row
equal to ``sample`` (issue 14, lockstep)."""

import math

import numpy as np
import pytest

from companion.trajectory import Helix, Lemniscate, Mission, Multisine, ReferenceTable, Station
from companion.trajectory.logged import LoggedReference

TRAJECTORIES = {
    "lemniscate": Lemniscate(),
    "lemniscate_5x": Lemniscate(time_scale=5.0, origin=(0.3, -0.2, 2.5)),
    "helix": Helix(radius=0.8, omega=-0.3, climb_rate=0.05, phase=0.4),
    "station": Station((1.0, 2.0, 3.0)),
    "multisine": Multisine(),
    "logged": LoggedReference(
        np.linspace(0.0, 10.0, 101),
        np.column_stack([np.sin(np.linspace(0, 3, 101)), np.cos(np.linspace(0, 2, 101)), np.linspace(1, 2, 101)]),
        np.full((101, 3), 0.1),
    ),
}


def _assert_rows_equal(table: ReferenceTable, sample, times) -> None:
    assert len(table) == len(times)
    np.testing.assert_array_equal(table.t, times)
    for k, t in enumerate(times):
        ref = sample(float(t))
        for name in ("xi_d", "xi_d_dot", "xi_d_ddot"):
            np.testing.assert_allclose(getattr(table, name)[k], getattr(ref, name), rtol=1e-12, atol=1e-12)
        assert table.phase[k] == ref.phase
        row = table[k]
        np.testing.assert_array_equal(row.xi_d, table.xi_d[k])


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_sample_many_equals_sample_per_point(name):
    traj = TRAJECTORIES[name]
    rng = np.random.default_rng(7)
    span = traj.duration if math.isfinite(traj.duration) else 100.0
    times = np.concatenate([np.arange(0, 3000) * 0.01, rng.uniform(-1.0, 1.2 * span, 500)])
    _assert_rows_equal(traj.sample_many(times), traj.sample, times)


@pytest.mark.parametrize("name", ["lemniscate_5x", "helix"])
def test_vectorised_tables_are_bit_for_bit(name):
    """The closed-form trajectories evaluate the same floating-point operations per row as ``sample``."""
    traj = TRAJECTORIES[name]
    times = np.arange(6283) * 0.01
    tab = traj.sample_many(times)
    for k in range(0, len(times), 7):
        ref = traj.sample(float(times[k]))
        assert np.array_equal(tab.xi_d[k], ref.xi_d) and np.array_equal(tab.xi_d_dot[k], ref.xi_d_dot)
        assert np.array_equal(tab.xi_d_ddot[k], ref.xi_d_ddot)


def test_mission_sample_many_covers_every_phase():
    traj = Lemniscate(time_scale=20.0)
    mission = Mission(traj, approach_speed=0.5, station_time=3.0)
    mission.start(1.0, xi_start=traj.sample(0.0).xi_d + [0.4, -0.3, 0.2])
    t_track, t_station, t_end = mission.phase_times
    times = np.concatenate([[0.0, 0.5], np.linspace(1.0, t_end + 2.0, 4001), [t_track, t_station, t_end]])
    tab = mission.sample_many(times)
    assert set(tab.phase) == {"approach", "track", "station", "done"}
    _assert_rows_equal(tab, mission.sample, times)


def test_mission_without_approach_and_endless_trajectory():
    mission = Mission(Helix(duration=math.inf), approach=False)
    mission.start(0.0)
    times = np.arange(2000) * 0.01
    tab = mission.sample_many(times)
    assert set(tab.phase) == {"track"}
    _assert_rows_equal(tab, mission.sample, times)


def test_table_is_read_only_and_checked():
    tab = Lemniscate().sample_many([0.0, 1.0])
    with pytest.raises(ValueError):
        tab.xi_d[0, 0] = 1.0
    with pytest.raises(ValueError, match="phase"):
        ReferenceTable(np.zeros(2), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), ("track", "flying"))
    with pytest.raises(ValueError, match="xi_d"):
        ReferenceTable(np.zeros(2), np.zeros((3, 3)), np.zeros((2, 3)), np.zeros((2, 3)), ("track",) * 2)
