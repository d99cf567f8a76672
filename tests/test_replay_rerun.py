"""``companion replay --rerun``: what-if runs of another compensator against a log."""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from test_replay import LOCKSTEP, flight_like_log, run_cli

from companion.replay.loader import PLOT_FIELDS, load_log
from companion.replay.rerun import RerunError, load_gains
from companion.trajectory.logged import LoggedReference
from hil.lockstep import Experiment, initial_state, run_experiment
from hil.rerun import rerun


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "lsmc.mcap"
    return run_experiment(LOCKSTEP, log_path=path), path


def test_rerun_of_a_lockstep_log_compares_with_what_flew(lockstep, tmp_path, capsys):
    res, path = lockstep
    code, out, err = run_cli(capsys, path, "--rerun", "smc", "--json", "--plots", tmp_path / "figs")
    assert code == 0, err
    rows = orjson.loads(out)["rerun"]
    assert [r["label"] for r in rows] == ["flown lsmc[default] (log)", "rerun smc[default] (sim, same experiment)"]
    assert rows[0]["metrics"]["ise_total"] == pytest.approx(res.metrics["measured"].ise_total, abs=1e-9)
    smc = run_experiment(Experiment(compensator="smc", time_scale=5.0, duration_s=40.0))
    assert rows[1]["metrics"]["ise_total"] == pytest.approx(smc.metrics["measured"].ise_total, abs=1e-12)
    assert {"lsmc_rerun_errors.png", "lsmc_rerun_ise.png"} <= {p.name for p in (tmp_path / "figs").iterdir()}
    code, text, _ = run_cli(capsys, path, "--rerun", "smc")
    assert "what-if rerun:" in text and "rerun smc[default]" in text


def test_rerunning_the_flown_controller_reproduces_the_log(lockstep):
    _, path = lockstep
    flown, again = rerun(load_log(path, PLOT_FIELDS), "lsmc")
    assert again.metrics == flown.metrics and again.metrics_true == flown.metrics_true
    assert np.array_equal(again.xi_tilde, flown.xi_tilde)


def test_gains_file_sets_preset_and_overrides(lockstep, tmp_path, capsys):
    _, path = lockstep
    gains = tmp_path / "gains.toml"
    gains.write_text('preset = "paper"\n[gains]\nk_d = [10.0, 10.0, 10.0, 10.0, 1.5, 1.5, 1.5]\n')
    assert load_gains(gains) == ("paper", {"k_d": [10.0, 10.0, 10.0, 10.0, 1.5, 1.5, 1.5]})
    code, out, err = run_cli(capsys, path, "--rerun", "lsmc", "--gains", gains, "--json")
    assert code == 0, err
    assert orjson.loads(out)["rerun"][1]["label"].startswith("rerun lsmc[paper,k_d=")
    runtime = tmp_path / "airframe.toml"
    runtime.write_text('[control]\npreset = "default"\n[control.gains]\nk_c = 0.2\n')
    assert load_gains(runtime) == ("default", {"k_c": 0.2})


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rerun", "pid"], "--rerun: unknown controller 'pid', allowed: kinematic, inverse_dynamics, smc, lsmc"),
        (["--rerun", "lsmc", "--gains", "GAINS"], "gains.k_zz: unknown gain for lsmc"),
        (["--rerun", "lsmc", "--gains", "BROKEN"], "--gains"),
        (["--gains", "GAINS"], "--gains needs --rerun"),
    ],
)
def test_rerun_errors_exit_2(lockstep, tmp_path, capsys, argv, message):
    _, path = lockstep
    (tmp_path / "g.toml").write_text("k_zz = 1.0\n")
    (tmp_path / "b.toml").write_text("k_zz = = 1\n")
    argv = [a.replace("GAINS", str(tmp_path / "g.toml")).replace("BROKEN", str(tmp_path / "b.toml")) for a in argv]
    code, out, err = run_cli(capsys, path, *argv)
    assert code == 2 and out == "" and message in err and err.count("\n") == 1


def test_rerun_of_a_flight_log_flies_the_logged_reference(lockstep, tmp_path):
    res, _ = lockstep
    path = flight_like_log(tmp_path / "flight.mcap", res, n_ready=150)
    traces = rerun(load_log(path, PLOT_FIELDS), "kinematic", transient_s=30.0)
    assert [t.label for t in traces] == [
        "flown lsmc[default] (log)",
        "flown controller lsmc[default] (sim, logged reference)",
        "rerun kinematic[default] (sim, logged reference)",
    ]
    flown, sim_flown, what_if = traces
    assert flown.metrics["ise_total"] == pytest.approx(res.metrics["measured"].ise_total, rel=1e-9)
    assert len(sim_flown.t) == len(what_if.t) == 3999 and sim_flown.t[0] == 0.0
    # the log came from this simulated world (same seed): from the logged state along the rebuilt
    # reference the flown controller flies it again almost exactly
    assert sim_flown.metrics["ise_total"] == pytest.approx(flown.metrics["ise_total"], rel=1e-3)
    assert sim_flown.metrics["rms_post"] == pytest.approx(flown.metrics["rms_post"], rel=0.02)
    # the kinematic controller alone tracks worse after the transient, as in the paper
    assert what_if.metrics["ise_post_total"] > sim_flown.metrics["ise_post_total"]


def test_a_log_without_tracking_cannot_be_rerun(lockstep, tmp_path):
    res, _ = lockstep
    path = flight_like_log(tmp_path / "ground.mcap", res, n_track=0)
    with pytest.raises(RerunError, match="no tracking cycles"):
        rerun(load_log(path, PLOT_FIELDS), "lsmc")


def test_the_loop_given_the_experiments_own_trajectory_and_start_is_the_loop():
    # what a rerun passes (a trajectory and an initial state) changes nothing else in the loop
    exp = Experiment(compensator="smc", time_scale=5.0, duration_s=3.0)
    ref = run_experiment(exp)
    q0 = initial_state(exp, exp.plant_config().true_params)
    got = run_experiment(exp, trajectory=exp.trajectory(), q0=q0, mu0=np.zeros(7))
    assert got.arrays.keys() == ref.arrays.keys()
    for k, v in got.arrays.items():
        assert np.array_equal(v, ref.arrays[k]), k
    # and they are used: another start gives another run
    moved = run_experiment(exp, trajectory=exp.trajectory(), q0=q0 + [0.1, 0, 0, 0, 0, 0, 0], mu0=np.zeros(7))
    assert not np.array_equal(moved.arrays["q"], ref.arrays["q"])


def test_rerun_of_a_flight_log_is_the_lockstep_loop_along_the_logged_reference(lockstep, tmp_path):
    # the rows of a flight-log rerun are exactly run_experiment's along the reference and from the state
    # read back from the log, at the logged rate: one loop serves compare and replay --rerun
    res, _ = lockstep
    path = flight_like_log(tmp_path / "flight.mcap", res, n_ready=150, n_track=500)
    rl = load_log(path, PLOT_FIELDS)
    _, *sims = rerun(rl, "smc", transient_s=2.0)
    c = rl.columns
    seg = np.flatnonzero(c["state"] == "tracking")
    t = c["t"][seg] - c["t"][seg[0]]
    ref = LoggedReference(t, c["xi_d"][seg], c["xi_d_dot"][seg])
    assert [s.label for s in sims] == [
        "flown controller lsmc[default] (sim, logged reference)",
        "rerun smc[default] (sim, logged reference)",
    ]
    for sim, compensator in zip(sims, ("lsmc", "smc"), strict=True):
        exp = Experiment(compensator=compensator, rate_hz=100.0, duration_s=ref.duration, transient_s=2.0)
        want = run_experiment(exp, trajectory=ref, q0=c["q"][seg[0]], mu0=np.nan_to_num(c["mu"][seg[0]]))
        assert np.array_equal(sim.t, want.arrays["t"]) and np.array_equal(sim.xi_tilde, want.arrays["xi_tilde"])
        assert sim.metrics == want.metrics["measured"].to_dict()
        assert sim.metrics_true == want.metrics["true"].to_dict()


def test_logged_reference_interpolates_position_velocity_and_acceleration():
    traj = Experiment(time_scale=5.0).trajectory()
    ts = np.arange(0.0, 5.0, 0.01)
    samples = [traj.sample(t) for t in ts]
    ref = LoggedReference(ts, np.array([s.xi_d for s in samples]), np.array([s.xi_d_dot for s in samples]))
    assert ref.duration == pytest.approx(4.99)
    for t in (0.0, 0.37, 0.375, 2.0, 4.99):
        got, want = ref.sample(t), traj.sample(t)
        assert np.allclose(got.xi_d, want.xi_d, atol=1e-10)
        assert np.allclose(got.xi_d_dot, want.xi_d_dot, atol=1e-7)
        if t < 4.99:
            assert np.allclose(got.xi_d_ddot, want.xi_d_ddot, atol=1e-3)
    end = ref.sample(10.0)
    assert np.array_equal(end.xi_d, samples[-1].xi_d) and not end.xi_d_dot.any()
    with pytest.raises(ValueError, match="needs >= 2 increasing samples"):
        LoggedReference(ts[:1], np.zeros((1, 3)), np.zeros((1, 3)))
