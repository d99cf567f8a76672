"""Tests of the flight log's message encoding (issue 14, item 4): the binary diagnostics channel, the
optional Foxglove mirror, and logs of the first encoding (every cycle one JSON message) still replaying."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from companion.record import read_log
from companion.replay.loader import PLOT_FIELDS, load_log
from companion.replay.summary import summarise_file

OLD_LOG = Path(__file__).parent / "data" / "old-log" / "v1-json.mcap"
OLD_EXPECTED = OLD_LOG.with_name("v1-json-expected.json")


def fingerprint(a: np.ndarray) -> dict[str, object]:
    """As ``tests/data/old-log/make_old_log.py`` stored them: dtype, shape, SHA-256 of the bytes."""
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}


def test_an_old_log_replays_identically_to_before():
    """The reader and loader of today decode the v1 (all-JSON) log bit for bit as those that wrote it did."""
    expected = json.loads(OLD_EXPECTED.read_text())
    log = read_log(OLD_LOG)
    got = {f"arrays.{k}": fingerprint(v) for k, v in log.arrays().items()}
    replay = load_log(OLD_LOG, PLOT_FIELDS)
    assert replay.fast
    got |= {f"columns.{k}": fingerprint(v) for k, v in replay.columns.items()}
    rest = {
        "events": log.events,
        "servo_health": log.servo_health,
        "config": log.config,
        "meta": log.meta,
        "metadata": log.metadata,
        "recovered_messages": log.recovered_messages,
        "summary": summarise_file(OLD_LOG),
    }
    got["decoded"] = json.loads(json.dumps(rest, default=str))
    assert got.keys() == expected.keys()
    for key in expected:
        assert got[key] == expected[key], key
    assert log.arrays()["diag.gad"].shape == (100, 7, 25) and not log.truncated
