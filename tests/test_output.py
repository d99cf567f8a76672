"""Output a person can read: status-line length, console lines, MAVSDK's log routing, compare's
progress and table, --help, `companion check` without hardware."""

import errno
import io
import logging
import os
import re
import subprocess
import sys
import time

import pytest

from companion import logging_setup
from companion.check import ARM_ITEMS, FLIGHT_ITEMS, check_serial_port, run_check
from companion.config import example_path
from companion.logging_setup import WIDTH, ConsoleFormatter, clean_mavsdk_line, fit, wrap
from companion.runtime.app import STATUS_PREFIX, status_line
from companion.runtime.loop import LoopStatus
from hil.world import free_udp_port

LONG_REASON = (
    "telemetry stale: the newest local position is 312 ms old (limit 200 ms); holding the arm still and "
    "streaming zero velocity until a fresh sample arrives"
)


def _statuses():
    for state, cause, reason in (
        ("tracking", "", ""),
        ("ready", "", ""),
        ("standby", "", "start-up: links not yet healthy"),
        ("holding", "done", "mission done (station keeping ended)"),
        ("holding", "telemetry", LONG_REASON),
        ("failsafe", "", LONG_REASON + LONG_REASON),
        ("landed", "", ""),
    ):
        for arm_ok, torque_on in ((True, True), (False, False)):
            yield LoopStatus(
                state=state,
                hold_cause=cause,
                reason=reason,
                phase="station" if state == "tracking" else "",
                ee_error_m=0.0123 if state == "tracking" else float("nan"),
                telemetry_age_s=0.021 if arm_ok else float("inf"),
                flight_mode="offboard" if arm_ok else "unknown",
                armed=arm_ok,
                landed_state="taking_off" if arm_ok else "unknown",
                arm_ok=arm_ok,
                torque_on=torque_on,
            )


@pytest.mark.parametrize("st", list(_statuses()), ids=lambda s: f"{s.state}-{s.arm_ok}")
def test_status_lines_fit_in_100_characters_and_keep_what_matters(st):
    line = status_line(st, lateness_p99_s=0.01234, overruns=12345)
    assert len(STATUS_PREFIX + line) <= WIDTH, line
    assert line.startswith(st.state)
    assert ("disarmed" if not st.armed else "armed") in line and st.landed_state in line
    assert ("not answering" in line) == (not st.arm_ok)
    if st.reason and st.state != "tracking":
        assert ": " + st.reason[:3] in line  # the reason is shortened last, never left out
        if st.arm_ok:
            assert st.reason[:20] in line
    if st.state == "tracking":
        assert "phase station" in line
        if st.arm_ok:
            assert "ee 0.012 m" in line and "tel 21 ms" in line


def test_short_status_lines_are_whole():
    st = LoopStatus(
        state="holding",
        hold_cause="done",
        reason="mission done",
        flight_mode="hold",
        armed=True,
        landed_state="in_air",
        arm_ok=True,
        telemetry_age_s=0.02,
    )
    line = status_line(st, 0.0004, 0)
    assert "..." not in line and "mission done" in line and "p99 0.40 ms" in line


def test_fit_and_wrap_keep_lines_within_the_width_and_wrap_loses_nothing():
    text = "word " * 60 + "a" * 150
    assert len(fit(text)) == WIDTH and fit(text).endswith("...") and fit("short") == "short"
    out = wrap(text)
    assert all(len(ln) <= WIDTH for ln in out.splitlines())
    assert "".join(out.split()) == "".join(text.split())


def test_mavsdk_lines_lose_colour_wall_clock_and_source_location():
    raw = "\x1b[34m[12:19:26|Info ] \x1b[0mMAVSDK version: v4.1.0 (mavsdk_impl.cpp:58)"
    assert clean_mavsdk_line(raw) == ("info", "MAVSDK version: v4.1.0")
    assert clean_mavsdk_line("plain message") == ("", "plain message")


def test_console_formatter_one_time_base_and_no_ansi_off_a_terminal():
    rec = logging.LogRecord("mavsdk", logging.WARNING, __file__, 1, "\x1b[31mred\x1b[0m " + "x" * 150, (), None)
    logging_setup.set_time_origin(time.perf_counter_ns() - 5_000_000_000)
    try:
        out = ConsoleFormatter(terminal=False).format(rec)
    finally:
        logging_setup.set_time_origin(time.perf_counter_ns())
    assert "\x1b" not in out and all(len(ln) <= WIDTH for ln in out.splitlines())
    m = re.match(r"mavsdk: \[ *(\d+\.\d{3})\] warning: red x", out)
    assert m and 5.0 <= float(m.group(1)) < 6.0, out


def test_mavsdk_log_goes_through_the_companion_logging(tmp_path):
    """MAVSDK itself (the C++ library) on a serial port that does not exist, stdout a pipe."""
    code = (
        "import asyncio, sys\n"
        "from companion import logging_setup\n"
        "logging_setup.configure(sys.stdout)\n"
        "assert logging_setup.route_mavsdk()\n"
        "from mavsdk.asyncio import ComponentType, Configuration, Mavsdk\n"
        "async def main():\n"
        "    m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))\n"
        "    try:\n"
        f"        await m.add_any_connection('serial://{tmp_path}/no-such-port:57600')\n"
        "    except Exception as e:\n"
        "        print('raised', type(e).__name__)\n"
        "asyncio.run(main())\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    out = p.stdout + p.stderr
    assert "\x1b" not in out and not re.search(r"\[\d\d:\d\d:\d\d\|", out), out
    assert re.search(r"^mavsdk: \[ *\d+\.\d{3}\] info: MAVSDK version", p.stdout, re.M), out
    assert re.search(r"^mavsdk: \[ *\d+\.\d{3}\] error: .*No such file or directory$", p.stdout, re.M), out


# --------------------------------------------------------------------------- compare's progress and table


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_progress_off_a_terminal_is_a_line_per_10_percent_from_the_start_with_a_sane_eta():
    from hil.compare import Progress

    clock, out = FakeClock(), io.StringIO()
    bar = Progress(200.0, stream=out, clock=clock)  # StringIO is not a terminal
    assert out.getvalue().startswith("compare:   0%") and "starting" in out.getvalue()
    clock.t += 16.0  # the first run compiles the plant before it reports anything
    bar.label = "kinematic[default] seed 0"
    for k in range(0, 101):
        bar.update(k / 100, 100.0)
        clock.t += 0.1  # 1 % of the first run (0.5 % of all) per 0.1 s
    bar.finish_run(100.0)
    for k in range(0, 101):
        bar.update(k / 100, 100.0)
        clock.t += 0.1
    bar.close()
    text = out.getvalue()
    lines = text.splitlines()
    assert "\r" not in text and "inf" not in text
    assert len(lines) == 11  # start, 10 %, ..., 100 %
    assert [int(re.match(r"compare: +(\d+)%", ln).group(1)) for ln in lines] == list(range(0, 101, 10))
    assert "estimating" in lines[1] or "s left" in lines[1]
    # 50 % after 10 s of progress (the 16 s of compile not counted): 10 s left
    m = re.search(r"~(\d+) s left", lines[5])
    assert m and 9 <= int(m.group(1)) <= 11, lines[5]
    assert lines[-1].endswith("done") and all(len(ln) <= WIDTH for ln in lines)


def test_progress_estimates_before_there_is_a_rate():
    from hil.compare import Progress

    clock, out = FakeClock(), io.StringIO()
    bar = Progress(100.0, stream=out, clock=clock, terminal=False)
    assert bar.eta(clock.t) == "estimating"
    bar.update(0.0, 100.0)
    clock.t += 0.5
    bar.update(0.001, 100.0)
    assert bar.eta(clock.t) == "estimating"  # 0.5 s and 0.1 %: no rate yet
    clock.t += 1.0
    bar.update(0.02, 100.0)
    assert re.fullmatch(r"~\d+ s left", bar.eta(clock.t))
    bar.close()


def test_progress_on_a_terminal_redraws_in_place_from_the_first_second():
    from hil.compare import Progress

    out = io.StringIO()
    bar = Progress(100.0, stream=out, terminal=True)
    time.sleep(1.2)  # no update at all (compiling): the ticker redraws the elapsed time
    bar.close()
    draws = out.getvalue().split("\r")[1:]
    assert len(draws) >= 3 and "estimating" in draws[0] and "inf" not in out.getvalue()
    assert all(len(d.rstrip("\n")) <= WIDTH for d in draws)


def _summary(duration_s: float, post: float):
    def st(x):
        return {"mean": x, "std": 0.0}

    m = {
        "ise_total": st(1.25),
        "ise_post_total": st(post),
        "rms_post": st(post),
        "max_post": st(post),
        "chattering_tv": st(123.0),
    }
    return {
        "conditions": {
            "time_scale": 1.0,
            "duration_s": duration_s,
            "rate_hz": 100.0,
            "wind_kmh": 8.3,
            "wind_from_deg": 270.0,
            "turbulence": "light",
            "mismatch": {"mass": 0.3},
            "transient_s": 30.0,
        },
        "seeds": [0],
        "variants": {
            "kinematic[default]": {"true": m, "speed_x": st(40.0), "chattering": {"runs": 0, "reasons": []}},
            "lsmc[default]": {
                "true": m,
                "speed_x": st(9.0),
                "chattering": {"runs": 1, "reasons": ["u_n at its limit 54.0% of tracking time (> 5%)"]},
            },
        },
    }


def test_compare_table_has_units_a_legend_and_explains_missing_values():
    from hil.compare import TABLE_COLUMNS, print_table

    out = io.StringIO()
    print_table(_summary(1.0, float("nan")), out)
    text = out.getvalue()
    assert "nan" not in text
    assert "no samples after the transient (duration 1 s <= transient 30 s)" in text
    for name, unit, _ in TABLE_COLUMNS:
        assert re.search(rf"^  {re.escape(name)}\s+{re.escape(unit)}\s+\w", text, re.M), name
    assert all(len(ln) <= WIDTH for ln in text.splitlines())
    assert re.search(r"^kinematic\[default\] .*  no$", text, re.M) and re.search(
        r"^lsmc\[default\] .*  yes u_n$", text, re.M
    )
    assert re.search(r"^  chatters\s+limit cycle: ", text, re.M)
    out = io.StringIO()
    print_table(_summary(60.0, 0.01), out)
    assert "no samples" not in out.getvalue() and "0.0100" in out.getvalue()


# --------------------------------------------------------------------------- --help


@pytest.mark.parametrize("command", ["compare", "sitl", "run", "check", "replay", "identify"])
def test_help_says_each_default_once(command, capsys, monkeypatch):
    from companion.cli import main

    monkeypatch.setenv("COLUMNS", "400")  # one line per option: nothing split across lines
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    assert "(default: None)" not in text and "(default: False)" not in text and "[default" not in text
    for line in text.splitlines():
        assert line.lower().count("default:") <= 1, line
    if command == "compare":
        assert "(default: one full figure)" in text and "(default: 100.0)" in text


# --------------------------------------------------------------------------- companion check without hardware


def _airframe_without_hardware(tmp_path) -> str:
    text = example_path("airframe").read_text()
    text = re.sub(r'^port = ".*"$', f'port = "{tmp_path}/no-arm"', text, count=1, flags=re.M)
    text = re.sub(r'^url = ".*"$', f'url = "serial://{tmp_path}/no-uart:921600"', text, count=1, flags=re.M)
    text = re.sub(r'^dir = ".*"$', f'dir = "{tmp_path / "logs"}"', text, count=1, flags=re.M)
    p = tmp_path / "airframe.toml"
    p.write_text(text)
    return str(p)


def _check(path) -> tuple[int, str]:
    """Exit code and the report, with the lines `wrap` folded joined again (continuations are indented)."""
    out = io.StringIO()
    sys_stdout, sys.stdout = sys.stdout, out
    try:
        code = run_check(path, timeout_s=2.0)
    finally:
        sys.stdout = sys_stdout
    text = out.getvalue()
    assert all(len(ln) <= WIDTH for ln in text.splitlines())
    return code, re.sub(r"\n {11,}", " ", text)


def test_check_without_hardware_names_the_cause_and_lists_what_it_skipped(tmp_path):
    t0 = time.monotonic()
    code, out = _check(_airframe_without_hardware(tmp_path))
    assert code == 1 and time.monotonic() - t0 < 2.0  # no MAVSDK wait on a port that cannot open
    flat = re.sub(r"\s+", "", out)  # a long path may be folded inside
    assert f"FAILflightcontrollerfoundcannotopentheserialport{tmp_path}/no-uart:nosuch" in flat, out
    assert f"FAILarmportarmport{tmp_path}/no-armdoesnotexist" in flat, out
    for name in ARM_ITEMS[1:] + FLIGHT_ITEMS[1:] + ("MAVLink signing on the wire",):
        assert re.search(rf"^SKIP\s+{re.escape(name)}\s+not checked: ", out, re.M), name
    fixes = re.findall(r"^\s+fix: (.*)$", out, re.M)
    assert len(fixes) == 2 and len(set(fixes)) == 2
    for line in out.splitlines():  # each hint once: no fix text repeated in a detail
        assert not any(f[:30] in line for f in fixes if not line.strip().startswith("fix:")), line
    assert "2 item(s) to fix before flight, 10 not checked (SKIP)" in out


def test_check_names_a_permission_problem_on_the_serial_port(monkeypatch):
    def refuse(path, flags):
        raise PermissionError(errno.EACCES, "Permission denied", path)

    monkeypatch.setattr(os, "open", refuse)
    item = check_serial_port("serial:///dev/ttyAMA0:921600")
    assert item is not None and not item.ok
    assert item.detail == "cannot open the serial port /dev/ttyAMA0: permission denied"
    assert "dialout" in item.fix and "udev" in item.fix
    assert check_serial_port(f"udpin://0.0.0.0:{free_udp_port()}") is None  # parsed only, never bound


def test_check_of_a_missing_config_says_no_such_file_with_a_fix_that_fits(tmp_path):
    code, out = _check(str(tmp_path / "missing.toml"))
    assert code == 2
    assert f"FAILconfigvalid{tmp_path}/missing.toml:nosuchfile" in re.sub(r"\s+", "", out), out
    assert "the message names the key" not in out and "companion/configs/" in out
    assert re.search(r"^PASS\s+system clock", out, re.M)
    for name in ARM_ITEMS + FLIGHT_ITEMS:
        assert re.search(rf"^SKIP\s+{re.escape(name)}\s+not checked: no valid config", out, re.M), name


def test_check_of_an_unwritable_log_dir_skips_its_disk_space(tmp_path):
    from companion.check import check_log_dir

    blocker = tmp_path / "file"
    blocker.write_text("x")
    items = check_log_dir(str(blocker / "logs"))  # a directory below a file cannot be created
    assert [(i.name, i.verdict) for i in items] == [("log directory writable", "FAIL"), ("log disk space", "SKIP")]
