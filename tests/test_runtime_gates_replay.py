"""Both shared real-PX4 flights (tests/data/px4_flights) replayed through the plausibility gates: no glitch.

The estimate arrives as LOCAL_POSITION_NED does (~50 Hz, no counter); the reset counter as ODOMETRY
carries it (~30 Hz: the counter visible at a sample is the one of the newest ODOMETRY tick at or
before it), so a reset's jump usually arrives before its counter and must wait for it.
"""

from __future__ import annotations

import csv
import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from companion.links import frames
from companion.links.base import VehicleSample
from companion.runtime.gates import HOLD_PLAUSIBILITY, HOLD_RESET, GateLimits, TrackingErrorMonitor, VehicleGate

DATA = Path(__file__).parent / "data" / "px4_flights"
ODOMETRY_PERIOD_S = 1.0 / 30.0
RX_LATENCY_S = 0.001  # the cycle that reads a sample runs this long after its reception


def load(name: str) -> dict[str, np.ndarray]:
    with gzip.open(DATA / f"{name}.csv.gz", "rt") as f:
        r = csv.reader(f)
        head = next(r)
        rows = [[float(x) for x in row] for row in r]
    a = np.array(rows)
    return {k: a[:, i] for i, k in enumerate(head)}


def replay(d: dict[str, np.ndarray], lim: GateLimits):
    g = VehicleGate(lim)
    t = d["t_s"]
    odo_t = np.arange(t[0], t[-1] + ODOMETRY_PERIOD_S, ODOMETRY_PERIOD_S)
    glitches, causes = [], []
    for k in range(len(t)):
        j = np.searchsorted(t, odo_t[np.searchsorted(odo_t, t[k], side="right") - 1], side="right") - 1
        counter = int(d["reset_counter"][max(j, 0)])
        v = VehicleSample(
            position=frames.ned_to_enu((d["x"][k], d["y"][k], d["z"][k])),
            velocity=frames.ned_to_enu((d["vx"][k], d["vy"][k], d["vz"][k])),
            t_position=t[k],
            yaw=frames.yaw_ned_to_enu(d["heading"][k]),
            yaw_rate=frames.yaw_rate_ned_to_enu(d["yaw_rate_frd"][k]),
            t_attitude=t[k],
            reset_counter=counter,
            t_reset_counter=t[k],
        )
        r = g.step(v, t[k] + RX_LATENCY_S)
        glitches += [(round(t[k], 2), tr.reason) for tr in r.triggers]
        causes.append(r.hold_cause)
    return g, glitches, causes


@pytest.mark.parametrize("name", ["lsmc", "kinematic"])
def test_the_shared_flights_pass_the_gates(name):
    d = load(name)
    g, glitches, causes = replay(d, GateLimits.from_config(_default_config()))
    assert glitches == [], glitches
    t = d["t_s"]
    held = t[np.array([c == HOLD_RESET for c in causes])]
    print(f"{name}: {g.resets} announced resets, {held.size} samples holding, at {np.unique(np.round(held, 0))} s")
    if name == "lsmc":  # the 0.73 rad heading reset at 26.4 s: announced -> holding, then resumed
        k = int(np.argmax((np.diff(d["heading_reset_counter"]) > 0) & (t[1:] > 20)))
        assert abs(t[k + 1] - 26.44) < 0.05 and abs(d["delta_heading"][k + 1] - 0.73) < 0.01
        during = [c for tt, c in zip(t, causes, strict=True) if t[k + 1] - 0.001 <= tt <= t[k + 1] + 0.5]
        assert HOLD_RESET in during
        after = [c for tt, c in zip(t, causes, strict=True) if t[k + 1] + 1.2 <= tt <= t[k + 1] + 3.0]
        assert after and all(c == "" for c in after)


@pytest.mark.parametrize("name", ["lsmc", "kinematic"])
def test_the_shared_flights_pass_the_gates_with_receive_jitter(name):
    """Receive times 1-16 ms after the sample (MAVSDK delivers in bursts on a loaded machine): still no glitch."""
    d = load(name)
    rng = np.random.default_rng(0)
    d["t_s"] = np.maximum.accumulate(d["t_s"] + rng.uniform(0.001, 0.016, d["t_s"].size))
    _, glitches, _ = replay(d, GateLimits.from_config(_default_config()))
    assert glitches == [], glitches


def test_the_replay_can_fail():
    """Without the counter the same flight's heading reset is a glitch; tighter margins find more."""
    d = load("lsmc")
    d["reset_counter"] = np.zeros_like(d["reset_counter"])  # the counter never changes: nothing announced
    _, glitches, causes = replay(d, GateLimits())
    assert any("yaw jumped" in why for _, why in glitches), glitches
    assert HOLD_PLAUSIBILITY in causes
    d = load("kinematic")
    _, glitches, _ = replay(d, GateLimits(position_margin_m=0.001, velocity_margin_mps=0.001))
    assert glitches


def _default_config():
    from companion.config import example_path, load_config

    return load_config(example_path("sitl"))


def test_heading_reset_is_not_wrapped_wrong():
    assert math.isclose(frames.wrap_angle(3.0 + 0.73), 3.73 - 2 * math.pi)


def test_the_shared_flights_tracking_errors_stay_below_the_default_failsafe():
    """The four real-PX4 flights' end-effector errors (max 1.28 m) never fire the default 2 m / 1 s trigger."""
    lim = GateLimits.from_config(_default_config())
    with gzip.open(DATA / "tracking_error.csv.gz", "rt") as f:
        rows = list(csv.DictReader(f))
    flights = sorted({r["flight"] for r in rows})
    assert len(flights) == 4
    worst = 0.0
    for name in flights:
        m = TrackingErrorMonitor(lim)
        errs = [(float(r["t_s"]), float(r["err_m"])) for r in rows if r["flight"] == name]
        fired = [t for t, e in errs if m.step(t, e) is not None]
        assert fired == [], (name, fired[:3])
        worst = max(worst, max(e for _, e in errs))
    assert 1.0 < worst < lim.tracking_error_max_m  # the data is what the README says; the bound has margin
    # and the trigger can fire on this data: a bound below the flights' error does
    m = TrackingErrorMonitor(GateLimits(tracking_error_max_m=0.5, tracking_error_time_s=0.5))
    assert any(m.step(float(r["t_s"]), float(r["err_m"])) for r in rows if r["flight"] == "lsmc-repeat")
