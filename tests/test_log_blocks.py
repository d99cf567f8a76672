"""Blocks of cycles logged in one call (issue 14): ``cycle_pb.encode_cycles``, ``LeanWriter.add_messages`` and
``FlightLogWriter.write_cycles`` against the cycle-at-a-time path they stand for, byte for byte."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from companion.record import PHASES, STATES, CycleBlock, CycleRecord, FlightLogWriter, read_log
from companion.record.cycle_pb import FIXED_SIZE, decode_cycle, encode_cycle, encode_cycles
from companion.record.mcap_fast import LeanWriter

LSMC_DIAG = (("s", (7,)), ("s_dot", (7,)), ("u_c", (7,)), ("u_d", (7,)), ("gad", (7, 25)))


def make_block(
    rng: np.random.Generator,
    m: int,
    k0: int = 0,
    diag=LSMC_DIAG,
    xi_true: bool = True,
    xi_tilt: bool = False,
    labels: str = "one",
    scalars: str = "rows",
) -> CycleBlock:
    """``m`` cycles from ``k0`` with random numbers, NaN and +-inf among them; rows of other arrays' slices (as the
    lockstep hands them over: views with strides)."""
    wide = rng.normal(size=(m, 60))  # the vectors as column slices of one buffer, as FusedCycle's rows
    wide[rng.random(wide.shape) < 0.01] = np.nan
    wide[3 % max(m, 1) : 4, 5] = np.inf
    values = {name: rng.normal(size=(m, *shape)) for name, shape in diag}
    if "gad" in values and m:
        values["gad"][0, 2, 3] = -np.inf
    state: object
    phase: object
    if labels == "one":
        state, phase = "tracking", "track"
    elif labels == "same per row":
        state, phase = ["tracking"] * m, np.full(m, "track", dtype=object)
    else:
        state = [STATES[(k0 + i) // 7 % len(STATES)] for i in range(m)]
        phase = np.array([PHASES[(k0 + i) // 5 % len(PHASES)] for i in range(m)], dtype=object)
    t = (k0 + np.arange(m)) * 0.01
    timing = {
        name: (float(rng.random()) if scalars == "one" else rng.random(m) * 1e-3)
        for name in ("lateness_s", "compute_s", "io_s", "telemetry_age_s")
    }
    return CycleBlock(
        cycle=k0 + np.arange(m),
        t=t,
        state=state,
        phase=phase,
        xi_d=wide[:, 0:3],
        xi_d_dot=wide[:, 3:6],
        xi=wide[:, 6:9],
        xi_tilde=wide[:, 9:12],
        q=wide[:, 12:19],
        mu=wide[:, 19:26],
        mu_c=wide[:, 26:33],
        mu_ref=wide[:, 33:40],
        diag=values,
        xi_true=wide[:, 40:43] if xi_true else None,
        xi_tilt=wide[:, 43:46] if xi_tilt else None,
        **timing,
    )


CASES = {
    "lsmc": {},
    "kinematic (no diagnostics)": {"diag": ()},
    "smc, xi_tilt, no xi_true": {
        "diag": (("s", (7,)), ("s_dot", (7,)), ("mu_tilde", (7,))),
        "xi_true": False,
        "xi_tilt": True,
    },
    "both optional vectors, labels per row": {"xi_tilt": True, "labels": "varied"},
    "one label given per row": {"labels": "same per row"},
    "timing scalars for the block": {"scalars": "one", "diag": (("mu_tilde", (7,)), ("sigma", (7,)))},
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
@pytest.mark.parametrize("diag_rows", ["all", "every 3rd", "none"])
def test_encode_cycles_writes_encode_cycles_bytes_for_every_row(case, diag_rows):
    block = make_block(np.random.default_rng(len(case)), 40, k0=7, **CASES[case])
    mask = {"all": True, "every 3rd": block.cycle % 3 == 0, "none": False}[diag_rows]
    got = encode_cycles(block, mask)
    rows = np.broadcast_to(np.asarray(mask), (40,))
    expected = [encode_cycle(block.record(i), bool(rows[i])) for i in range(40)]
    assert len(got) == 40 and all(type(m) is bytes for m in got)
    assert got == expected
    # and they decode to the rows
    for i in (0, 13, 39):
        d = decode_cycle(got[i])
        assert d["cycle"] == 7 + i and ("diag" in d) == (bool(rows[i]) and bool(block.diag))
        np.testing.assert_array_equal(d["mu_ref"], block.mu_ref[i])


def test_encode_cycles_of_unusual_shapes_falls_back_to_a_row_at_a_time():
    block = make_block(np.random.default_rng(1), 5)
    block.q = np.zeros((5, 6))  # not the usual (7,): no fixed layout
    got = encode_cycles(block)
    assert got == [encode_cycle(block.record(i)) for i in range(5)]
    assert len(got[0]) != len(encode_cycles(make_block(np.random.default_rng(1), 5))[0])
    assert encode_cycles(make_block(np.random.default_rng(1), 0)) == []


def test_a_block_changes_if_one_number_does():
    # the bulk encoder must carry every number: one changed bit in any field changes that row's message only
    rng = np.random.default_rng(5)
    block = make_block(rng, 12)
    before = encode_cycles(block)
    for name in ("xi_d", "q", "mu_ref", "xi_true", "telemetry_age_s", "gad"):
        a = block.diag[name] if name == "gad" else getattr(block, name)
        a = a.reshape(12, -1)
        a[4, -1] = np.nextafter(a[4, -1], np.inf)
        after = encode_cycles(block)
        assert after[4] != before[4] and after[:4] + after[5:] == before[:4] + before[5:], name
        before = after
    assert len(before[0]) > FIXED_SIZE


def _lean_file(calls, chunk_size: int, batched: bool) -> bytes:
    buf = io.BytesIO()
    w = LeanWriter(buf, chunk_size=chunk_size, compression=CompressionType.LZ4)
    assert w.lean
    w.start(library="test")
    schema = w.register_schema("x", "jsonschema", b"{}")
    channels = [w.register_channel(f"/c{k}", "json", schema) for k in range(3)]
    for messages in calls:
        messages = [(channels[c], stamp, data, sequence) for c, stamp, data, sequence in messages]
        if batched:
            w.add_messages(messages)
        else:
            for channel, stamp, data, sequence in messages:
                w.add_message(channel, stamp, data, stamp, sequence)
    w.finish()
    return buf.getvalue()


def test_add_messages_writes_the_bytes_of_add_message_one_by_one():
    rng = np.random.default_rng(2)
    calls, seq = [], [0, 0, 0]
    for k in range(300):  # runs of messages on mixed channels, stamps not monotonic, chunks closing mid-run
        messages = []
        for j in range(int(rng.integers(0, 12))):
            channel = int(rng.integers(0, 3)) if k % 3 else 0
            stamp = int(1e9 + k * 1e8 + j * 1e6 + rng.integers(-5e7, 5e7))
            messages.append((channel, stamp, rng.bytes(int(rng.integers(0, 3000))), seq[channel]))
            seq[channel] += 1
        calls.append(messages)
    batched = _lean_file(calls, 32 << 10, batched=True)
    assert batched == _lean_file(calls, 32 << 10, batched=False)
    reader = make_reader(io.BytesIO(batched), validate_crcs=True)
    assert reader.get_summary().statistics.chunk_count > 20
    assert sum(1 for _ in reader.iter_messages()) == sum(seq)
    # without the internals it needs (here: chunking off) it is mcap's own add_message, message by message
    files = []
    for cls in (LeanWriter, Writer):
        out = io.BytesIO()
        w = cls(out, use_chunking=False)
        w.start(library="test")
        channel = w.register_channel("/c", "json", w.register_schema("x", "jsonschema", b"{}"))
        messages = [(channel, 100 - k, bytes([k]) * k, k) for k in range(40)]
        if cls is LeanWriter:
            assert not w.lean
            w.add_messages(messages)
        else:
            for c, stamp, data, sequence in messages:
                w.add_message(c, stamp, data, stamp, sequence)
        w.finish()
        files.append(out.getvalue())
    assert files[0] == files[1]


def _write(path, blocks, per_cycle: bool, **options) -> None:
    with FlightLogWriter(
        path,
        blocking=True,
        fsync=False,
        overwrite=True,
        start_epoch_ns=1_700_000_000_000_000_000,
        flush_interval_s=1e6,
        **options,
    ) as w:
        for block in blocks:
            if per_cycle:
                for i in range(len(block)):
                    w.write_cycle(block.record(i))
            else:
                w.write_cycles(block)


WRITER_OPTIONS = {
    "defaults (lz4, Foxglove mirror at 20 Hz)": {},
    "diag every 4th, mirror at 33 Hz, zstd": {"diag_every": 4, "foxglove_hz": 33.0, "compression": "zstd"},
    "no mirror, small chunks": {"foxglove_hz": 0, "chunk_size": 8 << 10},
    "JSON cycles (a row at a time)": {"cycle_encoding": "json"},
}


@pytest.mark.parametrize("options", WRITER_OPTIONS, ids=list(WRITER_OPTIONS))
def test_write_cycles_writes_the_file_write_cycle_writes(tmp_path, options):
    rng = np.random.default_rng(3)
    blocks, k = [], 0
    for m in (1, 37, 125, 0, 64, 125, 3):  # blocks of any length, the mirror's slots falling anywhere
        blocks.append(make_block(rng, m, k0=k, labels="varied" if k > 200 else "one"))
        k += m
    a, b = tmp_path / "cycles.mcap", tmp_path / "blocks.mcap"
    _write(a, blocks, True, **WRITER_OPTIONS[options])
    _write(b, blocks, False, **WRITER_OPTIONS[options])
    assert b.read_bytes() == a.read_bytes()
    log = read_log(b)
    assert [c["cycle"] for c in log.cycles] == list(range(k)) and log.cycles_written == k
    records = [rec for block in blocks for rec in (block.record(i) for i in range(len(block)))]
    got = log.cycle_records()[100]
    assert isinstance(got, CycleRecord) and got.cycle == records[100].cycle
    np.testing.assert_array_equal(got.mu_ref, records[100].mu_ref)


def test_write_cycles_with_a_tap_or_a_queue_writes_each_row(tmp_path):
    blocks = [make_block(np.random.default_rng(4), 30, k0=k) for k in (0, 30)]
    taps: list[tuple[str, int]] = []
    with FlightLogWriter(tmp_path / "tap.mcap", blocking=True, fsync=False, tap=lambda *m: taps.append(m[:2])) as w:
        for block in blocks:
            w.write_cycles(block)
    assert sum(topic == "/companion/cycle" for topic, _ in taps) == 60
    with FlightLogWriter(tmp_path / "queue.mcap", blocking=False, fsync=False) as w:
        for block in blocks:
            w.write_cycles(block)
    assert [c["cycle"] for c in read_log(tmp_path / "queue.mcap").cycles] == list(range(60))
    w = FlightLogWriter(tmp_path / "closed.mcap", blocking=True, fsync=False)
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.write_cycles(blocks[0])


def test_write_cycles_with_mcaps_own_writer(tmp_path, monkeypatch):
    from companion.record import writer as log_writer

    blocks = [make_block(np.random.default_rng(6), 50, k0=k) for k in (0, 50)]
    _write(tmp_path / "lean.mcap", blocks, False)
    monkeypatch.setattr(log_writer, "LeanWriter", Writer)  # no add_messages: one add_message each
    _write(tmp_path / "mcap.mcap", blocks, False)
    assert (tmp_path / "mcap.mcap").read_bytes() == (tmp_path / "lean.mcap").read_bytes()
