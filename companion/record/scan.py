"""Record-level reading of an MCAP file that may be cut short or damaged anywhere.

The MCAP file is a sequence of records, each ``opcode (uint8) + length (uint64) + body``
(https://mcap.dev/spec). `scan` walks that sequence over the whole file once. A Chunk is kept
only if it decompresses to its stated size and its CRC (when the writer stored one) matches;
its inner records (schemas, channels, messages) are read only then. When a record cannot be
read (an unknown opcode, a length beyond the file, a chunk whose CRC or decompression fails,
a body that does not parse), the scan *resynchronises*: it looks forward, byte by byte, for
the next Chunk record that passes those checks and carries on from there, so one flipped byte
costs one chunk and not the rest of the file. Every skipped stretch is one `Damage` with its
byte range and what the file still says about it (the damaged chunk's own time range and the
Message Index records written after it, which lie outside the chunk).

Channels are taken from the chunks and from the summary section (found through the footer):
the summary repeats every Schema and Channel, so a finished file whose first chunk (where the
channels are defined) is damaged still names every message's topic.

Pure bytes in, records out: no file system access (`companion.record.reader` opens the file).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Header, Message, MessageIndex, Metadata, Schema, Statistics

MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start time, end time, uncompressed size, CRC, compression length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_FOOTER_SIZE = 9 + 20  # opcode, length, summary start, summary offset start, summary CRC
_MAX_OPCODE = 0x0F  # DATA_END, the highest opcode of the spec
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_MAX_CHUNK = 1 << 30
"""Largest uncompressed chunk believed [bytes] (the writer closes chunks at ~1 MiB)."""
_DATA_END_SIZE = 9 + 4


class _Bad(Exception):
    """A record that cannot be read (internal: triggers a resynchronisation)."""


@dataclass
class Damage:
    """A stretch of the file that could not be read.

    Attributes
    ----------
    offset, resume : int
        Byte range skipped: from the first unreadable byte to where reading resumed
        (the file size if it never did).
    what : str
        Why, e.g. ``"chunk at byte 123456: CRC mismatch"`` or ``"incomplete record at byte 9 (file ends)"``.
    messages_before : int
        Messages read (in file order) before the damage.
    chunk_times : tuple of int, optional
        ``(message_start_time, message_end_time)`` [ns] the damaged chunk's header states (not CRC-protected).
    lost_index : dict of int -> int
        Messages per channel id that the damaged chunk held, from its Message Index records
        (written after the chunk), when they were readable.
    """

    offset: int
    resume: int
    what: str
    messages_before: int
    chunk_times: tuple[int, int] | None = None
    lost_index: dict[int, int] = field(default_factory=dict)


@dataclass
class Scan:
    """What `scan` read.

    Attributes
    ----------
    size : int
        Bytes in the file.
    header : Header or None
    schemas, channels : dict
        By id, from the chunks and the summary section.
    messages : list of Message
        Every message of every intact chunk (and outside chunks), in file order.
    metadata : list of Metadata
    damage : list of Damage
        Stretches skipped, in file order.
    footer : bool
        The file ends with a footer and the closing magic (the writer finished).
    statistics : Statistics or None
        The summary's statistics record (message counts per channel as written).
    cut : bool
        The file ends inside a record or without a footer (the writer never finished).
    """

    size: int
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    footer: bool = False
    statistics: Statistics | None = None
    cut: bool = False


def scan(data: bytes) -> Scan:
    """Read every readable record of the MCAP file ``data`` (see the module docstring).

    Parameters
    ----------
    data : bytes
        The whole file, starting with the MCAP magic (the caller checks it).

    Returns
    -------
    Scan
    """
    size = len(data)
    out = Scan(size)
    end_of_data = size
    footer = _footer(data)
    if footer is not None:
        out.footer = True
        end_of_data = size - len(MAGIC) - _FOOTER_SIZE
        start = footer.summary_start
        # trusted only behind a DataEnd record: a damaged footer must not hide the data section
        if _DATA_END_SIZE + len(MAGIC) <= start < end_of_data and data[start - _DATA_END_SIZE] == Opcode.DATA_END:
            _read_summary(data, start, end_of_data, out)
    pos = len(MAGIC)
    damaged: Damage | None = None  # the damage that Message Index records now following belong to
    while pos < end_of_data:
        try:
            chunk = _chunk_or_none(data, pos, end_of_data)
            if chunk is not None:
                _take(chunk[0], out)
                damaged, pos = None, chunk[1]
                continue
            opcode, body, end = _record(data, pos, end_of_data)
            if opcode == Opcode.MESSAGE_INDEX:
                index = MessageIndex.read(_stream(body))
                if damaged is not None:
                    damaged.lost_index[index.channel_id] = len(index.records)
            else:
                damaged = None
                if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    break  # the summary, if any, was read through the footer
                _top_level(opcode, body, pos, out)
            pos = end
        except _Bad as bad:
            damaged = _resync(data, pos, end_of_data, str(bad), out)
            pos = damaged.resume
    out.cut = not out.footer
    return out


# --------------------------------------------------------------------------- records


def _record(data: bytes, pos: int, limit: int) -> tuple[int, memoryview, int]:
    """``(opcode, body, end)`` of the record at ``pos``; `_Bad` if it cannot be one."""
    if pos + _RECORD.size > limit:
        raise _Bad(f"incomplete record at byte {pos} (file ends)")
    opcode, length = _RECORD.unpack_from(data, pos)
    if not 0 < opcode <= _MAX_OPCODE:
        raise _Bad(f"no record at byte {pos} (opcode 0x{opcode:02x})")
    end = pos + _RECORD.size + length
    if end > limit:
        raise _Bad(f"incomplete record at byte {pos} ({length} bytes announced, {limit - pos - 9} left)")
    return opcode, memoryview(data)[pos + _RECORD.size : end], end


def _stream(body: Any) -> ReadDataStream:
    return ReadDataStream(BytesIO(bytes(body)))


def _top_level(opcode: int, body: memoryview, pos: int, out: Scan) -> None:
    """A record of the data section other than a chunk or a message index."""
    try:
        if opcode == Opcode.HEADER:
            out.header = Header.read(_stream(body))
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(body))
            out.schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(body))
            out.channels[channel.id] = channel
        elif opcode == Opcode.MESSAGE:
            out.messages.append(_message(body, 0, len(body)))
        elif opcode == Opcode.METADATA:
            out.metadata.append(Metadata.read(_stream(body)))
        # attachments and index records: not needed
    except Exception as exc:  # noqa: BLE001 - any parse failure of a record is damage
        raise _Bad(f"unreadable {Opcode(opcode).name.lower()} record at byte {pos} ({exc!r})") from None


def _message(buf: Any, i: int, end: int) -> Message:
    if end - i < _MESSAGE.size:
        raise ValueError("message record too short")
    channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(buf, i)
    data = bytes(buf[i + _MESSAGE.size : end])
    return Message(channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence)


def _chunk_or_none(data: bytes, pos: int, limit: int) -> tuple[list[Schema | Channel | Message], int] | None:
    """`_chunk_at` for a record that says it is a chunk (`_Bad` if damaged); for any other record, the
    chunk it is if its opcode byte alone was damaged, else None."""
    try:
        return _chunk_at(data, pos, limit)
    except _Bad:
        if data[pos] == Opcode.CHUNK:
            raise
        return None


def _chunk_at(data: bytes, pos: int, limit: int) -> tuple[list[Schema | Channel | Message], int]:
    """The inner records and the end of the Chunk record at ``pos``, checked; `_Bad` if it is damaged.

    No single field is trusted: the chunk's data length and the record's length each say where
    the data ends (either may be the damaged one), and the CRC (when stored) says whether the
    content is intact, whatever the stated uncompressed size. So a flipped byte in the opcode,
    a length or the size costs nothing; one in the data, the CRC or the compression costs the chunk.
    """
    h = pos + _RECORD.size
    if h + _CHUNK_HEAD.size > limit:
        raise _Bad(f"incomplete record at byte {pos} (file ends)")
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    _start, _end, usize, crc, clen = _CHUNK_HEAD.unpack_from(data, h)
    i = h + _CHUNK_HEAD.size
    compression = data[i : i + clen] if clen <= 4 else b"?"
    if compression not in _COMPRESSIONS:
        raise _Bad(f"chunk compression {compression[:16]!r}")
    i += clen
    if i + 8 > limit:
        raise _Bad(f"incomplete record at byte {pos} (file ends)")
    (dlen,) = struct.unpack_from("<Q", data, i)
    i += 8
    # the shorter first: a decompressor may ignore trailing bytes, never missing ones
    ends = sorted(e for e in {i + dlen, h + length} if i <= e <= limit)
    if not ends:
        raise _Bad(f"incomplete record at byte {pos} ({dlen} bytes of chunk data announced, {limit - i} left)")
    bad = _Bad("?")
    for end in ends:
        try:
            return _inner_records(_decompress(memoryview(data)[i:end], compression, usize, crc)), end
        except _Bad as exc:
            bad = exc
    raise bad


def _decompress(raw: memoryview, compression: bytes, usize: int, crc: int) -> bytes:
    """A chunk's content, checked against its CRC (else against its stated size); `_Bad` if damaged."""
    try:
        if compression == b"zstd":
            import zstandard

            size = zstandard.frame_content_size(raw)
            size = size if size >= 0 and crc else usize
            if size > _MAX_CHUNK:
                raise ValueError(f"{size} bytes stated")
            buf = zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
        elif compression == b"lz4":
            import lz4.frame

            buf = lz4.frame.decompress(bytes(raw))
        else:
            buf = bytes(raw)
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors: a damaged chunk
        raise _Bad(f"cannot decompress ({exc})") from None
    if crc and zlib.crc32(buf) != crc:
        raise _Bad("CRC mismatch")
    if not crc and len(buf) != usize:
        raise _Bad(f"decompresses to {len(buf)} bytes, not {usize}")
    return buf


def _inner_records(buf: bytes) -> list[Schema | Channel | Message]:
    records: list[Schema | Channel | Message] = []
    j, size = 0, len(buf)
    try:
        while j < size:
            opcode, n = _RECORD.unpack_from(buf, j)
            j += _RECORD.size
            if j + n > size:
                raise ValueError("inner record beyond the chunk")
            if opcode == Opcode.MESSAGE:
                records.append(_message(buf, j, j + n))
            elif opcode == Opcode.CHANNEL:
                records.append(Channel.read(_stream(buf[j : j + n])))
            elif opcode == Opcode.SCHEMA:
                records.append(Schema.read(_stream(buf[j : j + n])))
            j += n
    except Exception as exc:  # noqa: BLE001 - possible only without a CRC: damage all the same
        raise _Bad(f"unreadable records inside ({exc!r})") from None
    return records


def _take(records: list[Schema | Channel | Message], out: Scan) -> None:
    for r in records:
        if isinstance(r, Message):
            out.messages.append(r)
        elif isinstance(r, Channel):
            out.channels[r.id] = r
        else:
            out.schemas[r.id] = r


def _chunk_times(data: bytes, pos: int) -> tuple[int, int] | None:
    """The time range a (possibly damaged) chunk at ``pos`` states, if its header is there."""
    if len(data) < pos + _RECORD.size + 16 or data[pos] != Opcode.CHUNK:
        return None
    start, end = struct.unpack_from("<QQ", data, pos + _RECORD.size)
    return (start, end) if start <= end else None


def _resync(data: bytes, pos: int, limit: int, why: str, out: Scan) -> Damage:
    """After an unreadable record at ``pos``: the next intact chunk (or the end); the skipped stretch."""
    what = f"chunk at byte {pos}: {why}" if data[pos] == Opcode.CHUNK and not why.startswith("incomplete") else why
    damage = Damage(pos, limit, what, len(out.messages), _chunk_times(data, pos))
    out.damage.append(damage)
    # a damaged chunk whose length is intact: its Message Index records follow it
    stated_end = None
    if data[pos] == Opcode.CHUNK and pos + _RECORD.size <= limit:
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        stated_end = pos + _RECORD.size + length if pos + _RECORD.size + length < limit else None
    found = _next_chunk(data, pos + 1, stated_end or limit, limit)
    if found is not None:
        damage.resume = found
    elif stated_end is not None and data[stated_end] == Opcode.MESSAGE_INDEX:
        damage.resume = stated_end  # what follows is read normally, starting with its message indexes
    elif stated_end is not None:
        damage.resume = _next_chunk(data, stated_end, limit, limit) or limit
    return damage


def _next_chunk(data: bytes, p: int, stop: int, limit: int) -> int | None:
    """Offset of the first intact chunk record starting in ``[p, stop)`` (ending by ``limit``), or None."""
    while True:
        p = data.find(b"\x06", p, stop)
        if p < 0:
            return None
        try:
            _chunk_at(data, p, limit)
            return p
        except _Bad:
            p += 1


# --------------------------------------------------------------------------- footer and summary


def _footer(data: bytes) -> Footer | None:
    """The footer, if the file ends with one and the closing magic."""
    size = len(data)
    if size < 2 * len(MAGIC) + _FOOTER_SIZE or not data.endswith(MAGIC):
        return None
    pos = size - len(MAGIC) - _FOOTER_SIZE
    opcode, length = _RECORD.unpack_from(data, pos)
    if opcode != Opcode.FOOTER or length != _FOOTER_SIZE - _RECORD.size:
        return None
    footer: Footer = Footer.read(_stream(data[pos + _RECORD.size : pos + _FOOTER_SIZE]))
    return footer


def _read_summary(data: bytes, pos: int, limit: int, out: Scan) -> None:
    """Schemas, channels and statistics of the summary section; stops at the first unreadable record."""
    while pos < limit:
        try:
            opcode, body, end = _record(data, pos, limit)
            if opcode == Opcode.SCHEMA:
                schema = Schema.read(_stream(body))
                out.schemas.setdefault(schema.id, schema)
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(_stream(body))
                out.channels.setdefault(channel.id, channel)
            elif opcode == Opcode.STATISTICS:
                out.statistics = Statistics.read(_stream(body))
        except Exception:  # noqa: BLE001 - a damaged summary: keep what was read
            return
        pos = end
