"""The MCAP flight-log writer.

One MCAP file per run, chunked and compressed, JSON messages with JSON-Schema
("jsonschema") schemas so Foxglove can plot them:

==========================  ======================  ==================================
topic                       schema                  messages
==========================  ======================  ==================================
``/companion/cycle``        ``companion.Cycle``     one `CycleRecord` per control cycle
``/companion/event``        ``companion.Event``     `EventRecord` (state changes, ...)
``/companion/servo_health`` ``companion.ServoHealth`` `ServoHealth` samples
``/companion/config``       ``companion.Config``    one: the configuration used
``/companion/meta``         ``companion.Meta``      one: versions, start wall time, FC time sync
==========================  ======================  ==================================

Every channel carries ``{"schema_version": "<SCHEMA_VERSION>"}`` as channel
metadata, and the meta message is also written as an MCAP metadata record named
``"companion"`` (string values; non-strings JSON-encoded).

Time stamps: ``log_time = publish_time = start_epoch_ns + round(t * 1e9)``, where
``t`` is the record's control-clock time since the start of the run and
``start_epoch_ns`` the wall time of ``t = 0`` (so the log aligns with wall time
and with the autopilot's ULog through the TIMESYNC offset in the metadata).

Compression: ``COMPRESSION`` is zstd when the mcap writer can import
``zstandard``, else lz4 when it can import ``lz4``, else none. mcap 1.6 declares
both as dependencies, so a normal install writes zstd.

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
import errno
import math
import os
import platform
import queue
import threading
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, cast

from mcap import writer as _mcap_writer
from mcap.writer import CompressionType, Writer

from companion import __version__

from .cycle import (
    CONFIG_JSON_SCHEMA,
    CYCLE_JSON_SCHEMA,
    EVENT_JSON_SCHEMA,
    META_JSON_SCHEMA,
    SCHEMA_VERSION,
    SERVO_HEALTH_JSON_SCHEMA,
    CycleRecord,
    EventRecord,
    ServoHealth,
    dumps,
)
from .foxglove import FoxgloveEmitter

TOPIC_CYCLE = "/companion/cycle"
TOPIC_EVENT = "/companion/event"
TOPIC_SERVO_HEALTH = "/companion/servo_health"
TOPIC_CONFIG = "/companion/config"
TOPIC_META = "/companion/meta"

_SCHEMAS = {
    TOPIC_CYCLE: CYCLE_JSON_SCHEMA,
    TOPIC_EVENT: EVENT_JSON_SCHEMA,
    TOPIC_SERVO_HEALTH: SERVO_HEALTH_JSON_SCHEMA,
    TOPIC_CONFIG: CONFIG_JSON_SCHEMA,
    TOPIC_META: META_JSON_SCHEMA,
}
_TOPIC_OF_TYPE = {CycleRecord: TOPIC_CYCLE, EventRecord: TOPIC_EVENT, ServoHealth: TOPIC_SERVO_HEALTH}


def log_channels(foxglove: bool = True) -> list[tuple[str, dict[str, Any], dict[str, str]]]:
    """The log's channels in registration order: ``[(topic, JSON Schema, channel metadata)]``.

    The schema name is ``schema["title"]``, the encoding ``"jsonschema"``, messages ``"json"``;
    ``foxglove``: with ``/tf`` and ``/scene``. The live view (``companion.record.live``) serves the same.
    """
    out = [(topic, schema, {"schema_version": str(SCHEMA_VERSION)}) for topic, schema in _SCHEMAS.items()]
    if foxglove:
        out += [(topic, schema, {}) for topic, schema in FoxgloveEmitter.channels()]
    return out


def _pick_compression() -> CompressionType:
    """The best chunk compression the installed mcap writer supports without extra packages."""
    if getattr(_mcap_writer, "zstandard", None) is not None:
        return CompressionType.ZSTD
    if getattr(_mcap_writer, "lz4", None) is not None:
        return CompressionType.LZ4
    return CompressionType.NONE


COMPRESSION: CompressionType = _pick_compression()

BYTES_PER_CYCLE: dict[str, int] = {"lsmc": 2400, "smc": 650, "inverse_dynamics": 600, "kinematic": 400}
"""On-disk bytes of a flight log per control cycle at 100 Hz, by compensator (zstd chunks, with the
Foxglove /tf and /scene at 20 Hz): the difference between 40 s and 10 s lockstep logs of the 5x
lemniscate over the 3000 cycles between them (lsmc 2362, smc 626, inverse_dynamics 552, kinematic
366; whole SITL runtime logs of lsmc: 1462 and 1951 a cycle), rounded up. Most of lsmc's is its
diagnostic (the 7 x 25 GAD array). tests/test_log_space.py measures them again."""
LOG_OVERHEAD_BYTES = 64 * 1024
"""Bytes of a log besides its cycles (schemas, config, meta, summary): 23-37 kB measured, rounded up."""
COMPRESSION_FACTOR: dict[str, float] = {"zstd": 1.0, "lz4": 1.9, "none": 2.7}
"""Size relative to zstd of the same chunks (measured on the lsmc log's chunks: lz4 1.87, none 2.64)."""


def log_bytes(compensator: str, rate_hz: float, duration_s: float) -> int:
    """Bytes a flight log takes for ``duration_s`` [s] at ``rate_hz`` [Hz] with ``compensator``.

    ``LOG_OVERHEAD_BYTES`` + ``BYTES_PER_CYCLE`` (the largest for an unknown compensator) x
    `COMPRESSION_FACTOR` of the compression this writer uses x cycles.
    """
    per_cycle = BYTES_PER_CYCLE.get(compensator, max(BYTES_PER_CYCLE.values()))
    factor = COMPRESSION_FACTOR.get(COMPRESSION.name.lower(), 1.0)
    return LOG_OVERHEAD_BYTES + math.ceil(per_cycle * factor * rate_hz * duration_s)


_STOP = object()  # sentinel on the queue: drain and stop


def describe_os_error(exc: BaseException) -> str:
    """``"ENOSPC: No space left on device"`` for an OSError with an errno, else ``repr(exc)``."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return f"{errno.errorcode.get(exc.errno, str(exc.errno))}: {exc.strerror or exc}"
    return repr(exc)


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
        chunk_size: int = 1 << 20,
        fsync: bool = True,
        overwrite: bool = False,
        foxglove_hz: float = 20.0,
        tap: Any = None,
    ) -> None:
        self.path = Path(path)
        self.blocking = blocking
        self.start_epoch_ns = time.time_ns() if start_epoch_ns is None else int(start_epoch_ns)
        self.compression = COMPRESSION.name.lower()
        self._queue_full = 0  # cycles dropped on a full queue (producer thread only)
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
            self._mcap = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSION)
            self._mcap.start(library=f"aerial-companion/{__version__} {_mcap_writer.LIBRARY_IDENTIFIER}")
            self._channel: dict[str, int] = {}
            # Foxglove's 3-D panel: /tf and /scene from the cycle records at a reduced rate
            self._fox = FoxgloveEmitter(self.start_epoch_ns, rate_hz=foxglove_hz) if foxglove_hz > 0 else None
            for topic, schema, channel_meta in log_channels(foxglove=self._fox is not None):
                schema_id = self._mcap.register_schema(schema["title"], "jsonschema", dumps(schema))
                self._channel[topic] = self._mcap.register_channel(topic, "json", schema_id, channel_meta)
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
            "compression": self.compression,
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

    def _write_record(self, record: CycleRecord | EventRecord | ServoHealth) -> None:
        topic = _TOPIC_OF_TYPE[type(record)]
        self._add(topic, record.t, record.to_json_bytes())
        if topic is TOPIC_CYCLE:
            self.cycles_written += 1
            self._foxglove(cast(CycleRecord, record))  # the cycle topic carries CycleRecords only

    def _add(self, topic: str, t: float, data: bytes) -> None:
        channel_id = self._channel[topic]
        stamp = max(0, self.start_epoch_ns + round(t * 1e9)) if math.isfinite(t) else self.start_epoch_ns
        sequence = self._sequence[channel_id]
        self._sequence[channel_id] = sequence + 1
        if self.failure is None:  # after a failure only the tap (live view) still gets the messages
            self._mcap.add_message(channel_id, stamp, data, stamp, sequence)
        if self.tap is not None:
            try:
                self.tap(topic, stamp, data)
            except Exception as exc:  # noqa: BLE001 - the live view must never cost the log
                self.tap_error, self.tap = exc, None
        self._dirty = True
        if t > self._t_end:
            self._t_end = t

    def _flush(self) -> None:
        self._next_flush = time.monotonic() + self._flush_interval_s
        if not self._dirty or self.failure is not None:
            return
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
            data = record.to_json_bytes()
        except (TypeError, ValueError) as exc:  # a record orjson cannot serialise: count, keep logging
            self.encode_errors += 1
            self._first_encode_error = self._first_encode_error or f"{type(record).__name__}: {exc}"
            return
        topic = _TOPIC_OF_TYPE[type(record)]
        self._add(topic, record.t, data)
        if topic is TOPIC_CYCLE:
            if self.failure is None:
                self.cycles_written += 1
            self._foxglove(record)

    def _foxglove(self, record: CycleRecord) -> None:
        if self._fox is not None:
            for fox_topic, fox_data in self._fox.messages(record):
                self._add(fox_topic, record.t, fox_data)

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
