"""companion.notify against a fake NOTIFY_SOCKET, and the watchdog contract of a control loop.

`NotifyCapture` plays systemd's side: an AF_UNIX/SOCK_DGRAM socket bound in the
test's temporary directory (or in the abstract namespace) that records every
datagram with its arrival time and the sender's pid (SO_PASSCRED, as systemd
does for ``NotifyAccess=main``).

`check_watchdog_contract` is the check the issue asks of the runtime, written
against three callables so it can be pointed at any loop: ``start()`` (the loop
begins ticking and is expected to send READY=1, WATCHDOG=1 from its tick and
STATUS= about once a second), ``stall(seconds)`` (the loop's own tick blocks for
that long, starting within a cycle or two) and ``stop()``. Here it runs against
`FixedRateLoop`, a minimal stand-in of the runtime's control thread; for the real
runtime, ``ControlLoop.start``, a stalling arm link (``test_runtime_loop.StallingArmLink``) and
``ControlLoop.stop`` fit (tests/ is on sys.path under pytest: ``from test_notify import NotifyCapture,
check_watchdog_contract``).
"""

from __future__ import annotations

import itertools
import os
import socket
import statistics
import struct
import tempfile
import threading
import time
import uuid
from pathlib import Path

import pytest

from companion import notify
from companion.notify import Notifier, notify_address, watchdog_interval_s

# ---------------------------------------------------------------------- systemd's side


class NotifyCapture:
    """A fake ``$NOTIFY_SOCKET``: records ``(t_monotonic, sender_pid, text)`` of every datagram.

    Parameters
    ----------
    address : str
        A file-system path, or ``@name`` for the abstract namespace.
    """

    def __init__(self, address: str) -> None:
        self.address = address
        self.messages: list[tuple[float, int, str]] = []
        self._lock = threading.Lock()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self._sock.bind(notify_address(address))
        self._sock.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._recv, name="notify-capture", daemon=True)
        self._thread.start()

    @classmethod
    def in_dir(cls, directory: Path) -> NotifyCapture:
        """Bound at ``directory/notify.sock`` (a shorter temporary directory if that path is too long)."""
        path = Path(directory) / "notify.sock"
        if len(os.fsencode(path)) >= 100:  # sun_path holds 108 bytes
            path = Path(tempfile.mkdtemp(prefix="ntf")) / "notify.sock"
        return cls(str(path))

    def _recv(self) -> None:
        ucred = struct.calcsize("3i")
        while not self._stop.is_set():
            try:
                data, anc, _flags, _addr = self._sock.recvmsg(4096, socket.CMSG_SPACE(ucred))
            except TimeoutError:
                continue
            except OSError:
                return
            t = time.monotonic()
            pid = -1
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                    pid = struct.unpack("3i", payload[:ucred])[0]
            with self._lock:
                self.messages.append((t, pid, data.decode()))

    def env(self, **extra: str) -> dict[str, str]:
        """The environment systemd would give the service."""
        return {"NOTIFY_SOCKET": self.address, **extra}

    def lines(self, key: str) -> list[tuple[float, str]]:
        """``(t, value)`` of every ``KEY=value`` line received, in order."""
        with self._lock:
            msgs = list(self.messages)
        out = []
        for t, _pid, text in msgs:
            for line in text.split("\n"):
                k, _, v = line.partition("=")
                if k == key:
                    out.append((t, v))
        return out

    def times(self, key: str, value: str | None = None) -> list[float]:
        return [t for t, v in self.lines(key) if value is None or v == value]

    def wait_for(self, key: str, value: str | None = None, count: int = 1, timeout: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.times(key, value)) >= count:
                return True
            time.sleep(0.005)
        return False

    def pids(self) -> set[int]:
        with self._lock:
            return {pid for _t, pid, _text in self.messages}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sock.close()
        if not self.address.startswith("@"):
            Path(self.address).unlink(missing_ok=True)


@pytest.fixture
def capture(tmp_path):
    cap = NotifyCapture.in_dir(tmp_path)
    yield cap
    cap.close()


# ---------------------------------------------------------------------- a control loop stand-in


class FixedRateLoop:
    """The shape of the runtime's control thread: absolute deadlines, notifications from its own tick.

    ``ready()`` on the first tick; ``watchdog()`` every ``notifier.watchdog_every(rate_hz)``
    cycles (``pacing="cycles"``) or ``watchdog_tick(now_ns)`` every cycle (``pacing="time"``);
    ``status()`` every ``rate_hz`` cycles (1 Hz). ``stall(seconds)``: the next tick blocks.
    """

    def __init__(self, notifier: Notifier, rate_hz: float = 100.0, pacing: str = "cycles") -> None:
        self.n = notifier
        self.rate_hz = rate_hz
        self.pacing = pacing
        self.cycles = 0
        self.stall_started: float | None = None
        self._stall_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stall(self, seconds: float) -> None:
        self._stall_s = seconds

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        period = int(1e9 / self.rate_hz)
        every = self.n.watchdog_every(self.rate_hz)
        status_every = max(1, int(self.rate_hz))
        start = time.perf_counter_ns()
        k = 0
        while not self._stop.is_set():
            deadline = start + k * period
            now = time.perf_counter_ns()
            if deadline > now:
                time.sleep((deadline - now) * 1e-9)
            now = time.perf_counter_ns()
            if now - deadline > period:  # overrun: skip to the next deadline, as the runtime does
                k = (now - start) // period + 1
                continue
            if self._stall_s:  # the tick itself blocks: nothing may ping meanwhile
                s, self._stall_s = self._stall_s, 0.0
                self.stall_started = time.monotonic()
                time.sleep(s)
            if self.cycles == 0:
                self.n.ready()
            if self.pacing == "time":
                self.n.watchdog_tick(now)
            elif every and self.cycles % every == 0:
                self.n.watchdog()
            if self.cycles % status_every == 0:
                self.n.status(f"tracking | fc ok | arm ok | cycle {self.cycles}")
            self.cycles += 1
            k += 1


# ---------------------------------------------------------------------- the contract


def check_watchdog_contract(
    capture: NotifyCapture,
    start,
    stall,
    stop,
    *,
    interval_s: float,
    rate_hz: float,
    run_s: float = 2.5,
    stall_s: float = 1.0,
    status_period_s: float | None = 1.0,
) -> dict:
    """Run a loop under a fake NOTIFY_SOCKET and check READY, the WATCHDOG interval, STATUS and the stall.

    Parameters
    ----------
    capture : NotifyCapture
        The loop's notifier must send to it (``Notifier.from_env(capture.env(WATCHDOG_USEC=...))``).
    start, stall, stop : callables
        ``start()``; ``stall(seconds)`` blocks the loop's own tick for ``seconds``,
        starting within a couple of cycles; ``stop()``.
    interval_s : float
        The expected ping interval (``WATCHDOG_USEC / 2``).
    rate_hz : float
        The loop's rate (for the grace at the start of the stall).
    status_period_s : float or None
        Expected STATUS period; None skips that check.

    Returns
    -------
    dict
        The measured intervals (for the failure message or a report).
    """
    t_start = time.monotonic()
    start()
    try:
        assert capture.wait_for("READY", "1", timeout=5.0), "no READY=1 within 5 s of start"
        time.sleep(run_s)
        t_req = time.monotonic()
        stall(stall_s)
        time.sleep(stall_s + 2 * interval_s + 0.3)
    finally:
        stop()
    pings = capture.times("WATCHDOG", "1")
    ready = capture.times("READY", "1")
    stats: dict = {"pings": len(pings)}
    assert len(ready) == 1, f"READY=1 sent {len(ready)} times"
    assert ready[0] >= t_start
    before = [t for t in pings if t < t_req]
    iv = [b - a for a, b in itertools.pairwise(before)]
    assert len(iv) >= run_s / interval_s - 3, f"too few WATCHDOG=1 before the stall: {len(before)}"
    med = statistics.median(iv)
    stats.update(median_s=med, max_s=max(iv), min_s=min(iv), n_intervals=len(iv))
    assert abs(med - interval_s) <= 0.1 * interval_s, f"median WATCHDOG interval {med:.4f} s, expected {interval_s} s"
    assert max(iv) <= 1.5 * interval_s, f"longest WATCHDOG gap before the stall {max(iv):.3f} s ({stats})"
    assert min(iv) >= 0.5 * interval_s, f"WATCHDOG=1 too often: {min(iv):.3f} s ({stats})"
    # During the stall: the tick blocks within a couple of cycles of the request; nothing may ping then.
    grace = 3.0 / rate_hz + 0.02
    during = [t for t in pings if t_req + grace < t < t_req + stall_s - 0.02]
    stats["during_stall"] = len(during)
    assert not during, f"WATCHDOG=1 arrived during the stall, at {[round(t - t_req, 3) for t in during]} s"
    gaps = [b - a for a, b in itertools.pairwise(pings) if b > t_req]
    stats["stall_gap_s"] = max(gaps) if gaps else None
    assert gaps and max(gaps) >= stall_s - grace, f"no gap of the stall's length in the pings ({stats})"
    # Afterwards the pings resume.
    after = [t for t in pings if t > t_req + stall_s]
    assert after and after[0] <= t_req + stall_s + interval_s + 0.2, "WATCHDOG=1 did not resume after the stall"
    if status_period_s is not None:
        st = [t for t in capture.times("STATUS") if t < t_req]
        assert len(st) >= int(run_s / status_period_s), f"only {len(st)} STATUS= lines in {run_s} s"
        if len(st) >= 2:
            siv = statistics.median(b - a for a, b in itertools.pairwise(st))
            assert abs(siv - status_period_s) <= 0.2 * status_period_s, f"STATUS every {siv:.3f} s"
    assert capture.pids() == {os.getpid()}, "notifications must come from the main process (NotifyAccess=main)"
    return stats


@pytest.mark.parametrize("pacing", ["cycles", "time"])
def test_watchdog_from_the_loop_tick_and_silent_while_stalled(capture, pacing):
    interval = 0.2
    n = Notifier.from_env(capture.env(WATCHDOG_USEC=str(int(2 * interval * 1e6)), WATCHDOG_PID=str(os.getpid())))
    assert n.watchdog_interval_s() == pytest.approx(interval)
    assert n.watchdog_every(100.0) == 20
    loop = FixedRateLoop(n, rate_hz=100.0, pacing=pacing)
    stats = check_watchdog_contract(capture, loop.start, loop.stall, loop.stop, interval_s=interval, rate_hz=100.0)
    assert loop.stall_started is not None
    assert n.errors == 0, n.last_error
    assert stats["during_stall"] == 0


# ---------------------------------------------------------------------- the protocol


def test_ready_status_watchdog_stopping_arrive(capture):
    n = Notifier.from_env(capture.env())
    assert n.enabled
    assert n.ready()
    assert n.status("standby: flight controller not found at serial:///dev/ttyAMA0:921600, retrying")
    assert n.watchdog()
    assert n.stopping("stopping: SIGTERM")
    assert capture.wait_for("STOPPING", "1")
    with capture._lock:
        texts = [m[2] for m in capture.messages]
    assert texts == [
        "READY=1",
        "STATUS=standby: flight controller not found at serial:///dev/ttyAMA0:921600, retrying",
        "WATCHDOG=1",
        "STOPPING=1\nSTATUS=stopping: SIGTERM",
    ]
    assert n.sent == 4 and n.errors == 0


def test_status_is_one_line_and_ready_can_carry_status(capture):
    n = Notifier.from_env(capture.env())
    n.ready(status="ready | fc ok")
    n.status("failsafe:\nstale telemetry\r(0.3 s)")
    assert capture.wait_for("STATUS", count=2)
    assert [v for _t, v in capture.lines("STATUS")] == ["ready | fc ok", "failsafe: stale telemetry (0.3 s)"]
    assert capture.times("READY", "1")


def test_send_many_lines_in_one_datagram(capture):
    n = Notifier.from_env(capture.env())
    assert n.send("STATUS=x", "EXTEND_TIMEOUT_USEC=5000000")
    assert capture.wait_for("EXTEND_TIMEOUT_USEC")
    with capture._lock:
        assert capture.messages[0][2] == "STATUS=x\nEXTEND_TIMEOUT_USEC=5000000"


def test_abstract_namespace_socket():
    name = f"@aerial-companion-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    cap = NotifyCapture(name)
    try:
        assert notify_address(name) == b"\0" + name[1:].encode()
        n = Notifier.from_env(cap.env())
        assert n.enabled and n.address == b"\0" + name[1:].encode()
        assert n.ready() and n.watchdog()
        assert cap.wait_for("WATCHDOG", "1")
        assert cap.times("READY", "1")
    finally:
        cap.close()


def test_notifications_from_any_thread_carry_the_main_pid(capture):
    n = Notifier.from_env(capture.env())
    th = threading.Thread(target=lambda: [n.watchdog() for _ in range(5)])
    th.start()
    th.join()
    assert capture.wait_for("WATCHDOG", "1", count=5)
    assert capture.pids() == {os.getpid()}


def test_no_op_without_notify_socket(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    n = Notifier.from_env()
    assert not n.enabled
    assert not n.ready() and not n.status("x") and not n.watchdog() and not n.stopping()
    assert not n.watchdog_tick(time.perf_counter_ns())
    assert n.sent == 0 and n.errors == 0 and n.last_error == ""
    d = Notifier.disabled()
    assert not d.enabled and not d.watchdog() and d.watchdog_interval_s() is None


def test_unusable_address_is_a_no_op_with_a_reason():
    n = Notifier.from_env({"NOTIFY_SOCKET": "vsock:2:1234"})
    assert not n.enabled and not n.ready()
    assert "unsupported" in n.last_error
    assert notify_address("relative/path") is None and notify_address("@") is None and notify_address("") is None


def test_watchdog_interval_from_watchdog_usec():
    me = os.getpid()
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(me)}) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(me + 1)}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "x"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "abc"}) is None
    assert watchdog_interval_s({}) is None
    n = Notifier.from_env({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(me + 1)})
    assert n.watchdog_interval_s() is None and n.watchdog_every(100) is None
    n = Notifier.from_env({"WATCHDOG_USEC": "2000000"})
    assert n.watchdog_interval_s() == 1.0
    assert n.watchdog_every(100.0) == 100
    assert n.watchdog_every(0.5) == 1


def test_unset_environment(monkeypatch, capture):
    monkeypatch.setenv("NOTIFY_SOCKET", capture.address)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    n = Notifier.from_env(unset_environment=True)
    assert n.enabled and n.watchdog_interval_s() == 1.0
    assert "NOTIFY_SOCKET" not in os.environ and "WATCHDOG_USEC" not in os.environ and "WATCHDOG_PID" not in os.environ
    assert n.watchdog()


def test_watchdog_tick_pings_once_per_interval(capture):
    n = Notifier.from_env(capture.env(WATCHDOG_USEC="200000"))  # interval 0.1 s
    t0 = 1_000_000_000
    assert n.watchdog_tick(t0)  # the first call pings
    assert not n.watchdog_tick(t0 + 50_000_000)
    assert not n.watchdog_tick(t0 + 99_999_999)
    assert n.watchdog_tick(t0 + 100_000_000)
    assert not n.watchdog_tick(t0 + 150_000_000)
    assert n.watchdog_tick(t0 + 1_000_000_000)  # after a stall: at once
    assert capture.wait_for("WATCHDOG", "1", count=3)


def test_watchdog_never_blocks_nor_raises_when_systemd_does_not_read(tmp_path):
    """A receiver that never reads: the queue fills, sends fail fast with EAGAIN, errors are counted."""
    path = str(tmp_path / "n.sock") if len(str(tmp_path)) < 90 else tempfile.mkdtemp() + "/n.sock"
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(path)
    try:
        n = Notifier.from_env({"NOTIFY_SOCKET": path})
        t0 = time.perf_counter()
        results = [n.watchdog() for _ in range(3000)]
        dt = time.perf_counter() - t0
        assert results[0] is True
        assert not all(results), "the receive queue should have filled up"
        assert n.errors == results.count(False) and n.sent == results.count(True)
        assert "send" in n.last_error
        assert dt < 1.0, f"3000 pings took {dt:.3f} s"
    finally:
        rx.close()


def test_watchdog_cost_is_small(capture):
    n = Notifier.from_env(capture.env())
    t0 = time.perf_counter_ns()
    for _ in range(200):
        n.watchdog()
    per = (time.perf_counter_ns() - t0) / 200
    assert per < 200_000, f"a ping costs {per / 1e3:.1f} us"


def test_reconnects_after_the_socket_was_rebound(tmp_path, monkeypatch):
    """systemd re-executed (daemon-reexec) rebinds its socket: sends fail, count, then reconnect."""
    monkeypatch.setattr(notify, "RECONNECT_S", 0.0)
    cap = NotifyCapture.in_dir(tmp_path)
    address = cap.address
    n = Notifier.from_env(cap.env())
    assert n.watchdog()
    assert cap.wait_for("WATCHDOG", "1")
    cap.close()
    assert not n.watchdog()  # peer gone: ECONNREFUSED, counted
    assert n.errors >= 1
    cap2 = NotifyCapture(address)
    try:
        ok = False
        for _ in range(5):
            ok = n.watchdog() or ok
        assert ok, n.last_error
        assert cap2.wait_for("WATCHDOG", "1")
    finally:
        cap2.close()


def test_missing_socket_at_start_counts_an_error_and_never_raises(tmp_path):
    n = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "absent.sock")})
    assert n.enabled
    assert n.errors == 1 and "connect" in n.last_error
    assert not n.ready() and not n.watchdog()


def test_close_makes_it_a_no_op(capture):
    n = Notifier.from_env(capture.env())
    n.close()
    assert not n.enabled and not n.watchdog() and not n.status("x")
