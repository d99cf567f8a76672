"""The free-space check of `companion run` (issue 12, item 7): how many bytes a flight's log takes, measured
again here, and the refusal to start without them (exit 2, one line)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from collections import namedtuple
from pathlib import Path

import pytest

from companion.config import example_path, load_config
from companion.record import read_log
from companion.record.writer import BYTES_PER_CYCLE, log_bytes
from companion.runtime.app import check_log_space, flight_seconds
from hil.lockstep import Experiment, run_experiment
from hil.sitl import dump_toml

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("compensator", sorted(BYTES_PER_CYCLE["lz4"]))
def test_log_bytes_cover_a_measured_log(tmp_path, compensator):
    """A 10 s lockstep log at 100 Hz: the estimate covers it, and is not more than 25 % above it."""
    path = tmp_path / f"{compensator}.mcap"
    run_experiment(Experiment(compensator=compensator, time_scale=5.0, duration_s=10.0), log_path=path)
    n = len(read_log(path).cycles)
    size = path.stat().st_size
    estimate = log_bytes(compensator, 100.0, n / 100.0)
    print(f"\n{compensator}: {size} bytes, {n} cycles ({size / n:.0f} a cycle), estimate {estimate / size:.3f}x that")
    assert size <= estimate <= 1.25 * size


def test_flight_seconds_of_the_examples():
    sitl = load_config(example_path("sitl"))
    # approach bound: fence diagonal sqrt(20^2 + 20^2 + 7.5^2) m at 0.5 m/s, minimum-jerk peak 1.875
    approach = 1.875 * (20**2 + 20**2 + 7.5**2) ** 0.5 / 0.5
    # track: the figure's 60 s and its 2 s of ramps (trajectory.ramp_time)
    assert flight_seconds(sitl) == pytest.approx(approach + 60.0 + 2.0 + 5.0 + 120.0)
    air = load_config(example_path("airframe"))
    assert flight_seconds(air) == pytest.approx(approach + 2 * 3.141592653589793 / 0.02 + 2.0 + 10.0 + 120.0)


Usage = namedtuple("Usage", "total used free")


def test_check_log_space_says_what_is_needed(tmp_path, monkeypatch):
    cfg = load_config(example_path("sitl"))
    needed = cfg.log.min_free_factor * log_bytes("lsmc", 100.0, flight_seconds(cfg), cfg.log.compression)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**12, 0, 2_000_000))
    problem = check_log_space(cfg)
    assert problem.startswith(f"{cfg.log.dir} has 2.0 MB free, the configured flight needs {needed / 1e6:.1f} MB")
    assert "log.min_free_factor 2" in problem and "\n" not in problem
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**12, 0, int(needed)))
    assert check_log_space(cfg) == ""


def run_config(tmp_path: Path, log_dir: Path, **log) -> subprocess.CompletedProcess:
    data = tomllib.loads(example_path("sitl").read_text())
    data["log"].update(dir=str(log_dir), **log)
    cfg = tmp_path / "sitl.toml"
    cfg.write_text(dump_toml(data))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--sim"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_companion_run_refuses_a_flight_the_disk_cannot_hold(tmp_path):
    """Whatever the disk: an endless mission counted as a day, times 100 (petabytes)."""
    data = tomllib.loads(example_path("sitl").read_text())
    assert data["trajectory"]["trajectory"]["kind"] == "lemniscate"
    r = run_config(tmp_path, tmp_path / "logs", min_free_factor=100.0, margin_s=86400.0)
    assert r.returncode == 2 and r.stdout == "", r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("companion run: log.dir: ")
    assert "MB free, the configured flight needs" in r.stderr and "Traceback" not in r.stderr
    assert not list((tmp_path / "logs").glob("*.mcap"))


def test_companion_run_refuses_to_start_on_a_3_mb_tmpfs(tmp_path):
    mnt = tmp_path / "logs"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({(r.stderr or r.stdout).strip()}); needs root")
    try:
        r = run_config(tmp_path, mnt)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    cfg = load_config(example_path("sitl"))
    needed = cfg.log.min_free_factor * log_bytes("lsmc", 100.0, flight_seconds(cfg), cfg.log.compression)
    assert (
        f"companion run: log.dir: {mnt} has 3.1 MB free, the configured flight needs {needed / 1e6:.1f} MB" in r.stderr
    )
    print("\n" + r.stderr.strip())
