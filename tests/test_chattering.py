"""Chattering metrics (issue 13 item 4) and preset ``wave1``."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from companion.control import PRESETS, gains_for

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
