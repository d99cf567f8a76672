"""Cost of writing the flight log: bytes and CPU per cycle, the wave-1 encoding against the new one.

Builds realistic LSMC cycle records once (the 7 x 25 GAD array and four (7,) diagnostics, as
``bench/bench_replay.py`` does), then writes them with ``FlightLogWriter(blocking=True)`` under
several options and prints, for each, the file's bytes per cycle and the writing thread's CPU time
per cycle (``time.thread_time``: serialising, the mcap writer, chunk compression; not the disk).
The machine is shared, so every option is written once per round, the options interleaved, for
``--repeats`` rounds; the table gives the median CPU and each option's median over the rounds of
its CPU divided by the first row's in the same round (and the least CPU, the quiet-machine
figure). The first row is the encoding of logs before issue 14 (wave 1): diagnostics inside each
cycle's JSON, the Foxglove mirror built by the reference dicts, zstd at mcap's level 3, 1 MiB
chunks, and mcap's own ``Writer.add_message`` (the writer now uses
``companion.record.mcap_fast.LeanWriter``: same bytes, fewer Python calls; ``"mcap_writer"`` rows
put mcap's back, for comparison). "last session's" is the encoding before the binary cycle
(``cycle_encoding="json"``: a JSON cycle and a ``/companion/diag`` message) with the Foxglove
``/scene`` carrying the vehicle and arm in every message (now once a second). The "in blocks" rows write the
same records as ``CycleBlock`` arrays of 125 cycles with ``FlightLogWriter.write_cycles`` (the lockstep's
path with the log: the same file byte for byte, ``tests/test_log_blocks.py``); the arrays are stacked before
the clock starts, as the lockstep's compiled blocks hand them over.

Usage: python bench/bench_log.py [--cycles N] [--repeats R] [--quick]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from companion.record import CycleBlock, CycleRecord, FlightLogWriter
from companion.record import writer as log_writer
from companion.record.foxglove import FoxgloveEmitter

sys.path.insert(0, str(Path(__file__).parent))
from bench_replay import lsmc_cycle  # beside this file

TODAY = "wave 1: JSON diag, reference mirror, zstd 3, 1 MiB"


def lsmc_records(n: int, rate_hz: float = 100.0, seed: int = 0) -> list[CycleRecord]:
    """``n`` tracking cycles with the LSMC's diagnostics (those of ``bench_replay.py``)."""
    rng = np.random.default_rng(seed)
    return [lsmc_cycle(rng, k, k / rate_hz) for k in range(n)]


def options(quick: bool) -> dict[str, dict[str, Any]]:
    """Label -> FlightLogWriter keyword arguments (``"reference_mirror"``: the old Foxglove path)."""
    compression = log_writer.COMPRESSION.name.lower()
    chunk_kib = log_writer.CHUNK_SIZE >> 10
    today = {"diag_encoding": "json", "compression": "zstd", "compression_level": 3, "chunk_size": 1 << 20}
    out: dict[str, dict[str, Any]] = {
        TODAY: today | {"reference_mirror": True, "mcap_writer": True},
        f"new (defaults: {compression}, {chunk_kib} KiB)": {},
        "new, in blocks of 125 (write_cycles)": {"blocks": 125},
        "new, in blocks of 125, no Foxglove mirror": {"blocks": 125, "foxglove_hz": 0},
        "new, mcap's own add_message": {"mcap_writer": True},
        "last session's: JSON cycle + diag, arm in every /scene": {
            "cycle_encoding": "json",
            "foxglove_arm_every_s": 0.0,
        },
        "new, no Foxglove mirror": {"foxglove_hz": 0},
        "new, diag every 10th cycle": {"diag_every": 10},
        "new, no mirror, diag every 10th": {"foxglove_hz": 0, "diag_every": 10},
    }
    if quick:
        return out
    for level in (-3, 1, 3, 6):
        out[f"new, zstd {level}"] = {"compression": "zstd", "compression_level": level}
    out["new, zstd 1, no Foxglove mirror"] = {"compression": "zstd", "compression_level": 1, "foxglove_hz": 0}
    out["new, lz4"] = {"compression": "lz4"}
    out["new, no compression"] = {"compression": "none"}
    for size in (64, 1024, 4096):
        out[f"new, {size} KiB chunks"] = {"chunk_size": size << 10}
    out["new, the arm in every /scene (as before)"] = {"foxglove_arm_every_s": 0.0}
    for level in (-1, -5):
        out[f"new, zstd {level}"] = {"compression": "zstd", "compression_level": level}
    out["wave 1's, fast mirror"] = today
    out["wave 1's, fast mirror, zstd 1"] = today | {"compression_level": 1}
    out["wave 1's, fast mirror, lz4"] = today | {"compression": "lz4"}
    return out


def stack(records: list[CycleRecord]) -> CycleBlock:
    """``records`` (the same shapes and diagnostics, ``xi_true`` and ``xi_tilt`` in all or none) as one `CycleBlock`."""

    def rows(name: str) -> np.ndarray:
        return np.array([getattr(r, name) for r in records])

    first = records[0]
    return CycleBlock(
        cycle=rows("cycle"),
        t=rows("t"),
        state=[r.state for r in records],
        phase=[r.phase for r in records],
        **{name: rows(name) for name in ("xi_d", "xi_d_dot", "xi", "xi_tilde", "q", "mu", "mu_c", "mu_ref")},
        diag={key: np.array([r.diag[key] for r in records]) for key in first.diag},
        xi_true=None if first.xi_true is None else rows("xi_true"),
        xi_tilt=None if first.xi_tilt is None else rows("xi_tilt"),
        **{name: rows(name) for name in ("lateness_s", "compute_s", "io_s", "telemetry_age_s")},
    )


_stacked: dict[tuple[int, int], list[CycleBlock]] = {}


def write(path: Path, records: list[CycleRecord], kwargs: dict[str, Any]) -> float:
    """CPU seconds of this thread writing ``records`` to ``path`` (``kwargs["blocks"]``: in blocks of that many)."""
    kwargs = dict(kwargs)
    size = kwargs.pop("blocks", 0)
    blocks = None
    if size:
        blocks = _stacked.get((id(records), size))
        if blocks is None:
            blocks = _stacked[(id(records), size)] = [
                stack(records[i : i + size]) for i in range(0, len(records), size)
            ]
    reference = kwargs.pop("reference_mirror", False)
    mcap_own = kwargs.pop("mcap_writer", False)
    arm_every_s = kwargs.pop("foxglove_arm_every_s", None)
    lean = log_writer.LeanWriter
    if mcap_own:
        log_writer.LeanWriter = Writer  # type: ignore[misc]
    t0 = time.thread_time()
    try:
        w = FlightLogWriter(path, blocking=True, fsync=False, overwrite=True, start_epoch_ns=0, **kwargs)
    finally:
        log_writer.LeanWriter = lean  # type: ignore[misc]
    if arm_every_s is not None and w._fox is not None:
        w._fox.arm_every_s = arm_every_s
    if reference and w._fox is not None:  # the Foxglove messages of the readable reference (today's)
        w._fox = FoxgloveEmitter(w.start_epoch_ns, rate_hz=w._fox.rate_hz, reference=True, arm_every_s=0)
    with w:
        if blocks is not None:
            for block in blocks:
                w.write_cycles(block)
        else:
            for rec in records:
                w.write_cycle(rec)
    return time.thread_time() - t0


def mcap_add_message_us(n: int = 20_000) -> float:
    """CPU time [us] of one ``mcap.writer.Writer.add_message`` of 1.2 kB, uncompressed, chunks never closed."""
    w = Writer(io.BytesIO(), chunk_size=1 << 40, compression=CompressionType.NONE)
    w.start()
    channel = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
    data = bytes(1200)
    t0 = time.thread_time()
    for k in range(n):
        w.add_message(channel, k, data, k, k)
    return (time.thread_time() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=6000, help="cycles per log (default: 60 s at 100 Hz)")
    ap.add_argument("--repeats", type=int, default=7, help="rounds (each option written once per round)")
    ap.add_argument("--quick", action="store_true", help="only today's, the new defaults and two options")
    args = ap.parse_args()
    records = lsmc_records(args.cycles)
    opts = options(args.quick)
    cpu: dict[str, list[float]] = {label: [] for label in opts}
    size = dict.fromkeys(opts, 0)
    load = [Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"]
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for i, (label, kwargs) in enumerate(opts.items()):
                path = Path(tmp) / f"{i}.mcap"
                cpu[label].append(write(path, records, kwargs))
                size[label] = path.stat().st_size
    if Path("/proc/loadavg").exists():
        load.append(Path("/proc/loadavg").read_text().split()[0])
    n = args.cycles
    base, base_size = np.array(cpu[TODAY]), size[TODAY]
    print(
        f"flight log, {n} LSMC cycles, {args.repeats} interleaved rounds; CPU = the writing thread's time; "
        f"load average {' -> '.join(load)}"
    )
    head = f"{'option':56s} {'B/cycle':>8s} {'CPU us/cycle':>13s} {'(least)':>8s} {'bytes':>7s} {'CPU':>7s}"
    print(f"{head} {'(range)':>12s}")
    ratio = {}
    for label in opts:
        mine = np.array(cpu[label])
        r = mine / base  # per round: the same machine state for both
        ratio[label] = float(np.median(r))
        print(
            f"{label:56s} {size[label] / n:8.0f} {np.median(mine) / n * 1e6:13.1f} {mine.min() / n * 1e6:8.1f} "
            f"{size[label] / base_size:6.2f}x {ratio[label]:6.2f}x  {r.min():.2f}-{r.max():.2f}"
        )
    print(f"of which the mcap writer's add_message alone: {mcap_add_message_us():.1f} us per message")
    new = next(label for label in opts if label.startswith("new (defaults"))
    print(
        f"new defaults / wave 1's: CPU {ratio[new]:.2f}x (median of {args.repeats} rounds; target <= 0.33), "
        f"bytes {size[new] / base_size:.2f}x ({size[new] / n:.0f} against {base_size / n:.0f} B/cycle)"
    )
    blocks = next(label for label in opts if label.startswith("new, in blocks of 125 ("))
    per_round = np.median(np.array(cpu[blocks]) / np.array(cpu[new]))
    print(
        f"in blocks / a cycle at a time (the same file): CPU {per_round:.2f}x (median of {args.repeats} rounds), "
        f"{ratio[blocks]:.2f}x of wave 1's; bytes {size[blocks] / size[new]:.2f}x"
    )


if __name__ == "__main__":
    main()
