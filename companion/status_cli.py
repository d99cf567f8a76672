"""``companion status``: what the running onboard process is doing, from the drone's shell or over SSH.

Reads the Unix socket ``companion run`` serves (``status.socket``, default
``/run/aerial-companion/status.sock``; protocol in ``companion.runtime.status_server``). On a
terminal it redraws one screen once a second until Ctrl-C; when stdout is not a terminal it
prints one snapshot and exits; ``--json`` prints one snapshot as JSON (for scripts).

Exit codes: 0 a snapshot was shown; 1 no companion running (no socket, or nobody answers on
it), or it cannot be read (permissions); 2 a bad ``--config``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import sys
import textwrap
import time
from typing import Any

from companion.states import ExitCode, OpState

DEFAULT_SOCKET = "/run/aerial-companion/status.sock"
"""``status.socket``'s default (``companion.config.STATUS_SOCKET``), without importing the config."""
READ_TIMEOUT_S = 2.0
"""How long to wait for the snapshot [s]."""
REFRESH_S = 1.0
"""Redraw period on a terminal [s]."""


class NoCompanion(Exception):
    """Nothing to read at the socket: the message says why, in one line."""


def add_status_parser(sub: Any) -> None:
    """The ``status`` subcommand on ``companion``'s subparsers."""
    p = sub.add_parser(
        "status",
        help="what the running onboard process is doing: state, links, loop timing, last failsafe, log, disk",
        description="Read the status socket of a running `companion run` (status.socket in its config, default "
        f"{DEFAULT_SOCKET}) and show its state, link health, loop timing, last failsafe, current log file and "
        "free disk. On a terminal the screen refreshes once a second until Ctrl-C; otherwise one snapshot is "
        "printed. Exit 0 when a companion answered, 1 when none is running, 2 for a bad --config.",
    )
    p.add_argument("--socket", default=None, metavar="PATH", help=f"the status socket (default: {DEFAULT_SOCKET})")
    p.add_argument("--config", default=None, metavar="FILE", help="take the socket's path from this config file")
    p.add_argument("--json", action="store_true", help="print one snapshot as JSON and exit")


def read_snapshot(path: str, timeout_s: float = READ_TIMEOUT_S) -> dict[str, Any]:
    """One snapshot from the status socket ``path``.

    Raises
    ------
    NoCompanion
        No socket at ``path``, nobody answering, no permission, or an unreadable answer.
    """
    if not os.path.exists(path):
        raise NoCompanion(f"no companion running (no socket at {path})")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    chunks = []
    try:
        s.connect(path)
        while True:
            b = s.recv(65536)
            if not b:
                break
            chunks.append(b)
    except PermissionError:
        raise NoCompanion(
            f"cannot read {path}: permission denied (add your user to the service's group: "
            "sudo usermod -aG aerial-companion $USER, then log in again)"
        ) from None
    except (ConnectionRefusedError, FileNotFoundError):
        raise NoCompanion(f"no companion running (nobody answers at {path}: left by a process that died)") from None
    except TimeoutError:
        raise NoCompanion(f"the companion at {path} did not answer within {timeout_s:g} s") from None
    except OSError as err:
        raise NoCompanion(f"cannot read {path}: {err.strerror or err}") from None
    finally:
        s.close()
    try:
        return json.loads(b"".join(chunks))
    except ValueError:
        raise NoCompanion(f"the answer at {path} is not a status snapshot") from None


def _f(x: Any, fmt: str, unit: str = "", none: str = "-") -> str:
    return none if x is None else f"{x:{fmt}}{unit}"


def _bytes(n: Any) -> str:
    if n is None:
        return "?"
    for unit, k in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= k:
            return f"{n / k:.1f} {unit}"
    return f"{n} B"


def _trio(d: dict | None) -> str:
    if not d:
        return "-"
    return "/".join(_f(d.get(k), ".3f") for k in ("p50", "p99", "max"))


def format_snapshot(s: dict[str, Any]) -> list[str]:
    """The screen's lines (each within 100 characters for paths up to ~60 characters)."""
    if "error" in s:
        return [f"companion status: the process could not build its snapshot: {s['error']}"]
    lines = [
        f"companion {s.get('version', '?')}  pid {s.get('pid')}  {s.get('links')} links, policy {s.get('policy')}"
        f"  up {_f(s.get('uptime_s'), '.0f', ' s')}  {s.get('time_utc', '')}",
    ]
    state = str(s.get("state"))
    if s.get("hold_cause"):
        state += f" ({s['hold_cause']})"
    if s.get("phase"):
        state += f", phase {s['phase']}"
    lines.append(f"state     {state}  t {_f(s.get('t'), '.1f', ' s')}, cycle {_f(s.get('cycle'), 'd')}")
    if s.get("reason") and s.get("state") in (OpState.FAILSAFE, OpState.HOLDING, OpState.STANDBY):
        lines += textwrap.wrap(s["reason"], 100, initial_indent=" " * 10, subsequent_indent=" " * 10)
    fc = s.get("flight_controller") or {}
    age = fc.get("telemetry_age_s")
    lines.append(
        f"fc        link {fc.get('link')}, telemetry age {_f(None if age is None else age * 1e3, '.0f', ' ms')}; "
        f"{fc.get('flight_mode')}, {'armed' if fc.get('armed') else 'disarmed'}, {fc.get('landed_state')}"
    )
    lines.append(f"          {fc.get('url')}")
    arm = s.get("arm")
    if arm:
        lines.append(
            f"arm       {'ok' if arm.get('ok') else 'NOT ANSWERING'}, torque {'on' if arm.get('torque_on') else 'off'}"
            f"{', stowed' if arm.get('stowed') else ''}; failed reads {arm.get('read_failures')} "
            f"(longest run {arm.get('read_failures_longest')})"
        )
    else:
        lines.append("arm       -")
    lines.append(f"tracking  end-effector error {_f(s.get('ee_error_m'), '.3f', ' m')}")
    lp = s.get("loop") or {}
    lines.append(
        f"loop      {_f(lp.get('rate_hz'), 'g', ' Hz')}, {'running' if lp.get('running') else 'not running'}, "
        f"{_f(lp.get('cycles'), 'd')} cycles, {_f(lp.get('overruns'), 'd')} overruns"
    )
    if "lateness_ms" in lp:
        lines.append(
            f"          p50/p99/max [ms]: lateness {_trio(lp.get('lateness_ms'))}, "
            f"compute {_trio(lp.get('compute_ms'))},"
        )
        lines.append(f"          link I/O {_trio(lp.get('io_ms'))}")
    fs = s.get("last_failsafe")
    if fs:
        lines.append(f"failsafe  last at t {_f(fs.get('t'), '.1f', ' s')} ({fs.get('time_utc')}): {fs.get('reason')}")
    else:
        lines.append("failsafe  none in this run")
    log = s.get("log")
    if log:
        lines.append(
            f"log       {log.get('path')}, {_bytes(log.get('size_bytes'))}, {log.get('dropped')} records dropped"
        )
        if log.get("failed"):
            lines.append(
                f"          FAILED: {log['failed']} ({log.get('lost_after_failure')} cycles not written since)"
            )
    else:
        lines.append("log       not open yet")
    disk = s.get("disk") or {}
    free, total = disk.get("free_bytes"), disk.get("total_bytes")
    pct = f" ({100.0 * free / total:.0f} %)" if free is not None and total else ""
    lines.append(f"disk      {_bytes(free)} free of {_bytes(total)}{pct} in the log directory")
    lines.append(f"live      {s.get('live') or 'off'}")
    return lines


def socket_path(args: argparse.Namespace) -> str | int:
    """The socket to read: ``--socket``, else ``--config``'s ``status.socket``, else the default.

    Returns the exit code (after one line on stderr) for a bad config.
    """
    if args.socket:
        return args.socket
    if args.config:
        from companion.config import ConfigError, load_config

        try:
            return load_config(args.config).status.socket or DEFAULT_SOCKET
        except ConfigError as err:
            print(err, file=sys.stderr)
            return err.exit_code
    return DEFAULT_SOCKET


def cmd_status(args: argparse.Namespace) -> int:
    """``companion status`` (module docstring)."""
    path = socket_path(args)
    if isinstance(path, int):
        return path
    try:
        snap = read_snapshot(path)
    except NoCompanion as err:
        print(f"companion status: {err}", file=sys.stderr)
        return ExitCode.RUNTIME
    if args.json or not sys.stdout.isatty():
        try:
            print(json.dumps(snap, indent=2) if args.json else "\n".join(format_snapshot(snap)))
            sys.stdout.flush()
        except BrokenPipeError:  # `companion status --json | head`
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitCode.OK
    sys.stdout.write("\x1b[2J")
    lines = format_snapshot(snap)
    try:
        while True:
            width = shutil.get_terminal_size().columns
            body = [ln[: width - 1] + "\x1b[K" for ln in [*lines, "", "(Ctrl-C to quit)"]]
            # cursor home, each line cleared to its end, the rest of the screen cleared: redrawn in place
            sys.stdout.write("\x1b[H" + "\n".join(body) + "\n\x1b[J")
            sys.stdout.flush()
            time.sleep(REFRESH_S)
            try:
                lines = format_snapshot(read_snapshot(path))
            except NoCompanion as err:
                lines = [f"companion status: {err}; retrying every {REFRESH_S:g} s"]
    except KeyboardInterrupt:
        return ExitCode.OK
