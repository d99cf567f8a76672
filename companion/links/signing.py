"""MAVLink 2 message signing on the autopilot link, in front of MAVSDK (which can neither sign nor verify).

MAVSDK 4.x has no signing: its C++ API and the ``mavsdk`` 4.1 Python binding expose no key, no
``mavlink_signing_t`` and no accept-unsigned callback (``libcmavsdk`` exports none; MAVSDK issue
1060, 2020: "not planned"). A MAVLink C library without a signing struct on the channel accepts a
signed frame without checking it. So the signing sits in front of MAVSDK, as a proxy thread in the
companion process (:class:`SigningProxy`):

    autopilot (serial or UDP)  <->  SigningProxy  <->  127.0.0.1 loopback  <->  MAVSDK (udpin)

- Autopilot -> MAVSDK: each frame's signature is checked (HMAC-SHA-256 of the key and the frame,
  first 48 bits, and the timestamp rules below); a frame that is unsigned, MAVLink 1, signed with
  another key or replayed is dropped and counted (:class:`LinkStats`); a good one is passed on as it
  came. There is no accept-unsigned list: PX4 exempts HEARTBEAT and RADIO_STATUS on its side, but an
  unsigned HEARTBEAT as system 1 is exactly what the companion must not believe.
- MAVSDK -> autopilot: each MAVLink 2 frame is signed (:func:`sign_frame`) with our link id and a
  timestamp that follows the wall clock and grows by at least one per frame; MAVLink 1 frames
  (which cannot carry a signature) and unknown message ids are dropped and counted.
- Only MAVSDK's own socket may talk to the proxy's loopback side; on ``udpin`` the autopilot's
  address is learnt from the first frame that verifies, never from an unsigned one.

Timestamps (MAVLink spec, "Message Signing"): 48 bits, 10 us units since 2015-01-01T00:00:00 UTC.
Per stream (link id, system, component) a timestamp must be newer than the last one accepted; a new
stream is accepted if it is at most one minute behind our current timestamp, which is the larger of
our wall clock and the newest timestamp accepted. The signature is checked before any timestamp is
stored, so a forged frame cannot advance a stream and lock the real sender out (pymavlink's
``check_signature`` stores first).

The key file (:func:`read_key_file`): the 32-byte secret, either as 32 raw bytes or as 64 hex digits
(one line), in a regular file owned by the service user with no group/other permission bits
(mode 0600 or 0400). All zeros is refused (SETUP_SIGNING with a zero key means "signing off").
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import logging
import os
import select
import socket
import stat
import struct
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

KEY_BYTES = 32
"""Length of a MAVLink 2 signing key [bytes]."""
EPOCH_2015_S = 1420070400
"""Unix time of 2015-01-01T00:00:00 UTC, the signing timestamp's epoch [s]."""
TICKS_PER_S = 100_000
"""Signing timestamp units per second (10 us)."""
REPLAY_WINDOW_TICKS = 60 * TICKS_PER_S
"""How far behind our current timestamp a new stream may start (one minute) [10 us]."""
IFLAG_SIGNED = 0x01
STX_V1, STX_V2 = 0xFE, 0xFD
HEADER_V2, HEADER_V1 = 10, 6
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
UDP_SCHEMES = ("udpin", "udp", "udpout")

REASONS = ("unsigned", "mavlink1", "bad signature", "replayed", "stale", "garbage")
"""Why a frame from the autopilot was dropped (keys of :attr:`LinkStats.dropped`)."""


class KeyFileError(Exception):
    """The key file cannot be used: missing, unreadable, wrong owner or mode, wrong content."""


def read_key_file(path: str) -> bytes:
    """The 32-byte signing key in ``path``, after checking the file (see the module docstring).

    Parameters
    ----------
    path : str
        The key file: 32 raw bytes, or 64 hex digits (surrounding whitespace allowed).

    Returns
    -------
    bytes
        The key, shape (32,).

    Raises
    ------
    KeyFileError
        With one line saying what is wrong and how to fix it.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        what = {errno.ENOENT: "no such file", errno.EACCES: "permission denied", errno.ELOOP: "a symbolic link"}
        raise KeyFileError(f"{path}: {what.get(e.errno or 0, e.strerror or str(e))}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"{path}: not a regular file")
        if st.st_mode & 0o077:
            raise KeyFileError(
                f"{path}: mode {stat.S_IMODE(st.st_mode):04o} lets group or others read it; chmod 600 {path}"
            )
        if st.st_uid != os.geteuid():
            raise KeyFileError(f"{path}: owned by uid {st.st_uid}, not by this user (uid {os.geteuid()}); chown it")
        data = os.read(fd, 4096)
    finally:
        os.close(fd)
    return parse_key(data, path)


def parse_key(data: bytes, where: str = "key") -> bytes:
    """32 raw bytes or 64 hex digits -> the 32-byte key; ``KeyFileError`` otherwise."""
    if len(data) == KEY_BYTES:
        key = bytes(data)
    else:
        text = data.strip()
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_BYTES:
            raise KeyFileError(
                f"{where}: {len(data)} bytes, neither 32 raw bytes nor 64 hex digits "
                "(make one: (umask 077; head -c 32 /dev/urandom > FILE))"
            )
    if not any(key):
        raise KeyFileError(f"{where}: the all-zero key means 'signing off' (SETUP_SIGNING); make a random one")
    return key


def write_key_file(path: str, key: bytes | None = None) -> bytes:
    """Create ``path`` (mode 0600, must not exist) with ``key`` (random if None) as 64 hex digits."""
    key = os.urandom(KEY_BYTES) if key is None else parse_key(key)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, key.hex().encode() + b"\n")
    finally:
        os.close(fd)
    return key


def timestamp_now(unix_s: float | None = None) -> int:
    """The signing timestamp of ``unix_s`` (now by default) [10 us since 2015-01-01 UTC]."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - EPOCH_2015_S) * TICKS_PER_S))


def _crc_extra(msgid: int) -> int | None:
    from pymavlink.dialects.v20 import common

    cls = common.mavlink_map.get(msgid)
    return None if cls is None else int(cls.crc_extra)


def _x25(buf: bytes) -> int:
    from pymavlink.generator.mavcrc import x25crc

    return int(x25crc(buf).crc)


def sign_frame(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """``frame`` (one MAVLink 2 frame, signed or not) signed with ``key``.

    Sets the signed incompatibility flag, recomputes the CRC (it covers the flags) and appends link
    id, the 48-bit ``timestamp`` and the first 6 bytes of SHA-256(key + header + payload + CRC +
    link id + timestamp), as the MAVLink spec defines it.

    Raises
    ------
    ValueError
        A MAVLink 1 frame (no room for a signature) or an unknown message id (no CRC extra).
    """
    if not frame or frame[0] != STX_V2:
        raise ValueError("not a MAVLink 2 frame")
    plen = frame[1]
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    extra = _crc_extra(msgid)
    if extra is None:
        raise ValueError(f"unknown message id {msgid}")
    body = bytearray(frame[: HEADER_V2 + plen])
    body[2] |= IFLAG_SIGNED
    body += struct.pack("<H", _x25(bytes(body[1:]) + bytes([extra])))
    body += bytes([link_id & 0xFF]) + (timestamp & 0xFFFF_FFFF_FFFF).to_bytes(6, "little")
    body += hashlib.sha256(key + bytes(body)).digest()[:6]
    return bytes(body)


class Signer:
    """Signs outgoing frames: one link id, a timestamp from the wall clock, +1 at least per frame."""

    def __init__(self, key: bytes, link_id: int = 0) -> None:
        self.key = bytes(key)
        self.link_id = int(link_id) & 0xFF
        self.timestamp = 0

    def next_timestamp(self) -> int:
        self.timestamp = max(self.timestamp + 1, timestamp_now())
        return self.timestamp

    def sign(self, frame: bytes) -> bytes:
        return sign_frame(frame, self.key, self.link_id, self.next_timestamp())


class Verifier:
    """Checks incoming frames against the key and the spec's timestamp rules.

    :meth:`check` returns None for a frame to accept, else the reason (one of :data:`REASONS`).
    """

    def __init__(self, key: bytes) -> None:
        self.key = bytes(key)
        self.streams: dict[tuple[int, int, int], int] = {}  # (link id, sys, comp) -> newest timestamp
        self.newest = 0

    def check(self, frame: bytes) -> str | None:
        if frame[0] == STX_V1:
            return "mavlink1"
        if not frame[2] & IFLAG_SIGNED:
            return "unsigned"
        if len(frame) != HEADER_V2 + frame[1] + 2 + SIGNATURE_LEN:
            return "garbage"
        expect = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expect, frame[-6:]):
            return "bad signature"
        link_id = frame[-SIGNATURE_LEN]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replayed"
        elif ts + REPLAY_WINDOW_TICKS < max(self.newest, timestamp_now()):
            return "stale"
        self.streams[stream] = ts
        self.newest = max(self.newest, ts)
        return None


def frame_length(buf: bytes | bytearray, i: int) -> int:
    """Length of the frame starting at ``buf[i]`` (a start byte), from its header; 0 if not a start byte."""
    b = buf[i]
    if b == STX_V2:
        if len(buf) - i < 3:
            return -1  # header incomplete
        return HEADER_V2 + buf[i + 1] + 2 + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
    if b == STX_V1:
        if len(buf) - i < 2:
            return -1
        return HEADER_V1 + buf[i + 1] + 2
    return 0


def crc_ok(frame: bytes) -> bool:
    """The frame's CRC is right for a known message id (a real frame, not noise that starts with STX)."""
    if frame[0] == STX_V2:
        hl, msgid = HEADER_V2, frame[7] | (frame[8] << 8) | (frame[9] << 16)
    else:
        hl, msgid = HEADER_V1, frame[5]
    extra = _crc_extra(msgid)
    if extra is None:
        return False
    n = hl + frame[1]
    return struct.unpack_from("<H", frame, n)[0] == _x25(bytes(frame[1:n]) + bytes([extra]))


class Framer:
    """Splits a byte stream (serial reads or datagrams) into MAVLink frames; keeps a partial tail."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.skipped = 0  # bytes that started no frame

    def feed(self, data: bytes) -> list[bytes]:
        self.buf += data
        out: list[bytes] = []
        buf, i, n = self.buf, 0, len(self.buf)
        while i < n:
            length = frame_length(buf, i)
            if length == 0:
                i += 1
                self.skipped += 1
                continue
            if length < 0 or i + length > n:
                break
            out.append(bytes(buf[i : i + length]))
            i += length
        del buf[:i]
        if len(buf) > 4096:  # no frame is this long: noise
            self.skipped += len(buf)
            buf.clear()
        return out


@dataclass
class LinkStats:
    """What the proxy (or an observation window) saw on the autopilot side."""

    accepted: int = 0  # frames that verified and were passed to MAVSDK
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    signed_out: int = 0  # MAVSDK's frames signed and sent to the autopilot
    out_dropped: int = 0  # MAVSDK's frames that could not be signed (MAVLink 1, unknown id) or had no peer
    foreign_local: int = 0  # datagrams on the loopback side from anyone but MAVSDK
    last_drop: str = ""

    def as_dict(self) -> dict:
        return {
            "accepted": self.accepted,
            "dropped": {k: v for k, v in self.dropped.items() if v},
            "signed_out": self.signed_out,
            "out_dropped": self.out_dropped,
            "foreign_local": self.foreign_local,
        }


class Upstream:
    """The autopilot side of a MAVSDK URL: a UDP socket or a serial port, non-blocking.

    ``udpin://host:port`` (and ``udp://``) binds ``host:port`` and answers the peer learnt by
    :meth:`learn`; ``udpout://host:port`` sends to ``host:port`` from a free local port;
    ``serial://device[:baud]`` opens the port raw. TCP is not supported (say so).
    """

    def __init__(self, url: str) -> None:
        scheme, sep, rest = url.partition("://")
        self.url = url
        self.scheme = scheme
        self.peer: tuple[str, int] | None = None
        self.sock: socket.socket | None = None
        self.serial = None
        if scheme in UDP_SCHEMES:
            host, _, port = rest.rpartition(":")
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if scheme == "udpout":
                self.peer = (host, int(port))
                self.sock.bind(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            else:
                self.sock.bind((host, int(port)))
            self.sock.setblocking(False)
        elif scheme == "serial":
            import serial  # type: ignore[import-untyped]  # pyserial ships no stubs

            dev, _, baud = rest.partition(":")
            self.serial = serial.Serial(dev, int(baud) if baud else 57600, timeout=0, write_timeout=0)
        else:
            raise ValueError(f"MAVLink signing supports udpin/udpout/serial URLs, not {scheme}://")

    def fileno(self) -> int:
        if self.sock is not None:
            return self.sock.fileno()
        return int(self.serial.fileno())  # type: ignore[union-attr]

    def read(self) -> list[tuple[bytes, tuple[str, int] | None]]:
        """Whatever is waiting: (bytes, source address or None for serial)."""
        out: list[tuple[bytes, tuple[str, int] | None]] = []
        if self.sock is not None:
            while True:
                try:
                    data, addr = self.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ECONNREFUSED from an earlier send: like UDP
                    continue
                out.append((data, addr))
        else:
            data = self.serial.read(self.serial.in_waiting or 1)  # type: ignore[union-attr]
            if data:
                out.append((data, None))
        return out

    def learn(self, addr: tuple[str, int] | None) -> None:
        """The source of a frame that verified becomes the peer (udpin; PX4 answers its partner likewise)."""
        if addr is not None and self.scheme != "udpout":
            self.peer = addr

    def write(self, data: bytes) -> bool:
        try:
            if self.sock is not None:
                if self.peer is None:
                    return False
                self.sock.sendto(data, self.peer)
            else:
                self.serial.write(data)  # type: ignore[union-attr]
        except OSError:
            return False
        except Exception:  # noqa: BLE001 - pyserial's SerialTimeoutException: TX buffer full, like a lost frame
            return False
        return True

    def close(self) -> None:
        try:
            if self.sock is not None:
                self.sock.close()
            if self.serial is not None:
                self.serial.close()
        except Exception:  # noqa: BLE001
            pass


def free_loopback_port() -> int:
    """A UDP port on 127.0.0.1 free right now (for MAVSDK's ``udpin``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SigningProxy:
    """The signing layer between the autopilot link (``url``) and MAVSDK (:attr:`mavsdk_url`).

    Parameters
    ----------
    url : str
        The autopilot's MAVSDK URL (``udpin``/``udp``/``udpout``/``serial``).
    key : bytes
        The 32-byte shared secret.
    link_id : int
        Our signing link id (0..255) in the frames we sign.
    """

    def __init__(self, url: str, key: bytes, link_id: int = 0) -> None:
        self.url = url
        self.signer = Signer(key, link_id)
        self.verifier = Verifier(key)
        self.stats = LinkStats()
        self.upstream = Upstream(url)
        self.local = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.local.bind(("127.0.0.1", 0))
        self.local.setblocking(False)
        self.mavsdk_addr = ("127.0.0.1", free_loopback_port())
        self._up_framer = Framer()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._warned_t = -1e9
        self._lock = threading.Lock()

    @property
    def mavsdk_url(self) -> str:
        """Where MAVSDK connects instead of ``url``."""
        return f"udpin://{self.mavsdk_addr[0]}:{self.mavsdk_addr[1]}"

    def start(self) -> SigningProxy:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavlink-signing", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.upstream.close()
        self.local.close()

    def snapshot(self) -> dict:
        with self._lock:
            return self.stats.as_dict()

    # ------------------------------------------------------------------------------------------
    def _run(self) -> None:
        fds = [self.upstream.fileno(), self.local.fileno()]
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(fds, [], [], 0.2)
            except (OSError, ValueError):
                return
            try:
                if fds[0] in ready:
                    self._from_autopilot()
                if fds[1] in ready:
                    self._from_mavsdk()
            except Exception:
                log.exception("mavlink signing proxy")

    def _from_autopilot(self) -> None:
        for data, addr in self.upstream.read():
            framer = self._up_framer if addr is None else Framer()  # a datagram holds whole frames
            for frame in framer.feed(data):
                reason = self.verifier.check(frame)
                if reason is None:
                    self.upstream.learn(addr)
                    with self._lock:
                        self.stats.accepted += 1
                    try:
                        self.local.sendto(frame, self.mavsdk_addr)
                    except OSError:  # MAVSDK not bound yet
                        pass
                else:
                    if reason in ("unsigned", "mavlink1") and not crc_ok(frame):
                        reason = "garbage"
                    self._dropped(reason, frame, addr)

    def _dropped(self, reason: str, frame: bytes, addr) -> None:
        with self._lock:
            self.stats.dropped[reason] += 1
            self.stats.last_drop = reason
        now = time.monotonic()
        if reason != "garbage" and now - self._warned_t > 5.0:
            self._warned_t = now
            sysid, compid = (frame[5], frame[6]) if frame[0] == STX_V2 else (frame[3], frame[4])
            log.warning(
                "MAVLink signing: dropped a frame from %s (system %d, component %d): %s; dropped so far %s",
                addr or self.url,
                sysid,
                compid,
                reason,
                {k: v for k, v in self.stats.dropped.items() if v},
            )

    def _from_mavsdk(self) -> None:
        while True:
            try:
                data, addr = self.local.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if addr != self.mavsdk_addr:
                with self._lock:
                    self.stats.foreign_local += 1
                continue
            for frame in Framer().feed(data):
                try:
                    signed = self.signer.sign(frame)
                except ValueError:
                    ok = False
                else:
                    ok = self.upstream.write(signed)
                with self._lock:
                    if ok:
                        self.stats.signed_out += 1
                    else:
                        self.stats.out_dropped += 1


@dataclass
class Observation:
    """What the frames on the link showed in a window (``companion check``)."""

    frames: int = 0
    signed: int = 0  # signed frames (any key)
    good: int = 0  # signed and verified with our key
    unsigned: int = 0  # MAVLink 2 frames without a signature
    mavlink1: int = 0
    bad: int = 0  # signed, but not with our key (or replayed, or stale)
    bad_reasons: dict[str, int] = field(default_factory=dict)  # of ``bad``: reason -> count
    error: str = ""


def observe(url: str, key: bytes | None, window_s: float = 2.0) -> Observation:
    """Open the autopilot link for ``window_s`` and classify every frame by its flags and signature.

    For ``udpout`` (the autopilot waits to be contacted) a HEARTBEAT is sent first, signed if a key
    is given. The port must be free (call before MAVSDK opens it).
    """
    obs = Observation()
    try:
        up = Upstream(url)
    except (OSError, ValueError, ImportError) as e:
        obs.error = f"cannot open {url}: {e}"
        return obs
    except Exception as e:  # noqa: BLE001 - pyserial's SerialException
        obs.error = f"cannot open {url}: {e}"
        return obs
    verifier = Verifier(key) if key is not None else None
    try:
        if up.scheme == "udpout":
            hb = _heartbeat_frame()
            up.write(Signer(key).sign(hb) if key is not None else hb)
        _listen(up, obs, verifier, window_s)
    finally:
        up.close()
    return obs


def _listen(up: Upstream, obs: Observation, verifier: Verifier | None, window_s: float) -> None:
    """Classify every frame ``up`` receives for ``window_s`` into ``obs``."""
    framer = Framer()
    t_end = time.monotonic() + window_s
    while time.monotonic() < t_end:
        if not select.select([up.fileno()], [], [], 0.05)[0]:
            continue
        for data, addr in up.read():
            for frame in (framer if addr is None else Framer()).feed(data):
                _classify(obs, frame, verifier)


def _classify(obs: Observation, frame: bytes, verifier: Verifier | None) -> None:
    if frame[0] == STX_V1:
        if crc_ok(frame):
            obs.frames += 1
            obs.mavlink1 += 1
        return
    if frame[2] & IFLAG_SIGNED:
        obs.frames += 1
        obs.signed += 1
        if verifier is not None:
            reason = verifier.check(frame)
            if reason is None:
                obs.good += 1
            else:
                obs.bad += 1
                obs.bad_reasons[reason] = obs.bad_reasons.get(reason, 0) + 1
    elif crc_ok(frame):
        obs.frames += 1
        obs.unsigned += 1


def _heartbeat_frame() -> bytes:
    """A companion HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER), MAVLink 2, unsigned."""
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=191)
    return bytes(common.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav))


def setup_signing_frame(key: bytes, target_system: int = 1, target_component: int = 1) -> bytes:
    """SETUP_SIGNING(key, initial timestamp = now) from the companion (system 1, component 191), unsigned."""
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=191)
    msg = common.MAVLink_setup_signing_message(target_system, target_component, list(key), timestamp_now())
    return bytes(msg.pack(mav))


def provision(url: str, key: bytes, window_s: float = 3.0, wait_s: float = 5.0) -> Observation:
    """Give the autopilot ``key`` with SETUP_SIGNING over ``url``, then classify its frames for ``window_s``.

    Sent unsigned (an autopilot without a key takes the first one it gets, PX4-Autopilot PR 25284) and
    signed with ``key`` (an autopilot that already has it). An autopilot with another key refuses
    both (a key change must be signed with the current key): the observation then shows frames
    signed with another key. On ``udpin`` the autopilot's address is learnt from its first frame
    (within ``wait_s``). Provision over a link nobody else can reach (USB, the UART): the key
    travels in clear.
    """
    obs = Observation()
    try:
        up = Upstream(url)
    except Exception as e:  # noqa: BLE001 - OSError, ValueError (tcp), pyserial's SerialException
        obs.error = f"cannot open {url}: {e}"
        return obs
    try:
        t_end = time.monotonic() + wait_s
        while up.peer is None and up.serial is None and time.monotonic() < t_end:
            if select.select([up.fileno()], [], [], 0.05)[0]:
                for _, addr in up.read():
                    up.learn(addr)
        if up.peer is None and up.serial is None:
            obs.error = f"no frame from the autopilot on {url} within {wait_s:g} s"
            return obs
        frame = setup_signing_frame(key)
        signer = Signer(key)
        for _ in range(3):
            up.write(frame)
            up.write(signer.sign(frame))
            time.sleep(0.1)
        while select.select([up.fileno()], [], [], 0.0)[0]:  # what was sent before the key took
            up.read()
        _listen(up, obs, Verifier(key), window_s)
    finally:
        up.close()
    return obs
