"""The lockstep run's log written in blocks (``FusedCycle.run`` keeping the diagnostics, ``write_cycles``) against
the same run logged a cycle at a time (``log_per_cycle=True``: ``Controller.step``, ``FusedCycle.finish``, a
``CycleRecord`` and ``write_cycle`` per cycle), and the plants and controllers that keep the per-cycle path."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

import hil.lockstep as lockstep
from companion.control.kernels import DIAGNOSTICS
from companion.record import FlightLogWriter, read_log
from hil.lockstep import Experiment, run_experiment
from hil.plant.cycle import FusedCycle

pytestmark = pytest.mark.filterwarnings("ignore::numba.NumbaExperimentalFeatureWarning")


@pytest.fixture
def same_clock(monkeypatch):
    """The lockstep's writer with a fixed start time and no time-driven flush: two runs write the same file."""
    monkeypatch.setattr(
        lockstep, "FlightLogWriter", functools.partial(FlightLogWriter, start_epoch_ns=10**18, flush_interval_s=1e6)
    )


def _same(a, b) -> bool:
    """Decoded values equal, NaN where NaN."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)
    return a == b


def _fly_both(tmp_path, exp: Experiment):
    paths = {}
    for per_cycle in (True, False):
        paths[per_cycle] = tmp_path / f"{'cycles' if per_cycle else 'blocks'}.mcap"
        res = run_experiment(exp, log_path=paths[per_cycle], log_per_cycle=per_cycle)
    return res, read_log(paths[True]), read_log(paths[False]), paths


CASES = [
    Experiment(compensator="lsmc", time_scale=5.0, duration_s=12.0, seed=3),  # across a noise-block refill
    Experiment(compensator="kinematic", time_scale=5.0, duration_s=3.0, predict=False),
    Experiment(compensator="inverse_dynamics", time_scale=5.0, duration_s=3.0, wind_kmh=20.0),
    Experiment(compensator="smc", time_scale=10.0, duration_s=2.5, noise=False, rate_hz=200.0),
]


@pytest.mark.parametrize("exp", CASES, ids=lambda e: e.compensator)
def test_the_block_log_is_the_per_cycle_log(tmp_path, same_clock, exp):
    res, per_cycle, blocks, paths = _fly_both(tmp_path, exp)
    n = res.arrays["t"].shape[0]
    assert len(blocks.cycles) == len(per_cycle.cycles) == n == blocks.cycles_written
    for a, b in zip(per_cycle.cycles, blocks.cycles, strict=True):  # every field, the diagnostics included
        assert _same(a, b), a["cycle"]
    names = {name for name, _shape in DIAGNOSTICS[exp.compensator]}
    assert all(c.get("diag", {}).keys() == names for c in blocks.cycles)  # kinematic: none
    assert blocks.events == per_cycle.events and len(blocks.events) == 3  # start, end, the writer's summary
    # the Foxglove mirror and everything else: the same file, byte for byte
    assert paths[False].read_bytes() == paths[True].read_bytes()
    # and the log holds the run's own numbers
    arr = blocks.arrays()
    for key in ("mu_ref", "mu_c", "xi", "xi_tilde", "q", "mu", "xi_true"):
        assert np.array_equal(arr[key], res.arrays[key], equal_nan=True), key


def test_the_block_log_holds_each_cycles_diagnostics(tmp_path):
    # not the last cycle's repeated, nor a neighbour's: the diagnostics of cycle k are those of the step of cycle k
    exp = Experiment(compensator="lsmc", time_scale=5.0, duration_s=1.5)
    run_experiment(exp, log_path=tmp_path / "run.mcap")
    arr = read_log(tmp_path / "run.mcap").arrays()
    s = arr["diag.s"]
    assert s.shape == (150, 7) and arr["diag.gad"].shape == (150, 7, 25)
    assert len({row.tobytes() for row in s}) > 140 and len({g.tobytes() for g in arr["diag.gad"]}) > 140
    # the block buffer is reused: a block's last rows are not the next block's (blocks of n // 50 = 3 cycles here)
    assert not any(np.array_equal(s[k], s[k + 3]) for k in range(0, 147, 3))


def test_the_block_path_is_taken_with_a_compiled_step_only(tmp_path, monkeypatch):
    calls: list[bool] = []
    run = FusedCycle.run

    def spy(self, ctl, xi_d, xi_d_dot, k0, k1, diag=None):
        calls.append(diag is not None)
        return run(self, ctl, xi_d, xi_d_dot, k0, k1, diag)

    monkeypatch.setattr(FusedCycle, "run", spy)
    exp = Experiment(compensator="smc", time_scale=5.0, duration_s=1.0)
    run_experiment(exp, log_path=tmp_path / "a.mcap")
    assert calls and all(calls)
    calls.clear()
    run_experiment(exp, log_path=tmp_path / "b.mcap", log_per_cycle=True)
    assert not calls


@pytest.mark.parametrize(
    "exp",
    [
        Experiment(compensator="lsmc", time_scale=5.0, duration_s=2.0, cycle="generic"),
        Experiment(compensator="smc", time_scale=5.0, duration_s=1.0, plant="rigid"),
    ],
    ids=["generic cycle", "rigid plant"],
)
def test_the_other_cycles_still_log_every_cycle(tmp_path, exp):
    res = run_experiment(exp, log_path=tmp_path / "run.mcap")
    log = read_log(tmp_path / "run.mcap")
    arr = log.arrays()
    n = res.arrays["t"].shape[0]
    assert len(log.cycles) == n and np.array_equal(arr["cycle"], np.arange(n))
    for key in ("mu_ref", "mu_c", "xi", "xi_tilde", "q", "mu"):
        assert np.array_equal(arr[key], res.arrays[key]), key
    names = {name for name, _shape in DIAGNOSTICS[exp.compensator]}
    assert all(c["diag"].keys() == names for c in log.cycles)
    # the same numbers as the block path's log of the fused cycle (the generic cycle gives the same bits)
    if exp.cycle == "generic":
        run_experiment(replace(exp, cycle="auto"), log_path=tmp_path / "fused.mcap")
        fused = read_log(tmp_path / "fused.mcap").cycles
        assert all(_same(a, b) for a, b in zip(log.cycles, fused, strict=True))


def test_a_controller_without_a_compiled_step_logs_a_cycle_at_a_time(tmp_path, monkeypatch):
    from companion.control import controller as controller_mod

    make = lockstep.make_controller

    def readable(*args, **kwargs):
        ctl = make(*args, **kwargs)
        ctl._compiled = None  # the readable numpy path (as without numba)
        return ctl

    monkeypatch.setattr(lockstep, "make_controller", readable)
    assert controller_mod.Controller.path.fget is not None
    exp = Experiment(compensator="inverse_dynamics", time_scale=5.0, duration_s=1.0)
    res = run_experiment(exp, log_path=tmp_path / "run.mcap")
    log = read_log(tmp_path / "run.mcap")
    assert np.array_equal(log.arrays()["mu_ref"], res.arrays["mu_ref"]) and len(log.cycles) == 100
    assert all(c["diag"].keys() == {"mu_tilde", "sigma"} for c in log.cycles)


def test_blocks_shorter_than_the_progress_step_log_the_same(tmp_path, same_clock, monkeypatch):
    exp = Experiment(compensator="lsmc", time_scale=5.0, duration_s=4.0)  # progress every 8 cycles
    run_experiment(exp, log_path=tmp_path / "cycles.mcap", log_per_cycle=True)
    monkeypatch.setattr(lockstep, "LOG_BLOCK", 3)
    done: list[float] = []
    run_experiment(exp, log_path=tmp_path / "blocks.mcap", progress=done.append)
    assert (tmp_path / "blocks.mcap").read_bytes() == (tmp_path / "cycles.mcap").read_bytes()
    assert 45 <= len(done) <= 60 and done == sorted(done) and done[-1] == 1.0
