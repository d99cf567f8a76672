"""Chattering metrics (issue 13 item 4) and preset ``wave1``."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from companion.control import PRESETS, VelocityLimits, gains_for
from companion.metrics import chattering_metrics, sign_changes
from hil.compare import run_chattering
from hil.lockstep import Experiment, run_experiment

# gains_for(name, "default") at commit 65882e7, dumped from that commit's tree (git archive 65882e7)
WAVE1_AT_65882E7 = {
    "kinematic": {"W": (1.0, 1.0, 1.0), "K": (1.0, 1.0, 1.0), "q_d": (0.0, 0.0, 0.0)},
    "inverse_dynamics": {"K_D": (3.0,) * 4 + (50.0,) * 3, "Q_D": (3.0,) * 4 + (50.0,) * 3, "tau_d": 0.05},
    "smc": {
        "lambda_p": 1.0,
        "lambda_i": (1.0,) * 4 + (20.0,) * 3,
        "lambda_d": 0.0,
        "k2": (1.0,) * 4 + (20.0,) * 3,
        "delta": 0.6,
        "tau_d": 0.05,
        "i_max": 1.0,
    },
    "lsmc": {
        "lambda_p": 1.0,
        "lambda_i": 1.0,
        "lambda_d": 0.0,
        "k2": (0.4,) * 4 + (0.2,) * 3,
        "k_cL": (0.02,) * 4 + (0.01,) * 3,
        "k_c": 0.1,
        "k_d": (10.0,) * 4 + (1.5,) * 3,
        "alpha": 0.8,
        "p": 1.0,
        "mode": "correction",
        "tau_d": 0.05,
        "i_max": 1.0,
        "tau_mu": 0.02,
    },
}


@pytest.mark.parametrize("name", sorted(WAVE1_AT_65882E7))
def test_preset_wave1_is_the_default_of_65882e7(name):
    assert "wave1" in PRESETS
    assert asdict(gains_for(name, "wave1")) == WAVE1_AT_65882E7[name]


# ---------------------------------------------------------------------------------- the metrics, by hand

RATE = 100.0
DT = 1.0 / RATE
BOUNDS = VelocityLimits().as_array()  # horizontal 2 (on the norm of u_l, u_m), vertical 1, yaw 1, joints 2


def _signals(seconds: float = 10.0):
    t = np.arange(int(round(seconds * RATE))) * DT
    return t, np.zeros((len(t), 7)), np.zeros((len(t), 7))


def test_square_wave_at_the_limit():
    """u_n = +-1 m/s (its bound) at 1 Hz for 10 s: 100 samples a period, the first half +1."""
    t, u, c = _signals()
    n_per = 100
    u[:, 2] = np.where((np.arange(len(t)) % n_per) < n_per // 2, 1.0, -1.0)
    c[:, 2] = 0.5 * np.sin(2 * np.pi * 3.0 * t)  # mu_c: a 3 Hz sine, amplitude 0.5
    m = chattering_metrics(t, u, BOUNDS, c)
    assert m.tracking_s == pytest.approx(10.0)  # 1000 cycles x 10 ms
    assert m.at_limit["u_n"] == 1.0 and m.at_limit["horizontal"] == 0.0
    # 20 half periods -> 19 changes of sign in 10 s
    assert m.sign_changes_per_s["u_n"] == pytest.approx(1.9)
    assert m.tv_per_s["u_n"] == pytest.approx(19 * 2.0 / 10.0)  # each change of sign is a step of 2 m/s
    # power above 2 Hz: all of the square wave's mean square (1) but its fundamental's; the sampled
    # square wave's fundamental has amplitude 4 / (N sin(pi / N)), N = 100 samples a period
    a1 = 4.0 / (n_per * math.sin(math.pi / n_per))
    assert m.hf_power_ratio["u_n"] == pytest.approx((1.0 - a1**2 / 2) / (0.5**2 / 2), rel=1e-9)
    assert m.chattering
    assert m.reasons == [
        "u_n at its limit 100.0% of tracking time (> 5%)",
        "u_n changes sign beyond half its bound 1.90 times/s (> 0.5)",
    ]


def test_the_horizontal_pair_counts_by_its_norm():
    """(u_l, u_m) turning at 2 m/s, one turn in 10 s: the norm is at its bound all the time, each axis
    only near its peaks; u_l (a cosine) crosses from beyond +1 to beyond -1 and back: 2 changes."""
    t, u, _ = _signals()
    th = 2 * np.pi * 0.1 * t
    u[:, 0], u[:, 1] = 2.0 * np.cos(th), 2.0 * np.sin(th)
    m = chattering_metrics(t, u, BOUNDS)
    assert m.at_limit["horizontal"] == 1.0
    assert m.sign_changes_per_s["u_l"] == pytest.approx(0.2) and m.sign_changes_per_s["u_m"] == pytest.approx(0.1)
    assert m.chattering and m.reasons == ["horizontal at its limit 100.0% of tracking time (> 5%)"]
    assert math.isnan(m.hf_power_ratio["u_l"])  # no mu_c given


def test_smooth_sine_does_not_chatter():
    """u_n = 0.4 sin(2 pi 0.2 t), 10 s: never beyond half its bound, never at its limit; its total
    variation: up 0.4, down 0.8, up 0.8, down 0.8, up 0.4 (1 - sin(0.004 pi)) to the last sample."""
    t, u, c = _signals()
    u[:, 2] = 0.4 * np.sin(2 * np.pi * 0.2 * t)
    u[:, 3] = 0.3 * np.sin(2 * np.pi * 0.5 * t) + 0.01 * np.sin(2 * np.pi * 5.0 * t)
    c[:] = u  # mu_ref = mu_c: the compensator adds nothing
    m = chattering_metrics(t, u, BOUNDS, c)
    assert all(v == 0.0 for v in m.at_limit.values())
    assert all(v == 0.0 for v in m.sign_changes_per_s.values())
    assert m.tv_per_s["u_n"] == pytest.approx(0.4 * (8.0 - math.sin(0.004 * math.pi)) / 10.0, rel=1e-9)
    assert m.hf_power_ratio["omega"] == pytest.approx(1.0)
    assert math.isnan(m.hf_power_ratio["dq1"])  # neither has any power above 2 Hz
    assert not m.chattering and m.reasons == []


def test_segments_are_counted_apart():
    """Two tracking segments, +1 in the first, -1 in the second: no change of sign across the gap,
    no total variation across it, and the time is that of the tracking cycles only."""
    t, u, _ = _signals(3.0)
    u[:100, 2], u[200:, 2] = 1.0, -1.0
    mask = np.zeros(len(t), bool)
    mask[:100] = mask[200:] = True
    m = chattering_metrics(t, u, BOUNDS, mask=mask)
    assert m.tracking_s == pytest.approx(2.0)
    assert m.sign_changes_per_s["u_n"] == 0.0 and m.tv_per_s["u_n"] == 0.0
    assert m.at_limit["u_n"] == 1.0
    assert sign_changes(np.array([0.6, 0.2, -0.2, 0.7, -0.6, 0.0, -0.9]), 0.5) == 1  # +, +, - (the zone skipped)


# ---------------------------------------------------------------------------------- the detector on runs


@pytest.mark.parametrize(("compensator", "chatters"), [("lsmc", True), ("kinematic", False)])
def test_detector_in_a_lockstep_run_of_preset_wave1(compensator, chatters):
    """20 s of the lemniscate at 1x in lockstep (default world: 8.3 km/h, light gusts, 30 % mismatch):
    wave1's LSMC limit-cycles in the vertical channel, the kinematic controller does not."""
    r = run_experiment(Experiment(compensator=compensator, preset="wave1", duration_s=20.0))
    m = run_chattering(r)
    assert m.chattering is chatters, m.reasons
    if chatters:
        assert any(x.startswith("u_n ") for x in m.reasons), m.reasons
        print(
            f"\nwave1 lsmc, lockstep 20 s: u_n at limit {m.at_limit['u_n']:.1%}, {m.sign_changes_per_s['u_n']:.2f} /s"
        )
    else:
        assert max(m.sign_changes_per_s.values()) <= 0.2 and max(m.at_limit.values()) == 0.0


@pytest.mark.parametrize("compensator", ["smc", "lsmc"])
def test_detector_fires_on_the_paper_presets_sliding_modes(compensator):
    """The paper's SMC and LSMC gains switch bang-bang in every vehicle channel (20 s, lockstep, 1x)."""
    m = run_chattering(run_experiment(Experiment(compensator=compensator, preset="paper", duration_s=20.0)))
    assert m.chattering
    assert min(m.at_limit[k] for k in ("horizontal", "u_n", "omega")) > 0.5, m.at_limit


PX4_DIR = Path(__file__).parent / "data" / "px4-closed-loop"


@pytest.mark.parametrize(("flight", "chatters"), [("lsmc", True), ("kinematic", False)])
def test_detector_on_the_real_px4_flights_through_companion_replay(flight, chatters, capsys):
    """The shared real-PX4 flights (10 s of tracking of each, tests/data/px4-closed-loop/README.md)
    through `companion replay`: the LSMC's limit cycle (u_l, u_m, u_n bang-bang) is found, the
    kinematic flight is clean."""
    from companion.cli import main

    path = PX4_DIR / f"{flight}_tracking_30-40s.mcap"
    assert main(["replay", str(path), "--transient", "0", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    s = s["logs"][0]
    ch = s["chattering"]
    assert ch["chattering"] is chatters, ch["reasons"]
    if chatters:
        assert ch["at_limit"]["horizontal"] > 0.5 and ch["at_limit"]["u_n"] > 0.05
        assert min(ch["sign_changes_per_s"][k] for k in ("u_l", "u_m", "u_n")) > 0.5
    else:
        assert (
            max(ch["at_limit"].values()) == 0.0 and max(ch["sign_changes_per_s"].values()) <= 0.2
        )  # at most 2 in the 10 s
    assert main(["replay", str(path), "--transient", "0"]) == 0
    text = capsys.readouterr().out
    assert ("limit cycle yes: " if chatters else "limit cycle no ") in text
