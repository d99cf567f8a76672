"""The arm bus on real hardware: three Dynamixel X-series servos through dynamixel-sdk 4.1.0.

``DynamixelArmLink`` implements ``companion.links.base.ArmLink``. Units are converted here,
through ``companion.links.servo_units`` only: joint angles [rad] and rates [rad/s] in, servo
ticks and 0.229 rpm units on the wire.

Threading
    dynamixel-sdk is not thread-safe and every TxRx call blocks until the answer or the
    timeout. All methods must be called from the one thread that owns the port (the control
    thread of ``companion.runtime``), never from the asyncio loop. The port may be handed over
    between threads (open and configure at start-up, then the control thread), but two threads
    must never use it at once: a method that finds the link busy fails at once (``read`` returns
    ``ok=False``, ``write_velocity`` False, ``read_health`` None, the others raise
    ``ArmLinkError``) instead of corrupting a transaction.

What one control cycle costs on the bus (1 Mbps, Return Delay Time 0)
    ``write_velocity``: one Sync Write of Goal Velocity (29 bytes, no answer); ``read``: one
    Sync Read of Present Velocity + Present Position (addr. 128..135, 8 bytes: a 17-byte request
    and three 19-byte status packets), about 1 ms of bus time in all. A servo that does not
    answer costs the SDK's timeout: bytes x 10 / baud + 2 x LATENCY_TIMER + 2 ms, ~4.6 ms with
    ``latency_timer_ms = 1``. The byte budget (10 bits a byte): 103 bytes = 1.03 ms a cycle, so
    400 Hz (2.5 ms) uses 41 % of a 1 Mbps bus and fits. The health registers (126..146) ride on
    one cycle's read every ``WIDE_READ_S / 3``, one servo at a time: that read is a Bulk Read
    (25-byte request, 126..146 from that servo, 128..135 from the two others), so the widest
    cycle is 124 bytes (1.24 ms, 50 % of a 400 Hz period; one Sync Read of 126..146 from all
    three made it 142 bytes, 57 %); ``read_health`` then reads only the Bus Watchdog (17 + 3 x 12
    bytes) in idle time. The config refuses a rate whose widest cycle's bus time is over half the
    period (`companion.links.config.WIDEST_CYCLE_BYTES`): at most 403 Hz at 1 Mbps; 2 Mbps halves
    and 4 Mbps quarters every figure. The read waits at least its 0.74 ms of bus time (request +
    three status packets), plus the adapter's USB latency on real hardware.

dynamixel-sdk 4.1.0 behaviour this module works around (read in its sources)
    - ``port_handler.LATENCY_TIMER`` (16 ms) is a module global read at call time by
      ``PortHandler.setPacketTimeout``; the copy re-exported as ``dynamixel_sdk.LATENCY_TIMER``
      is never read. We set ``dynamixel_sdk.port_handler.LATENCY_TIMER`` (process-wide).
    - The SDK times with ``time.time()``: a wall-clock step (NTP, GPS) fakes or hides a timeout.
      Our ``PortHandler`` subclass times with ``time.monotonic_ns()``.
    - The SDK busy-polls the serial port (``timeout=0`` reads in a Python loop), holding the GIL
      between system calls. Our subclass waits in ``select()`` until a byte arrives or the
      packet timeout ends, so the control thread sleeps in a system call while the servos
      answer.
    - ``GroupSyncRead.rxPacket`` drops every status packet's error byte (the hardware-error
      alert bit is lost), discards packets of other IDs while waiting for the next one and
      stops at the first missing servo without saying which. The per-cycle Sync Read and Sync
      Write therefore do not go through the SDK's packet code at all: the packets are built
      here (``sync_read_packet`` once at start, ``sync_write_packet`` per cycle; tests hold them
      equal to the SDK's) and the status packets are parsed here by the SDK's own rules
      (``take_status``), by ID. The SDK's Python per byte (a 256-entry CRC table rebuilt in every
      ``updateCRC``, a 1024-element list per ``addStuffing``, one wake-up per status packet) cost
      ~0.25 ms a Sync Write and ~0.4 ms a Sync Read of control-thread CPU on the 2-vCPU VM,
      ~40 % of a 400 Hz cycle with the bus time. Set-up, pings and single items still use the SDK.
    - dynamixel-sdk 4.1.0's ``txPacket`` ignores ``addStuffing``'s result when stuffing makes
      the packet longer, so it would send a packet containing FF FF FD unstuffed; ours stuffs
      (a Goal Velocity within +-1023 never contains that sequence).
    - ``fastSyncRead`` (there is no GroupFastSyncRead class) is not used: it needs newer servo
      firmware, skips byte-unstuffing (a reply containing FF FF FD is misread), drops the
      per-servo error bytes and turns one silent servo into a corrupt packet for all three.
    - An exception inside a TxRx (pyserial raises on a USB unplug) leaves ``port.is_using``
      True, after which every call returns COMM_PORT_BUSY; we reset it.
    - ``GroupSyncRead.getData`` and ``read4ByteTxRx`` return unsigned values: signed items go
      through ``servo_units.to_signed``.
"""

from __future__ import annotations

import errno
import math
import os
import select
import struct
import threading
import time
from pathlib import Path
from typing import cast

import dynamixel_sdk
import dynamixel_sdk.port_handler as _sdk_port_handler
import numpy as np
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS

from companion.links import servo_units as su
from companion.links.base import ArmLinkError, ArmSample, ServoHealthSample
from companion.links.config import ArmConfig

# X-series control table (Protocol 2.0), addresses and sizes.
ADDR_MODEL_NUMBER = 0
ADDR_RETURN_DELAY_TIME = 9
ADDR_OPERATING_MODE = 11
ADDR_VELOCITY_LIMIT = 44
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR_STATUS = 70
ADDR_BUS_WATCHDOG = 98
ADDR_GOAL_VELOCITY = 104
ADDR_PRESENT_CURRENT = 126  # XM430: Present Current (2.69 mA); "Present Load" is the XL430 / MX-28 name
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
ADDR_PRESENT_INPUT_VOLTAGE = 144
ADDR_PRESENT_TEMPERATURE = 146

VELOCITY_MODE = 1
OPERATING_MODES = {
    0: "current",
    1: "velocity",
    3: "position",
    4: "extended position",
    5: "current-based position",
    16: "PWM",
}
HARDWARE_ERRORS = {
    0x01: "input voltage",
    0x04: "overheating",
    0x08: "motor encoder",
    0x10: "electrical shock",
    0x20: "overload",
}
MODELS = {
    1020: "XM430-W350",
    1030: "XM430-W210",
    1120: "XM540-W270",
    1130: "XM540-W150",
    1010: "XH430-W350",
    1000: "XH430-W210",
    1060: "XL430-W250",
    1200: "XL330-M288",
    1190: "XL330-M077",
}

UDEV_RULE = "systemd/99-aerial-companion.rules"
_READ_START, _READ_LEN = ADDR_PRESENT_VELOCITY, 8  # Present Velocity (4) + Present Position (4)
_HEALTH_START = ADDR_PRESENT_CURRENT
_HEALTH_LEN = ADDR_PRESENT_TEMPERATURE + 1 - ADDR_PRESENT_CURRENT  # 126..146: 21 bytes
_HW_REREAD_S = 1.0  # while the alert bit stays set, re-read Hardware Error Status this often
_ALERT_UNKNOWN = 0x80  # hardware_error value when the alert bit is set but addr. 70 could not be read
WIDE_READ_S = 0.1
"""Every servo's health registers (126..146) ride on a cycle's `DynamixelArmLink.read` this often [s]: one servo's
every ``WIDE_READ_S / 3``, in turn (a Bulk Read), so that no cycle carries all three."""
_VEL_POS = struct.Struct("<ii")  # Present Velocity, Present Position (signed, little-endian)
_RETRIES = 3  # set-up reads/writes and pings are repeated after a lost answer (not the hot path): up to
# ~20 ms of a busy host (measured in CI: two answers in a row lost while configuring an emulated servo)


_HEADER = b"\xff\xff\xfd\x00"
_BROADCAST_ID = 0xFE
_INST_STATUS = 0x55
_INST_SYNC_READ = 0x82
_INST_SYNC_WRITE = 0x83
_INST_BULK_READ = 0x92
_STATUS_MIN_LEN = 11  # header 4, ID, LEN 2, INST, ERR, CRC 2
_RX_MAX_LEN = 1024  # the SDK's RXPACKET_MAX_LEN

_CRC_TABLE = []
for _i in range(256):
    _c = _i << 8
    for _ in range(8):
        _c = ((_c << 1) ^ 0x8005) if _c & 0x8000 else (_c << 1)
    _CRC_TABLE.append(_c & 0xFFFF)
del _i, _c


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """Protocol 2.0 CRC-16 (polynomial 0x8005, initial 0, MSB first): the SDK's ``updateCRC`` on bytes.

    The SDK rebuilds its 256-entry table in every call; this one is built once.
    """
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def _stuff(prefix: bytes, body: bytes) -> bytes:
    """Protocol 2.0 byte stuffing of INST + params: FD after every FF FF FD (looking back into ``prefix``)."""
    if b"\xff\xff\xfd" not in prefix[-2:] + body:
        return body
    ctx = bytearray(prefix[-2:])
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and ctx[-1] == 0xFF and ctx[-2] == 0xFF:
            out.append(0xFD)
        ctx.append(b)
    return bytes(out)


def instruction_packet(dxl_id: int, inst: int, params: bytes) -> bytes:
    """A complete Protocol 2.0 instruction packet, as the SDK's ``txPacket`` builds it (stuffed, CRC).

    Parameters
    ----------
    dxl_id : int
        Servo ID or 0xFE (broadcast, as Sync Read/Write are sent).
    inst : int
        Instruction byte.
    params : bytes
        Parameters, unstuffed.
    """
    prefix = _HEADER + bytes((dxl_id,))
    body = _stuff(prefix + b"\x00\x00", bytes((inst,)) + params)
    n = len(body) + 2
    pkt = prefix + bytes((n & 0xFF, n >> 8)) + body
    crc = crc16(pkt)
    return pkt + bytes((crc & 0xFF, crc >> 8))


def sync_read_packet(start: int, length: int, ids: tuple[int, ...]) -> bytes:
    """The Sync Read request of ``length`` bytes from ``start`` for ``ids`` (``GroupSyncRead.txPacket``'s)."""
    return instruction_packet(_BROADCAST_ID, _INST_SYNC_READ, struct.pack("<HH", start, length) + bytes(ids))


def bulk_read_packet(entries: tuple[tuple[int, int, int], ...]) -> bytes:
    """The Bulk Read request of ``(id, start, length)`` per servo, in that order (``GroupBulkRead.txPacket``'s)."""
    params = b"".join(struct.pack("<BHH", i, start, length) for i, start, length in entries)
    return instruction_packet(_BROADCAST_ID, _INST_BULK_READ, params)


def sync_write_packet(start: int, ids: tuple[int, ...], values: list[int]) -> bytes:
    """The Sync Write of one signed 4-byte item at ``start`` (``GroupSyncWrite.txPacket``'s packet).

    Parameters
    ----------
    start : int
        Address of the item (104: Goal Velocity).
    ids : tuple of int
    values : list of int
        Signed 32-bit value for each servo, in the order of ``ids``.
    """
    params = bytearray(struct.pack("<HH", start, 4))
    for i, v in zip(ids, values, strict=True):
        params.append(i)
        params += struct.pack("<i", v)
    return instruction_packet(_BROADCAST_ID, _INST_SYNC_WRITE, bytes(params))


def _unstuff(body: bytes | bytearray) -> bytes:
    """Undo `_stuff` on INST + params (the FD after FF FF FD is dropped), as the SDK's ``removeStuffing``."""
    body = bytes(body)
    if b"\xff\xff\xfd\xfd" not in body:
        return body
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def take_status(buf: bytearray, max_id: int = 0xFC) -> tuple[str, int, int, bytes]:
    """Take the first status packet out of ``buf`` (received bytes), by the SDK's ``rxPacket`` rules.

    Bytes before a header, and a header whose reserved byte, ID, LEN or instruction cannot be a status
    packet's, are dropped one at a time, as the SDK does.

    Returns
    -------
    tuple (kind, id, error, params)
        ``kind`` is ``"ok"`` (``params`` unstuffed), ``"corrupt"`` (a whole packet with a wrong CRC: ``id`` as
        read) or ``"need"`` (no complete packet yet; nothing more to take).
    """
    while True:
        i = buf.find(b"\xff\xff\xfd")
        while i >= 0 and i + 3 < len(buf) and buf[i + 3] == 0xFD:  # FF FF FD FD is stuffing, not a header
            i = buf.find(b"\xff\xff\xfd", i + 1)
        if i < 0:
            del buf[: max(0, len(buf) - 2)]
            return "need", 0, 0, b""
        del buf[:i]
        if len(buf) < _STATUS_MIN_LEN:
            return "need", 0, 0, b""
        n = buf[5] | (buf[6] << 8)
        if buf[3] != 0 or buf[4] > max_id or n < 4 or n > _RX_MAX_LEN or buf[7] != _INST_STATUS:
            del buf[:1]
            continue
        if len(buf) < 7 + n:
            return "need", 0, 0, b""
        pkt = bytes(buf[: 7 + n])
        del buf[: 7 + n]
        dxl_id = pkt[4]
        if crc16(memoryview(pkt)[:-2]) != pkt[-2] | (pkt[-1] << 8):
            return "corrupt", dxl_id, 0, b""
        body = _unstuff(pkt[7:-2])  # INST, ERR, params
        return "ok", dxl_id, body[1], body[2:]


def set_sdk_latency_timer(ms: float) -> None:
    """Set dynamixel-sdk's ``port_handler.LATENCY_TIMER`` [ms] (process-wide; the SDK default is 16).

    The SDK waits ``bytes x byte time + 2 x LATENCY_TIMER + 2 ms`` for a status packet, so this
    decides what a silent servo costs. It models the USB adapter's latency, so lower it only with
    the FTDI latency_timer at 1 ms too (``ftdi_latency_warning``).
    """
    _sdk_port_handler.LATENCY_TIMER = float(ms)


def ftdi_latency_warning(port: str, sysfs_root: str | os.PathLike = "/sys") -> str | None:
    """A warning if the FTDI adapter behind ``port`` buffers for more than 1 ms; None if fine.

    The FTDI chip (U2D2) holds received bytes for ``latency_timer`` ms (default 16) before
    sending them over USB, so every status packet arrives that late whatever the SDK waits.

    Parameters
    ----------
    port : str
        Serial device, symlinks followed (``/dev/dynamixel`` -> ``/dev/ttyUSB0``).
    sysfs_root : path
        Root of sysfs (tests pass a fake tree).

    Returns
    -------
    str or None
        None for a correct setting, a device without the attribute (a pty, a non-FTDI adapter)
        or a missing device; otherwise a one-line warning naming the fix.
    """
    try:
        name = Path(os.path.realpath(port)).name
    except OSError:
        return None
    f = Path(sysfs_root) / "bus" / "usb-serial" / "devices" / name / "latency_timer"
    if not f.exists():
        return None
    try:
        value = int(f.read_text().strip())
    except (OSError, ValueError) as err:
        return f"cannot read the FTDI latency_timer of {port} ({f}): {err}"
    if value == 1:
        return None
    return (
        f"FTDI latency_timer of {port} ({name}) is {value} ms, not 1: every servo answer reaches us up to "
        f"{value} ms late; the udev rule {UDEV_RULE} sets 1 (now: echo 1 | sudo tee {f})"
    )


def describe_hardware_error(bits: int) -> str:
    """Hardware Error Status (70) bits in words: ``0x24 -> "overheating, overload"``."""
    if bits == _ALERT_UNKNOWN:
        return "alert bit set, status not readable"
    names = [n for b, n in HARDWARE_ERRORS.items() if bits & b]
    return ", ".join(names) if names else f"0x{bits:02X}"


class _PortHandler(dynamixel_sdk.PortHandler):
    """``PortHandler`` with a monotonic clock and a select() wait instead of the busy poll."""

    def getCurrentTime(self) -> float:  # the SDK's method name
        return time.monotonic_ns() / 1e6

    def readPort(self, length: int):  # the SDK's method name
        if length <= 0:
            return b""
        data = self.ser.read(length)
        if data or self.packet_timeout <= 0:
            return data
        remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
        if remaining_ms > 0:
            select.select([self.ser.fileno()], [], [], min(remaining_ms, 100.0) / 1000.0)
            data = self.ser.read(length)
        return data


class DynamixelArmLink:
    """``ArmLink`` over dynamixel-sdk: Protocol 2.0, velocity mode, one owner thread.

    Parameters
    ----------
    cfg : ArmConfig
        Port, baud, IDs, offsets, directions, joint limits, Bus Watchdog, LATENCY_TIMER.
    clock : callable
        Time source of ``ArmSample.t`` / ``ServoHealthSample.t`` [s] (``time.monotonic``).
    sysfs_root : path
        Where to look for the FTDI latency_timer (tests pass a fake tree).

    Attributes
    ----------
    warnings : list of str
        Problems found by ``open`` (FTDI latency_timer) and ``configure``; also in
        ``configure``'s result.
    model_numbers : dict of int -> int
        Model Number of each servo, from the pings.
    velocity_limit_units : ndarray of int, shape (3,)
        Velocity Limit (44) of each servo [0.229 rpm]; Goal Velocity is clamped to it.
    watchdog_expiries : int
        How often ``read_health`` found a latched Bus Watchdog and re-armed it.
    """

    def __init__(self, cfg: ArmConfig, clock=time.monotonic, sysfs_root: str | os.PathLike = "/sys") -> None:
        self.cfg = cfg
        self.ids = tuple(int(i) for i in cfg.ids)
        self._clock = clock
        self._sysfs = sysfs_root
        self._offsets = np.asarray(cfg.offsets_rad, dtype=float)
        self._dirs = np.asarray(cfg.directions, dtype=np.int64)
        self._q_min = np.asarray(cfg.joint_min_rad, dtype=float)
        self._q_max = np.asarray(cfg.joint_max_rad, dtype=float)
        self._watchdog_units = su.bus_watchdog_units(cfg.bus_watchdog_ms)
        self._ph = dynamixel_sdk.PacketHandler(2.0)
        self._port: _PortHandler | None = None
        self._req_read = sync_read_packet(_READ_START, _READ_LEN, self.ids)
        self._req_health = sync_read_packet(_HEALTH_START, _HEALTH_LEN, self.ids)
        self._req_watchdog = sync_read_packet(ADDR_BUS_WATCHDOG, 1, self.ids)
        self._offsets_f = [float(x) for x in self._offsets]
        self._dirs_i = [int(x) for x in self._dirs]
        self._q_min_f = [float(x) for x in self._q_min]
        self._q_max_f = [float(x) for x in self._q_max]
        self._lock = threading.Lock()
        self.warnings: list[str] = []
        self.model_numbers: dict[int, int] = {}
        self.velocity_limit_units = np.zeros(3, dtype=np.int64)
        self.watchdog_expiries = 0
        self.last_health_error = ""
        self.last_goal_units = np.zeros(3, dtype=np.int64)
        self._q_last = [math.nan] * 3
        # read_health's registers of every servo are at most this old [s]: one servo's ride on a cycle's read
        # (a Bulk Read) every _wide_every_s / 3, in turn
        self._wide_every_s = min(WIDE_READ_S, 0.5 / float(cfg.health_rate_hz))
        self._slice_every_s = self._wide_every_s / len(self.ids)
        self._t_wide = -math.inf
        self._wide_k = 0
        self._bulk = [
            tuple(
                (i, _HEALTH_START, _HEALTH_LEN) if j == k else (i, _READ_START, _READ_LEN)
                for j, i in enumerate(self.ids)
            )
            for k in range(len(self.ids))
        ]
        self._req_bulk = [bulk_read_packet(e) for e in self._bulk]
        self._bulk_len = [tuple(n for _, _, n in e) for e in self._bulk]
        self._health_by: list[tuple[float, tuple[float, float, float, int]] | None] = [None] * len(self.ids)
        self._hw = [0, 0, 0]
        self._hw_t = [-math.inf] * 3
        self._notes: list[str] = []

    # ------------------------------------------------------------------ helpers

    def _busy(self) -> bool:
        return not self._lock.acquire(blocking=False)

    def _reason(self, result: int, error: int = 0) -> str:
        if result != COMM_SUCCESS:
            return self._ph.getTxRxResult(result)
        return self._ph.getRxPacketError(error & 0x7F)

    def _recover(self) -> None:
        """After an exception inside the SDK: free the port flag, drop stale input."""
        if self._port is not None:
            self._port.is_using = False
            try:
                self._port.clearPort()
            except Exception:  # noqa: BLE001 (the device may be gone)
                pass

    def _read_item(self, dxl_id: int, addr: int, size: int, what: str) -> int:
        """A single read (set-up and health paths only); `_RETRIES` retries on a lost or corrupt answer."""
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx, 4: self._ph.read4ByteTxRx}[size]
        for _ in range(_RETRIES + 1):
            value, result, error = fn(self._port, dxl_id, addr)
            if result == COMM_SUCCESS:
                break
        if result != COMM_SUCCESS or error & 0x7F:
            raise ArmLinkError(f"servo {dxl_id}: cannot read {what} (addr. {addr}): {self._reason(result, error)}")
        return value

    def _write_item(self, dxl_id: int, addr: int, size: int, value: int, what: str, retries: int = _RETRIES) -> None:
        """A single acknowledged write of an absolute value (idempotent, so retrying is safe)."""
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[size]
        for _ in range(retries + 1):
            result, error = fn(self._port, dxl_id, addr, su.to_unsigned(int(value), 8 * size))
            if result == COMM_SUCCESS:
                break
        if result != COMM_SUCCESS or error & 0x7F:
            raise ArmLinkError(f"servo {dxl_id}: writing {what} (addr. {addr}) failed: {self._reason(result, error)}")

    def _sync_read(
        self, request: bytes, length: int | tuple[int, ...]
    ) -> tuple[dict[int, tuple[int, bytes]], dict[int, str]]:
        """One Sync Read (or Bulk Read): the prepared ``request`` sent, the status packets collected by ID.

        ``length``: the data bytes each servo answers, one for all (Sync Read) or one per servo in the order of
        ``ids`` (Bulk Read).

        The bytes go to and come from the port's file descriptor directly (not through the SDK's
        per-byte Python packet code: ~0.4 ms a cycle on the 2-vCPU VM). Input left over from an
        earlier request is dropped first, as the SDK's ``txPacket`` does. The control thread then
        sleeps until the whole answer can have arrived at the bus rate (request and status bytes x
        10 / baud: it cannot be complete earlier) and reads everything there is; it waits in
        ``select`` only for what is still missing, up to the SDK's own timeout (status bytes x byte
        time + 2 x LATENCY_TIMER + 2 ms). So a good cycle wakes the thread once or twice, not once
        per packet.

        Returns ``(answers, failures)``: ``answers[id] = (error byte, data)``; ``failures[id]`` the
        reason for every listed servo without a good status packet.
        """
        port = cast(_PortHandler, self._port)  # open: every caller checked
        fd = port.ser.fd
        n_ids = len(self.ids)
        want = (
            dict(zip(self.ids, length, strict=True)) if isinstance(length, tuple) else dict.fromkeys(self.ids, length)
        )
        status_bytes = sum(_STATUS_MIN_LEN + n for n in want.values())
        clock = time.monotonic
        port.clearPort()
        self._write_all(request)
        t0 = clock()
        t_end = t0 + (port.tx_time_per_byte * status_bytes + 2.0 * _sdk_port_handler.LATENCY_TIMER + 2.0) * 1e-3
        t_earliest = t0 + (len(request) + status_bytes) * port.tx_time_per_byte * 1e-3
        answers: dict[int, tuple[int, bytes]] = {}
        corrupt: set[int] = set()
        buf = bytearray()
        ids = self.ids
        wait = t_earliest - t0
        if wait > 0:
            time.sleep(wait)
        ready: list = []
        while len(answers) < n_ids:
            try:
                chunk = os.read(fd, 4096)  # non-blocking (pyserial's fd), VMIN 0: b"" when nothing came
            except BlockingIOError:
                chunk = b""
            if not chunk and ready:  # pyserial's test: readable, yet no data
                raise OSError(errno.EIO, "the arm port reports data but returns none (device disconnected?)")
            if chunk:
                ready = []
                buf += chunk
                while True:
                    kind, i, error, data = take_status(buf)
                    if kind == "need":
                        break
                    if kind == "corrupt":  # bad CRC: the next may be fine
                        if i in ids:
                            corrupt.add(i)
                        continue
                    # a status packet of another length is a late answer to an earlier request
                    # (a read that timed out): never take its bytes for this one's
                    if i in ids and i not in answers and len(data) == want[i]:
                        answers[i] = (error, data)
                continue
            remaining = t_end - clock()
            if remaining <= 0:
                break
            ready = select.select([fd], [], [], remaining)[0]
        failures = {}
        for i in ids:
            if i not in answers:
                failures[i] = self._ph.getTxRxResult(COMM_RX_CORRUPT if i in corrupt else COMM_RX_TIMEOUT)
            elif answers[i][0] & 0x7F:
                failures[i] = self._ph.getRxPacketError(answers[i][0] & 0x7F)
        return answers, failures

    def _write_all(self, data: bytes) -> None:
        """Write a packet to the port (pyserial's write finishes one the TX buffer did not take at once)."""
        port = cast(_PortHandler, self._port)
        try:
            n = os.write(port.ser.fd, data)
        except BlockingIOError:
            n = 0
        if n < len(data):
            port.ser.write(data[n:])

    def _hardware_error(self, k: int, alert: bool, now: float) -> int:
        """Hardware Error Status of joint k, read when the alert bit is set (at most every 1 s)."""
        if not alert:
            self._hw[k] = 0
            return 0
        if self._hw[k] == 0 or now - self._hw_t[k] > _HW_REREAD_S:
            value, result, error = self._ph.read1ByteTxRx(self._port, self.ids[k], ADDR_HARDWARE_ERROR_STATUS)
            self._hw_t[k] = now
            self._hw[k] = value if result == COMM_SUCCESS and not error & 0x7F and value else _ALERT_UNKNOWN
        return self._hw[k]

    def drain_notes(self) -> list[str]:
        """Events worth a log line since the last call (e.g. a Bus Watchdog found expired)."""
        notes, self._notes = self._notes, []
        return notes

    # ------------------------------------------------------------------ ArmLink

    def open(self) -> None:
        """Open the port at ``cfg.baud``, ping the servos, read their Velocity Limits.

        Raises
        ------
        ArmLinkError
            Missing port, no permission, a servo that does not answer: one line with the fix.
        """
        if self._busy():
            raise ArmLinkError("arm bus: open() while another thread uses the link")
        try:
            if self._port is not None:
                return
            set_sdk_latency_timer(self.cfg.latency_timer_ms)
            port = self.cfg.port
            if not os.path.exists(port):
                where = "this symlink" if port == "/dev/dynamixel" else "/dev/dynamixel (or check arm.port)"
                raise ArmLinkError(
                    f"arm port {port} does not exist: is the U2D2 plugged in? the udev rule {UDEV_RULE} creates {where}"
                )
            p = _PortHandler(port)
            try:
                p.openPort()
                if p.getBaudRate() != self.cfg.baud and not p.setBaudRate(self.cfg.baud):
                    raise ArmLinkError(f"arm port {port}: dynamixel-sdk cannot set {self.cfg.baud} baud")
            except ArmLinkError:
                raise
            except Exception as err:  # noqa: BLE001 (pyserial raises SerialException with errno)
                code = getattr(err, "errno", None)
                if code == errno.EACCES or isinstance(err, PermissionError) or "Permission denied" in str(err):
                    raise ArmLinkError(
                        f"arm port {port}: permission denied: add the user to the dialout group "
                        f"(sudo usermod -aG dialout $USER) or check the udev rule {UDEV_RULE}"
                    ) from None
                if code == errno.EBUSY:
                    raise ArmLinkError(f"arm port {port} is busy: is another process using the bus?") from None
                raise ArmLinkError(f"arm port {port} cannot be opened: {err}") from None
            self._port = p
            try:
                self._ping_all()
                for k, i in enumerate(self.ids):
                    self.velocity_limit_units[k] = self._read_item(i, ADDR_VELOCITY_LIMIT, 4, "Velocity Limit")
            except ArmLinkError:
                self._close_port()
                raise
            w = ftdi_latency_warning(port, self._sysfs)
            if w:
                self.warnings.append(w)
        finally:
            self._lock.release()

    def _ping_all(self) -> None:
        missing = []
        for i in self.ids:
            for _ in range(_RETRIES + 1):
                model, result, _error = self._ph.ping(self._port, i)
                if result == COMM_SUCCESS:
                    break
            if result == COMM_SUCCESS:
                self.model_numbers[i] = model
            else:
                missing.append(i)
        if missing:
            baud = self.cfg.baud
            if len(missing) == len(self.ids):
                hint = "check wiring, power, IDs and baud rate (factory default 57600)"
            else:
                answering = [str(i) for i in self.ids if i not in missing]
                verb = "answers" if len(answering) == 1 else "answer"
                hint = f"check wiring, power, ID and baud rate (servo {', '.join(answering)} {verb})"
            raise ArmLinkError(f"servo {missing[0]} does not answer at {baud} baud: {hint}")

    def inspect(self) -> dict[int, dict[str, int]]:
        """Read-only snapshot of each servo's settings, for the preflight check.

        Returns
        -------
        dict of servo id -> dict
            ``operating_mode``, ``return_delay`` (units of 2 us), ``torque`` (0/1),
            ``bus_watchdog`` (raw, -1 latched), ``hardware_error`` (bits), ``model``.

        Raises
        ------
        ArmLinkError
            If a servo does not answer (names the servo).
        """
        if self._port is None:
            raise ArmLinkError("arm bus: inspect() before open()")
        if self._busy():
            raise ArmLinkError("arm bus: inspect() while another thread uses the link")
        try:
            out = {}
            for i in self.ids:
                out[i] = {
                    "model": self.model_numbers.get(i, 0),
                    "operating_mode": self._read_item(i, ADDR_OPERATING_MODE, 1, "Operating Mode"),
                    "return_delay": self._read_item(i, ADDR_RETURN_DELAY_TIME, 1, "Return Delay Time"),
                    "torque": self._read_item(i, ADDR_TORQUE_ENABLE, 1, "Torque Enable"),
                    "bus_watchdog": su.to_signed(self._read_item(i, ADDR_BUS_WATCHDOG, 1, "Bus Watchdog"), 8),
                    "hardware_error": self._read_item(i, ADDR_HARDWARE_ERROR_STATUS, 1, "Hardware Error Status"),
                }
            return out
        finally:
            self._lock.release()

    def configure(self, on_ground: bool) -> list[str]:
        """Velocity mode, Return Delay Time 0, Bus Watchdog, Goal Velocity 0, torque on.

        Operating Mode (11) and Return Delay Time (9) live in EEPROM and need torque off: they are
        written only if they differ and only when ``on_ground``; in the air a difference is
        reported as a warning and nothing is touched. The Bus Watchdog (98, RAM) is first written
        0 (which also clears a latched watchdog, read as -1), then ``bus_watchdog_ms / 20``. Goal
        Velocity is set to 0 before torque is enabled (a servo in velocity mode runs at its Goal
        Velocity the moment torque comes on). Torque is never switched off in the air.

        Returns
        -------
        list of str
            What was found and changed, one line each; warnings start with ``"WARNING"``.

        Raises
        ------
        ArmLinkError
            If a servo does not answer or refuses a write.
        """
        if self._port is None:
            raise ArmLinkError("arm bus: configure() before open()")
        if self._busy():
            raise ArmLinkError("arm bus: configure() while another thread uses the link")
        try:
            return self._configure(on_ground)
        except ArmLinkError:
            raise
        except Exception as err:  # noqa: BLE001
            self._recover()
            raise ArmLinkError(f"arm bus: {type(err).__name__}: {err}") from None
        finally:
            self._lock.release()

    def _configure(self, on_ground: bool) -> list[str]:
        lines = [f"WARNING {w}" for w in self.warnings]
        lines.append(f"dynamixel-sdk LATENCY_TIMER = {_sdk_port_handler.LATENCY_TIMER:g} ms")
        for k, i in enumerate(self.ids):
            model = self.model_numbers.get(i, 0)
            mode = self._read_item(i, ADDR_OPERATING_MODE, 1, "Operating Mode")
            rdt = self._read_item(i, ADDR_RETURN_DELAY_TIME, 1, "Return Delay Time")
            torque = self._read_item(i, ADDR_TORQUE_ENABLE, 1, "Torque Enable")
            watchdog = self._read_item(i, ADDR_BUS_WATCHDOG, 1, "Bus Watchdog")
            hw = self._read_item(i, ADDR_HARDWARE_ERROR_STATUS, 1, "Hardware Error Status")
            limit = int(self.velocity_limit_units[k])
            lines.append(
                f"servo {i}: model {model} ({MODELS.get(model, 'unknown')}), Velocity Limit {limit} "
                f"({su.velocity_units_to_rad_s(limit):.2f} rad/s)"
            )
            if hw:
                self._hw[k] = hw
                lines.append(
                    f"WARNING servo {i}: Hardware Error Status 0x{hw:02X} ({describe_hardware_error(hw)}): "
                    "clears only on REBOOT"
                )
            eeprom = []
            if mode != VELOCITY_MODE:
                was = f"Operating Mode {mode} ({OPERATING_MODES.get(mode, '?')})"
                eeprom.append((ADDR_OPERATING_MODE, VELOCITY_MODE, "Operating Mode", was, "1 (velocity)"))
            if rdt != 0:
                was = f"Return Delay Time {rdt} ({su.return_delay_us(rdt):g} us)"
                eeprom.append((ADDR_RETURN_DELAY_TIME, 0, "Return Delay Time", was, "0"))
            if eeprom and on_ground:
                if torque:
                    self._write_item(i, ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
                    torque = 0
                    lines.append(f"servo {i}: torque off to write EEPROM")
                for addr, value, what, was, now in eeprom:
                    self._write_item(i, addr, 1, value, what)
                    lines.append(f"servo {i}: {was} -> {now}")
            elif eeprom:
                for _addr, _value, _what, was, now in eeprom:
                    lines.append(
                        f"WARNING servo {i}: {was}, not {now}: not changed in the air (EEPROM needs torque off); "
                        "it is written at the next start on the ground"
                    )
            if su.to_signed(watchdog, 8) < 0:
                lines.append(f"servo {i}: Bus Watchdog had expired (latched, Goal Velocity read-only): cleared")
            self._write_item(i, ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
            self._write_item(i, ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
            self._write_item(i, ADDR_BUS_WATCHDOG, 1, self._watchdog_units, "Bus Watchdog")
            lines.append(f"servo {i}: Bus Watchdog {self.cfg.bus_watchdog_ms} ms ({self._watchdog_units} x 20 ms)")
            if not torque:
                self._write_item(i, ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")
                lines.append(f"servo {i}: torque on (Goal Velocity 0)" + ("" if on_ground else " in the air"))
        self.last_goal_units[:] = 0
        self.warnings = [ln[len("WARNING ") :] for ln in lines if ln.startswith("WARNING ")]
        return lines

    def read(self) -> ArmSample:
        """One Sync Read of Present Velocity + Present Position of the three servos. Never raises.

        Returns
        -------
        ArmSample
            Joint angles and rates (NaN for a servo without a good answer); ``ok=False`` with
            ``error`` naming each failing servo, e.g. ``"servo 2: [TxRxResult] There is no status
            packet!"``. ``hardware_error`` holds Hardware Error Status (70) of a servo whose status
            packet carries the alert bit (0x80 if that register could not be read).
        """
        if self._port is None:
            return ArmSample(np.full(3, np.nan), np.full(3, np.nan), self._clock(), ok=False, error="arm bus: not open")
        if self._busy():
            return ArmSample(
                np.full(3, np.nan), np.full(3, np.nan), self._clock(), ok=False, error="arm bus: used by another thread"
            )
        try:
            return self._read()
        except Exception as err:  # noqa: BLE001 (read never raises)
            self._recover()
            return ArmSample(
                np.full(3, np.nan),
                np.full(3, np.nan),
                self._clock(),
                ok=False,
                error=f"arm bus: {type(err).__name__}: {err}",
            )
        finally:
            self._lock.release()

    def _read(self) -> ArmSample:
        now = self._clock()
        k_h = -1  # the servo whose health registers ride on this read (-1: none)
        if now - self._t_wide >= self._slice_every_s:
            # one Bulk Read: servo k_h Present Current .. Present Temperature (126..146, position and velocity
            # inside), the others 128..135; the widest cycle's bus time (`WIDEST_CYCLE_BYTES`)
            k_h, self._wide_k = self._wide_k, (self._wide_k + 1) % len(self.ids)
            answers, failures = self._sync_read(self._req_bulk[k_h], self._bulk_len[k_h])
            self._t_wide = now
        else:
            answers, failures = self._sync_read(self._req_read, _READ_LEN)
        nan = math.nan
        q, dq = [nan, nan, nan], [nan, nan, nan]
        hw = [0, 0, 0]
        for k, i in enumerate(self.ids):
            if i not in answers:
                continue
            error, data = answers[i]
            if error & 0x80 or self._hw[k]:
                hw[k] = self._hardware_error(k, bool(error & 0x80), now)
            at, length = (ADDR_PRESENT_VELOCITY - _HEALTH_START, _HEALTH_LEN) if k == k_h else (0, _READ_LEN)
            if i in failures or len(data) < length:
                continue
            vel, pos = _VEL_POS.unpack_from(data, at)
            q[k], dq[k] = su.present_to_joint(pos, vel, self._offsets_f[k], self._dirs_i[k])
        ok = not failures
        if ok:
            self._q_last = q
        if k_h >= 0 and self.ids[k_h] not in failures:
            self._health_by[k_h] = (now, self._health_of(k_h, *answers[self.ids[k_h]], now))
        q_a, dq_a = np.array(q), np.array(dq)
        why = "; ".join(f"servo {i}: {r}" for i, r in failures.items())
        return ArmSample(
            q_a, dq_a, self._clock(), ok=ok, error=why, hardware_error=cast(tuple[int, int, int], tuple(hw))
        )

    def write_velocity(self, dq: np.ndarray) -> bool:
        """One Sync Write of Goal Velocity for the three joints.

        Parameters
        ----------
        dq : array_like, shape (3,)
            Joint rates [rad/s]. NaN/inf -> 0; rounded to 0.229 rpm and clamped to each servo's
            Velocity Limit. Last line of defence: a joint at or beyond its software limit
            (``joint_min_rad``/``joint_max_rad``, by the last good ``read``) is not driven further
            out (position limits 48/52 do nothing in velocity mode); the runtime's joint-limit
            failsafe is the real guard.

        Returns
        -------
        bool
            False if the packet could not be sent (a Sync Write has no answer: True does not prove
            that a servo took it; a latched Bus Watchdog rejects it silently, see ``read_health``).
        """
        if self._port is None or self._busy():
            return False
        try:
            q = self._q_last
            q_min, q_max = self._q_min_f, self._q_max_f
            units = []
            for k, x in enumerate(np.asarray(dq, dtype=float).reshape(3).tolist()):
                if not math.isfinite(x) or (q[k] >= q_max[k] and x > 0) or (q[k] <= q_min[k] and x < 0):
                    x = 0.0
                units.append(su.goal_velocity_unit(x, self._dirs_i[k], int(self.velocity_limit_units[k])))
            self._port.clearPort()
            self._write_all(sync_write_packet(ADDR_GOAL_VELOCITY, self.ids, units))
            self.last_goal_units = np.array(units, dtype=np.int64)
            return True
        except Exception:  # noqa: BLE001
            self._recover()
            return False
        finally:
            self._lock.release()

    def read_health(self) -> ServoHealthSample | None:
        """Temperature, input voltage, motor current and hardware error of each servo (slow rate).

        One Sync Read of 126..146 (Present Current .. Present Temperature, 21 bytes), one of the Bus
        Watchdog (98, 1 byte), and a read of Hardware Error Status (70) for a servo whose status
        packet carries the alert bit: ~1.7 ms of bus at 1 Mbps. The registers ride on the cycle's
        `read` instead, one servo's every ``WIDE_READ_S / 3`` in turn (a Bulk Read that takes 126..146,
        which holds Present Velocity and Position, from that servo: +0.21 ms of bus on that cycle); a
        call finds every servo's at most `WIDE_READ_S` old and then only reads the Bus Watchdog
        (0.53 ms of bus), which fits the idle time of a 400 Hz cycle. A temperature or voltage is so
        checked at most ``1 / health_rate_hz + WIDE_READ_S`` after it appeared (0.6 s at 2 Hz; the
        sample's ``t`` is the oldest share's read time); a hardware error is still seen by the
        alert bit of every cycle's read. A Bus Watchdog found expired
        (latched: the servo stopped and ignores Goal Velocity) is re-armed (0, then the configured
        period), counted in ``watchdog_expiries`` and reported by ``drain_notes``.

        Returns
        -------
        ServoHealthSample or None
            None if a servo did not answer (the reason in ``last_health_error``).
        """
        if self._port is None or self._busy():
            self.last_health_error = "arm bus: not open" if self._port is None else "arm bus: used by another thread"
            return None
        try:
            return self._read_health()
        except Exception as err:  # noqa: BLE001
            self._recover()
            self.last_health_error = f"arm bus: {type(err).__name__}: {err}"
            return None
        finally:
            self._lock.release()

    def _health_of(self, k: int, error: int, d: bytes, now: float) -> tuple[float, float, float, int]:
        """Current [A], voltage [V], temperature [deg C] and hardware error of joint k from its 126..146 data."""

        def b(addr: int) -> int:
            return d[addr - _HEALTH_START]

        current = float(su.current_units_to_amps(b(ADDR_PRESENT_CURRENT) | (b(ADDR_PRESENT_CURRENT + 1) << 8)))
        volt = float(su.voltage_to_volts(b(ADDR_PRESENT_INPUT_VOLTAGE) | (b(ADDR_PRESENT_INPUT_VOLTAGE + 1) << 8)))
        temp = float(su.temperature_to_celsius(b(ADDR_PRESENT_TEMPERATURE)))
        self._hw_t[k] = -math.inf  # the health check always re-reads a set alert
        return current, volt, temp, self._hardware_error(k, bool(error & 0x80), now)

    def _read_health(self) -> ServoHealthSample | None:
        now = self._clock()
        by = self._health_by
        if all(h is not None and now - h[0] <= self._wide_every_s for h in by):
            got = cast(list[tuple[float, tuple[float, float, float, int]]], by)
            t_regs = min(t for t, _ in got)
            current, volt, temp, hw = (list(x) for x in zip(*(v for _, v in got), strict=True))
        else:  # the reads' share is missing or too old (e.g. failed reads): all three now, in one Sync Read
            answers, failures = self._sync_read(self._req_health, _HEALTH_LEN)
            if failures:
                self.last_health_error = "; ".join(f"servo {i}: {r}" for i, r in failures.items())
                return None
            t_regs = self._clock()
            values = [self._health_of(k, *answers[i], t_regs) for k, i in enumerate(self.ids)]
            current, volt, temp, hw = (list(x) for x in zip(*values, strict=True))
        wd_answers, wd_failures = self._sync_read(self._req_watchdog, 1)
        for i in self.ids:
            if i in wd_failures or su.to_signed(wd_answers[i][1][0], 8) >= 0:
                continue
            self.watchdog_expiries += 1
            try:
                # in the control thread's idle time: one retry only (each lost answer costs ~4.6 ms)
                self._write_item(i, ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog", retries=1)
                self._write_item(i, ADDR_BUS_WATCHDOG, 1, self._watchdog_units, "Bus Watchdog", retries=1)
                self._notes.append(
                    f"servo {i}: Bus Watchdog had expired (no packet for {self.cfg.bus_watchdog_ms} ms: the servo "
                    "stopped and ignored Goal Velocity): re-armed"
                )
            except ArmLinkError as err:
                self._notes.append(f"servo {i}: Bus Watchdog expired and could not be re-armed: {err}")
        self.last_health_error = ""
        return ServoHealthSample(
            t=t_regs,
            ids=self.ids,
            temperature_c=tuple(temp),
            voltage_v=tuple(volt),
            current_a=tuple(current),
            hardware_error=tuple(hw),
        )

    def torque_off(self) -> bool:
        """Torque Enable 0 on every servo (only when disarmed: the runtime decides). True if all acknowledged."""
        if self._port is None:
            return False
        if self._busy():
            raise ArmLinkError("arm bus: torque_off() while another thread uses the link")
        ok = True
        try:
            for i in self.ids:
                try:
                    self._write_item(i, ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
                except ArmLinkError as err:
                    ok = False
                    self._notes.append(str(err))
                except Exception as err:  # noqa: BLE001
                    self._recover()
                    ok = False
                    self._notes.append(f"servo {i}: torque off failed: {err}")
        finally:
            self._lock.release()
        return ok

    def close(self) -> None:
        """Close the port (waits up to 1 s for a transaction of another thread). Idempotent."""
        got = self._lock.acquire(timeout=1.0)
        try:
            self._close_port()
        finally:
            if got:
                self._lock.release()

    def _close_port(self) -> None:
        if self._port is not None:
            try:
                self._port.closePort()
            except Exception:  # noqa: BLE001
                pass
            self._port = None
