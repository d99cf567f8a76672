"""``mcap.writer.Writer`` with a cheaper ``add_message``: the same bytes, a third of the Python calls.

mcap's own ``add_message`` builds a ``Message`` dataclass and writes it field by field (six
``struct.pack`` calls and a seek back for the record's length), which ``bench/bench_log.py``
measured at 5-8 us per message on the 2-vCPU development VM: with two or three messages per control
cycle, most of the log's CPU. `LeanWriter.add_message` packs the record's head in one
``struct.pack`` and updates the same statistics and chunk index as the original, so the file is byte
for byte the one mcap writes (``tests/test_log_encoding.py`` compares them, chunk boundaries and
summary included). `LeanWriter.add_messages` adds many messages (a block of lockstep cycles and their
Foxglove mirror, ``FlightLogWriter.write_cycles``) with one write per chunk, the same bytes again.

It reaches into the writer's private state (``Writer.__chunk_builder``, ``__statistics``,
``__chunk_size``; mcap 1.2-1.6 have the same layout). When an installed mcap lacks any of it,
`LeanWriter` says so in `LeanWriter.lean` (False) and every message goes through mcap's own
``add_message``.
"""

from __future__ import annotations

import itertools
import struct
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

_OPCODE_MESSAGE = 0x05
_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_FIXED = 2 + 4 + 8 + 8  # the record's bytes before its data


def _widen(span: Any, first: bool, log_time: int) -> None:
    """``span.message_start_time`` / ``message_end_time`` (the file's statistics or a chunk's) to take ``log_time``."""
    if first or log_time < span.message_start_time:
        span.message_start_time = log_time
    if log_time > span.message_end_time:
        span.message_end_time = log_time


class _LeanIndex(MessageIndex):
    """``mcap.records.MessageIndex`` whose ``write`` packs the (time, offset) pairs in one call (same bytes)."""

    def write(self, stream: RecordBuilder) -> None:
        n = len(self.records)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(struct.pack(f"<HI{2 * n}Q", self.channel_id, 16 * n, *itertools.chain.from_iterable(self.records)))
        stream.finish_record()


class LeanWriter(Writer):
    """``mcap.writer.Writer`` whose ``add_message`` writes the record in one piece (module docstring).

    Parameters
    ----------
    *args, **kwargs
        As ``mcap.writer.Writer``.

    Attributes
    ----------
    lean : bool
        The cheaper path is in use (False: the installed mcap's internals differ; mcap's own
        ``add_message`` runs).

    Notes
    -----
    The chunk's message indexes (written when a chunk closes) are packed in one call each too.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        builder = getattr(self, "_Writer__chunk_builder", None)
        self._stats = getattr(self, "_Writer__statistics", None)
        self._chunk_size = getattr(self, "_Writer__chunk_size", None)
        self.lean = (
            builder is not None
            and self._stats is not None
            and isinstance(self._chunk_size, int)
            and all(hasattr(self._stats, a) for a in ("message_count", "message_start_time", "message_end_time"))
            and hasattr(self._stats, "channel_message_counts")
            and all(hasattr(builder, a) for a in ("message_indices", "num_messages", "record_writer"))
            and hasattr(getattr(builder, "record_writer", None), "_buffer")
            and callable(getattr(self, "_Writer__finalize_chunk", None))
        )

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """As ``mcap.writer.Writer.add_message`` (same arguments, same bytes in the file)."""
        if not self.lean:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._stats
        assert stats is not None
        _widen(stats, stats.message_count == 0, log_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        builder = self._Writer__chunk_builder  # type: ignore[attr-defined]
        _widen(builder, builder.num_messages == 0, log_time)
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = _LeanIndex(channel_id=channel_id, records=[])
        buf = builder.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        builder.num_messages += 1
        buf.write(_HEAD.pack(_OPCODE_MESSAGE, _FIXED + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._chunk_size:
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]

    def add_messages(self, messages: list[tuple[int, int, bytes, int]]) -> None:
        """`add_message` of each ``(channel_id, log_time, data, sequence)`` in order (publish time = log time): the
        same bytes, chunks closed after the same messages, one write per chunk instead of two per message.

        Parameters
        ----------
        messages : list of (int, int, bytes, int)
            Channel id, log time [ns], data, sequence number, as `add_message`'s.
        """
        if not self.lean:
            for channel_id, stamp, data, sequence in messages:
                super().add_message(channel_id, stamp, data, stamp, sequence)
            return
        n = len(messages)
        if n == 0:
            return
        stats = self._stats
        assert stats is not None
        stamps = [message[1] for message in messages]
        _widen(stats, stats.message_count == 0, min(stamps))
        _widen(stats, False, max(stamps))
        stats.message_count += n
        counts, pack, limit = stats.channel_message_counts, _HEAD.pack, self._chunk_size
        assert limit is not None
        i = 0
        while i < n:
            builder = self._Writer__chunk_builder  # type: ignore[attr-defined]
            buf = builder.record_writer._buffer  # a new one after each chunk
            indices, parts = builder.message_indices, []
            at, start = buf.tell(), i
            while i < n:  # up to the message after which add_message would close the chunk
                channel_id, stamp, data, sequence = messages[i]
                index = indices.get(channel_id)
                if index is None:
                    index = indices[channel_id] = _LeanIndex(channel_id=channel_id, records=[])
                index.records.append((stamp, at))
                counts[channel_id] += 1
                parts.append(pack(_OPCODE_MESSAGE, _FIXED + len(data), channel_id, sequence, stamp, stamp))
                parts.append(data)
                at += _HEAD.size + len(data)
                i += 1
                if at > limit:
                    break
            _widen(builder, builder.num_messages == 0, min(stamps[start:i]))
            _widen(builder, False, max(stamps[start:i]))
            builder.num_messages += i - start
            buf.write(b"".join(parts))
            if at > limit:
                self._Writer__finalize_chunk()  # type: ignore[attr-defined]


__all__ = ["LeanWriter"]
