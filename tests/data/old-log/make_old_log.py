"""Write ``v1-json.mcap``: a flight log in the first encoding (every cycle one JSON message, diagnostics
included), and ``v1-json-expected.json``: what the reader and the replay loader of that time decoded from it (arrays
as dtype, shape and SHA-256 of their bytes; everything else as JSON).

Run once at commit 103c447 (before diagnostics moved to the binary ``/companion/diag`` channel), from the
repository root: ``PYTHONPATH=. python tests/data/old-log/make_old_log.py``. Kept to check that a log of the old
encoding still replays identically (``tests/test_record.py``); running it again with a later writer would write
the new encoding, so do not.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from companion.record import CycleRecord, EventRecord, FlightLogWriter, ServoHealth, read_log
from companion.replay.loader import PLOT_FIELDS, load_log
from companion.replay.summary import summarise_file

HERE = Path(__file__).parent
N = 100


def fingerprint(a: np.ndarray) -> dict[str, object]:
    """An array as dtype, shape and the SHA-256 of its C-ordered bytes."""
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}


def main() -> None:
    path = HERE / "v1-json.mcap"
    rng = np.random.default_rng(14)
    with FlightLogWriter(
        path,
        blocking=True,
        fsync=False,
        overwrite=True,
        start_epoch_ns=1_765_000_000_000_000_000,
        metadata={"source": "test-data"},
        config={"control": {"compensator": "lsmc", "preset": "default", "rate_hz": 100.0}},
    ) as w:
        w.write_event(EventRecord(0.0, "state", "ready", "links healthy"))
        for k in range(N):
            t = k * 0.01
            state = "ready" if k < 20 else ("tracking" if k < 85 else "failsafe")
            if k == 20:
                w.write_event(EventRecord(t, "state", "tracking", "offboard, armed, in air"))
            if k == 85:
                w.write_event(EventRecord(t, "failsafe", "failsafe", "telemetry stale", {"age_s": 0.31}))
            if k == 50:
                w.write_servo_health(
                    ServoHealth(
                        t,
                        np.array([1, 2, 3]),
                        np.array([40.0, 41, 42]),
                        np.full(3, 12.0),
                        np.array([5.0, 10, 15]),
                        np.array([0, 0, 4]),
                    )
                )
            xi_d = np.array([np.sin(t), np.cos(t), 2.0 + 0.1 * t])
            xi_tilde = rng.normal(0.0, 0.02, 3)
            mu = rng.normal(0, 0.3, 7)
            if k == 40:
                mu[2] = np.nan
            w.write_cycle(
                CycleRecord(
                    cycle=k,
                    t=t,
                    state=state,
                    phase="track" if state == "tracking" else "",
                    xi_d=xi_d,
                    xi_d_dot=0.1 * np.ones(3),
                    xi=xi_d - xi_tilde,
                    xi_tilde=xi_tilde,
                    q=np.r_[xi_d + [0.0, 0.0, 0.6], rng.normal(0, 0.1, 4)],
                    mu=mu,
                    mu_c=rng.normal(0, 0.3, 7),
                    mu_ref=rng.normal(0, 0.3, 7),
                    diag={
                        "s": rng.normal(size=7),
                        "s_dot": rng.normal(size=7),
                        "u_c": rng.normal(size=7),
                        "u_d": rng.normal(size=7),
                        "gad": rng.random((7, 25)) ** 4,
                    },
                    xi_true=xi_d - xi_tilde + 0.001 if k % 2 == 0 else None,
                    xi_tilt=xi_d - xi_tilde + rng.normal(0, 0.01, 3),
                    lateness_s=abs(rng.normal(2e-5, 1e-5)),
                    compute_s=abs(rng.normal(4e-4, 5e-5)),
                    io_s=abs(rng.normal(3e-4, 1e-4)),
                    telemetry_age_s=rng.uniform(0.0, 0.02),
                )
            )
    log = read_log(path)
    expected = {f"arrays.{k}": fingerprint(v) for k, v in log.arrays().items()}
    expected |= {f"columns.{k}": fingerprint(v) for k, v in load_log(path, PLOT_FIELDS).columns.items()}
    rest = {
        "events": log.events,
        "servo_health": log.servo_health,
        "config": log.config,
        "meta": log.meta,
        "metadata": log.metadata,
        "recovered_messages": log.recovered_messages,
        "summary": summarise_file(path),
    }
    expected["decoded"] = json.loads(json.dumps(rest, default=str))
    (HERE / "v1-json-expected.json").write_text(json.dumps(expected, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
