"""A control cycle as one binary (protobuf) message on ``/companion/cycle``, its diagnostics inside.

The JSON cycle message and the separate ``/companion/diag`` message cost two serialisations and two
MCAP records per cycle (``bench/bench_log.py``: ~40 % of the log's CPU). This encoding writes the
whole `CycleRecord` in one message whose numbers are raw little-endian float64 (8 B each; NaN and
+-inf kept), with named fields, so Foxglove plots the same paths as from the JSON cycle
(``/companion/cycle.xi_tilde[0]``, ``/companion/cycle.diag[:]{name=="gad"}.values[12]``) and
``mcap cat --json`` prints it from the schema in the file alone.

The schema (``FILE_DESCRIPTOR_SET``: a serialised ``google.protobuf.FileDescriptorSet``)::

    syntax = "proto3";
    package companion;
    message Array {                 // as in companion/diagnostics.proto (companion.record.diag)
      string name = 1;
      repeated uint32 shape = 2;
      repeated double values = 3;   // row-major
    }
    message Cycle {                 // companion.record.CycleRecord; ENU, SI units, radians
      sfixed64 cycle = 1;
      double t = 2;                 // [s] since the start of the run, control clock
      string state = 3;
      string phase = 4;
      repeated double xi_d = 5;     // (3,) [m]
      repeated double xi_d_dot = 6; // (3,) [m/s]
      repeated double xi = 7;       // (3,) [m]
      repeated double xi_tilde = 8; // (3,) [m]
      repeated double q = 9;        // (7,) [m, rad]
      repeated double mu = 10;      // (7,) [m/s, rad/s]
      repeated double mu_c = 11;    // (7,)
      repeated double mu_ref = 12;  // (7,)
      repeated Array diag = 13;     // the controller diagnostics (every log.diag_every-th cycle)
      repeated double xi_true = 14; // (3,) or empty: None (the airframe)
      repeated double xi_tilt = 15; // (3,) or empty: None
      double lateness_s = 16;
      double compute_s = 17;
      double io_s = 18;
      double telemetry_age_s = 19;
    }

Wire layout written (any valid encoding of the message is read back, `decode_cycle`): the fields in
the order 1, 2, 16-19, 5-12, [14], [15], 3, 4, 13..., each scalar written even when 0. With the
usual shapes everything up to ``xi_tilt`` lies at fixed offsets (`FIXED_SIZE` bytes, plus 26 per
optional vector), so `cycle_columns` reads a whole log's numbers with one ``numpy.frombuffer`` and
checks every message's field headers in the same pass; a message of another layout is decoded on its
own. The channel's message encoding (``"protobuf"``, ``"json"`` before) says which a log holds; where the
channel record is lost (a damaged first chunk), `is_binary` tells them apart by the first byte.
"""

from __future__ import annotations

import operator
import struct
from typing import Any

import numpy as np

from .diag import (
    _F8,
    _OPTIONAL,
    _REPEATED,
    _TYPE_DOUBLE,
    _TYPE_MESSAGE,
    _TYPE_SFIXED64,
    _TYPE_STRING,
    _WIRE_I64,
    _WIRE_LEN,
    ARRAY_DESCRIPTOR,
    _array_prefix,
    _decode_array,
    _field_descriptor,
    _len_field,
    _message_descriptor,
    _read_varint,
    _skip,
)

SCHEMA_NAME = "companion.Cycle"
SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"

VECTORS: tuple[tuple[str, int, int], ...] = (
    ("xi_d", 5, 3),
    ("xi_d_dot", 6, 3),
    ("xi", 7, 3),
    ("xi_tilde", 8, 3),
    ("q", 9, 7),
    ("mu", 10, 7),
    ("mu_c", 11, 7),
    ("mu_ref", 12, 7),
)
"""The always-present vectors: (name, field number, usual length), in wire order."""
OPTIONAL: tuple[tuple[str, int, int], ...] = (("xi_true", 14, 3), ("xi_tilt", 15, 3))
SCALARS: tuple[tuple[str, int], ...] = (("lateness_s", 16), ("compute_s", 17), ("io_s", 18), ("telemetry_age_s", 19))
_DIAG = 13

# --------------------------------------------------------------------------- the schema


def _file_descriptor_set() -> bytes:
    fields = [
        _field_descriptor("cycle", 1, _OPTIONAL, _TYPE_SFIXED64),
        _field_descriptor("t", 2, _OPTIONAL, _TYPE_DOUBLE),
        _field_descriptor("state", 3, _OPTIONAL, _TYPE_STRING),
        _field_descriptor("phase", 4, _OPTIONAL, _TYPE_STRING),
        *(_field_descriptor(name, number, _REPEATED, _TYPE_DOUBLE) for name, number, _n in VECTORS),
        _field_descriptor("diag", _DIAG, _REPEATED, _TYPE_MESSAGE, ".companion.Array"),
        *(_field_descriptor(name, number, _REPEATED, _TYPE_DOUBLE) for name, number, _n in OPTIONAL),
        *(_field_descriptor(name, number, _OPTIONAL, _TYPE_DOUBLE) for name, number in SCALARS),
    ]
    file = (
        _len_field(1, b"companion/cycle.proto")
        + _len_field(2, b"companion")
        + _len_field(4, ARRAY_DESCRIPTOR)
        + _len_field(4, _message_descriptor("Cycle", fields))
        + _len_field(12, b"proto3")
    )
    return _len_field(1, file)


FILE_DESCRIPTOR_SET: bytes = _file_descriptor_set()
"""The schema record's data: a serialised ``FileDescriptorSet`` of ``companion/cycle.proto``."""

# --------------------------------------------------------------------------- encoding


def _key(number: int, wire: int) -> int:
    """A field key (< 2**14) as the little-endian uint16 of its two-byte varint, or its one byte."""
    k = number << 3 | wire
    return k if k < 0x80 else (k & 0x7F | 0x80) | (k >> 7) << 8


_HEAD = struct.Struct("<BqBd" + "Hd" * len(SCALARS))  # cycle, t, the four timing scalars (two-byte keys)
_HEAD_KEYS = (_key(1, _WIRE_I64), _key(2, _WIRE_I64), *(_key(n, _WIRE_I64) for _name, n in SCALARS))
_VEC_HEAD = {(number, n): bytes([number << 3 | _WIRE_LEN, 8 * n]) for _name, number, n in VECTORS + OPTIONAL}
_USUAL = tuple(_VEC_HEAD[(number, n)] for _name, number, n in VECTORS)
_TRUE_HEAD, _TILT_HEAD = (_VEC_HEAD[(number, n)] for _name, number, n in OPTIONAL)
FIXED_SIZE = _HEAD.size + sum(2 + 8 * n for _name, _number, n in VECTORS)
"""Bytes of a message before its optional vectors, with the usual shapes (the fixed part)."""


def _vector_head(number: int, n: int) -> bytes:
    head = _VEC_HEAD.get((number, n))
    if head is None:
        length = 8 * n
        varint = bytearray()
        while length > 0x7F:
            varint.append(length & 0x7F | 0x80)
            length >>= 7
        varint.append(length)
        head = bytes([number << 3 | _WIRE_LEN]) + bytes(varint)
    return head


_F8N = np.dtype(np.float64)  # the native float64 (a singleton: compared with ``is``, ~20x cheaper than ``==``)
_VECTOR_HEADS: tuple[dict[tuple[int, ...], bytes], ...] = tuple(
    {(n,): _VEC_HEAD[(number, n)]} for _name, number, n in VECTORS
)
"""Per always-present vector: shape -> its field header (the usual shape; others are added when met)."""
_OPTIONAL_HEADS: tuple[dict[tuple[int, ...], bytes], ...] = tuple(
    {(n,): _VEC_HEAD[(number, n)]} for _name, number, n in OPTIONAL
)


def _f8(a: Any) -> np.ndarray:
    return a if type(a) is np.ndarray and a.dtype is _F8N else np.asarray(a, dtype=_F8N)


def _head(heads: dict[tuple[int, ...], bytes], number: int, shape: tuple[int, ...]) -> bytes:
    """The field header of a vector of ``shape`` (any shape: written flat, C order)."""
    head = heads.get(shape)
    if head is None:
        head = _vector_head(number, int(np.prod(shape)))
        if len(heads) < 16:
            heads[shape] = head
    return head


_labels: dict[tuple[str, str], bytes] = {}
_diag_prefixes: dict[tuple[str, tuple[int, ...]], bytes] = {}


def _label(state: str, phase: str) -> bytes:
    """Fields 3 and 4 (state, phase) as bytes; cached (a handful of pairs in a run)."""
    out = _labels.get((state, phase))
    if out is None:
        out = _len_field(3, state.encode()) + _len_field(4, phase.encode())
        if len(_labels) < 256:
            _labels[(state, phase)] = out
    return out


def _diag_prefix(name: str, shape: tuple[int, ...]) -> bytes:
    prefix = _array_prefix(name, shape, _DIAG)
    if len(_diag_prefixes) < 1024:
        _diag_prefixes[(name, shape)] = prefix
    return prefix


def _as_float(x: Any) -> float:
    return float("nan") if x is None else float(x)


def encode_cycle(record: Any, diag: bool = True) -> bytes:
    """One ``companion.Cycle`` message of a `CycleRecord` (~2.1 kB with the LSMC's diagnostics, ~10 us).

    ``diag=False``: without the diagnostics (the cycles between two ``diag_every``-th).
    """
    r = record
    try:
        head = _HEAD.pack(
            0x09,
            r.cycle,
            0x11,
            r.t,
            0x0181,
            r.lateness_s,
            0x0189,
            r.compute_s,
            0x0191,
            r.io_s,
            0x0199,
            r.telemetry_age_s,
        )
    except (struct.error, TypeError):  # a None (JSON's null) or a numpy scalar struct refuses: as NaN, as JSON reads it
        scalars = [_as_float(x) for x in (r.t, r.lateness_s, r.compute_s, r.io_s, r.telemetry_age_s)]
        head = _HEAD.pack(
            0x09,
            int(r.cycle),
            0x11,
            scalars[0],
            *(x for k, v in zip(_HEAD_KEYS[2:], scalars[1:], strict=True) for x in (k, v)),
        )
    parts = [head]
    append = parts.append
    vectors = (r.xi_d, r.xi_d_dot, r.xi, r.xi_tilde, r.q, r.mu, r.mu_c, r.mu_ref)
    for heads, spec, value in zip(_VECTOR_HEADS, VECTORS, vectors, strict=True):
        a = value if type(value) is np.ndarray and value.dtype is _F8N else np.asarray(value, dtype=_F8N)
        vector_head = heads.get(a.shape)
        append(vector_head if vector_head is not None else _head(heads, spec[1], a.shape))
        append(a.tobytes())
    for heads, spec, value in zip(_OPTIONAL_HEADS, OPTIONAL, (r.xi_true, r.xi_tilt), strict=True):
        if value is not None:
            a = _f8(value)
            append(_head(heads, spec[1], a.shape))
            append(a.tobytes())
    label = _labels.get((r.state, r.phase))
    append(label if label is not None else _label(r.state, r.phase))
    if diag and r.diag:
        prefixes = _diag_prefixes
        for name, value in r.diag.items():
            a = value if type(value) is np.ndarray and value.dtype is _F8N else np.asarray(value, dtype=_F8N)
            prefix = prefixes.get((name, a.shape))
            append(prefix if prefix is not None else _diag_prefix(name, a.shape))
            append(a.tobytes())
    return b"".join(parts)


def _rows(a: Any, m: int, dtype: str = "<f8") -> np.ndarray:
    """``a`` (m, ...) as contiguous little-endian rows of bytes, shape (m, bytes per row)."""
    return np.ascontiguousarray(a, dtype=dtype).reshape(m, -1).view(np.uint8)


def _usual(block: Any, m: int) -> bool:
    """The block's vectors have the usual shapes (the fixed layout of `_LAYOUTS`) and its scalars one per row."""
    for name, _number, n in VECTORS:
        if np.shape(getattr(block, name)) != (m, n):
            return False
    for name, _number, n in OPTIONAL:
        value = getattr(block, name)
        if value is not None and np.shape(value) != (m, n):
            return False
    if np.shape(block.cycle) != (m,) or np.shape(block.t) != (m,):
        return False
    return all(np.ndim(getattr(block, name)) == 0 or np.shape(getattr(block, name)) == (m,) for name, _n in SCALARS)


def encode_cycles(block: Any, diag: Any = True) -> list[bytes]:
    """`encode_cycle` of every row of a ``CycleBlock`` (``companion.record.CycleBlock``), byte for byte, in bulk.

    Every message of the block has the fixed layout (`FIXED_SIZE` and the optional vectors, `_LAYOUTS`), then
    its state and phase, then the same diagnostic entries: numpy builds all of them as one byte matrix per
    (state, phase, with diagnostics) group, without Python per field or per cycle. A block of other shapes is
    encoded a row at a time (`encode_cycle` of ``block.record(i)``).

    Parameters
    ----------
    block : CycleBlock
        ``m`` cycles.
    diag : bool or ndarray of bool, shape (m,)
        Which rows get their diagnostics (``encode_cycle``'s ``diag``).

    Returns
    -------
    list of bytes
        ``m`` ``companion.Cycle`` messages, in row order.
    """
    m = len(block)
    with_diag = np.broadcast_to(np.asarray(diag, dtype=bool), (m,))
    if m == 0:
        return []
    if not _usual(block, m):
        return [encode_cycle(block.record(i), bool(with_diag[i])) for i in range(m)]
    optional = tuple(getattr(block, name) for name, _number, _n in OPTIONAL)
    dtype, headers, size = _LAYOUTS[(optional[0] is not None, optional[1] is not None)]
    fields = dtype.fields
    assert fields is not None
    fixed = np.empty((m, size), np.uint8)
    for offset, byte in headers:
        fixed[:, offset] = byte
    for name in dtype.names or ():
        value = getattr(block, name)
        if name in _SCALAR_NUMBERS.values() and np.ndim(value) == 0:
            value = np.full(m, _as_float(value))
        rows = _rows(value, m, "<i8" if name == "cycle" else "<f8")
        at = fields[name][1]
        fixed[:, at : at + rows.shape[1]] = rows
    entries = []  # the diagnostic entries: (prefix, values as bytes (m, 8 k))
    for name, value in block.diag.items():
        a = np.asarray(value, dtype=_F8N)
        shape = a.shape[1:]
        prefix = _diag_prefixes.get((name, shape))
        entries.append((prefix if prefix is not None else _diag_prefix(name, shape), _rows(a, m)))
    diag_size = sum(len(prefix) + values.shape[1] for prefix, values in entries)
    # rows grouped by their (state, phase, with diagnostics): one byte matrix per group
    state, phase = (v if isinstance(v, str) or len(set(v)) > 1 else str(v[0]) for v in (block.state, block.phase))
    if isinstance(state, str) and isinstance(phase, str):
        labels = [_label(state, phase)] * m
    else:
        labels = [_label(block.label("state", i), block.label("phase", i)) for i in range(m)]
    groups: dict[tuple[bytes, bool], list[int]] = {}
    for i, (label, has) in enumerate(zip(labels, (with_diag & bool(entries)).tolist(), strict=True)):
        groups.setdefault((label, has), []).append(i)
    out: list[bytes] = [b""] * m
    for (label, has), members in groups.items():
        everyone = len(members) == m
        pick: Any = slice(None) if everyone else np.array(members)
        width = size + len(label) + (diag_size if has else 0)
        buf = np.empty((len(members), width), np.uint8)
        buf[:, :size] = fixed[pick]
        buf[:, size : size + len(label)] = np.frombuffer(label, np.uint8)
        at = size + len(label)
        if has:
            for prefix, values in entries:
                buf[:, at : at + len(prefix)] = np.frombuffer(prefix, np.uint8)
                at += len(prefix)
                buf[:, at : at + values.shape[1]] = values[pick]
                at += values.shape[1]
        data = buf.tobytes()
        messages = [data[j : j + width] for j in range(0, len(data), width)]
        if everyone:
            return messages
        for i, message in zip(members, messages, strict=True):
            out[i] = message
    return out


# --------------------------------------------------------------------------- decoding


def is_binary(data: bytes) -> bool:
    """True for a ``companion.Cycle`` message as `encode_cycle` writes it (its first byte is field 1's key,
    ``0x09``, which no JSON text that orjson writes starts with), False for a JSON cycle. For a channel
    whose record is lost; a channel's ``message_encoding`` says it otherwise."""
    return data[:1] == b"\x09"


_NUMBERS = {number: name for name, number, _n in VECTORS + OPTIONAL}
_SCALAR_NUMBERS = {number: name for name, number in SCALARS}


_FIXED = struct.Struct("<BqBd" + "Hd" * len(SCALARS) + "".join(f"H{n}d" for _name, _number, n in VECTORS))
_FIXED_KEYS = [0, 2, 4, 6, 8, 10]  # indexes of the field keys in _FIXED's values (cycle, t, the scalars, ...)
_FIXED_WANT = [0x09, 0x11, *(_key(n, _WIRE_I64) for _name, n in SCALARS)]
_SLICES: list[tuple[str, int, int]] = []  # (vector, first, end) in _FIXED's values
_at = 12
for _name, _number, _n in VECTORS:
    _FIXED_KEYS.append(_at)
    _FIXED_WANT.append(_VEC_HEAD[(_number, _n)][0] | _VEC_HEAD[(_number, _n)][1] << 8)
    _SLICES.append((_name, _at + 1, _at + 1 + _n))
    _at += 1 + _n
_fixed_keys = operator.itemgetter(*_FIXED_KEYS)
_FIXED_WANT_T = tuple(_FIXED_WANT)
_V3 = struct.Struct("<3d")
_known_diag: dict[bytes, tuple[str, tuple[int, ...], int]] = {}
"""A diag entry's prefix (as `encode_cycle` writes it) -> (name, shape, number of values); learnt from messages
decoded the slow way."""


def _decode_fast(data: bytes) -> dict[str, Any] | None:
    """`decode_cycle` of a message in the layout `encode_cycle` writes (the usual shapes, known diagnostics);
    None for any other (then decoded field by field)."""
    end = len(data)
    if end < FIXED_SIZE + 4:
        return None
    v = _FIXED.unpack_from(data)
    if _fixed_keys(v) != _FIXED_WANT_T:
        return None
    out: dict[str, Any] = {"cycle": v[1], "t": v[3], "state": "", "phase": ""}
    for name, a, b in _SLICES:
        out[name] = list(v[a:b])
    i = FIXED_SIZE
    optional: list[list[float] | None] = []
    for head in (_TRUE_HEAD, _TILT_HEAD):
        if data.startswith(head, i) and i + 26 <= end:
            optional.append(list(_V3.unpack_from(data, i + 2)))
            i += 26
        else:
            optional.append(None)
    # state and phase: one-byte lengths (< 128), then only diagnostics
    if data[i] != 0x1A or data[i + 1] > 0x7F or i + 2 + data[i + 1] >= end - 1 or data[i + 2 + data[i + 1]] != 0x22:
        return None
    j = i + 2 + data[i + 1]
    stop = j + 2 + data[j + 1]
    if data[j + 1] > 0x7F or stop > end:
        return None
    out["state"], out["phase"] = data[i + 2 : j].decode(), data[j + 2 : stop].decode()
    i = stop
    diag: dict[str, Any] = {}
    while i < end:
        if data[i] != 0x6A:
            return None
        for prefix, (name, shape, n) in _known_diag.items():
            if data.startswith(prefix, i):
                i += len(prefix)
                if i + 8 * n > end:
                    raise ValueError("a diagnostic runs past the end of the message")
                diag[name] = np.frombuffer(data, _F8, n, i).reshape(shape).tolist()
                i += 8 * n
                break
        else:
            return None
    if diag:
        out["diag"] = diag
    out["xi_true"], out["xi_tilt"] = optional
    for (name, _number), k in zip(SCALARS, (5, 7, 9, 11), strict=True):
        out[name] = v[k]
    return out


def decode_cycle(data: bytes) -> dict[str, Any]:
    """The cycle as the JSON cycle's dict: numbers, lists of floats, ``"diag"`` (a dict of nested
    lists) only when the message has diagnostics, None for an absent ``xi_true`` / ``xi_tilt``.

    Any valid encoding of the message is read (fields in any order, unknown fields skipped); the layout
    `encode_cycle` writes takes a short cut (`_decode_fast`, ~10x cheaper).

    Raises
    ------
    ValueError
        If the bytes are not such a message (truncated, a length that runs past the end, ...).
    """
    fast = _decode_fast(data)
    if fast is not None:
        return fast
    out: dict[str, Any] = {"cycle": 0, "t": 0.0, "state": "", "phase": ""}
    vectors: dict[str, list[float]] = {}
    scalars: dict[str, float] = {}
    diag: dict[str, Any] = {}
    i, end = 0, len(data)
    try:
        while i < end:
            key, i = _read_varint(data, i)
            number, wire = key >> 3, key & 7
            if wire == _WIRE_I64 and number == 1:
                (out["cycle"],) = struct.unpack_from("<q", data, i)
                i += 8
            elif wire == _WIRE_I64 and (number == 2 or number in _SCALAR_NUMBERS):
                (value,) = struct.unpack_from("<d", data, i)
                i += 8
                if number == 2:
                    out["t"] = value
                else:
                    scalars[_SCALAR_NUMBERS[number]] = value
            elif wire == _WIRE_LEN:
                n, i = _read_varint(data, i)
                if i + n > end:
                    raise ValueError("a field runs past the end of the message")
                if number in (3, 4):
                    out["state" if number == 3 else "phase"] = data[i : i + n].decode()
                elif number in _NUMBERS:
                    if n % 8:
                        raise ValueError(f"{_NUMBERS[number]}: {n} bytes of doubles")
                    vectors[_NUMBERS[number]] = np.frombuffer(data, _F8, n // 8, i).tolist()
                elif number == _DIAG:
                    name, value, at = _decode_array(data, i, i + n)
                    diag[name] = value.tolist()
                    entry = _array_prefix(name, value.shape, _DIAG)
                    if at >= 0 and len(_known_diag) < 64 and data[at - len(entry) : at] == entry:
                        _known_diag[entry] = (name, value.shape, value.size)  # the next ones take the short cut
                i += n
            else:
                i = _skip(data, i, wire)
    except (IndexError, struct.error):
        raise ValueError("truncated protobuf message") from None
    if i != end:
        raise ValueError("a field runs past the end of the message")
    for name, _number, _n in VECTORS:
        out[name] = vectors.get(name, [])
    if diag:
        out["diag"] = diag
    for name, _number, _n in OPTIONAL:
        out[name] = vectors.get(name)
    for name, _number in SCALARS:
        out[name] = scalars.get(name, 0.0)
    return out


def _layout(optional: tuple[bool, bool]) -> tuple[np.dtype, list[tuple[int, int]], int]:
    """The structured dtype of the fixed part (and the present optional vectors), the (offset, byte)
    pairs of its field headers, and its size."""
    names, offsets = ["cycle", "t"], [1, 10]
    formats: list[Any] = ["<i8", "<f8"]
    headers = [(0, 0x09), (9, 0x11)]
    at = 18
    for name, number in SCALARS:
        key = _key(number, _WIRE_I64)
        headers += [(at, key & 0xFF), (at + 1, key >> 8)]
        names.append(name)
        formats.append("<f8")
        offsets.append(at + 2)
        at += 10
    vectors = VECTORS + tuple(v for v, present in zip(OPTIONAL, optional, strict=True) if present)
    for name, number, n in vectors:
        head = _VEC_HEAD[(number, n)]
        headers += [(at, head[0]), (at + 1, head[1])]
        names.append(name)
        formats.append((_F8, (n,)))
        offsets.append(at + 2)
        at += 2 + 8 * n
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": at})
    return dtype, headers, at


_LAYOUTS = {opt: _layout(opt) for opt in ((False, False), (True, False), (False, True), (True, True))}


def cycle_columns(messages: list[bytes], fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The ``fields`` of binary cycles as columns (the layout of ``companion.replay.loader``).

    ``"t"``, the timing scalars (N,) float, ``"cycle"`` (N,) int64, vectors (N, k), ``"state"`` /
    ``"phase"`` (N,) str, an absent ``xi_true`` / ``xi_tilt`` NaN (left out when absent everywhere).
    Messages of the layout `encode_cycle` writes are read in bulk, every header byte checked; any other
    is decoded with `decode_cycle` (a ValueError from it propagates). ``diag`` is not read.
    """
    n = len(messages)
    out: dict[str, np.ndarray] = {}
    if n == 0:
        return out
    # which optional vectors each message has: the two bytes after the fixed part
    big = FIXED_SIZE + 2 * 26
    heads = b"".join([m[:big].ljust(big, b"\0") for m in messages])
    raw = np.frombuffer(heads, np.uint8).reshape(n, big)
    k0 = raw[:, FIXED_SIZE].astype(np.int64) << 8 | raw[:, FIXED_SIZE + 1]
    k1 = raw[:, FIXED_SIZE + 26].astype(np.int64) << 8 | raw[:, FIXED_SIZE + 27]
    true_key, tilt_key = (h[0] << 8 | h[1] for h in (_TRUE_HEAD, _TILT_HEAD))
    has_true = k0 == true_key
    has_tilt = np.where(has_true, k1 == tilt_key, k0 == tilt_key)
    lengths = np.fromiter(map(len, messages), np.int64, n)
    vector_fields = [f for f in fields if f not in ("state", "phase")]
    columns: dict[str, np.ndarray] = {}
    for name in vector_fields:
        width = next((w for v, _num, w in VECTORS + OPTIONAL if v == name), None)
        if name in ("cycle",):
            columns[name] = np.zeros(n, np.int64)
        elif width is not None:
            columns[name] = np.full((n, width), np.nan)
        elif name == "t" or name in _SCALAR_NUMBERS.values():
            columns[name] = np.full(n, np.nan)
    good = np.zeros(n, bool)
    label_at = np.zeros(n, np.int64)
    for optional, (dtype, headers, size) in _LAYOUTS.items():
        rows = np.flatnonzero((has_true == optional[0]) & (has_tilt == optional[1]) & (lengths >= size + 4))
        if not len(rows):
            continue
        block = raw[rows, :size]
        ok = np.ones(len(rows), bool)
        for offset, byte in headers:
            ok &= block[:, offset] == byte
        rows, block = rows[ok], np.ascontiguousarray(block[ok])
        view = block.view(dtype).reshape(len(rows))
        for name, column in columns.items():
            if name in (dtype.names or ()):
                column[rows] = view[name]
        good[rows] = True
        label_at[rows] = size
    strings = [f for f in ("state", "phase") if f in fields]
    labels: dict[str, list[str]] = {f: [""] * n for f in strings}
    decoded: dict[bytes, str] = {}  # state/phase bytes -> text
    for row in range(n):
        m = messages[row]
        if good[row]:
            i = int(label_at[row])
            if m[i] == 0x1A and m[i + 1] < 0x80 and i + 3 + m[i + 1] < len(m) and m[i + 2 + m[i + 1]] == 0x22:
                j = i + 2 + m[i + 1]
                stop = j + 2 + m[j + 1]
                if m[j + 1] < 0x80 and stop <= len(m) and (stop == len(m) or m[stop] == 0x6A):  # then only diag entries
                    if strings:
                        for f, a, b in (("state", i + 2, j), ("phase", j + 2, stop)):
                            if f in labels:
                                piece = m[a:b]
                                text = decoded.get(piece)
                                if text is None:
                                    text = decoded[piece] = piece.decode()
                                labels[f][row] = text
                    continue
        d = decode_cycle(m)  # another layout: the slow, sure way
        for name, column in columns.items():
            value = d.get(name)
            if value is None or (isinstance(value, list) and column.ndim == 2 and len(value) != column.shape[1]):
                if value is not None:
                    raise ValueError(f"{name}: rows of different widths")
                continue
            column[row] = value
        for f in strings:
            labels[f][row] = d[f]
    for name in fields:
        if name in labels:
            out[name] = np.array(labels[name])
        elif name in columns:
            column = columns[name]
            if name in ("xi_true", "xi_tilt") and bool(np.all(np.isnan(column))):
                continue  # absent everywhere, as the JSON columns leave it out
            out[name] = column
    return out


__all__ = [
    "FILE_DESCRIPTOR_SET",
    "FIXED_SIZE",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "SCHEMA_NAME",
    "cycle_columns",
    "decode_cycle",
    "encode_cycle",
    "encode_cycles",
    "is_binary",
]
