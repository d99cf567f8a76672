"""A Dynamixel Protocol 2.0 bus of X-series servos (XM430-W350) behind a pseudo-terminal.

``BusEmulator`` opens a pty (``os.openpty``) and answers on its master side like a chain of
servos on a half-duplex bus, so the unchanged ``dynamixel_sdk`` (``PortHandler(bus.path)``)
talks to it exactly as to a U2D2. It is written from the protocol's definition (e-manual,
"Protocol 2.0" and the XM430-W350 control table), on purpose without ``companion``'s unit code,
so that a unit or sign error on the companion side shows up instead of cancelling out.

Wire format
    Instruction and status packets ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L
    CRC_H``; LEN counts INST + params + CRC after byte stuffing; status packets have INST 0x55
    and an error byte first. CRC-16 (polynomial 0x8005, initial 0, no reflection: the SDK's
    table) over every byte before the CRC *as sent*, i.e. after stuffing. Stuffing: in INST and
    params every ``FF FF FD`` is followed by an extra ``FD`` (sent ``FF FF FD FD``); it is
    removed on receive.

Instructions
    PING (0x01, also broadcast: every servo answers, in ID order), READ (0x02), WRITE (0x03,
    also broadcast), REBOOT (0x08), SYNC READ (0x82: one status packet per listed ID, in the
    order of the list), SYNC WRITE (0x83), FAST SYNC READ (0x8A: one status packet from ID 0xFE
    with one ``ERR ID DATA CRC`` segment per servo, the segment CRCs being running CRCs of the
    unstuffed packet, which the SDK does not check), BULK READ (0x92: an address and a length
    per listed ID, one status packet each, in the order of the list, like SYNC READ). BULK
    WRITE, REG WRITE / ACTION, FACTORY RESET and CLEAR are not emulated (a unicast one gets an
    instruction error; the arm link does not use them).

Error byte of a status packet
    0x01 result fail, 0x02 instruction error (unknown instruction), 0x03 CRC error (only with
    ``crc_error_reply=True``, see below), 0x04 data range (value outside the item's range;
    a Goal value while the Bus Watchdog is latched; a Bus Watchdog value other than 0 while
    latched), 0x05 data length (wrong parameter count, or a write that covers an item only
    partly), 0x06 data limit (Goal Velocity beyond Velocity Limit (44)), 0x07 access (write to a
    read-only or undefined address, read of an undefined address, or an EEPROM item, addr.
    < 64, while Torque Enable is 1). Bit 0x80 (alert) is set in every status packet while
    Hardware Error Status (70) is non-zero. A rejected write changes nothing (all or nothing).

Decisions where the servos' behaviour is not spelled out (documented, testable)
    - A packet with a wrong CRC is dropped without an answer: the servo cannot trust the ID in
      a corrupted packet, and ROBOTIS' own slave implementation (Dynamixel2Arduino's
      ``Slave::processPacket``) discards such packets silently; the client sees
      COMM_RX_TIMEOUT. ``crc_error_reply=True`` answers with error 0x03 instead (the code
      the protocol lists), for the addressed ID.
    - Sync Read with a silent servo in the list: by default (``sync_read_gap="stop"``) the
      servos after it stay silent too, because each one waits for the status packet of the one
      before it (reported for a Dynamixel-Pro, ROBOTIS-GIT/DynamixelSDK#331); the worst case for
      the client. ``sync_read_gap="skip"`` lets them answer. Fast Sync Read with a silent servo
      sends the segments before it and never completes the packet (the SDK: corrupt packet).
    - Bus Watchdog (98, units of 20 ms, checked while torque is on): a servo that has seen no
      valid instruction packet concerning it (its ID, broadcast, or a Sync list naming it) for
      longer than the period stops: Goal Velocity is set to 0, the register reads -1 (0xFF) and
      latches; Goal values (PWM 100, Current 102, Velocity 104, Position 116) become read-only
      (data-range error) until 0 is written to 98 again.
    - A hardware error set with ``set_hardware_error`` switches the torque off if its bits
      intersect Shutdown (63, default 0x34: overheating, electrical shock, overload), as the
      servos do; REBOOT clears it.
    - Status Return Level (68): 2 answers everything, 1 only PING and reads, 0 only PING.
    - A servo whose Baud Rate register (8) does not match the bus rate never hears anything.
    - Undefined addresses inside 0..147 read as 0 (reads across gaps are allowed); addresses
      from 148 on are undefined (indirect addressing is not emulated).

Timing (``timing=True``)
    A packet of n bytes occupies the bus n x 10 / baud seconds (8N1); a servo starts its
    answer Return Delay Time (9, 2 us units) after the end of the instruction, or of the
    previous servo's status packet in a Sync Read. The emulator writes each status packet to
    the pty when its last byte would have arrived, so the SDK sees real-bus latencies (without
    the USB adapter's). Sleeps are ``time.sleep`` (expect ~50-100 us of OS slack).
    The emulator is a thread of the client's process: a client that busy-polls the port (stock
    ``dynamixel_sdk.PortHandler``) holds the GIL between its zero-timeout reads, so the emulator
    may wait up to ``sys.getswitchinterval()`` (5 ms) to answer, and on a loaded machine the
    scheduler adds a few ms now and then. ``DynamixelArmLink`` waits in ``select()`` instead.
    Give clients a generous SDK timeout (LATENCY_TIMER 16) unless a timeout is what is measured.

The plant
    Each servo (``bus.servos[id]``, an ``EmulatedServo``) has ``present_position_ticks`` and
    ``present_velocity_units`` that a plant writes and ``goal_velocity_units`` that it reads,
    plus ``torque_enabled`` and the raw ``peek``/``poke``. With ``integrate=True`` (default)
    the emulator itself integrates position from Goal Velocity while torque is on in velocity
    mode (present velocity = goal velocity). With ``servo_model=ServoConfig()`` the built-in plant
    is instead the X-series velocity loop of ``hil.servo`` (PI with PWM, current and velocity
    limits, back-EMF) on an unloaded output of inertia ``load_inertia``, with the gains and limits
    of the servo's own control table (Velocity I/P Gain 76/78, PWM Limit 36, Current Limit 38,
    Velocity Limit 44: a write takes effect): Present Velocity follows Goal Velocity with the loop's
    dynamics (~25 ms envelope), Present Current (126, 2.69 mA) and Present PWM (124) are the
    model's. ``plant(bus, now)`` is called with ``bus.lock``
    held before every instruction is answered (``now`` = ``time.monotonic()``); code in other
    threads that changes several fields at once should hold ``bus.lock``.
"""

from __future__ import annotations

import collections
import math
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from hil.servo.config import ServoConfig
from hil.servo.pi import N_SERVO_STATE, ST_CURRENT, ST_PWM, pack_servo, servo_torque

# --------------------------------------------------------------------------- protocol constants

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REBOOT = 0x08
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_FAST_SYNC_READ = 0x8A

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80

# Hardware Error Status (70) bits.
HW_INPUT_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_ENCODER = 0x08
HW_ELECTRICAL_SHOCK = 0x10
HW_OVERLOAD = 0x20

BAUD_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
"""Baud Rate register (8) value -> bus rate [baud]."""

MODEL_XM430_W350 = 1020

# Unit definitions of the e-manual, restated here on purpose (see the module docstring).
_TICKS_PER_REV = 4096
_RPM_PER_VELOCITY_UNIT = 0.229
_TICKS_PER_S_PER_VELOCITY_UNIT = _RPM_PER_VELOCITY_UNIT / 60.0 * _TICKS_PER_REV
_RAD_S_PER_VELOCITY_UNIT = _RPM_PER_VELOCITY_UNIT * 2.0 * math.pi / 60.0
_A_PER_CURRENT_UNIT = 2.69e-3
_SERVO_STEP_S = 1e-3  # integration step of the servo model [s]
_WATCHDOG_UNIT_S = 0.020
_RETURN_DELAY_UNIT_S = 2e-6
_EEPROM_END = 64
_TABLE_END = 148
_MAX_PACKET = 1024
_STALE_PARTIAL_S = 0.1


@dataclass(frozen=True)
class Item:
    """One control-table item: address, size [bytes], writable, factory default and range."""

    addr: int
    size: int
    name: str
    writable: bool
    default: int
    lo: int = 0
    hi: int = 0
    signed: bool = False
    choices: tuple[int, ...] = ()


# XM430-W350 (Protocol 2.0) control table, e-manual; EEPROM below 64, RAM from 64.
ITEMS: tuple[Item, ...] = (
    Item(0, 2, "model_number", False, MODEL_XM430_W350),
    Item(2, 4, "model_information", False, 0),
    Item(6, 1, "firmware_version", False, 52),
    Item(7, 1, "id", True, 1, 0, MAX_ID),
    Item(8, 1, "baud_rate", True, 1, 0, 7),
    Item(9, 1, "return_delay_time", True, 250, 0, 254),
    Item(10, 1, "drive_mode", True, 0, 0, 13),
    Item(11, 1, "operating_mode", True, 3, choices=(0, 1, 3, 4, 5, 16)),
    Item(12, 1, "secondary_id", True, 255, 0, 255),
    Item(13, 1, "protocol_type", True, 2, choices=(1, 2)),
    Item(20, 4, "homing_offset", True, 0, -1_044_479, 1_044_479, signed=True),
    Item(24, 4, "moving_threshold", True, 10, 0, 1023),
    Item(31, 1, "temperature_limit", True, 80, 0, 100),
    Item(32, 2, "max_voltage_limit", True, 160, 95, 160),
    Item(34, 2, "min_voltage_limit", True, 95, 95, 160),
    Item(36, 2, "pwm_limit", True, 885, 0, 885),
    Item(38, 2, "current_limit", True, 1193, 0, 1193),
    Item(44, 4, "velocity_limit", True, 200, 0, 1023),
    Item(48, 4, "max_position_limit", True, 4095, 0, 4095),
    Item(52, 4, "min_position_limit", True, 0, 0, 4095),
    Item(60, 1, "startup_configuration", True, 0, 0, 3),
    Item(63, 1, "shutdown", True, 0x34, 0, 255),
    Item(64, 1, "torque_enable", True, 0, 0, 1),
    Item(65, 1, "led", True, 0, 0, 1),
    Item(68, 1, "status_return_level", True, 2, 0, 2),
    Item(69, 1, "registered_instruction", False, 0),
    Item(70, 1, "hardware_error_status", False, 0),
    Item(76, 2, "velocity_i_gain", True, 1920, 0, 16383),
    Item(78, 2, "velocity_p_gain", True, 100, 0, 16383),
    Item(80, 2, "position_d_gain", True, 0, 0, 16383),
    Item(82, 2, "position_i_gain", True, 0, 0, 16383),
    Item(84, 2, "position_p_gain", True, 800, 0, 16383),
    Item(88, 2, "feedforward_2nd_gain", True, 0, 0, 16383),
    Item(90, 2, "feedforward_1st_gain", True, 0, 0, 16383),
    Item(98, 1, "bus_watchdog", True, 0, 0, 127, signed=True),
    Item(100, 2, "goal_pwm", True, 0, -885, 885, signed=True),
    Item(102, 2, "goal_current", True, 0, -1193, 1193, signed=True),
    Item(104, 4, "goal_velocity", True, 0, -1023, 1023, signed=True),
    Item(108, 4, "profile_acceleration", True, 0, 0, 32767),
    Item(112, 4, "profile_velocity", True, 0, 0, 32767),
    Item(116, 4, "goal_position", True, 0, -1_048_575, 1_048_575, signed=True),
    Item(120, 2, "realtime_tick", False, 0),
    Item(122, 1, "moving", False, 0),
    Item(123, 1, "moving_status", False, 0),
    Item(124, 2, "present_pwm", False, 0, signed=True),
    Item(126, 2, "present_current", False, 0, signed=True),  # about 2.69 mA (XL430 / MX-28: Present Load, 0.1 %)
    Item(128, 4, "present_velocity", False, 0, signed=True),
    Item(132, 4, "present_position", False, 2048, signed=True),
    Item(136, 4, "velocity_trajectory", False, 0, signed=True),
    Item(140, 4, "position_trajectory", False, 0, signed=True),
    Item(144, 2, "present_input_voltage", False, 120),
    Item(146, 1, "present_temperature", False, 30),
    Item(147, 1, "backup_ready", False, 0),
)
ITEM_BY_NAME = {it.name: it for it in ITEMS}
_ITEM_AT: list[Item | None] = [None] * _TABLE_END
for _it in ITEMS:
    for _a in range(_it.addr, _it.addr + _it.size):
        _ITEM_AT[_a] = _it
_GOAL_ITEMS = {100, 102, 104, 116}

# --------------------------------------------------------------------------- packet helpers

_CRC_TABLE = []
for _i in range(256):
    _c = _i << 8
    for _ in range(8):
        _c = ((_c << 1) ^ 0x8005) if _c & 0x8000 else (_c << 1)
    _CRC_TABLE.append(_c & 0xFFFF)


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """Protocol 2.0 CRC-16: polynomial 0x8005, initial value 0, MSB first (the SDK's ``updateCRC``)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def _stuff(prefix: bytes, body: bytes) -> bytes:
    """Byte-stuff INST + params: after every FF FF FD (looking back into ``prefix``) insert FD."""
    if b"\xff\xff\xfd" not in prefix[-2:] + body:  # nearly every packet: nothing to stuff
        return bytes(body)
    ctx = bytearray(prefix)
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and ctx[-1] == 0xFF and ctx[-2] == 0xFF:
            out.append(0xFD)
        ctx.append(b)
    return bytes(out)


def _unstuff(prefix: bytes, body: bytes) -> bytes:
    """Undo ``_stuff``: the FD that follows FF FF FD is dropped."""
    if b"\xfd\xfd" not in body and not (body[:1] == b"\xfd" and prefix.endswith(b"\xff\xff\xfd")):
        return bytes(body)  # no FD FD anywhere: nothing was stuffed
    out = bytearray(prefix)
    n0, i = len(prefix), 0
    while i < len(body):
        b = body[i]
        out.append(b)
        i += 1
        if b == 0xFD and out[-2] == 0xFF and out[-3] == 0xFF and i < len(body) and body[i] == 0xFD:
            i += 1
    return bytes(out[n0:])


def build_packet(dxl_id: int, body: bytes, corrupt_crc: bool = False) -> bytes:
    """A complete packet: header, ID, LEN, stuffed ``body`` (INST + params), CRC.

    Parameters
    ----------
    dxl_id : int
    body : bytes
        Instruction (or 0x55 + error byte for a status packet) followed by the parameters,
        unstuffed.
    corrupt_crc : bool
        Send a wrong CRC (fault injection).
    """
    prefix = HEADER + bytes([dxl_id])
    stuffed = _stuff(prefix + b"\x00\x00", body)
    length = len(stuffed) + 2
    pkt = prefix + bytes([length & 0xFF, length >> 8]) + stuffed
    crc = crc16(pkt) ^ (0xFFFF if corrupt_crc else 0)
    return pkt + bytes([crc & 0xFF, crc >> 8])


def instruction_packet(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """An instruction packet (for tests and raw clients)."""
    return build_packet(dxl_id, bytes([inst]) + bytes(params))


def parse_packet(pkt: bytes) -> tuple[int, int, bytes]:
    """(ID, INST, unstuffed params) of a complete packet whose CRC is right; ValueError otherwise."""
    if len(pkt) < 10 or pkt[:4] != HEADER:
        raise ValueError("not a Protocol 2.0 packet")
    length = pkt[5] | (pkt[6] << 8)
    if len(pkt) != 7 + length:
        raise ValueError(f"length field {length} does not match {len(pkt)} bytes")
    if crc16(pkt[:-2]) != (pkt[-2] | (pkt[-1] << 8)):
        raise ValueError("CRC mismatch")
    body = _unstuff(pkt[:7], pkt[7:-2])
    return pkt[4], body[0], body[1:]


def _to_signed(v: int, bits: int) -> int:
    return v - (1 << bits) if v >= 1 << (bits - 1) else v


# --------------------------------------------------------------------------- one servo


class EmulatedServo:
    """One X-series servo: its control table, its motion and its faults.

    The register content is the truth; the properties are views of it. Setting a property (or
    ``poke``) bypasses the protocol's checks: that is the plant's and the test's side.
    """

    def __init__(self, dxl_id: int, baud: int, model: int = MODEL_XM430_W350) -> None:
        self.table = bytearray(_TABLE_END)
        for it in ITEMS:
            self._put(it, it.default)
        self._put(ITEM_BY_NAME["model_number"], model)
        self._put(ITEM_BY_NAME["id"], dxl_id)
        code = {v: k for k, v in BAUD_CODES.items()}.get(baud, 3)
        self._put(ITEM_BY_NAME["baud_rate"], code)
        self.silent = False
        self.corrupt_crc_count = 0
        self.last_error = 0
        """Error of the last instruction this servo processed (also for Sync Write, which has no answer)."""
        self.t_last_packet = time.monotonic()
        self.t_advanced = self.t_last_packet
        self._pos = float(self.present_position_ticks)
        self.servo_model: ServoConfig | None = None
        """Velocity-loop model of the built-in plant (``BusEmulator(servo_model=...)``); None: ideal."""
        self.load_inertia = 0.02
        """Inertia on the output in the servo model [kg m^2]."""
        self._w = 0.0  # output speed of the servo model [rad/s]
        self._pi_key: tuple | None = None
        self._pi_prm = np.zeros((1, 0))
        self._pi_st = np.zeros((1, N_SERVO_STATE))
        self._pi_io = np.zeros((3, 1))  # goal, speed, torque

    # raw access ---------------------------------------------------------------------------

    def _put(self, it: Item, value: int) -> None:
        self.table[it.addr : it.addr + it.size] = (int(value) & ((1 << (8 * it.size)) - 1)).to_bytes(it.size, "little")

    def _get(self, it: Item) -> int:
        v = int.from_bytes(self.table[it.addr : it.addr + it.size], "little")
        return _to_signed(v, 8 * it.size) if it.signed else v

    def peek(self, name: str) -> int:
        """The value of item ``name`` (signed items decoded)."""
        return self._get(ITEM_BY_NAME[name])

    def poke(self, name: str, value: int) -> None:
        """Set item ``name`` directly (no access, range or torque checks)."""
        it = ITEM_BY_NAME[name]
        self._put(it, value)
        if name == "present_position":
            self._pos = float(value)

    # views --------------------------------------------------------------------------------

    @property
    def id(self) -> int:
        return self.table[7]

    @property
    def torque_enabled(self) -> bool:
        return self.table[64] == 1

    @torque_enabled.setter
    def torque_enabled(self, on: bool) -> None:
        self.table[64] = 1 if on else 0

    @property
    def operating_mode(self) -> int:
        return self.table[11]

    @property
    def return_delay_s(self) -> float:
        return self.table[9] * _RETURN_DELAY_UNIT_S

    @property
    def goal_velocity_units(self) -> int:
        """Goal Velocity (104) [0.229 rpm], signed."""
        return self.peek("goal_velocity")

    @goal_velocity_units.setter
    def goal_velocity_units(self, v: int) -> None:
        self.poke("goal_velocity", v)

    @property
    def present_velocity_units(self) -> int:
        """Present Velocity (128) [0.229 rpm], signed."""
        return self.peek("present_velocity")

    @present_velocity_units.setter
    def present_velocity_units(self, v: int) -> None:
        self.poke("present_velocity", v)

    @property
    def present_position_ticks(self) -> int:
        """Present Position (132) [ticks], signed 32-bit (multi-turn in velocity mode)."""
        return self.peek("present_position")

    @present_position_ticks.setter
    def present_position_ticks(self, v: int) -> None:
        self.poke("present_position", v)

    @property
    def velocity_limit_units(self) -> int:
        return self.peek("velocity_limit")

    @property
    def hardware_error(self) -> int:
        return self.table[70]

    @property
    def bus_watchdog(self) -> int:
        """Bus Watchdog (98): 0 off, 1..127 (x 20 ms), -1 expired (latched)."""
        return self.peek("bus_watchdog")

    @property
    def watchdog_latched(self) -> bool:
        return self.bus_watchdog < 0

    @property
    def baud(self) -> int:
        return BAUD_CODES.get(self.table[8], 0)

    # protocol -----------------------------------------------------------------------------

    def error_byte(self, err: int) -> int:
        return err | (ERR_ALERT if self.table[70] else 0)

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        """(error, data) of a READ: undefined addresses from 148 on give an access error."""
        if length == 0:
            return ERR_DATA_LENGTH, b""
        if addr + length > _TABLE_END:
            return ERR_ACCESS, b""
        return 0, bytes(self.table[addr : addr + length])

    def write(self, addr: int, data: bytes, now: float) -> int:
        """Apply a WRITE of ``data`` at ``addr`` (all or nothing); returns the error code (0 = ok)."""
        n = len(data)
        if n == 0:
            return ERR_DATA_LENGTH
        if addr + n > _TABLE_END:
            return ERR_ACCESS
        items: list[tuple[Item, int]] = []
        a = addr
        while a < addr + n:
            it = _ITEM_AT[a]
            if it is None or not it.writable:
                return ERR_ACCESS
            if it.addr != a or it.addr + it.size > addr + n:
                return ERR_DATA_LENGTH
            raw = int.from_bytes(data[a - addr : a - addr + it.size], "little")
            items.append((it, _to_signed(raw, 8 * it.size) if it.signed else raw))
            a += it.size
        for it, v in items:
            if not it.writable:
                return ERR_ACCESS
            if it.addr < _EEPROM_END and self.torque_enabled:
                return ERR_ACCESS
            if it.addr in _GOAL_ITEMS and self.watchdog_latched:
                return ERR_DATA_RANGE
            if it.name == "bus_watchdog" and self.watchdog_latched and v != 0:
                return ERR_DATA_RANGE
            if it.choices:
                if v not in it.choices:
                    return ERR_DATA_RANGE
            elif not it.lo <= v <= it.hi:
                return ERR_DATA_RANGE
            if it.name == "goal_velocity" and abs(v) > self.velocity_limit_units:
                return ERR_DATA_LIMIT
        for it, v in items:
            if it.name == "torque_enable" and v and not self.torque_enabled:
                self.t_last_packet = now  # the watchdog counts from torque-on
            self._put(it, v)
        return 0

    def reboot(self) -> None:
        """REBOOT: RAM back to defaults, hardware error cleared, position back within one turn."""
        pos = self.present_position_ticks % _TICKS_PER_REV
        for it in ITEMS:
            if it.addr >= _EEPROM_END and it.name not in ("present_input_voltage", "present_temperature"):
                self._put(it, it.default)
        self.present_position_ticks = pos

    # motion -------------------------------------------------------------------------------

    def advance(self, now: float, integrate: bool) -> None:
        """Bring the servo to time ``now``: Bus Watchdog expiry, then the built-in integrator."""
        t0 = self.t_advanced
        if now <= t0:
            return
        wd = self.bus_watchdog
        if wd > 0 and self.torque_enabled:
            t_exp = self.t_last_packet + wd * _WATCHDOG_UNIT_S
            if t_exp < now:
                if integrate:
                    self._integrate(max(t0, t_exp) - t0)
                    t0 = max(t0, t_exp)
                self.poke("bus_watchdog", -1)
                self.goal_velocity_units = 0
        if integrate:
            self._integrate(now - t0)
        self.t_advanced = now

    def _integrate(self, dt: float) -> None:
        if dt <= 0:
            return
        if self.servo_model is not None:
            self._integrate_model(dt)
            return
        if self.torque_enabled and self.operating_mode == 1:
            v = self.goal_velocity_units
            self._pos += v * _TICKS_PER_S_PER_VELOCITY_UNIT * dt
            self.poke("present_velocity", v)
            self.poke("velocity_trajectory", v)
            pos = self._pos
            self._put(ITEM_BY_NAME["present_position"], int(math.floor(pos + 0.5)))
        else:
            self.poke("present_velocity", 0)

    def _integrate_model(self, dt: float) -> None:
        """The built-in plant with ``hil.servo``'s velocity loop on an unloaded output (1 ms steps)."""
        assert self.servo_model is not None
        if not (self.torque_enabled and self.operating_mode == 1):
            self._w = 0.0
            self._pi_st[:] = 0.0
            for name in ("present_velocity", "present_current", "present_pwm"):
                self.poke(name, 0)
            return
        key = tuple(self.peek(n) for n in ("velocity_p_gain", "velocity_i_gain", "pwm_limit", "current_limit"))
        key += (self.velocity_limit_units,)
        if key != self._pi_key:
            p, i, pwm, cur, vel = key
            cfg = replace(
                self.servo_model,
                velocity_p_gain=p,
                velocity_i_gain=i,
                pwm_limit=pwm,
                current_limit=cur,
                velocity_limit=vel,
            )
            self._pi_prm = pack_servo([cfg])
            self._pi_key = key
        n = max(1, int(math.ceil(dt / _SERVO_STEP_S - 1e-9)))
        h = dt / n
        goal, w, tau = self._pi_io
        goal[0] = self.goal_velocity_units * _RAD_S_PER_VELOCITY_UNIT
        for _ in range(n):
            w[0] = self._w
            servo_torque(goal, w, h, self._pi_prm, self._pi_st, tau)
            self._w += tau[0] / self.load_inertia * h
            self._pos += self._w * h / (2.0 * math.pi) * _TICKS_PER_REV
        self._put(ITEM_BY_NAME["present_position"], int(math.floor(self._pos + 0.5)))
        self.poke("present_velocity", int(round(self._w / _RAD_S_PER_VELOCITY_UNIT)))
        self.poke("velocity_trajectory", self.goal_velocity_units)
        self.poke("present_current", int(round(self._pi_st[0, ST_CURRENT] / _A_PER_CURRENT_UNIT)))
        self.poke("present_pwm", int(round(self._pi_st[0, ST_PWM])))


# --------------------------------------------------------------------------- the bus


class BusEmulator:
    """A chain of emulated X-series servos on a pseudo-terminal (see the module docstring).

    Parameters
    ----------
    ids : sequence of int
        Servo IDs on the bus.
    baud : int
        Bus rate [baud]; the servos' Baud Rate registers are set to match.
    timing : bool
        Reproduce the bus's byte times and Return Delay Time (False: answer at once).
    integrate : bool
        Built-in plant: position integrates Goal Velocity while torque is on (velocity mode).
    plant : callable, optional
        ``plant(bus, now)``, called with ``bus.lock`` held before every instruction is answered.
    crc_error_reply : bool
        Answer a packet with a wrong CRC with error 0x03 instead of staying silent.
    sync_read_gap : {"stop", "skip"}
        What the servos after a silent one in a Sync Read do (see the module docstring).
    model : int
        Model Number of every servo (1020 = XM430-W350).
    servo_model : ServoConfig, optional
        Built-in plant with the X-series velocity loop (see the module docstring); default None:
        present velocity = goal velocity.
    load_inertia : float
        Inertia on each servo's output in that model [kg m^2] (rotor 0.010 plus a light link).

    Attributes
    ----------
    path : str
        The pty slave device to give to ``PortHandler``.
    servos : dict of int -> EmulatedServo
    lock : threading.RLock
    crc_errors : int
        Packets dropped (or answered 0x03) for a wrong CRC.
    log : collections.deque of (float, int, int, bytes)
        ``(time, id, instruction, params)`` of every valid instruction packet received.
    """

    def __init__(
        self,
        ids=(1, 2, 3),
        baud: int = 1_000_000,
        timing: bool = True,
        integrate: bool = True,
        plant: Callable[[BusEmulator, float], None] | None = None,
        crc_error_reply: bool = False,
        sync_read_gap: str = "stop",
        model: int = MODEL_XM430_W350,
        servo_model: ServoConfig | None = None,
        load_inertia: float = 0.02,
    ) -> None:
        if sync_read_gap not in ("stop", "skip"):
            raise ValueError(f"sync_read_gap must be 'stop' or 'skip', got {sync_read_gap!r}")
        self.baud = int(baud)
        self.timing = timing
        self.integrate = integrate
        self.plant = plant
        self.crc_error_reply = crc_error_reply
        self.sync_read_gap = sync_read_gap
        self.lock = threading.RLock()
        self.servos: dict[int, EmulatedServo] = {i: EmulatedServo(i, self.baud, model) for i in ids}
        for sv in self.servos.values():
            sv.servo_model = servo_model
            sv.load_inertia = float(load_inertia)
        self.crc_errors = 0
        self.max_answer_delay_s = 0.0  # longest time from a request's bytes read to its answer written [s]
        # how long after its last byte would have arrived on a real bus each answer was written [s] (timing only)
        self.answer_late_s: collections.deque = collections.deque(maxlen=100_000)
        # per answered request: (request read, answer due on a real bus, last answer written), monotonic [s]
        self.answer_times: collections.deque = collections.deque(maxlen=100_000)
        self.max_loop_gap_s = (0.0, 0.0)  # (longest time between two wake-ups of the bus thread [s], when)
        self.goal_writes = 0  # SYNC WRITEs of Goal Velocity (104) received
        self.max_goal_gap_s = 0.0  # longest time between two of them [s]
        self._t_goal: float | None = None
        self.log: collections.deque = collections.deque(maxlen=100_000)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus_free = 0.0

    # lifecycle ----------------------------------------------------------------------------

    def start(self) -> BusEmulator:
        """Start answering (a daemon thread). Returns self."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="dxl-bus-emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the pty."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1

    def __enter__(self) -> BusEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # fault hooks --------------------------------------------------------------------------

    def silence(self, dxl_id: int, silent: bool = True) -> None:
        """The servo stops hearing and answering (cable cut, power lost); ``silent=False`` restores it."""
        with self.lock:
            self.servos[dxl_id].silent = silent

    def corrupt_next_crc(self, dxl_id: int, count: int = 1) -> None:
        """The next ``count`` status packets of the servo carry a wrong CRC."""
        with self.lock:
            self.servos[dxl_id].corrupt_crc_count += count

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Set Hardware Error Status (70); non-zero sets the alert bit in every status packet
        and, for the bits in Shutdown (63), switches the torque off. 0 clears it (REBOOT also)."""
        with self.lock:
            s = self.servos[dxl_id]
            s.poke("hardware_error_status", bits)
            if bits & s.peek("shutdown"):
                s.torque_enabled = False

    # main loop ----------------------------------------------------------------------------

    def _run(self) -> None:
        buf = bytearray()
        t_data = t_loop = time.monotonic()
        while not self._stop.is_set():
            armed = any(s.bus_watchdog > 0 and s.torque_enabled for s in self.servos.values())
            try:
                ready, _, _ = select.select([self._master], [], [], 0.002 if armed else 0.05)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if armed and now - t_loop > self.max_loop_gap_s[0]:
                self.max_loop_gap_s = (now - t_loop, now)
            t_loop = now
            if ready:
                try:
                    chunk = os.read(self._master, 4096)
                except BlockingIOError:
                    chunk = b""
                except OSError:  # EIO: no slave side open (cannot happen while we hold ours)
                    time.sleep(0.01)
                    continue
                if chunk:
                    buf += chunk
                    t_data = now
            with self.lock:
                self._advance(now)
            while True:
                pkt = self._extract(buf, now - t_data > _STALE_PARTIAL_S)
                if pkt is None:
                    break
                self._handle(pkt, now)

    def _advance(self, now: float) -> None:
        for s in self.servos.values():
            s.advance(now, self.integrate)

    @staticmethod
    def _extract(buf: bytearray, stale: bool) -> bytes | None:
        """Take the next complete packet (header to CRC) out of ``buf``; None if there is none yet."""
        while True:
            i = buf.find(HEADER)
            if i < 0:
                del buf[: max(0, len(buf) - 3)]
                return None
            del buf[:i]
            if len(buf) < 7:
                return None
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > _MAX_PACKET:
                del buf[:1]
                continue
            if len(buf) < 7 + length:
                if stale:  # an incomplete packet nobody will finish: resynchronise
                    del buf[:1]
                    continue
                return None
            pkt = bytes(buf[: 7 + length])
            del buf[: 7 + length]
            return pkt

    def _byte_time(self, n: int) -> float:
        return n * 10.0 / self.baud if self.timing else 0.0

    def _handle(self, pkt: bytes, t_arrival: float) -> None:
        t_end = max(t_arrival, self._bus_free) + self._byte_time(len(pkt))
        replies: list[tuple[float, bytes]] = []  # (return delay [s], status packet)
        with self.lock:
            try:
                dxl_id, inst, params = parse_packet(pkt)
            except ValueError:
                self.crc_errors += 1
                s = self.servos.get(pkt[4])
                if self.crc_error_reply and s is not None and self._hears(s):
                    replies.append((s.return_delay_s, self._status(s, ERR_CRC)))
            else:
                self.log.append((t_arrival, dxl_id, inst, params))
                if inst == INST_SYNC_WRITE and len(params) >= 2 and params[0] | (params[1] << 8) == 104:
                    if self._t_goal is not None:
                        self.max_goal_gap_s = max(self.max_goal_gap_s, t_arrival - self._t_goal)
                    self._t_goal = t_arrival
                    self.goal_writes += 1
                if self.plant is not None:
                    self.plant(self, t_arrival)
                replies = self._dispatch(dxl_id, inst, params, t_arrival)
        self._send(replies, t_end, t_arrival)

    def _send(self, replies, t_end: float, t_arrival: float) -> None:
        t = t_end
        for delay, data in replies:
            t += (delay if self.timing else 0.0) + self._byte_time(len(data))
            if self.timing:
                dt = t - time.monotonic()
                if dt > 0:
                    time.sleep(dt)
            try:
                os.write(self._master, data)
            except OSError:
                return
        if replies:
            done = time.monotonic()
            self.max_answer_delay_s = max(self.max_answer_delay_s, done - t_arrival)
            if self.timing:
                self.answer_late_s.append(done - t)
            self.answer_times.append((t_arrival, t, done))
        self._bus_free = t

    def _hears(self, s: EmulatedServo) -> bool:
        return not s.silent and s.baud == self.baud

    def _status(self, s: EmulatedServo, err: int, params: bytes | bytearray = b"") -> bytes:
        s.last_error = err
        corrupt = s.corrupt_crc_count > 0
        if corrupt:
            s.corrupt_crc_count -= 1
        return build_packet(s.id, bytes([INST_STATUS, s.error_byte(err)]) + params, corrupt_crc=corrupt)

    def _answers(self, s: EmulatedServo, inst: int) -> bool:
        level = s.table[68]
        reads = (INST_READ, INST_SYNC_READ, INST_FAST_SYNC_READ, INST_BULK_READ)
        return level >= 2 or inst == INST_PING or (level == 1 and inst in reads)

    def _dispatch(self, dxl_id: int, inst: int, p: bytes, now: float) -> list:
        if dxl_id == BROADCAST_ID:
            targets = [s for s in self.servos.values() if self._hears(s)]
        else:
            s = self.servos.get(dxl_id)
            targets = [s] if s is not None and self._hears(s) else []
        # Sync instructions name their servos in the parameters.
        if inst in (INST_SYNC_READ, INST_FAST_SYNC_READ, INST_SYNC_WRITE) and dxl_id == BROADCAST_ID:
            return self._sync(inst, p, now)
        if inst == INST_BULK_READ and dxl_id == BROADCAST_ID:
            return self._bulk_read(p, now)
        for s in targets:
            s.t_last_packet = now
        out = []
        if inst == INST_PING:
            for s in sorted(targets, key=lambda s: s.id):
                out.append((s.return_delay_s, self._status(s, 0, s.table[0:2] + s.table[6:7])))
            return out
        if dxl_id == BROADCAST_ID and inst != INST_WRITE:
            return []  # broadcast READ/REBOOT/unknown: nothing to answer
        for s in targets:
            if inst == INST_READ:
                if len(p) != 4:
                    out.append((s.return_delay_s, self._status(s, ERR_DATA_LENGTH)))
                    continue
                err, data = s.read(p[0] | (p[1] << 8), p[2] | (p[3] << 8))
                if self._answers(s, inst):
                    out.append((s.return_delay_s, self._status(s, err, data)))
            elif inst == INST_WRITE:
                answers = self._answers(s, inst)  # by the Status Return Level before this write
                if len(p) < 3:
                    err = ERR_DATA_LENGTH
                else:
                    old_id = s.id
                    err = s.write(p[0] | (p[1] << 8), p[2:], now)
                    if s.id != old_id:
                        self.servos = {k: v for k, v in self.servos.items() if v is not s}
                        self.servos[s.id] = s
                s.last_error = err
                if dxl_id != BROADCAST_ID and answers:
                    out.append((s.return_delay_s, self._status(s, err)))
            elif inst == INST_REBOOT:  # the servo answers, then restarts
                if self._answers(s, inst):
                    out.append((s.return_delay_s, self._status(s, 0)))
                s.reboot()
            else:
                out.append((s.return_delay_s, self._status(s, ERR_INSTRUCTION)))
        return out

    def _bulk_read(self, p: bytes, now: float) -> list:
        """BULK READ: ``ID ADDR_L ADDR_H LEN_L LEN_H`` per servo, each its own range; answered in the list's order,
        each servo after the one before it (a silent one stops the rest, as in a Sync Read, ``sync_read_gap``)."""
        entries = [(p[k], p[k + 1] | (p[k + 2] << 8), p[k + 3] | (p[k + 4] << 8)) for k in range(0, len(p) - 4, 5)]
        for i, _, _ in entries:
            s = self.servos.get(i)
            if s is not None and self._hears(s):
                s.t_last_packet = now
        return self._answer_in_turn(INST_BULK_READ, entries)

    def _answer_in_turn(self, inst: int, entries: list[tuple[int, int, int]]) -> list:
        """The status packets of a Sync or Bulk Read: ``(id, addr, length)`` in the list's order (`sync_read_gap`)."""
        out = []
        for i, addr, length in entries:
            s = self.servos.get(i)
            if s is None or not self._hears(s) or not self._answers(s, inst):
                if self.sync_read_gap == "stop":
                    break
                continue
            err, data = s.read(addr, length)
            out.append((s.return_delay_s, self._status(s, err, data)))
        return out

    def _sync(self, inst: int, p: bytes, now: float) -> list:
        if len(p) < 4:
            return []
        addr, length = p[0] | (p[1] << 8), p[2] | (p[3] << 8)
        if inst == INST_SYNC_WRITE:
            rec = 1 + length
            for k in range(4, len(p) - rec + 1, rec):
                s = self.servos.get(p[k])
                if s is not None and self._hears(s):
                    s.t_last_packet = now
                    s.last_error = s.write(addr, p[k + 1 : k + rec], now)
            return []
        ids = list(p[4:])
        for i in ids:
            s = self.servos.get(i)
            if s is not None and self._hears(s):
                s.t_last_packet = now
        if inst == INST_SYNC_READ:
            return self._answer_in_turn(inst, [(i, addr, length) for i in ids])
        # Fast Sync Read: one packet from the broadcast ID, a segment per servo.
        body = bytearray([INST_STATUS])
        prefix = HEADER + bytes([BROADCAST_ID])
        length_field = 1 + (length + 4) * len(ids)  # INST + segments (the last CRC is the packet's)
        head = prefix + bytes([length_field & 0xFF, length_field >> 8])
        delay = 0.0
        for n, i in enumerate(ids):
            s = self.servos.get(i)
            if s is None or not self._hears(s):
                # The packet is never completed: send what the servos before this one put on the bus.
                return [(delay, head + _stuff(head, bytes(body)))] if n else []
            err, data = s.read(addr, length)
            if len(data) != length:
                data = bytes(length)
            body += bytes([s.error_byte(err), s.id]) + data
            delay += s.return_delay_s
            if n < len(ids) - 1:
                crc = crc16(head + body)
                body += bytes([crc & 0xFF, crc >> 8])
        stuffed = _stuff(head, bytes(body))
        length_field = len(stuffed) + 2
        pkt = prefix + bytes([length_field & 0xFF, length_field >> 8]) + stuffed
        crc = crc16(pkt)
        return [(delay, pkt + bytes([crc & 0xFF, crc >> 8]))]
