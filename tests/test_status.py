"""`companion status`: the status socket of a running `companion run --sim`, its mode, and no companion at all."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

from test_runtime_cli import _env, _sitl_config

from companion.cli import main
from companion.config import StatusConfig, load_config, parse_config
from companion.runtime.status_server import SOCKET_MODE, StatusServer
from companion.status_cli import DEFAULT_SOCKET, NoCompanion, format_snapshot, read_snapshot
from hil.world import free_udp_port

STATE_KEYS = {"state", "reason", "flight_controller", "arm", "loop", "last_failsafe", "log", "disk", "live"}


def _status(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "companion", "status", *args],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=30,
    )


def stop_run(proc: subprocess.Popen) -> str:
    """SIGTERM to a `companion run` (killed if it does not end within 30 s); its stderr."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=30)[1]
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()[1] + "\n(killed: did not stop within 30 s)"


def test_default_socket_is_in_the_units_runtime_directory():
    assert StatusConfig().socket == DEFAULT_SOCKET == "/run/aerial-companion/status.sock"
    unit = (Path(__file__).resolve().parents[1] / "systemd" / "aerial-companion.service").read_text()
    assert "\nRuntimeDirectory=aerial-companion\n" in unit and "\nRuntimeDirectoryMode=0750\n" in unit


def test_status_config_is_validated():
    url = {"flight_controller": {"url": f"udp://127.0.0.1:{free_udp_port()}"}}  # parsed only
    cfg = parse_config({**url, "status": {"socket": "", "live": True, "live_port": 0}})
    assert cfg.status == StatusConfig(socket="", live=True, live_port=0)
    for bad, key in (
        ({"socket": "/tmp/" + "x" * 120}, "status.socket"),
        ({"live_port": 70000}, "status.live_port"),
        ({"live_host": " "}, "status.live_host"),
        ({"sockets": "a"}, "status.sockets"),
    ):
        try:
            parse_config({**url, "status": bad})
        except ValueError as err:
            assert key in str(err), err
        else:
            raise AssertionError(f"{bad} accepted")


def test_no_companion_running(tmp_path, capsys):
    path = tmp_path / "status.sock"
    assert main(["status", "--socket", str(path)]) == 1
    err = capsys.readouterr().err
    assert f"no companion running (no socket at {path})" in err
    # a socket left by a process that died: nobody answers
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()
    assert main(["status", "--socket", str(path), "--json"]) == 1
    assert "no companion running (nobody answers" in capsys.readouterr().err


def _serve(path: str, snapshot_fn, body) -> None:
    """Run ``body(server)`` in a thread while a StatusServer serves on this thread's event loop."""

    async def go():
        server = StatusServer(path, snapshot_fn)
        problem = await server.start()
        assert problem == "", problem
        try:
            await asyncio.get_running_loop().run_in_executor(None, body, server)
        finally:
            await server.close()

    asyncio.run(go())


def test_server_mode_snapshot_thread_and_cleanup(tmp_path, capsys):
    path = str(tmp_path / "run" / "status.sock")  # the directory is created
    served_on = []

    def snap():
        served_on.append(threading.current_thread())
        return {"schema": "companion.status/1", "state": "holding", "reason": "telemetry stale", "x": float("nan")}

    def body(server):
        st = os.stat(path)
        assert stat.S_ISSOCK(st.st_mode)
        assert stat.S_IMODE(st.st_mode) == SOCKET_MODE == 0o660
        assert st.st_gid == os.getegid()  # the process's group: the service user's under systemd
        # a client that connects and never reads does not stop the next one
        idle = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        idle.connect(path)
        assert main(["status", "--socket", path, "--json"]) == 0
        idle.close()
        # a second server on the same path is refused: the first one answers
        assert asyncio.run(StatusServer(path, snap).start()) == f"another companion serves {path}"

    _serve(path, snap, body)
    out = json.loads(capsys.readouterr().out)
    assert out["state"] == "holding" and out["x"] is None  # NaN is null: strict JSON
    assert served_on and all(t is threading.main_thread() for t in served_on)  # on the event loop's thread
    assert not os.path.exists(path)  # removed on close


def test_stale_socket_is_replaced(tmp_path):
    path = str(tmp_path / "status.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(path)
    s.close()
    os.chmod(path, 0o777)
    _serve(path, lambda: {"state": "standby"}, lambda server: None)
    Path(path).write_text("not a socket")
    assert asyncio.run(StatusServer(path, dict).start()) == f"{path} exists and is not a socket"


def test_status_of_a_running_sim_flight(tmp_path):
    sock = tmp_path / "status.sock"
    cfg = _sitl_config(tmp_path, **{'socket = "out/status.sock"': f'socket = "{sock}"'})
    assert load_config(cfg).status.socket == str(sock)
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--sim"],
        cwd=tmp_path,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    seen: list[dict] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:  # in-process reads: cheap, no interpreter
            if sock.exists():
                with contextlib.suppress(NoCompanion):
                    seen.append(read_snapshot(str(sock)))
                    if seen[-1]["state"] in ("tracking", "failsafe"):
                        break
            time.sleep(0.5)
        assert seen and seen[-1]["state"] in ("tracking", "failsafe"), (seen[-1:], proc.poll())
        st = os.stat(sock)
        assert stat.S_IMODE(st.st_mode) == 0o660 and st.st_gid == os.getegid()
        # the command line, as a script would use it
        p = _status("--json", "--config", str(cfg), cwd=tmp_path)
        assert p.returncode == 0, p.stderr
        snap = json.loads(p.stdout)
        assert STATE_KEYS <= set(snap) and snap["pid"] == proc.pid
        assert snap["state"] in ("tracking", "holding", "failsafe", "landed"), snap["state"]
        if snap["state"] == "failsafe":  # a loaded machine can trip one: then it must be the last failsafe
            assert snap["last_failsafe"] is not None and snap["last_failsafe"]["reason"], snap
        else:
            assert snap["last_failsafe"] is None or seen[-1]["state"] == "failsafe"
        assert snap["flight_controller"]["link"] in ("ok", "stale") and snap["flight_controller"]["armed"] is True
        assert snap["arm"]["ok"] is True and snap["loop"]["running"] is True
        assert snap["loop"]["cycles"] > seen[0]["loop"].get("cycles", 0)
        assert snap["loop"]["lateness_ms"]["p99"] is not None
        log = Path(snap["log"]["path"])
        assert log.parent == tmp_path / "logs" and snap["log"]["size_bytes"] > 0
        assert snap["disk"]["free_bytes"] > 0 and snap["live"] is None
        # not a terminal: one readable snapshot, no escape codes, lines within 100 characters
        p = _status("--socket", str(sock), cwd=tmp_path)
        assert p.returncode == 0, p.stderr
        lines = p.stdout.splitlines()
        assert lines[1].startswith("state     "), lines
        assert "\x1b" not in p.stdout
        long = [ln for ln in format_snapshot(snap) if len(ln) > 100 and str(log) not in ln]
        assert not long, long
    finally:
        err = stop_run(proc)
    assert proc.returncode == 0, err
    assert not sock.exists()
    p = _status("--config", str(cfg), cwd=tmp_path)
    assert p.returncode == 1 and f"no companion running (no socket at {sock})" in p.stderr


def test_on_a_terminal_it_redraws_in_place_once_a_second(tmp_path):
    import pty
    import select

    path = str(tmp_path / "status.sock")
    n = [0]

    def snap():
        n[0] += 1
        return {"state": "tracking", "cycle": 100 * n[0], "loop": {"rate_hz": 100.0, "running": True}}

    out = bytearray()

    def body(server):
        master, slave = pty.openpty()
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion", "status", "--socket", path],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            env=_env(),
            cwd=tmp_path,
            # Ctrl-C as on a terminal, whatever the test process did with SIGINT
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        os.close(slave)

        def drain(seconds: float, until_exit: bool) -> None:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end and not (until_exit and proc.poll() is not None):
                if select.select([master], [], [], 0.1)[0]:
                    try:
                        out.extend(os.read(master, 65536))
                    except OSError:  # EIO: the child closed the terminal
                        return

        drain(3.6, until_exit=False)
        n_out = len(out)
        proc.send_signal(signal.SIGINT)
        drain(10.0, until_exit=True)  # a terminal keeps reading: the child's last flush never blocks
        if proc.poll() is None:
            proc.kill()
        assert proc.wait(timeout=10) == 0, out[n_out:].decode(errors="replace")[-2000:]
        del out[n_out:]
        os.close(master)

    _serve(path, snap, body)
    text = out.decode(errors="replace")
    frames = text.split("\x1b[H")[1:]  # each redraw starts at the cursor's home
    assert 2 <= len(frames) <= 5, len(frames)  # ~once a second for 3.6 s (after the start-up)
    cycles = [int(m) for f in frames for m in re.findall(r"cycle (\d+)", f)]
    assert cycles == sorted(cycles) and len(set(cycles)) == len(frames), cycles  # a fresh snapshot each time
    assert all("state     tracking" in f for f in frames)


def test_snapshot_while_still_connecting(tmp_path):
    """Before the control loop runs (standby, no flight controller yet): the status line's state and reason."""
    from types import SimpleNamespace

    from companion.runtime.status_server import snapshot

    cfg = parse_config({"flight_controller": {"url": "serial:///dev/ttyAMA0:921600"}, "log": {"dir": str(tmp_path)}})
    line = "standby: flight controller not found at serial:///dev/ttyAMA0:921600, retrying every 2 s (attempt 3)"
    app = SimpleNamespace(
        cfg=cfg,
        loop=None,
        status=line,
        links="real",
        started_monotonic=time.monotonic() - 12.0,
        last_failsafe=None,
        last_failsafe_utc=None,
        log_path=None,
        log=None,
    )
    s = json.loads(json.dumps(snapshot(app), allow_nan=False))
    assert s["state"] == "standby" and s["reason"] == line.partition(": ")[2]
    assert s["loop"]["running"] is False and s["log"] is None and s["arm"] is None
    assert s["flight_controller"]["link"] == "none" and 11.0 < s["uptime_s"] < 60.0
    lines = format_snapshot(s)
    assert all(len(ln) <= 100 for ln in lines), lines
    assert "retrying every 2 s (attempt 3)" in " ".join(" ".join(lines).split())  # wrapped, not cut
