"""Replay speed: the summary of a 10-minute 100 Hz flight log against mcap's own reader.

Writes a log of 60,000 cycles with realistic records (LSMC diagnostics with
the 7 x 25 GAD array, timing fields, a few state changes and a failsafe),
then times

- ``companion replay``'s summary (read, decode, metrics; no plots),
- the bare ``mcap`` reader iterating over the same messages (decoding none),
- ``read_log`` (every message decoded, the binary diagnostics included),

and prints them and the ratios to the bare reader (target: the summary within 1.3x). With
``--old-encoding`` the log is written as before issue 14 (diagnostics in each cycle's JSON,
zstd 3, 1 MiB chunks), to compare on the same machine.

Usage: python bench/bench_replay.py [--cycles N] [--keep FILE] [--old-encoding]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from companion.record import CycleRecord, EventRecord, FlightLogWriter, read_log
from companion.replay.summary import summarise_file

OLD_ENCODING = {"diag_encoding": "json", "compression": "zstd", "compression_level": 3, "chunk_size": 1 << 20}
"""FlightLogWriter options that write a log as it was written before issue 14."""


def write_flight_log(path: Path, n: int = 60_000, rate_hz: float = 100.0, seed: int = 0, **writer_options: Any) -> None:
    """A flight-like log: 5 s ready, tracking a lemniscate, a failsafe, 5 s holding at the end."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    n_ready, n_hold = int(5 * rate_hz), int(5 * rate_hz)
    with FlightLogWriter(
        path,
        blocking=True,
        fsync=False,
        metadata={"source": "bench"},
        config={"control": {"compensator": "lsmc", "preset": "default", "rate_hz": rate_hz}},
        **writer_options,
    ) as w:
        w.write_event(EventRecord(0.0, "state", "ready", "links healthy"))
        for k in range(n):
            t = k * dt
            state = "ready" if k < n_ready else ("tracking" if k < n - n_hold else "failsafe")
            if k == n_ready:
                w.write_event(EventRecord(t, "state", "tracking", "offboard, armed, in air"))
            if k == n - n_hold:
                w.write_event(
                    EventRecord(t, "failsafe", "failsafe", "telemetry stale for 0.31 s", {"trigger": "stale"})
                )
            w.write_cycle(lsmc_cycle(rng, k, t, state))


def lsmc_cycle(rng: np.random.Generator, k: int, t: float, state: str = "tracking") -> CycleRecord:
    """Cycle ``k`` at ``t`` [s] on a lemniscate, with random LSMC diagnostics (the 7 x 25 GAD array)."""
    s = 0.1 * t
    xi_d = np.array([2.5 * np.sin(s), 2.5 * np.sin(s) * np.cos(s), 2.0 + 0.5 * np.sin(s)])
    xi_tilde = rng.normal(0.0, 0.02, 3)
    mu_c = rng.normal(0.0, 0.3, 7)
    return CycleRecord(
        cycle=k,
        t=t,
        state=state,
        phase="track" if state == "tracking" else "",
        xi_d=xi_d,
        xi_d_dot=0.25 * np.cos(s) * np.ones(3),
        xi=xi_d - xi_tilde,
        xi_tilde=xi_tilde,
        q=np.r_[xi_d + [0.0, 0.0, 0.6], rng.normal(0, 0.1, 4)],
        mu=rng.normal(0, 0.3, 7),
        mu_c=mu_c,
        mu_ref=mu_c + rng.normal(0, 0.02, 7),
        diag={
            "s": rng.normal(size=7),
            "s_dot": rng.normal(size=7),
            "u_c": rng.normal(size=7),
            "u_d": rng.normal(size=7),
            "gad": rng.random((7, 25)),
        },
        xi_tilt=xi_d - xi_tilde + rng.normal(0, 0.01, 3),
        lateness_s=abs(rng.normal(2e-5, 1e-5)),
        compute_s=abs(rng.normal(4e-4, 5e-5)),
        io_s=abs(rng.normal(3e-4, 1e-4)),
        telemetry_age_s=rng.uniform(0.0, 0.02),
    )


def time_mcap_iteration(path: Path) -> tuple[float, int]:
    """Wall time of mcap's indexed reader yielding every message, none decoded."""
    t0 = time.perf_counter()
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages(log_time_order=True))
    return time.perf_counter() - t0, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=60_000, help="cycles in the log (default: 10 min at 100 Hz)")
    ap.add_argument("--keep", type=Path, default=None, help="write the log here and keep it")
    ap.add_argument("--old-encoding", action="store_true", help="write the log as before issue 14")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.keep or Path(tmp) / "flight.mcap"
        t0 = time.perf_counter()
        write_flight_log(path, args.cycles, **(OLD_ENCODING if args.old_encoding else {}))
        size = path.stat().st_size
        print(f"log: {args.cycles} cycles, {size / 1e6:.1f} MB, written in {time.perf_counter() - t0:.1f} s")
        raw, n_msg = min(time_mcap_iteration(path) for _ in range(3))
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            summary = summarise_file(path)
            best = min(best, time.perf_counter() - t0)
        assert summary["cycles"] == args.cycles
        t0 = time.perf_counter()
        log = read_log(path)
        full = time.perf_counter() - t0
        assert len(log.cycles) == args.cycles
        print(f"mcap reader, iteration only ({n_msg} messages):  {raw:6.3f} s")
        print(
            f"companion replay summary:                        {best:6.3f} s  "
            f"({args.cycles / best:,.0f} cycles/s, {size / best / 1e6:.0f} MB/s)"
        )
        print(f"read_log, every message decoded:                 {full:6.3f} s")
        print(f"ratio summary / raw iteration:                   {best / raw:6.2f}x  (target: <= 1.3x)")
        print(f"ratio read_log / raw iteration:                  {full / raw:6.2f}x")


if __name__ == "__main__":
    main()
