"""Reading a flight log back, including one whose writer never finished.

A finished file is read through its index (``mcap.reader.make_reader``). A file
without a footer (crash, power loss, a copy taken mid-flight) is read as a
stream (``mcap.stream_reader.StreamReader``, the loop inside
``NonSeekingReader.iter_messages``, used directly so that metadata records come
out of the same single pass) up to the cut: every chunk that is complete
before the cut is kept, the partial one is dropped (its length or CRC does not
check out), and `FlightLog.warning` says so.

Messages: JSON everywhere but on ``/companion/diag`` (protobuf,
``companion.record.diag``), whose diagnostics go back into the cycle dict of
the same cycle number as ``"diag"``: a log of either encoding (diagnostics
inside each cycle's JSON, as before that channel, or beside it) reads the same.

The input file is opened read-only and never written.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from .cycle import SCHEMA_VERSION, CycleRecord
from .diag import decode_diagnostics
from .writer import TOPIC_CONFIG, TOPIC_CYCLE, TOPIC_DIAG, TOPIC_EVENT, TOPIC_META, TOPIC_SERVO_HEALTH

MCAP_MAGIC = b"\x89MCAP0\r\n"


class LogError(ValueError):
    """A file that cannot be read as a flight log; the message names the file and the problem."""


@dataclass
class FlightLog:
    """The decoded content of one flight log.

    Attributes
    ----------
    path : Path
        The file read.
    cycles, events, servo_health : list of dict
        Decoded JSON messages of ``/companion/cycle``, ``/companion/event``,
        ``/companion/servo_health``, in log-time order (see `CycleRecord` etc.
        for fields, units and frames). A cycle's ``"diag"`` (nested lists of
        floats) comes from its JSON in a log of the first encoding, from
        ``/companion/diag`` in a later one (where NaN stays NaN instead of
        JSON's null; a cycle without diagnostics there, see ``diag_every``, has
        no ``"diag"``).
    config, meta : dict or None
        The ``/companion/config`` and ``/companion/meta`` messages.
    metadata : dict of str -> dict of str -> str
        MCAP metadata records by name (``"companion"`` mirrors `meta`).
    truncated : bool
        True if the file has no footer (the writer never finished).
    recovered_messages : int
        Number of messages decoded (all topics).
    warning : str or None
        One line when something is missing, e.g. ``"log ends abruptly (no
        footer): recovered 812 cycles up to t = 8.110 s"``.
    """

    path: Path
    cycles: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    servo_health: list[dict[str, Any]] = field(default_factory=list)
    config: dict[str, Any] | None = None
    meta: dict[str, Any] | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    recovered_messages: int = 0
    warning: str | None = None
    _arrays: dict[str, np.ndarray] | None = field(default=None, repr=False, compare=False)

    def arrays(self) -> dict[str, np.ndarray]:
        """The cycles as columns: one array per field, stacked over the N cycles.

        Returns
        -------
        dict of str -> ndarray
            e.g. ``"t"`` (N,), ``"cycle"`` (N,) int, ``"state"`` (N,) str,
            ``"xi_tilde"`` (N, 3), ``"q"`` (N, 7), and each diagnostic as
            ``"diag.<name>"``, e.g. ``"diag.gad"`` (N, 7, 25). A value missing
            in some cycles (``xi_true`` on the airframe, null = NaN) is NaN
            there; a field missing in every cycle is left out.
        """
        if self._arrays is None:
            self._arrays = _columns(self.cycles)
        return self._arrays

    def cycle_records(self) -> list[CycleRecord]:
        """The cycles as `CycleRecord` objects."""
        return [CycleRecord.from_dict(d) for d in self.cycles]

    @property
    def dropped(self) -> int | None:
        """Cycles the writer dropped (from its closing event); None if it never closed."""
        for event in reversed(self.events):
            if "dropped" in event.get("detail", {}):
                return int(event["detail"]["dropped"])
        return None


def read_log(path: str | Path) -> FlightLog:
    """Read a flight log written by `FlightLogWriter`, finished or not.

    Raises
    ------
    LogError
        The file is missing, empty, not an MCAP file, not a companion log, or
        written with another record schema version.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file" if not path.exists() else f"{path} is not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise LogError(f"{path} is empty (0 bytes): not a flight log")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC[: len(head)]:
            raise LogError(f"{path} is not an MCAP file (bad magic {head!r})")
        damage: Exception | None = None
        if _has_footer(f, size):
            log = _Collector(path)
            try:
                f.seek(0)
                _read_indexed(f, log)
                return log.result(truncated=False)
            except LogError:
                raise
            except Exception as exc:  # noqa: BLE001 - a damaged finished file: read what streams
                damage = exc
        log = _Collector(path)
        f.seek(0)
        cut = _read_stream(f, log)
        return log.result(truncated=damage is None, problem=damage or cut)


def _has_footer(f: Any, size: int) -> bool:
    """True if the file ends with a footer record and the closing magic."""
    if size < 2 * len(MCAP_MAGIC) + FOOTER_SIZE:
        return False
    f.seek(size - len(MCAP_MAGIC) - FOOTER_SIZE)
    tail = f.read(FOOTER_SIZE + len(MCAP_MAGIC))
    opcode, length = struct.unpack_from("<BQ", tail)
    return bool(opcode == Opcode.FOOTER and length == FOOTER_SIZE - 9 and tail.endswith(MCAP_MAGIC))


def _read_indexed(f: Any, log: _Collector) -> None:
    """A finished file, through its summary. Log-time order: mcap's insert-order
    mode would decompress every chunk before yielding the first message."""
    reader = make_reader(f, validate_crcs=True)
    for _schema, channel, message in reader.iter_messages(log_time_order=True):
        log.take(channel, message)
    for record in reader.iter_metadata():
        log.metadata[record.name] = dict(record.metadata)


def _read_stream(f: Any, log: _Collector) -> Exception | None:
    """Read records in file order until the end or the cut; return what stopped it."""
    channels: dict[int, Channel] = {}
    records = StreamReader(f, validate_crcs=True).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return None
        except Exception as exc:  # noqa: BLE001 - the cut: EndOfFile, struct.error, CRC, ...
            return exc
        if isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message) and record.channel_id in channels:
            log.take(channels[record.channel_id], record)
        elif isinstance(record, Metadata):
            log.metadata[record.name] = dict(record.metadata)


class _Collector:
    """Sort decoded messages by topic and check the schema version once per channel."""

    def __init__(self, path: Path) -> None:
        self.log = FlightLog(path)
        self.metadata = self.log.metadata
        self._checked: set[int] = set()
        self._lists = {
            TOPIC_CYCLE: self.log.cycles,
            TOPIC_EVENT: self.log.events,
            TOPIC_SERVO_HEALTH: self.log.servo_health,
        }
        self._topics: set[str] = set()
        self._diags: dict[int, dict[str, Any]] = {}

    def take(self, channel: Channel, message: Message) -> None:
        if channel.id not in self._checked:
            self._check(channel)
        if channel.topic == TOPIC_DIAG:
            try:
                cycle, _t, diag = decode_diagnostics(message.data)
            except ValueError as exc:
                raise LogError(
                    f"{self.log.path}: a message on {channel.topic} is not a companion.Diagnostics message ({exc})"
                ) from None
            self._diags[cycle] = {name: value.tolist() for name, value in diag.items()}  # as JSON would
            self.log.recovered_messages += 1
            return
        try:
            value = orjson.loads(message.data)
        except orjson.JSONDecodeError as exc:
            raise LogError(f"{self.log.path}: a message on {channel.topic} is not valid JSON ({exc})") from None
        self.log.recovered_messages += 1
        target = self._lists.get(channel.topic)
        if target is not None:
            target.append(value)
        elif channel.topic == TOPIC_CONFIG:
            self.log.config = value
        elif channel.topic == TOPIC_META:
            self.log.meta = value

    def _check(self, channel: Channel) -> None:
        self._checked.add(channel.id)
        self._topics.add(channel.topic)
        if not channel.topic.startswith("/companion/"):
            return
        version = channel.metadata.get("schema_version")
        if version is None:
            raise LogError(
                f"{self.log.path}: channel {channel.topic} has no schema_version: not written by companion.record"
            )
        if version != str(SCHEMA_VERSION):
            raise LogError(
                f"{self.log.path} was written with record schema version {version}, "
                f"this reader understands {SCHEMA_VERSION}"
            )

    def result(self, *, truncated: bool, problem: Exception | None = None) -> FlightLog:
        log = self.log
        log.truncated = truncated
        if self._diags:  # the binary diagnostics back into their cycles (by cycle number)
            diags = self._diags
            for cycle in log.cycles:
                diag = diags.get(cycle.get("cycle", -1))
                if diag is not None:
                    cycle["diag"] = diag
        if not truncated and problem is None and log.meta is None:
            topics = ", ".join(sorted(self._topics)) or "none"
            raise LogError(f"{log.path} is an MCAP file but not a companion flight log (topics: {topics})")
        if truncated or problem is not None:
            n = len(log.cycles)
            what = "log ends abruptly (no footer)" if truncated else f"log is damaged ({problem!r})"
            log.warning = f"{what}: recovered {n} cycles" + (f" up to t = {log.cycles[-1]['t']:.3f} s" if n else "")
            if log.meta is None:
                log.warning += "; its meta message is lost, so the schema version is unchecked"
        return log


def _columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Stack a list of cycle dicts field by field."""
    keys = _union(row.keys() for row in rows)
    out: dict[str, np.ndarray] = {}
    for key in keys:
        if key == "diag":
            diags = [row.get("diag") or {} for row in rows]
            for name in _union(d.keys() for d in diags):
                column = _stack([d.get(name) for d in diags])
                if column is not None:
                    out[f"diag.{name}"] = column
            continue
        column = _stack([row.get(key) for row in rows])
        if column is not None:
            out[key] = column
    return out


def _union(key_sets: Iterable[Iterable[str]]) -> list[str]:
    seen: dict[str, None] = {}
    for keys in key_sets:
        seen.update(dict.fromkeys(keys))
    return list(seen)


def _stack(values: list[Any]) -> np.ndarray | None:
    """One column: strings -> str array, all-int -> int64, else float with NaN for missing."""
    present = [v for v in values if v is not None]
    if not present:
        return None
    if isinstance(present[0], str):
        return np.array([v if v is not None else "" for v in values])
    if len(present) == len(values) and all(type(v) is int for v in values):
        return np.asarray(values, dtype=np.int64)
    if len(present) < len(values):
        fill = np.full(np.shape(present[0]), np.nan).tolist()
        values = [fill if v is None else v for v in values]
    try:
        return np.asarray(values, dtype=float)
    except ValueError:  # shapes differ between cycles: keep one array per cycle
        column = np.empty(len(values), dtype=object)
        column[:] = [np.asarray(v, dtype=float) for v in values]
        return column
