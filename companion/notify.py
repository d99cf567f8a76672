"""systemd's notify protocol (``sd_notify``), implemented directly: READY, STATUS, WATCHDOG, STOPPING.

The protocol
------------
A service started with ``Type=notify`` finds the address of systemd's
notification socket in ``$NOTIFY_SOCKET``: a file-system path (``/run/systemd/notify``)
or, starting with ``@``, a name in the abstract namespace (the ``@`` stands for
a leading NUL byte). A notification is one ``AF_UNIX``/``SOCK_DGRAM`` datagram of
newline-separated ``KEY=VALUE`` lines (``READY=1``, ``STATUS=...``, ``WATCHDOG=1``,
``STOPPING=1``). systemd learns who sent it from the kernel (``SO_PASSCRED``);
with ``NotifyAccess=main`` any thread of the main process may send. When the unit
has ``WatchdogSec=``, systemd sets ``$WATCHDOG_USEC`` (the period) and
``$WATCHDOG_PID`` (the process meant) and kills the service if no ``WATCHDOG=1``
arrives within a period; it recommends pinging at half the period.

Why no library
--------------
The whole protocol is one ``sendto()`` of a few bytes. ``python-systemd`` (the
``systemd.daemon.notify`` binding) is a C extension that needs the libsystemd
headers and a compiler on the board to install from PyPI; ``sdnotify`` (pure
Python) has been unmaintained since 2018 and opens nothing more than this module
does. Neither offers the two things this module is for: a socket connected once
and sent on without blocking (the control loop must never wait for systemd), and
errors counted instead of raised (a lost ping must not stop the loop).

The contract with the runtime
-----------------------------
- ``notifier = Notifier.from_env()`` once at start-up. Without ``$NOTIFY_SOCKET``
  (a terminal, the tests, SITL) every method is a no-op that returns False.
- ``notifier.ready()`` once the process is up and its loop runs: the config is
  loaded, the log directory is writable and the arm is open (the checks that exit
  with code 2), and the control loop ticks. **Not** when the links are healthy: a
  flight controller that boots late leaves the process in ``standby`` for as long
  as it takes; systemd must not time the start out (``TimeoutStartSec=``) and
  restart it into its start limit.
- ``notifier.watchdog()`` from the control thread's own tick, so that a stalled
  loop is what stops the pings (not a helper thread that keeps pinging while the
  loop is stuck). Either every ``notifier.watchdog_every(rate_hz)`` cycles, or
  ``notifier.watchdog_tick(now_ns)`` once per cycle, which pings when
  `watchdog_interval_s` has passed since the last ping (one comparison
  otherwise). The tick version keeps the interval in wall time when cycles are
  skipped after overruns; with the cycle count, a loop that skips every other
  deadline would ping at the full period and be killed. The cost of a ping is
  one non-blocking ``send()`` on a connected socket (a few microseconds); it
  never blocks and never raises.
- ``notifier.status(text)`` about once a second (from the control thread or the
  asyncio side: every method is safe to call from any thread): the state
  machine's state and the link health; ``systemctl status`` shows the newest line.
- ``notifier.stopping()`` when the shutdown begins (SIGTERM, or a stop of its
  own). systemd then stops enforcing the watchdog and gives the shutdown
  ``TimeoutStopSec=`` to finish.
"""

from __future__ import annotations

import errno
import os
import socket
import threading
import time
from collections.abc import Mapping

RECONNECT_S = 1.0
"""After a failed send, try to connect the socket again at most this often [s]."""

_RECONNECT_ERRNOS = frozenset(
    {errno.ECONNREFUSED, errno.ENOENT, errno.ENOTCONN, errno.EDESTADDRREQ, errno.EPIPE, errno.EBADF}
)
"""Send errors after which the peer is gone (systemd re-executed, socket rebound): connect again."""


def notify_address(value: str | None) -> str | bytes | None:
    """The socket address of a ``$NOTIFY_SOCKET`` value, or None if it is unset or unusable.

    ``/path`` is a file-system socket; ``@name`` the abstract socket ``"\\0name"``
    (returned as bytes). Anything else (relative paths, ``vsock:`` addresses of
    virtual machines) gives None.
    """
    if not value:
        return None
    if value.startswith("@"):
        if len(value) < 2:
            return None
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    return None


def watchdog_interval_s(environ: Mapping[str, str] | None = None, pid: int | None = None) -> float | None:
    """How often to send ``WATCHDOG=1`` [s]: half of ``$WATCHDOG_USEC``, or None.

    None when the unit has no watchdog (``$WATCHDOG_USEC`` unset, 0 or not a
    number) or the watchdog is meant for another process (``$WATCHDOG_PID`` set
    and not ``pid``, by default ``os.getpid()``: e.g. a child that inherited the
    environment).
    """
    env = os.environ if environ is None else environ
    raw = env.get("WATCHDOG_USEC", "")
    try:
        usec = int(raw)
    except ValueError:
        return None
    if usec <= 0:
        return None
    wpid = env.get("WATCHDOG_PID", "")
    if wpid:
        try:
            if int(wpid) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            return None
    return usec / 2e6


class Notifier:
    """Sends notifications to systemd (see the module docstring for the contract).

    Parameters
    ----------
    address : str, bytes or None
        The socket address (`notify_address`); None makes every method a no-op.
    watchdog_interval : float or None
        Ping interval [s] (`watchdog_interval_s`); None: the unit has no watchdog.

    Attributes
    ----------
    address : str, bytes or None
    sent : int
        Datagrams sent.
    errors : int
        Sends that failed (counted, never raised).
    last_error : str
        The newest failure, "" if none.
    """

    def __init__(self, address: str | bytes | None, *, watchdog_interval: float | None = None) -> None:
        self.address = address
        self._interval = watchdog_interval
        self._interval_ns = int(watchdog_interval * 1e9) if watchdog_interval else 0
        self._next_ping_ns = 0
        self.sent = 0
        self.errors = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()  # (re)connecting only; sends do not take it
        self._next_connect = 0.0
        if address is not None and not self._connect():
            self.errors += 1  # the first send tries again (the socket may appear later)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, *, unset_environment: bool = False) -> Notifier:
        """The notifier of this process: ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC``, ``$WATCHDOG_PID``.

        No-op when ``$NOTIFY_SOCKET`` is unset (not started by systemd). With
        ``unset_environment`` the three variables are removed from ``os.environ``
        afterwards, so that child processes do not notify in our name.
        """
        env = os.environ if environ is None else environ
        raw = env.get("NOTIFY_SOCKET")
        address = notify_address(raw)
        n = cls(address, watchdog_interval=watchdog_interval_s(env))
        if raw and address is None:
            n.last_error = f"unsupported NOTIFY_SOCKET address {raw!r}"
        if unset_environment and environ is None:
            for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(key, None)
        return n

    @classmethod
    def disabled(cls) -> Notifier:
        """A notifier that sends nothing (tests, simulation)."""
        return cls(None)

    @property
    def enabled(self) -> bool:
        """True if there is a socket to send to."""
        return self.address is not None

    # ------------------------------------------------------------------ the messages

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (optionally with a ``STATUS=``): the process is up and its loop runs."""
        lines = ["READY=1"]
        if status is not None:
            lines.append("STATUS=" + _one_line(status))
        return self.send(*lines)

    def status(self, text: str) -> bool:
        """``STATUS=text`` (newlines become spaces): shown by ``systemctl status``."""
        return self.send("STATUS=" + _one_line(text))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: call from the control loop's own tick (module docstring).

        One non-blocking ``send()``; never blocks, never raises (failures count in
        `errors`). Returns True if the datagram went out.
        """
        sock = self._sock
        if sock is None:
            return self._send_slow(b"WATCHDOG=1")
        try:
            sock.send(b"WATCHDOG=1")
        except OSError as err:
            self._failed(err)
            return False
        self.sent += 1
        return True

    def watchdog_tick(self, now_ns: int) -> bool:
        """Call once per control cycle with ``time.perf_counter_ns()``; pings when one is due.

        Due = `watchdog_interval_s` since the previous ping (the first call pings).
        Returns True if it pinged. Without a watchdog it does nothing.
        """
        if not self._interval_ns or now_ns < self._next_ping_ns:
            return False
        due = self._next_ping_ns + self._interval_ns
        # On schedule: the next ping is one interval after this one was due (no drift by a cycle per
        # ping); after a stall or on the first call: one interval from now.
        self._next_ping_ns = due if due > now_ns else now_ns + self._interval_ns
        return self.watchdog()

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` (optionally with a ``STATUS=``): the shutdown has begun."""
        lines = ["STOPPING=1"]
        if status is not None:
            lines.append("STATUS=" + _one_line(status))
        return self.send(*lines)

    def send(self, *lines: str) -> bool:
        """Any notification: ``send("READY=1", "STATUS=up")`` sends one datagram of those lines."""
        if self.address is None or not lines:
            return False
        data = "\n".join(lines).encode("utf-8", "replace")
        sock = self._sock
        if sock is None:
            return self._send_slow(data)
        try:
            sock.send(data)
        except OSError as err:
            self._failed(err)
            return False
        self.sent += 1
        return True

    # ------------------------------------------------------------------ the watchdog's period

    def watchdog_interval_s(self) -> float | None:
        """Ping interval [s]: half of the unit's ``WatchdogSec=``; None without a watchdog."""
        return self._interval

    def watchdog_every(self, rate_hz: float) -> int | None:
        """Cycles between pings for a loop at ``rate_hz`` (at least 1); None without a watchdog."""
        if self._interval is None:
            return None
        return max(1, int(self._interval * rate_hz))

    def close(self) -> None:
        """Close the socket; later calls are no-ops that return False."""
        with self._lock:
            sock, self._sock = self._sock, None
            self.address = None
        if sock is not None:
            sock.close()

    # ------------------------------------------------------------------ internals

    def _connect(self) -> bool:
        """(Re)connect, at most every `RECONNECT_S`; never blocks (a connect of a UNIX datagram socket).

        Returns False (and sets `last_error` on a real failure) if not connected now; the caller counts.
        """
        if not self._lock.acquire(blocking=False):
            return False
        try:
            if self.address is None:
                return False
            now = time.monotonic()
            if now < self._next_connect:
                return False
            self._next_connect = now + RECONNECT_S
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            try:
                sock.setblocking(False)
                sock.connect(self.address)
            except OSError as err:
                sock.close()
                self.last_error = f"connect {self.address!r}: {err}"
                return False
            old, self._sock = self._sock, sock
            if old is not None:
                old.close()
            return True
        finally:
            self._lock.release()

    def _send_slow(self, data: bytes) -> bool:
        """No connected socket: try to connect (rate-limited), then send."""
        if self.address is None:
            return False
        if not self._connect():
            self.errors += 1
            return False
        sock = self._sock
        try:
            sock.send(data)  # type: ignore[union-attr]  # None (closed meanwhile): AttributeError, below
        except (OSError, AttributeError) as err:
            self._failed(err if isinstance(err, OSError) else OSError(str(err)))
            return False
        self.sent += 1
        return True

    def _failed(self, err: OSError) -> None:
        self.errors += 1
        self.last_error = f"send: {err}"
        if err.errno in _RECONNECT_ERRNOS:
            self._sock = None  # the next send connects again (rate-limited); the old socket is left to GC

    def __repr__(self) -> str:
        return (
            f"Notifier(address={self.address!r}, watchdog_interval={self._interval}, sent={self.sent}, "
            f"errors={self.errors})"
        )


def _one_line(text: str) -> str:
    return str(text).replace("\r", " ").replace("\n", " ")
