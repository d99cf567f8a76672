"""The status socket of ``companion status``: a JSON snapshot of the running process on a Unix socket.

Protocol: a client connects to ``status.socket`` and reads one JSON document (one line, UTF-8)
until the server closes the connection; nothing is sent to the server. `snapshot` says what
the document holds (``"schema": SNAPSHOT_SCHEMA``); non-finite numbers are ``null``.

Where it runs: an asyncio server on the process's event loop (the asyncio thread, never the
control thread). A snapshot is built when a client connects, from what the control loop
already publishes for the status line (`LoopStatus`, replaced every cycle, and `LoopTiming`),
plus two system calls (the log file's size, the disk's free space). The control thread never
waits for it; a client that does not read is dropped after ``WRITE_TIMEOUT_S``.

Permissions: the socket is bound under a temporary name, set to mode 0660 and then renamed to
its path, so it never exists with a wider mode. Its group is the process's group: under
systemd the service user's (``Group=aerial-companion``), so an operator in that group can read
it; the unit's ``RuntimeDirectory=aerial-companion`` (/run/aerial-companion, mode 0750) holds it.
No network listener: only the file system's permissions decide who reads it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import shutil
import socket
import stat
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

SNAPSHOT_SCHEMA = "companion.status/1"
"""Name and version of the snapshot's layout."""
SOCKET_MODE = 0o660
"""Mode of the status socket: owner and group read/write (connect needs write permission)."""
WRITE_TIMEOUT_S = 1.0
"""A client that does not take its snapshot within this long is dropped [s]."""


def _num(x: Any) -> float | None:
    """A float, or None if not finite (JSON has no NaN)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _ms(h: Any) -> dict[str, float | None]:
    """p50 / p99 / max of a `companion.runtime.timing.Histogram` [ms]."""
    return {
        "p50": _num(h.percentile(50) * 1e3),
        "p99": _num(h.percentile(99) * 1e3),
        "max": _num(h.max_s * 1e3),
    }


def link_health(age_s: float, max_age_s: float, lost_s: float) -> str:
    """``"ok"``, ``"stale"`` (older than ``timeouts.telemetry_max_age_s``), ``"lost"`` or ``"none"``."""
    if not math.isfinite(age_s):
        return "none"
    if age_s > lost_s:
        return "lost"
    return "stale" if age_s > max_age_s else "ok"


def snapshot(app: Any, live_url: str | None = None) -> dict[str, Any]:
    """What `companion.runtime.app.App` shows ``companion status``, as a JSON-able dict.

    Parameters
    ----------
    app : App
        The running process (read only: its config, status line, control loop, flight log).
    live_url : str, optional
        The live view's WebSocket URL, if one is served.

    Returns
    -------
    dict
        ``schema``, ``pid``, ``version``, ``time_utc``, ``uptime_s`` [s], ``config_file``,
        ``links``, ``policy``, ``status_line``; ``state``, ``reason``, ``hold_cause``, ``phase``,
        ``t`` [s, run clock], ``cycle``; ``flight_controller`` (url, link health, telemetry age
        [s], flight mode, armed, landed state); ``arm`` (ok, torque, stowed, read failures);
        ``ee_error_m`` [m]; ``loop`` (rate [Hz], running, cycles, overruns, lateness / compute /
        io p50/p99/max [ms]); ``last_failsafe`` (t [s], reason, time_utc) or None; ``log``
        (path, size_bytes, dropped; ``failed``: why the file cannot be written, or None;
        ``lost_after_failure``: cycles not written since) or None; ``disk`` (path, free_bytes, total_bytes) of the log
        directory; ``live`` (the live view's URL) or None.
    """
    from companion import __version__

    cfg = app.cfg
    loop = app.loop
    out: dict[str, Any] = {
        "schema": SNAPSHOT_SCHEMA,
        "pid": os.getpid(),
        "version": __version__,
        "time_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "uptime_s": _num(time.monotonic() - app.started_monotonic),
        "config_file": cfg.source,
        "links": app.links,
        "policy": cfg.arming.policy,
        "status_line": app.status,
    }
    fc = {"url": cfg.flight_controller.url}
    if loop is None:  # still connecting: only the status line knows
        state = app.status.partition(":")[0] or "standby"
        out.update(state=state, reason=app.status.partition(": ")[2], hold_cause="", phase="", t=None, cycle=None)
        fc.update(link="none", telemetry_age_s=None, flight_mode="unknown", armed=False, landed_state="unknown")
        out["flight_controller"] = fc
        out["arm"] = None
        out["ee_error_m"] = None
        out["loop"] = {"rate_hz": cfg.control.rate_hz, "running": False}
    else:
        st = loop.status
        tm = loop.timing
        out.update(
            state=str(st.state),
            reason=st.reason,
            hold_cause=st.hold_cause,
            phase=st.phase,
            t=_num(st.t),
            cycle=st.cycle,
        )
        to = cfg.timeouts
        fc.update(
            link=link_health(st.telemetry_age_s, to.telemetry_max_age_s, to.link_lost_s),
            telemetry_age_s=_num(st.telemetry_age_s),
            flight_mode=str(st.flight_mode),
            armed=st.armed,
            landed_state=st.landed_state,
        )
        out["flight_controller"] = fc
        out["arm"] = {
            "ok": st.arm_ok,
            "torque_on": st.torque_on,
            "stowed": st.stowed,
            "read_failures": loop.arm_read_failures,
            "read_failures_longest": loop.arm_read_failures_longest,
        }
        out["ee_error_m"] = _num(st.ee_error_m)
        out["loop"] = {
            "rate_hz": cfg.control.rate_hz,
            "running": st.running,
            "cycles": tm.cycles,
            "overruns": tm.overruns,
            "lateness_ms": _ms(tm.lateness),
            "compute_ms": _ms(tm.compute),
            "io_ms": _ms(tm.io),
        }
    ev = app.last_failsafe
    out["last_failsafe"] = (
        None
        if ev is None
        else {"t": _num(ev.t), "reason": ev.reason, "state": str(ev.state), "time_utc": app.last_failsafe_utc}
    )
    out["log"] = None
    if app.log_path is not None:
        try:
            size = os.stat(app.log_path).st_size
        except OSError:
            size = None
        w = app.log
        out["log"] = {
            "path": str(app.log_path),
            "size_bytes": size,
            "dropped": w.dropped if w is not None else 0,
            "failed": w.failure if w is not None else None,
            "lost_after_failure": w.lost_after_failure if w is not None else 0,
        }
    try:
        du = shutil.disk_usage(cfg.log.dir)
        out["disk"] = {"path": cfg.log.dir, "free_bytes": du.free, "total_bytes": du.total}
    except OSError:
        out["disk"] = {"path": cfg.log.dir, "free_bytes": None, "total_bytes": None}
    out["live"] = live_url
    return out


class StatusServer:
    """Serve ``snapshot_fn()`` as JSON to every client of the Unix socket ``path``.

    Parameters
    ----------
    path : str
        The socket's path (``status.socket``).
    snapshot_fn : callable
        Builds the snapshot (called on the event loop, once per client).

    Attributes
    ----------
    served : int
        Snapshots sent.
    """

    def __init__(self, path: str, snapshot_fn: Callable[[], dict[str, Any]]) -> None:
        self.path = path
        self.snapshot_fn = snapshot_fn
        self.served = 0
        self._server: asyncio.AbstractServer | None = None
        self._ino: int | None = None

    async def start(self) -> str:
        """Bind and listen; "" when serving, else the problem in one line (nothing is served then)."""
        path = Path(self.path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o750)
        except OSError as err:
            return f"cannot create {path.parent}: {err.strerror}"
        if path.exists() or path.is_symlink():
            if not stat.S_ISSOCK(path.lstat().st_mode):
                return f"{path} exists and is not a socket"
            if _answers(str(path)):
                return f"another companion serves {path}"
            with contextlib.suppress(FileNotFoundError):
                path.unlink()  # left by a process that died
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            sock.bind(str(tmp))
            os.chmod(tmp, SOCKET_MODE)  # before it has its name: never visible with a wider mode
            os.replace(tmp, path)
            sock.listen(8)
            sock.setblocking(False)
            self._ino = os.stat(path).st_ino
            self._server = await asyncio.start_unix_server(self._handle, sock=sock)
        except OSError as err:
            sock.close()
            with contextlib.suppress(OSError):
                tmp.unlink()
            return f"cannot serve {path}: {err.strerror or err}"
        return ""

    async def close(self) -> None:
        """Stop serving and remove the socket (if it is still ours)."""
        if self._server is None:
            return
        self._server.close()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._server.wait_closed(), 1.0)
        self._server = None
        with contextlib.suppress(OSError):
            if os.stat(self.path).st_ino == self._ino:
                os.unlink(self.path)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            data = json.dumps(_finite(self.snapshot_fn()), allow_nan=False, default=str).encode() + b"\n"
        except Exception as err:  # noqa: BLE001 - a snapshot bug must not stop the process
            data = json.dumps({"schema": SNAPSHOT_SCHEMA, "error": f"{type(err).__name__}: {err}"}).encode() + b"\n"
        try:
            writer.write(data)
            await asyncio.wait_for(writer.drain(), WRITE_TIMEOUT_S)
            self.served += 1
        except (OSError, TimeoutError):
            pass
        finally:
            writer.close()
            with contextlib.suppress(OSError, TimeoutError):
                await asyncio.wait_for(writer.wait_closed(), WRITE_TIMEOUT_S)


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _answers(path: str) -> bool:
    """Whether a process accepts connections on the Unix socket ``path``."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(0.5)
    try:
        s.connect(path)
        return True
    except OSError:
        return False
    finally:
        s.close()
