"""The MCAP flight-log writer.

One MCAP file per run, chunked and compressed: each control cycle one binary (protobuf)
message with its diagnostics inside, the rare records JSON with JSON-Schema ("jsonschema")
schemas; Foxglove plots both from the schemas in the file:

==========================  ======================  ==================================
topic                       schema                  messages
==========================  ======================  ==================================
``/companion/cycle``        ``companion.Cycle``     one `CycleRecord` per control cycle
                            (protobuf,              with its ``diag`` (every
                            ``record.cycle_pb``)    ``diag_every``-th cycle)
``/companion/diag``         ``companion.Diagnostics`` none in this encoding (registered so
                                                    that channel ids stay those of the
                                                    earlier encodings, see below)
``/companion/event``        ``companion.Event``     `EventRecord` (state changes, ...)
``/companion/servo_health`` ``companion.ServoHealth`` `ServoHealth` samples
``/companion/config``       ``companion.Config``    one: the configuration used
``/companion/meta``         ``companion.Meta``      one: versions, start wall time, FC time sync
==========================  ======================  ==================================

Earlier encodings, which `read_log` and the replay read alike: JSON cycles without ``diag`` and a
``companion.Diagnostics`` message on ``/companion/diag`` per cycle (``cycle_encoding="json"`` still
writes it); before that, ``diag`` inside each cycle's JSON (``diag_encoding="json"``). A binary
cycle starts with ``0x09``, a JSON one with ``{``: the reader tells them apart by the message.

Every ``/companion/`` channel carries ``{"schema_version": "<SCHEMA_VERSION>"}`` as channel
metadata, and the meta message is also written as an MCAP metadata record named
``"companion"`` (string values; non-strings JSON-encoded).

Time stamps: ``log_time = publish_time = start_epoch_ns + round(t * 1e9)``, where
``t`` is the record's control-clock time since the start of the run and
``start_epoch_ns`` the wall time of ``t = 0`` (so the log aligns with wall time
and with the autopilot's ULog through the TIMESYNC offset in the metadata).

Compression: ``COMPRESSION`` is lz4 when the mcap writer can import ``lz4``,
else zstd when it can import ``zstandard``, else none. mcap 1.6 declares both
as dependencies, so a normal install writes lz4: ``bench/bench_log.py`` measured
it the cheapest in CPU (the scarce resource onboard) for ~17 % more bytes than
zstd at level 1 (still within ~10 % of the bytes of the all-JSON logs at zstd 3).
Measured again with binary cycles (2-vCPU VM, load 8, medians of interleaved
rounds): lz4, zstd -1 and zstd -3 within each other's noise (0.26-0.31x of the
wave-1 log's CPU), zstd 1 0.36x for 9 % fewer bytes than lz4, no compression
0.24x for 37 % more: lz4 stays.
``compression="zstd"`` writes zstd at ``ZSTD_LEVEL`` or ``compression_level``
(mcap's own writer has no level option and compresses at zstandard's default
3, see `_LeveledZstd`). ``CHUNK_SIZE``: 256 KiB, as cheap as 1 MiB or 4 MiB
and close to what the runtime's 1 s flushes close anyway (~250 kB at 100 Hz).

Blocks of cycles: `FlightLogWriter.write_cycles` logs a `CycleBlock` (the cycles of a block as arrays, as the
lockstep's compiled blocks leave them) in one call, the same messages in the same order as `write_cycle` of
each row, the Foxglove mirror's included (``tests/test_log_blocks.py`` holds the files byte for byte): the
messages are built by numpy (``cycle_pb.encode_cycles``) and added one chunk at a time
(``mcap_fast.LeanWriter.add_messages``). ``bench/bench_log.py``: ~0.6x of the CPU of a cycle at a time.

A file that cannot be written (disk full, I/O error: any ``OSError``) does not stop
the run: the writer sets `FlightLogWriter.failure` (one line) at once, stops writing
to that file, and from then on counts the records it no longer writes (the live-view
tap still gets them); ``close`` then raises with `FlightLogWriter.failure_report`:
since when, what the file holds (everything up to its last flush) and how much was
lost. The runtime turns ``failure`` into an event and a status-line field.

A crash leaves a readable file: the first chunk (schemas, channels, config,
meta) is flushed at once, and then the writer flushes (closes the chunk in
progress, writes it, ``fsync``) about every ``flush_interval_s``; `read_log`
recovers everything up to the last flush of a file that was never closed.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import itertools
import math
import os
import platform
import queue
import threading
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, cast

import numpy as np
from mcap import writer as _mcap_writer
from mcap.writer import CompressionType, Writer

from companion import __version__

from . import cycle_pb
from .cycle import (
    CONFIG_JSON_SCHEMA,
    CYCLE_JSON_SCHEMA,
    EVENT_JSON_SCHEMA,
    META_JSON_SCHEMA,
    SCHEMA_VERSION,
    SERVO_HEALTH_JSON_SCHEMA,
    CycleBlock,
    CycleRecord,
    EventRecord,
    ServoHealth,
    dumps,
)
from .diag import FILE_DESCRIPTOR_SET, MESSAGE_ENCODING, SCHEMA_ENCODING, SCHEMA_NAME, encode_diagnostics
from .foxglove import FoxgloveEmitter
from .mcap_fast import LeanWriter

TOPIC_CYCLE = "/companion/cycle"
TOPIC_EVENT = "/companion/event"
TOPIC_SERVO_HEALTH = "/companion/servo_health"
TOPIC_CONFIG = "/companion/config"
TOPIC_META = "/companion/meta"
TOPIC_DIAG = "/companion/diag"

_SCHEMAS = {
    TOPIC_CYCLE: CYCLE_JSON_SCHEMA,
    TOPIC_EVENT: EVENT_JSON_SCHEMA,
    TOPIC_SERVO_HEALTH: SERVO_HEALTH_JSON_SCHEMA,
    TOPIC_CONFIG: CONFIG_JSON_SCHEMA,
    TOPIC_META: META_JSON_SCHEMA,
}
_TOPIC_OF_TYPE = {CycleRecord: TOPIC_CYCLE, EventRecord: TOPIC_EVENT, ServoHealth: TOPIC_SERVO_HEALTH}


@dataclass(frozen=True)
class LogChannel:
    """One channel of the log: its topic, schema and encodings, as registered in the MCAP file.

    Attributes
    ----------
    topic : str
        e.g. ``"/companion/cycle"``.
    schema_name : str
        e.g. ``"companion.Cycle"`` (a JSON Schema's ``title``, a protobuf message's full name).
    schema_encoding : str
        ``"jsonschema"`` or ``"protobuf"``.
    schema_data : bytes
        The JSON Schema as JSON, or a serialised protobuf ``FileDescriptorSet``.
    message_encoding : str
        ``"json"`` or ``"protobuf"``.
    metadata : dict of str -> str
        Channel metadata (``schema_version`` on the ``/companion/`` channels).
    """

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: dict[str, str]


def _json_channel(topic: str, schema: dict[str, Any], metadata: dict[str, str]) -> LogChannel:
    return LogChannel(topic, schema["title"], "jsonschema", dumps(schema), "json", metadata)


def log_channels(foxglove: bool = True, diag: bool = True, binary_cycle: bool = True) -> list[LogChannel]:
    """The log's channels in registration order.

    ``binary_cycle``: ``/companion/cycle`` as protobuf ``companion.Cycle`` (else JSON); ``diag``: with
    ``/companion/diag`` (protobuf); ``foxglove``: with ``/tf`` and ``/scene``. The live view
    (``companion.record.live``) serves the same.
    """
    version = {"schema_version": str(SCHEMA_VERSION)}
    out = [_json_channel(topic, schema, version) for topic, schema in _SCHEMAS.items()]
    if binary_cycle:
        out[0] = LogChannel(
            TOPIC_CYCLE,
            cycle_pb.SCHEMA_NAME,
            cycle_pb.SCHEMA_ENCODING,
            cycle_pb.FILE_DESCRIPTOR_SET,
            cycle_pb.MESSAGE_ENCODING,
            version,
        )
    if diag:
        out.append(LogChannel(TOPIC_DIAG, SCHEMA_NAME, SCHEMA_ENCODING, FILE_DESCRIPTOR_SET, MESSAGE_ENCODING, version))
    if foxglove:
        out += [_json_channel(topic, schema, {}) for topic, schema in FoxgloveEmitter.channels()]
    return out


def _pick_compression() -> CompressionType:
    """The cheapest chunk compression the installed mcap writer supports (lz4, else zstd)."""
    if getattr(_mcap_writer, "lz4", None) is not None:
        return CompressionType.LZ4
    if getattr(_mcap_writer, "zstandard", None) is not None:
        return CompressionType.ZSTD
    return CompressionType.NONE


COMPRESSION: CompressionType = _pick_compression()

BYTES_PER_CYCLE: dict[str, dict[str, int]] = {
    "lz4": {"lsmc": 2270, "smc": 680, "inverse_dynamics": 610, "kinematic": 430},
    "zstd": {"lsmc": 2030, "smc": 580, "inverse_dynamics": 520, "kinematic": 355},
    "none": {"lsmc": 3240, "smc": 1680, "inverse_dynamics": 1610, "kinematic": 1460},
}
"""On-disk bytes of a flight log per control cycle at 100 Hz, by chunk compression and compensator (binary
cycles with their diagnostics on every cycle, the Foxglove /tf and /scene at 20 Hz, 256 KiB chunks): the
difference between 40 s and 10 s lockstep logs of the 5x lemniscate over the 3000 cycles between them, rounded
up by ~5 % (measured: lz4 2157 / 645 / 577 / 408, zstd level 1 1929 / 552 / 490 / 335, none 3078 / 1599 / 1533 /
1390 for lsmc / smc / inverse_dynamics / kinematic). Most of lsmc's is its diagnostic (the 7 x 25 GAD array,
which does not compress). tests/test_log_space.py measures the default again."""
LOG_OVERHEAD_BYTES = 64 * 1024
"""Bytes of a log besides its cycles (schemas, config, meta, summary): 23-37 kB measured with JSON cycles, 5-14 kB
with binary ones (the intercepts of the BYTES_PER_CYCLE measurement), rounded up."""


def log_bytes(compensator: str, rate_hz: float, duration_s: float, compression: str = "lz4") -> int:
    """Bytes a flight log takes for ``duration_s`` [s] at ``rate_hz`` [Hz] with ``compensator``.

    ``LOG_OVERHEAD_BYTES`` + ``BYTES_PER_CYCLE[compression]`` (the largest for an unknown compensator
    or compression) x cycles. A lower ``log.diag_every`` or the Foxglove mirror off only write less.
    """
    table = BYTES_PER_CYCLE.get(compression, BYTES_PER_CYCLE["none"])
    per_cycle = table.get(compensator, max(table.values()))
    return LOG_OVERHEAD_BYTES + math.ceil(per_cycle * rate_hz * duration_s)


_STOP = object()  # sentinel on the queue: drain and stop


def describe_os_error(exc: BaseException) -> str:
    """``"ENOSPC: No space left on device"`` for an OSError with an errno, else ``repr(exc)``."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return f"{errno.errorcode.get(exc.errno, str(exc.errno))}: {exc.strerror or exc}"
    return repr(exc)


ZSTD_LEVEL = 1
"""The zstd level of the log's chunks with ``compression="zstd"``. Chosen by ``bench/bench_log.py`` on
the 2-vCPU development VM: with the binary diagnostics level 1 takes ~60 % of the compression time
of zstandard's default 3 for a file 2 % larger; level 6 takes twice level 3's for 1.4 % fewer bytes
(the float mantissas do not compress)."""

CHUNK_SIZE = 256 << 10
"""Uncompressed bytes after which the writer closes a chunk (see the module docstring)."""


class _LeveledZstd:
    """Stands in for the ``zstandard`` module inside ``mcap.writer``, which compresses each chunk with
    ``zstandard.compress(data)`` (level 3) and has no option for the level.

    ``compress`` uses the level that the calling thread set (`set_level`: each `FlightLogWriter` sets
    its own around every call into its mcap writer, and None after it; a chunk is compressed inside
    those calls, in the thread that makes them), and zstandard's default for every other user of
    ``mcap.writer``. Everything else is the real module's.
    """

    def __init__(self, module: Any) -> None:
        self._module = module
        self._local = threading.local()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)

    def set_level(self, level: int | None) -> None:
        self._local.level = level

    def compress(self, data: bytes, level: int | None = None) -> bytes:
        level = getattr(self._local, "level", None) if level is None else level
        if level is None:
            return cast(bytes, self._module.compress(data))
        return cast(bytes, self._module.compress(data, level))


_zstd: _LeveledZstd | None = None
if getattr(_mcap_writer, "zstandard", None) is not None:
    if not isinstance(_mcap_writer.zstandard, _LeveledZstd):
        setattr(_mcap_writer, "zstandard", _LeveledZstd(_mcap_writer.zstandard))  # noqa: B010 - typed as a module
    _zstd = cast(_LeveledZstd, getattr(_mcap_writer, "zstandard"))  # noqa: B009

_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def log_options(log: Any) -> dict[str, Any]:
    """`FlightLogWriter` keyword arguments from the ``[log]`` section (``companion.config.LogConfig``).

    The encoding keys only: ``foxglove`` / ``foxglove_hz``, ``diag_every``, ``compression``,
    ``compression_level`` (and ``queue_size``, ``flush_interval_s``).
    """
    return {
        "queue_size": log.queue_size,
        "flush_interval_s": log.flush_interval_s,
        "foxglove_hz": log.foxglove_hz if log.foxglove else 0.0,
        "diag_every": log.diag_every,
        "compression": log.compression,
        "compression_level": log.compression_level,
    }


class FlightLogWriter:
    """Write one run's records into an MCAP file.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create.
    blocking : bool
        True (lockstep simulator, replay tools): every ``write_*`` serialises
        and writes at once in the caller's thread and nothing is ever dropped.
        False (onboard runtime): ``write_cycle`` only puts the record object
        on a bounded queue (``put_nowait``) and returns; a full queue counts
        the record in `dropped`. A writer thread serialises and writes in
        short bursts (at most ``burst_s`` of Python work, then a short sleep,
        so it never holds the GIL long against the control loop). Events and
        servo-health samples are never dropped (an overflow deque takes them
        when the queue is full). A write that fails (``OSError``) sets `failure`;
        the thread then keeps taking records off the queue and counts them
        (`dropped`, `records_lost`), so the producer never notices.
    queue_size : int
        Capacity of the queue in records (non-blocking mode).
    flush_interval_s : float
        Period [s] of the flushes that make a crashed run's log readable.
    metadata : dict, optional
        Extra entries for the meta message and the MCAP metadata record, e.g.
        the flight controller's boot time or TIMESYNC offset. Keys must not
        collide with the writer's own (``software_version``, ...).
    config : dict or dataclass, optional
        The configuration used, written once on ``/companion/config``.
    start_epoch_ns : int, optional
        Wall time [ns since the Unix epoch] of ``t = 0``; default: now.
    chunk_size : int
        Uncompressed bytes after which a chunk is closed even between flushes.
    fsync : bool
        ``os.fsync`` after each flush (survives power loss, not only a crash).
    overwrite : bool
        Replace an existing file; by default an existing file is an error.
    foxglove_hz : float
        Rate [Hz] of the ``/tf`` and ``/scene`` mirror for Foxglove's 3-D panel; 0: no mirror
        (and no such channels).
    diag_every : int
        Write a cycle's ``diag`` on ``/companion/diag`` every this many cycles (``cycle % diag_every
        == 0``); 1: every cycle, 0: never (the channel is still registered).
    diag_encoding : str
        ``"protobuf"`` (binary: inside the binary cycle, or on ``/companion/diag`` beside a JSON
        cycle) or ``"json"``: inside each cycle's JSON, as the first logs were written (no
        ``/companion/diag`` channel; implies JSON cycles; for comparisons and tests).
    cycle_encoding : str
        ``"protobuf"`` (one ``companion.Cycle`` message per cycle, diagnostics inside) or ``"json"``
        (a JSON cycle and a ``/companion/diag`` message, the encoding of the logs before; for
        comparisons and tests).
    compression : str, optional
        Chunk compression, ``"zstd"``, ``"lz4"`` or ``"none"``; default `COMPRESSION`.
    compression_level : int, optional
        zstd level; default `ZSTD_LEVEL`.
    tap : callable, optional
        Called as ``tap(topic, log_time_ns, data)`` with every message written, in the thread
        that writes it (the writer thread in non-blocking mode); the live view. An exception
        from it is kept in `tap_error` and the tap is not called again.

    Notes
    -----
    In non-blocking mode the record is serialised later, in the writer thread:
    the caller must not modify its arrays after ``write_cycle`` (build a new
    record each cycle, with arrays it does not reuse). Safe for one producer
    thread; ``close()`` from the same thread.
    """

    burst_s: float = 5e-4
    """Longest stretch of serialising/writing before the writer thread sleeps [s]."""
    pause_s: float = 2e-4
    """Length of that sleep [s]; it hands the GIL to the control loop."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        blocking: bool,
        queue_size: int = 4096,
        flush_interval_s: float = 1.0,
        metadata: Mapping[str, Any] | None = None,
        config: Any = None,
        start_epoch_ns: int | None = None,
        chunk_size: int = CHUNK_SIZE,
        fsync: bool = True,
        overwrite: bool = False,
        foxglove_hz: float = 20.0,
        tap: Any = None,
        diag_every: int = 1,
        diag_encoding: str = "protobuf",
        cycle_encoding: str = "protobuf",
        compression: str | None = None,
        compression_level: int | None = None,
    ) -> None:
        if diag_encoding not in ("protobuf", "json"):
            raise ValueError(f'diag_encoding: "protobuf" or "json", not {diag_encoding!r}')
        if cycle_encoding not in ("protobuf", "json"):
            raise ValueError(f'cycle_encoding: "protobuf" or "json", not {cycle_encoding!r}')
        if int(diag_every) != diag_every or diag_every < 0:
            raise ValueError(f"diag_every: an integer >= 0, not {diag_every!r}")
        chunk_compression = COMPRESSION if compression is None else _COMPRESSIONS[compression]
        self.path = Path(path)
        self.blocking = blocking
        self.start_epoch_ns = time.time_ns() if start_epoch_ns is None else int(start_epoch_ns)
        self.compression = chunk_compression.name.lower()
        self._queue_full = 0  # cycles dropped on a full queue (producer thread only)
        self._zstd_level = ZSTD_LEVEL if compression_level is None else int(compression_level)
        self._leveled = _zstd if chunk_compression is CompressionType.ZSTD else None
        self._diag_json = diag_encoding == "json"
        self._binary = cycle_encoding == "protobuf" and not self._diag_json
        self._diag_every = int(diag_every)
        self.cycles_written = 0
        """Cycle records in the file (after a failure: up to its last successful flush)."""
        self.encode_errors = 0
        self.error: BaseException | None = None
        """The exception that made the file unwritable, if any."""
        self.failure: str | None = None
        """One line once the file cannot be written (e.g. ``"cannot write X: ENOSPC: No space left on device"``),
        else None. Set by the thread that met the error, after `error` and `failed_monotonic`."""
        self.failed_monotonic: float | None = None
        """``time.monotonic()`` of the failed write."""
        self.failed_t: float | None = None
        """Record time [s] of the newest record handed to the file when it failed."""
        self.saved_t: float | None = None
        """Record time [s] of the newest record certainly in the file after a failure (its last flush)."""
        self.records_lost = 0
        """Events and servo-health samples not written because the file had failed."""
        self._flush_interval_s = float(flush_interval_s)
        self._fsync = fsync
        self._closed = False
        self._dirty = False
        self._t_end = 0.0  # latest record time written [s]
        self._last_state = ""
        self._first_encode_error = ""
        self._lost = 0  # cycles not in the file because it failed (the writing thread only)
        self._flushed_cycles = 0
        self._flushed_t = 0.0
        self._sequence: dict[int, int] = collections.defaultdict(int)
        self.tap = tap
        self.tap_error: BaseException | None = None
        meta = self._meta(dict(metadata or {}), queue_size)

        self._file = open(self.path, "wb" if overwrite else "xb")
        try:
            # mcap's Writer, with an add_message of a third of the Python calls (same bytes: mcap_fast)
            self._mcap: Writer = LeanWriter(self._file, chunk_size=chunk_size, compression=chunk_compression)
            self._mcap.start(library=f"aerial-companion/{__version__} {_mcap_writer.LIBRARY_IDENTIFIER}")
            self._channel: dict[str, int] = {}
            # Foxglove's 3-D panel: /tf and /scene from the cycle records at a reduced rate
            self._fox = FoxgloveEmitter(self.start_epoch_ns, rate_hz=foxglove_hz) if foxglove_hz > 0 else None
            for ch in log_channels(foxglove=self._fox is not None, diag=not self._diag_json, binary_cycle=self._binary):
                schema_id = self._mcap.register_schema(ch.schema_name, ch.schema_encoding, ch.schema_data)
                self._channel[ch.topic] = self._mcap.register_channel(
                    ch.topic, ch.message_encoding, schema_id, ch.metadata
                )
            self._add(TOPIC_CONFIG, 0.0, dumps({} if config is None else config, lenient=True))
            self._add(TOPIC_META, 0.0, dumps(meta, lenient=True))
            self._mcap.add_metadata(
                "companion", {k: v if isinstance(v, str) else dumps(v, lenient=True).decode() for k, v in meta.items()}
            )
            self._flush()
        except BaseException:
            self._file.close()
            raise
        self._next_flush = time.monotonic() + self._flush_interval_s
        self._lock = threading.Lock()
        if not blocking:
            self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
            self._overflow: collections.deque[Any] = collections.deque()
            self._thread = threading.Thread(target=self._run, name="flight-log-writer", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ producer side

    def write_cycle(self, record: CycleRecord) -> None:
        """Log one cycle. Non-blocking mode: never waits; drops (and counts) on a full queue."""
        if self._closed:
            raise RuntimeError(f"flight log {self.path} is closed")
        self._last_state = record.state
        if self.blocking:
            self._write_now(record)
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self._queue_full += 1

    def write_cycles(self, block: CycleBlock) -> None:
        """Log the cycles of ``block`` in one call: the same messages, in the same order, as `write_cycle` of each
        of its rows (``block.record(i)``), the Foxglove mirror's included.

        Blocking mode with binary cycles encodes the whole block at once (``cycle_pb.encode_cycles``); otherwise
        (a queue, JSON cycles, a tap, a failed file) the rows go through `write_cycle` one by one. The flush
        check runs once per block.
        """
        if self._closed:
            raise RuntimeError(f"flight log {self.path} is closed")
        m = len(block)
        if m == 0:
            return
        t = np.asarray(block.t, dtype=float)
        if not (self.blocking and self._binary and self.tap is None and self.failure is None) or not bool(
            np.all(np.abs(t) < 1e9)  # time stamps in int64 (else Python's ints, a record at a time)
        ):
            for i in range(m):
                self.write_cycle(block.record(i))
            return
        every = self._diag_every
        messages = cycle_pb.encode_cycles(block, np.asarray(block.cycle) % every == 0 if every > 0 else False)
        stamps = np.maximum(0, self.start_epoch_ns + np.round(t * 1e9).astype(np.int64)).tolist()
        fox = self._fox
        due: list[int] = []
        if fox is not None:  # the cycles FoxgloveEmitter.due takes, without asking it per cycle
            slots = np.floor(t * fox.rate_hz + 1e-6)
            before = np.maximum.accumulate(np.concatenate(([float(fox._slot)], slots[:-1])))
            due = np.flatnonzero(slots > before).tolist()
        with self._lock:
            self._last_state = block.label("state", m - 1)
            channels, sequences = self._channel, self._sequence
            channel_id = channels[TOPIC_CYCLE]
            first = sequences[channel_id]
            items: list[tuple[int, int, bytes, int]] = []  # the block's messages in order, the mirror's among them
            start = 0
            for i in [*due, m]:  # the cycles up to each mirrored one, then its /tf and /scene
                stop = min(i + 1, m)
                items += zip(
                    itertools.repeat(channel_id, stop - start),
                    stamps[start:stop],
                    messages[start:stop],
                    range(first + start, first + stop),
                    strict=True,
                )
                start = stop
                if i < m and fox is not None:
                    record = {"t": float(t[i]), "q": block.q[i], "xi_d": block.xi_d[i], "xi": block.xi[i]}
                    for topic, data in fox.messages(record):
                        mirror = channels[topic]
                        items.append((mirror, stamps[i], data, sequences[mirror]))
                        sequences[mirror] += 1
            leveled = self._leveled
            if leveled is not None:  # a full chunk is compressed inside add_messages: at our level
                leveled.set_level(self._zstd_level)
            try:
                add = getattr(self._mcap, "add_messages", None)
                if add is not None:
                    add(items)
                else:  # mcap's own writer (bench_log's comparison)
                    for channel, stamp, data, sequence in items:
                        self._mcap.add_message(channel, stamp, data, stamp, sequence)
            finally:
                if leveled is not None:
                    leveled.set_level(None)
            sequences[channel_id] = first + m
            self.cycles_written += m
            self._dirty = True
            self._t_end = max(self._t_end, float(t.max()))
            if time.monotonic() >= self._next_flush:
                self._flush()

    @property
    def dropped(self) -> int:
        """Cycle records not in the file: dropped on a full queue, or after the file failed."""
        return self._queue_full + self._lost

    @property
    def lost_after_failure(self) -> int:
        """Cycle records not in the file because it had failed (those after its last flush)."""
        return self._lost

    @property
    def failure_code(self) -> str:
        """Short name of what made the file unwritable: ``"ENOSPC"``, ``"EIO"``, ... (else the exception's
        type); "" while it can be written."""
        err = self.error
        if self.failure is None or err is None:
            return ""
        if isinstance(err, OSError) and err.errno is not None:
            return errno.errorcode.get(err.errno, type(err).__name__)
        return type(err).__name__

    def failure_report(self) -> str:
        """One line on a failed file: since when, why, what it holds and what was lost; "" if it has not failed."""
        if self.failure is None:
            return ""
        saved = f"t = {self.saved_t:.3f} s" if self.saved_t is not None else "its start"
        failed = f" at t = {self.failed_t:.3f} s" if self.failed_t is not None else ""
        return (
            f"flight log {self.failure}{failed}: the file holds the records up to {saved} (its last flush); "
            f"{self._lost} cycles and {self.records_lost} events/health samples lost after that, "
            f"{self._queue_full} cycles dropped on a full queue"
        )

    def write_event(self, event: EventRecord) -> None:
        """Log an event (never dropped)."""
        self._write_rare(event)

    def write_servo_health(self, sample: ServoHealth) -> None:
        """Log a servo-health sample (never dropped)."""
        self._write_rare(sample)

    def close(self) -> None:
        """Drain the queue, write a summary event (with the drop count), finish the file.

        Raises
        ------
        RuntimeError
            If the file could not be written (disk full, I/O error: `failure`); the
            message is `failure_report` (the file holds everything up to its last flush).
        """
        if self._closed:
            return
        self._closed = True
        if not self.blocking:
            while self._thread.is_alive():
                try:
                    self._queue.put(_STOP, timeout=0.1)
                    break
                except queue.Full:
                    continue
            self._thread.join()
            self._count_unwritten()
        try:
            if self.failure is None:
                while not self.blocking and self._overflow:
                    self._write_record(self._overflow.popleft())
                self._write_record(self._summary_event())
                with self._at_level():
                    self._mcap.finish()
                self._flush()
        except Exception as exc:  # noqa: BLE001 - reported below
            self._fail(exc)
        finally:
            try:
                self._file.close()
            except OSError as exc:  # flushing the buffer of a failed file fails again
                if self.failure is None:
                    self._fail(exc)
        if self.failure is not None:
            self.records_lost += len(self._overflow) if not self.blocking else 0
            raise RuntimeError(self.failure_report()) from self.error

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _meta(self, metadata: dict[str, Any], queue_size: int) -> dict[str, Any]:
        start = datetime.fromtimestamp(self.start_epoch_ns / 1e9, UTC)
        meta: dict[str, Any] = {
            "software": "aerial-companion",
            "software_version": __version__,
            "schema_version": SCHEMA_VERSION,
            "start_time_ns": self.start_epoch_ns,
            "start_time_utc": start.isoformat(),
            "host": platform.node(),
            "python": platform.python_version(),
            "mcap_library": _mcap_writer.LIBRARY_IDENTIFIER,
            "compression": self.compression + (f" (level {self._zstd_level})" if self.compression == "zstd" else ""),
            "cycle": "protobuf (companion.Cycle)" if self._binary else "json",
            "diag": "in the cycle JSON"
            if self._diag_json
            else f"{'in the cycle' if self._binary else TOPIC_DIAG + ' (protobuf)'}, every {self._diag_every}",
            "writer_mode": "blocking" if self.blocking else f"queued ({queue_size})",
            "flush_interval_s": self._flush_interval_s,
        }
        clash = sorted(set(meta) & set(metadata))
        if clash:
            raise ValueError(f"metadata keys {clash} are reserved by the flight-log writer")
        return meta | metadata

    def _write_rare(self, record: EventRecord | ServoHealth) -> None:
        if self._closed:
            raise RuntimeError(f"flight log {self.path} is closed")
        if self.blocking:
            self._write_now(record)
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self._overflow.append(record)

    def _write_now(self, record: Any) -> None:
        with self._lock:
            self._write_record(record)
            if time.monotonic() >= self._next_flush:
                self._flush()

    def _encode(self, record: CycleRecord | EventRecord | ServoHealth) -> list[tuple[str, bytes]]:
        """The messages of one record: ``[(topic, data)]``; a cycle's diagnostics on their own channel."""
        if type(record) is not CycleRecord:
            return [(_TOPIC_OF_TYPE[type(record)], record.to_json_bytes())]
        if self._binary:
            every = self._diag_every
            return [(TOPIC_CYCLE, cycle_pb.encode_cycle(record, every > 0 and record.cycle % every == 0))]
        if self._diag_json:
            return [(TOPIC_CYCLE, record.to_json_bytes())]
        cycle = (TOPIC_CYCLE, record.to_json_bytes(diag=False))
        if record.diag and self._diag_every and record.cycle % self._diag_every == 0:
            # first: a chunk closes after a message, so a cycle in a complete chunk has its diagnostics too
            return [(TOPIC_DIAG, encode_diagnostics(record.cycle, record.t, record.diag)), cycle]
        return [cycle]

    def _write_record(self, record: CycleRecord | EventRecord | ServoHealth) -> None:
        self._add_all(self._encode(record), record.t)
        if type(record) is CycleRecord:
            self.cycles_written += 1
            self._foxglove(record)

    def _add(self, topic: str, t: float, data: bytes) -> None:
        self._add_all(((topic, data),), t)

    def _add_all(self, messages: Iterable[tuple[str, bytes]], t: float) -> None:
        """``[(topic, data)]`` of one record at record time ``t`` [s] (one time stamp for all)."""
        stamp = max(0, self.start_epoch_ns + round(t * 1e9)) if math.isfinite(t) else self.start_epoch_ns
        channels, sequences, add = self._channel, self._sequence, self._mcap.add_message
        leveled = self._leveled if self.failure is None else None
        if leveled is not None:  # a full chunk is compressed inside add_message: at our level, and only ours
            leveled.set_level(self._zstd_level)
        try:
            for topic, data in messages:
                channel_id = channels[topic]
                sequence = sequences[channel_id]
                sequences[channel_id] = sequence + 1
                if self.failure is None:  # after a failure only the tap (live view) still gets the messages
                    add(channel_id, stamp, data, stamp, sequence)
                if self.tap is not None:
                    try:
                        self.tap(topic, stamp, data)
                    except Exception as exc:  # noqa: BLE001 - the live view must never cost the log
                        self.tap_error, self.tap = exc, None
                self._dirty = True
                if t > self._t_end:
                    self._t_end = t
        finally:
            if leveled is not None:
                leveled.set_level(None)

    @contextlib.contextmanager
    def _at_level(self) -> Iterator[None]:
        """Chunks that the mcap writer closes inside this block are compressed at our zstd level."""
        leveled = self._leveled
        if leveled is None:
            yield
            return
        leveled.set_level(self._zstd_level)
        try:
            yield
        finally:
            leveled.set_level(None)

    def _flush(self) -> None:
        self._next_flush = time.monotonic() + self._flush_interval_s
        if not self._dirty or self.failure is not None:
            return
        with self._at_level():
            self._mcap.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._dirty = False
        self._flushed_cycles, self._flushed_t = self.cycles_written, self._t_end

    def _fail(self, exc: BaseException) -> None:
        """The file cannot be written (called once, by the thread that met ``exc``): stop writing to it,
        count what it lost since its last flush, then publish `failure`."""
        if self.failure is not None:
            return
        self.error = exc
        self.failed_monotonic = time.monotonic()
        self.failed_t, self.saved_t = self._t_end, self._flushed_t
        self._lost += self.cycles_written - self._flushed_cycles  # in the chunk that did not reach the disk
        self.cycles_written = self._flushed_cycles
        self.failure = f"cannot write {self.path}: {describe_os_error(exc)}"

    def _discard(self, record: Any) -> None:
        """After a failure: count a record instead of writing it; the tap still gets it."""
        if isinstance(record, CycleRecord):
            self._lost += 1
        else:
            self.records_lost += 1
        if self.tap is not None:
            self._write_queued(record)

    def _run(self) -> None:
        """Writer thread: take records off the queue, write in bursts, flush on time."""
        item: Any = None
        try:
            burst_start = time.perf_counter()
            while True:
                item = None
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:  # idle: wait for work or for the next flush
                    try:
                        item = self._queue.get(timeout=max(0.0, self._next_flush - time.monotonic()))
                    except queue.Empty:
                        pass
                    burst_start = time.perf_counter()
                if item is _STOP:
                    return
                while self._overflow:
                    self._write_or_discard(self._overflow.popleft())
                if item is not None:
                    self._write_or_discard(item)
                    item = None
                if time.monotonic() >= self._next_flush:  # after a failure: only the next wake-up time
                    try:
                        self._flush()
                    except Exception as exc:  # noqa: BLE001 - disk full, I/O error: the flight goes on
                        self._fail(exc)
                if time.perf_counter() - burst_start > self.burst_s:
                    time.sleep(self.pause_s)
                    burst_start = time.perf_counter()
        except BaseException as exc:  # noqa: BLE001 - the producer must never see it; close() reports it
            self._fail(exc)
            self._lost += int(isinstance(item, CycleRecord))  # taken off the queue, never written

    def _write_or_discard(self, record: Any) -> None:
        """Writer thread: one record into the file, or counted once the file has failed."""
        if self.failure is not None:
            self._discard(record)
            return
        before = self.cycles_written
        try:
            self._write_queued(record)
        except Exception as exc:  # noqa: BLE001 - disk full, I/O error: the flight goes on
            counted = self.cycles_written > before  # failed after the cycle itself was added: _fail counts it
            self._fail(exc)
            if not counted:
                self._discard(record)

    def _write_queued(self, record: Any) -> None:
        try:
            messages = self._encode(record)
        except (TypeError, ValueError) as exc:  # a record orjson cannot serialise: count, keep logging
            self.encode_errors += 1
            self._first_encode_error = self._first_encode_error or f"{type(record).__name__}: {exc}"
            return
        self._add_all(messages, record.t)
        if type(record) is CycleRecord:
            if self.failure is None:
                self.cycles_written += 1
            self._foxglove(record)

    def _foxglove(self, record: CycleRecord) -> None:
        if self._fox is not None:
            messages = self._fox.messages(record)
            if messages:  # one cycle in rate_hz / control rate
                self._add_all(messages, record.t)

    def _count_unwritten(self) -> None:
        """After the thread stopped: records it never wrote (only if it failed) count as dropped."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, CycleRecord):
                self._lost += 1
            elif item is not _STOP:
                self._overflow.append(item)

    def _summary_event(self) -> EventRecord:
        reason = f"log closed: {self.cycles_written} cycles written, {self.dropped} dropped (queue full)"
        detail: dict[str, Any] = {"cycles_written": self.cycles_written, "dropped": self.dropped}
        if self.encode_errors:
            reason += f", {self.encode_errors} could not be serialised ({self._first_encode_error})"
            detail["encode_errors"] = self.encode_errors
        kind = "error" if self.dropped or self.encode_errors else "info"
        return EventRecord(self._t_end, kind, self._last_state, reason, detail)
