"""Tests of ``companion replay`` (issue 6): summary, JSON, figures, HTML, comparison, robustness."""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from companion.cli import main
from companion.metrics import compute_metrics, compute_metrics_segments
from companion.record import TOPIC_CYCLE, CycleRecord, EventRecord, FlightLogWriter, read_log
from companion.replay.loader import PLOT_FIELDS, cut_columns, load_log
from companion.replay.summary import summarise
from hil.lockstep import Experiment, run_experiment

LOCKSTEP = Experiment(compensator="lsmc", time_scale=5.0, duration_s=40.0)


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    """A 40 s lockstep run of the 5x lemniscate with its log."""
    path = tmp_path_factory.mktemp("replay") / "lsmc.mcap"
    return run_experiment(LOCKSTEP, log_path=path), path


@pytest.fixture(scope="module")
def second_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay2") / "kinematic.mcap"
    run_experiment(Experiment(compensator="kinematic", time_scale=5.0, duration_s=40.0), log_path=path)
    return path


def flight_like_log(
    path: Path, res, *, n_ready: int = 100, n_fail: int = 50, gap_at: int | None = None, n_track: int | None = None
) -> Path:
    """A runtime-style log built from a lockstep run: ready -> tracking (``n_track`` cycles of ``res``) -> failsafe.

    Not tracking, the error fields are NaN as the runtime writes them; with
    ``gap_at`` the tracking leaves for 20 cycles ("holding") and comes back.
    """
    a, traj = res.arrays, res.experiment.trajectory()
    dt = 1.0 / res.experiment.rate_hz
    nan3, nan7 = np.full(3, np.nan), np.full(7, np.nan)
    cfg = {"control": {"compensator": res.experiment.compensator, "preset": res.experiment.preset, "rate_hz": 100}}
    with FlightLogWriter(
        path, blocking=True, fsync=False, config=cfg, metadata={"source": "runtime", "links": "sim"}, overwrite=True
    ) as w:
        w.write_event(EventRecord(0.0, "state", "ready", "links healthy"))
        k = 0
        for _ in range(n_ready):
            w.write_cycle(
                CycleRecord(
                    k,
                    k * dt,
                    "ready",
                    "",
                    nan3,
                    nan3,
                    a["xi"][0],
                    nan3,
                    a["q"][0],
                    np.zeros(7),
                    nan7,
                    np.zeros(7),
                    lateness_s=1e-4,
                    compute_s=2e-4,
                    io_s=3e-4,
                )
            )
            k += 1
        w.write_event(EventRecord(k * dt, "state", "tracking", "offboard, armed, in air"))
        for j in range(len(a["t"]) if n_track is None else n_track):
            state = "holding" if gap_at is not None and gap_at <= j < gap_at + 20 else "tracking"
            err = a["xi_tilde"][j] if state == "tracking" else nan3
            w.write_cycle(
                CycleRecord(
                    k,
                    k * dt,
                    state,
                    "track",
                    a["xi_d"][j],
                    traj.sample(a["t"][j]).xi_d_dot,
                    a["xi"][j],
                    err,
                    a["q"][j],
                    a["mu"][j],
                    a["mu_c"][j],
                    a["mu_ref"][j],
                    diag={"gad": np.full((7, 25), 0.5)},
                    lateness_s=1e-4 + 1e-5 * (j % 7),
                    compute_s=2e-4,
                    io_s=3e-4,
                    telemetry_age_s=0.01,
                )
            )
            k += 1
        w.write_event(EventRecord(k * dt, "failsafe", "failsafe", "telemetry stale for 0.31 s", {"trigger": "stale"}))
        for _ in range(n_fail):
            w.write_cycle(
                CycleRecord(
                    k, k * dt, "failsafe", "", nan3, nan3, a["xi"][-1], nan3, a["q"][-1], np.zeros(7), nan7, np.zeros(7)
                )
            )
            k += 1
    return path


def fingerprint(path: Path) -> tuple[str, int]:
    return hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main(["replay", *(str(a) for a in argv)])
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- figures of a lockstep run


def test_replay_reproduces_the_lockstep_ise(lockstep, capsys):
    res, path = lockstep
    code, out, err = run_cli(capsys, path, "--json")
    assert code == 0 and err == ""
    s = orjson.loads(out)["logs"][0]
    m, ref = s["metrics"], res.metrics["measured"]
    assert m["ise_total"] == pytest.approx(ref.ise_total, abs=1e-9)
    assert m["ise_post_total"] == pytest.approx(ref.ise_post_total, abs=1e-9)
    assert np.allclose(m["ise_xyz"], ref.ise_xyz, rtol=0, atol=1e-9)
    assert m["transient_s"] == ref.transient_s == 30.0
    for key in ("rms_post", "max_post", "max_all", "chattering_tv"):
        assert m[key] == pytest.approx(getattr(ref, key), abs=1e-9), key
    assert s["metrics_true"]["ise_post_total"] == pytest.approx(res.metrics["true"].ise_post_total, abs=1e-9)


def test_summary_counts_cycles_rate_states_and_timing(lockstep, capsys):
    res, path = lockstep
    code, out, _ = run_cli(capsys, path, "--json")
    s = orjson.loads(out)["logs"][0]
    assert s["cycles"] == 4000 == res.metrics["measured"].cycles
    assert s["rate"]["achieved_hz"] == pytest.approx(100.0, abs=1e-6) and s["rate"]["nominal_hz"] == 100.0
    assert s["rate"]["gaps"] == 0 and s["duration_s"] == pytest.approx(39.99)
    assert s["states"] == {"tracking": {"cycles": 4000, "time_s": pytest.approx(40.0)}}
    assert s["tracking"]["start_s"] == 0.0 and s["failsafes"] == [] and s["dropped"] == 0
    assert set(s["timing"]) == {"lateness_s", "compute_s", "io_s"} and s["source"] == "lockstep"
    assert s["label"] == "lsmc[default]" and not s["truncated"] and s["warning"] is None
    code, text, _ = run_cli(capsys, path, "--transient", "10")
    assert code == 0
    for word in (
        "4000 over 39.99 s",
        "rate 100.00 Hz achieved",
        "tracking 40.00 s",
        "ISE",
        "effort",
        "chattering",
        "lateness",
        "dropped     0",
    ):
        assert word in text, word


def test_transient_counts_from_the_first_tracking_cycle(lockstep, tmp_path):
    res, _ = lockstep
    path = flight_like_log(tmp_path / "flight.mcap", res, n_ready=250)
    s = summarise(load_log(path), transient_s=30.0)
    ref = res.metrics["measured"]
    assert s["tracking"]["start_s"] == pytest.approx(2.5)
    assert s["states"]["ready"]["cycles"] == 250 and s["states"]["failsafe"]["cycles"] == 50
    assert s["metrics"]["cycles"] == 4000
    # t - 2.5 differs from the lockstep t in the last bits only
    assert s["metrics"]["ise_post_total"] == pytest.approx(ref.ise_post_total, rel=1e-9)
    assert s["metrics"]["ise_total"] == pytest.approx(ref.ise_total, rel=1e-9)
    assert [f["reason"] for f in s["failsafes"]] == ["telemetry stale for 0.31 s"]
    assert s["failsafes"][0]["trigger"] == "stale" and s["source"] == "runtime"


def test_metrics_segments_do_not_integrate_across_a_gap(lockstep, tmp_path):
    res, _ = lockstep
    s = summarise(load_log(flight_like_log(tmp_path / "gap.mcap", res, gap_at=2000)))
    assert s["tracking"]["segments"] == 2 and s["metrics"]["cycles"] == 3980
    t, e, u = res.arrays["t"], res.arrays["xi_tilde"], res.arrays["mu_ref"]
    keep = np.ones(len(t), bool)
    keep[2000:2020] = False
    parts = [compute_metrics(t[:2000], e[:2000], u[:2000]), compute_metrics(t[2020:], e[2020:], u[2020:])]
    assert s["metrics"]["ise_total"] == pytest.approx(sum(p.ise_total for p in parts), rel=1e-9)
    one = compute_metrics_segments(t, e, u, np.ones(len(t), bool))
    assert one == compute_metrics(t, e, u)


def test_several_logs_side_by_side(lockstep, second_log, capsys, tmp_path):
    _, path = lockstep
    code, out, _ = run_cli(capsys, path, second_log)
    assert code == 0
    table, legend = out[out.index("log  ") :].split("\n\n", 1)
    table = table.splitlines()
    assert "ISE" in table[0] and len(table) == 4
    assert table[2].startswith("lsmc.mcap") and table[3].startswith("kinematic.mcap")
    from companion.replay.summary import COMPARISON_COLUMNS

    for head, _, _ in COMPARISON_COLUMNS:  # every column explained under the table, with its unit
        assert re.search(rf"^  {re.escape(head)}\s+\S", legend, re.M), head
    code, out, _ = run_cli(capsys, path, second_log, "--json", "--plots", tmp_path / "figs")
    logs = orjson.loads(out)["logs"]
    assert [s["label"] for s in logs] == ["lsmc[default]", "kinematic[default]"]
    assert (tmp_path / "figs" / "compare_ise.png").stat().st_size > 1000


# --------------------------------------------------------------------------- figures and report


def test_plots_write_pngs(lockstep, tmp_path, capsys):
    _, path = lockstep
    code, _, err = run_cli(capsys, path, "--plots", tmp_path / "figs")
    assert code == 0 and "wrote 5 figures" in err
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == [f"lsmc_{n}.png" for n in ("control", "errors", "ise", "joints", "trajectory")]
    for p in (tmp_path / "figs").iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_html_report_is_one_self_contained_file(lockstep, second_log, tmp_path, capsys):
    _, path = lockstep
    page = tmp_path / "report.html"
    code, _, _ = run_cli(capsys, path, second_log, "--html", page)
    assert code == 0 and sorted(os.listdir(tmp_path)) == ["report.html"]
    text = page.read_text()
    assert text.count('<img src="data:image/png;base64,') == 11  # 5 per log + the ISE comparison
    refs = re.findall(r"""\b(?:src|href|srcset|action|data)\s*=\s*["']?([^"'\s>]*)""", text, re.I)
    assert len(refs) == 11 and all(r.startswith("data:image/png;base64,") for r in refs)
    assert "url(" not in text and "@import" not in text
    assert "http" not in text and "<script" not in text and "<link" not in text
    assert "Comparison" in text and "kinematic[default]" in text and "<table>" in text


# --------------------------------------------------------------------------- robustness


def chunk_ends(path: Path) -> list[tuple[int, int]]:
    """(end offset, number of cycle messages) of every chunk, from the summary's chunk indexes."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        cycle_channel = next(c.id for c in summary.channels.values() if c.topic == TOPIC_CYCLE)
        table = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(f))
            n = sum(isinstance(r, Message) and r.channel_id == cycle_channel for r in breakup_chunk(chunk))
            table.append((ci.chunk_start_offset + ci.chunk_length, n))
    return table


def test_truncated_at_random_offsets_replays_every_complete_chunk(lockstep, tmp_path, capsys):
    _, path = lockstep
    data = path.read_bytes()
    ends = chunk_ends(path)
    assert len(ends) > 5 and sum(n for _, n in ends) == 4000
    rng = np.random.default_rng(6)
    offsets = sorted(rng.integers(1, len(data), size=10).tolist())
    for offset in offsets:
        cut = tmp_path / f"cut_{offset}.mcap"
        cut.write_bytes(data[:offset])
        code, out, err = run_cli(capsys, cut, "--json")
        complete = sum(n for end, n in ends if end <= offset)
        assert code == 0, (offset, err)
        assert err.startswith("companion replay: warning: log ends abruptly (no footer): recovered "), err
        assert f"recovered {complete} cycles" in err and err.count("\n") == 1
        s = orjson.loads(out)["logs"][0]
        assert s["cycles"] == complete and s["truncated"], offset
        if complete:
            assert f"up to t = {(complete - 1) * 0.01:.3f} s" in err


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("empty.mcap", b"", "is empty"),
        ("notes.mcap", b"time,x,y\n0,1,2\n", "is not an MCAP file"),
        ("noise.mcap", bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8)), "is not an MCAP file"),
        ("missing.mcap", None, "no such file"),
    ],
)
def test_bad_files_exit_2_with_one_line(tmp_path, capsys, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    code, out, err = run_cli(capsys, path)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err and str(path) in err and err.startswith("companion replay: ")


def test_other_schema_version_exit_2(tmp_path, capsys):
    path = tmp_path / "v2.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("companion.Cycle", "jsonschema", b"{}")
        ch = w.register_channel(TOPIC_CYCLE, "json", sid, {"schema_version": "2"})
        w.add_message(ch, 1, orjson.dumps({"cycle": 0, "t": 0.0}), 1)
        w.finish()
    code, _, err = run_cli(capsys, path)
    assert code == 2 and "written with record schema version 2" in err and err.count("\n") == 1


def test_exit_code_from_a_real_process(tmp_path):
    path = tmp_path / "bad.mcap"
    path.write_bytes(b"not a log")
    proc = subprocess.run(
        [sys.executable, "-m", "companion.replay", str(path)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parents[1],
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == f"companion replay: {path} is not an MCAP file (bad magic b'not a lo')"


def test_inputs_are_never_written(lockstep, tmp_path, capsys):
    _, path = lockstep
    copy = tmp_path / "in.mcap"
    copy.write_bytes(path.read_bytes())
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: copy.stat().st_size // 2])
    for p in (copy, cut):
        os.utime(p, ns=(1_000_000_000, 1_000_000_000))
    before = [fingerprint(p) for p in (copy, cut)]
    code, _, _ = run_cli(
        capsys,
        copy,
        cut,
        "--json",
        "--plots",
        tmp_path / "f",
        "--html",
        tmp_path / "r.html",
        "--foxglove",
        tmp_path / "fox",
    )
    assert code == 0
    assert [fingerprint(p) for p in (copy, cut)] == before
    code, _, err = run_cli(capsys, copy, "--html", copy)
    assert code == 2 and "is an input log" in err and fingerprint(copy) == before[0]


# --------------------------------------------------------------------------- the loader


def test_fast_and_reference_paths_give_the_same_columns(lockstep, tmp_path):
    _, path = lockstep
    fast = load_log(path, PLOT_FIELDS)
    cut = tmp_path / "no_footer.mcap"
    cut.write_bytes(path.read_bytes()[:-1])  # every chunk complete, only the footer's end missing
    slow = load_log(cut, PLOT_FIELDS)
    assert fast.fast and not slow.fast and slow.log.truncated
    arrays = read_log(path).arrays()
    assert set(fast.columns) == set(slow.columns) == set(PLOT_FIELDS) - {"xi_tilt"}
    for k, v in fast.columns.items():
        assert (
            np.array_equal(v, slow.columns[k])
            if v.dtype.kind == "U"
            else np.array_equal(v, slow.columns[k], equal_nan=True)
        ), k
        assert np.array_equal(v, arrays[k]) if v.dtype.kind == "U" else np.array_equal(v, arrays[k], equal_nan=True), k
    assert fast.log.events == slow.log.events and fast.log.config == slow.log.config
    assert fast.log.meta == slow.log.meta and fast.log.dropped == 0


def test_cut_columns_falls_back_to_json_when_the_text_misleads():
    # a diagnostic named "t" ahead of the real field, nulls, and a missing optional vector
    rows = [
        {
            "cycle": k,
            "diag": {"t": [9, 9]},
            "t": k * 0.5,
            "state": "tracking",
            "xi_true": None if k % 2 else [k, 1e-05, None],
        }
        for k in range(5)
    ]
    raw = [orjson.dumps(r) for r in rows]
    c = cut_columns(raw, ("t", "state", "xi_true", "absent"))
    assert np.array_equal(c["t"], [0, 0.5, 1.0, 1.5, 2.0]) and list(c["state"]) == ["tracking"] * 5
    assert np.array_equal(
        c["xi_true"],
        [[0, 1e-05, np.nan], [np.nan] * 3, [2, 1e-05, np.nan], [np.nan] * 3, [4, 1e-05, np.nan]],
        equal_nan=True,
    )
    assert "absent" not in c
