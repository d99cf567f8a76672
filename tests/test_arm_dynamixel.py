"""DynamixelArmLink through the real dynamixel-sdk against the Protocol 2.0 bus emulator on a pty."""

import errno
import math
import os
import time

import dynamixel_sdk.port_handler as sdk_port_handler
import numpy as np
import pytest
import serial

from companion.links import servo_units as su
from companion.links.arm_dynamixel import DynamixelArmLink, ftdi_latency_warning
from companion.links.base import ArmLinkError
from companion.links.config import ArmConfig
from hil import dxl_bus as db
from hil.dxl_bus import BusEmulator

IDS = (1, 2, 3)
OFFSETS = (math.pi, 1.0, 0.5)
DIRECTIONS = (1, -1, 1)


@pytest.fixture(autouse=True)
def _restore_latency_timer(monkeypatch):
    # open() sets the SDK's process-wide module constant: give it back after each test.
    monkeypatch.setattr(sdk_port_handler, "LATENCY_TIMER", sdk_port_handler.LATENCY_TIMER)


def make_cfg(port, **kw):
    # LATENCY_TIMER 16 (the SDK default) except where a timeout is measured: on a loaded 2-vCPU test
    # machine the emulator thread can be scheduled a few ms late, which the product's 1 ms (a 4.6 ms
    # timeout) would turn into a false "no status packet" although no real bus is involved.
    base = dict(
        port=port, ids=IDS, offsets_rad=OFFSETS, directions=DIRECTIONS, bus_watchdog_ms=200, latency_timer_ms=16.0
    )
    base.update(kw)
    return ArmConfig(**base)


@pytest.fixture
def bus():
    b = BusEmulator(ids=IDS, timing=False, integrate=False).start()
    yield b
    b.stop()


@pytest.fixture
def link(bus):
    lk = DynamixelArmLink(make_cfg(bus.path))
    lk.open()
    yield lk
    lk.close()


def _writes(bus, since=0):
    """(id, addr, data) of every WRITE / SYNC WRITE the emulator received after log entry ``since``."""
    out = []
    for _t, dxl_id, inst, p in list(bus.log)[since:]:
        if inst == db.INST_WRITE:
            out.append((dxl_id, p[0] | (p[1] << 8), bytes(p[2:])))
        elif inst == db.INST_SYNC_WRITE:
            addr, n = p[0] | (p[1] << 8), p[2] | (p[3] << 8)
            for k in range(4, len(p), n + 1):
                out.append((p[k], addr, bytes(p[k + 1 : k + 1 + n])))
    return out


# ---------------------------------------------------------------- open / configure


def test_open_sets_latency_timer_and_pings(bus):
    lk = DynamixelArmLink(make_cfg(bus.path, latency_timer_ms=2.0))
    lk.open()
    try:
        assert sdk_port_handler.LATENCY_TIMER == 2.0
        assert lk.model_numbers == {1: 1020, 2: 1020, 3: 1020}
        np.testing.assert_array_equal(lk.velocity_limit_units, [200, 200, 200])
        assert lk.warnings == []  # a pty has no FTDI latency_timer
    finally:
        lk.close()
    lk.close()  # idempotent


def test_configure_on_the_ground_changes_mode_and_return_delay(bus, link):
    bus.servos[2].torque_enabled = True  # EEPROM locked: configure must switch it off first
    lines = link.configure(on_ground=True)
    print("\n".join(lines))
    text = "\n".join(lines)
    for i in IDS:
        assert f"servo {i}: Operating Mode 3 (position) -> 1 (velocity)" in text
        assert f"servo {i}: Return Delay Time 250 (500 us) -> 0" in text
        assert f"servo {i}: Bus Watchdog 200 ms (10 x 20 ms)" in text
        s = bus.servos[i]
        assert (s.operating_mode, s.return_delay_s, s.bus_watchdog, s.torque_enabled) == (1, 0.0, 10, True)
        assert s.goal_velocity_units == 0
    assert "servo 2: torque off to write EEPROM" in text
    assert not any(ln.startswith("WARNING") for ln in lines)
    # A second start finds everything right and writes no EEPROM.
    n = len(bus.log)
    lines2 = link.configure(on_ground=True)
    assert not any("->" in ln for ln in lines2)
    assert all(addr >= 64 for _i, addr, _d in _writes(bus, n))


def test_configure_in_the_air_touches_no_eeprom_and_never_cuts_torque(bus, link):
    for i in IDS:
        bus.servos[i].torque_enabled = True  # flying with factory EEPROM (position mode, RDT 500 us)
    n = len(bus.log)
    lines = link.configure(on_ground=False)
    print("\n".join(lines))
    warnings = [ln for ln in lines if ln.startswith("WARNING")]
    assert len(warnings) == 6  # mode and RDT of three servos
    assert any("servo 2: Operating Mode 3 (position), not 1 (velocity): not changed in the air" in w for w in warnings)
    assert link.warnings and all(not w.startswith("WARNING") for w in link.warnings)
    writes = _writes(bus, n)
    assert all(addr >= 64 for _i, addr, _d in writes)  # no EEPROM write
    assert not [w for w in writes if w[1] == 64 and w[2] == b"\x00"]  # torque never switched off
    for i in IDS:
        s = bus.servos[i]
        assert (s.operating_mode, s.table[9], s.torque_enabled, s.bus_watchdog) == (3, 250, True, 10)


def test_configure_clears_a_latched_bus_watchdog(bus, link):
    bus.servos[3].poke("bus_watchdog", -1)  # expired while nobody listened
    lines = link.configure(on_ground=True)
    assert "servo 3: Bus Watchdog had expired (latched, Goal Velocity read-only): cleared" in lines
    assert bus.servos[3].bus_watchdog == 10
    # first 0 (clears the latch), then the period
    wd_writes = [d for i, addr, d in _writes(bus) if i == 3 and addr == 98]
    assert wd_writes == [b"\x00", b"\x0a"]


def test_configure_reports_hardware_error(bus, link):
    bus.set_hardware_error(1, db.HW_OVERHEATING)
    lines = link.configure(on_ground=True)
    assert any(ln.startswith("WARNING servo 1: Hardware Error Status 0x04 (overheating)") for ln in lines)


# ---------------------------------------------------------------- errors at open


def test_missing_port_names_the_fix(tmp_path):
    with pytest.raises(ArmLinkError) as e:
        DynamixelArmLink(make_cfg("/dev/dynamixel")).open()
    assert str(e.value) == (
        "arm port /dev/dynamixel does not exist: is the U2D2 plugged in? "
        "the udev rule systemd/99-aerial-companion.rules creates this symlink"
    )
    with pytest.raises(ArmLinkError, match=r"arm port .*ttyUSB9 does not exist: is the U2D2 plugged in\?"):
        DynamixelArmLink(make_cfg(str(tmp_path / "ttyUSB9"))).open()


def test_permission_denied_names_the_fix(bus, monkeypatch):
    def refuse(*_a, **kw):
        msg = f"could not open port {kw.get('port')}: [Errno 13] Permission denied"
        raise serial.SerialException(errno.EACCES, msg)

    monkeypatch.setattr(sdk_port_handler.serial, "Serial", refuse)
    with pytest.raises(ArmLinkError) as e:
        DynamixelArmLink(make_cfg(bus.path)).open()
    msg = str(e.value)
    assert bus.path in msg and "permission denied" in msg
    assert "add the user to the dialout group (sudo usermod -aG dialout $USER) or check the udev rule" in msg


def test_missing_servo_names_id_and_baud():
    b = BusEmulator(ids=(1, 3), timing=False).start()
    try:
        with pytest.raises(ArmLinkError) as e:
            DynamixelArmLink(make_cfg(b.path)).open()
        assert str(e.value).startswith("servo 2 does not answer at 1000000 baud: check wiring, power, ID and baud rate")
    finally:
        b.stop()


def test_ftdi_latency_timer_check(tmp_path):
    dev = tmp_path / "dev"
    dev.mkdir()
    (dev / "ttyUSB0").touch()
    (dev / "dynamixel").symlink_to(dev / "ttyUSB0")
    attr = tmp_path / "sys" / "bus" / "usb-serial" / "devices" / "ttyUSB0" / "latency_timer"
    attr.parent.mkdir(parents=True)
    attr.write_text("16\n")
    w = ftdi_latency_warning(str(dev / "dynamixel"), tmp_path / "sys")
    assert w is not None and "is 16 ms, not 1" in w and "99-aerial-companion.rules" in w and "ttyUSB0" in w
    attr.write_text("1\n")
    assert ftdi_latency_warning(str(dev / "dynamixel"), tmp_path / "sys") is None
    assert ftdi_latency_warning(str(dev / "ttyUSB0"), tmp_path / "sys") is None
    b = BusEmulator(ids=(1,), timing=False)
    try:
        assert ftdi_latency_warning(b.path) is None  # a pty: nothing to check
    finally:
        b.stop()


# ---------------------------------------------------------------- read / write


def test_read_converts_ticks_to_joint_angles(bus, link):
    link.configure(on_ground=True)
    plant = {1: (3072, 0), 2: (1000, 42), 3: (-100, -262)}  # ticks, velocity units
    for i, (pos, vel) in plant.items():
        bus.servos[i].present_position_ticks = pos
        bus.servos[i].present_velocity_units = vel
    s = link.read()
    assert s.ok and s.error == "" and s.hardware_error == (0, 0, 0)
    tick, unit = 2 * math.pi / 4096, 0.229 * 2 * math.pi / 60
    # servo_angle = offset + direction * q, by hand:
    np.testing.assert_allclose(s.q, [3072 * tick - math.pi, -(1000 * tick - 1.0), -100 * tick - 0.5], atol=1e-12)
    np.testing.assert_allclose(s.dq, [0.0, -42 * unit, -262 * unit], atol=1e-12)
    assert s.q[0] == pytest.approx(math.pi / 2)
    assert s.dq[2] == pytest.approx(-2 * math.pi, rel=1e-4)  # 262 units = 1 rev/s
    assert abs(s.t - time.monotonic()) < 0.5


def test_write_velocity_reaches_the_servos_in_units(bus, link):
    link.configure(on_ground=True)
    n = len(bus.log)
    assert link.write_velocity(np.array([1.0, 1.0, np.nan]))
    time.sleep(0.01)
    # direction -1 flips servo 2; NaN -> 0; 1 rad/s = 41.7 units -> 42
    assert [bus.servos[i].goal_velocity_units for i in IDS] == [42, -42, 0]
    assert [e[2] for e in list(bus.log)[n:]] == [db.INST_SYNC_WRITE]  # one packet
    assert link.write_velocity(np.array([100.0, -100.0, -4.0]))
    time.sleep(0.01)
    # clamped to the Velocity Limit 200; -4 rad/s = -166.8 units -> -167
    assert [bus.servos[i].goal_velocity_units for i in IDS] == [200, 200, -167]


def test_velocity_limit_of_the_servo_is_respected(bus):
    bus.servos[1].poke("velocity_limit", 100)
    lk = DynamixelArmLink(make_cfg(bus.path))
    lk.open()
    try:
        lk.configure(on_ground=True)
        assert lk.write_velocity(np.array([10.0, 0.0, 0.0]))
        time.sleep(0.01)
        assert bus.servos[1].goal_velocity_units == 100
    finally:
        lk.close()


def test_write_velocity_does_not_drive_past_a_joint_limit(bus, link):
    link.configure(on_ground=True)
    # joint 2 (direction -1, offset 1 rad) beyond its max pi/2: servo angle 1 - 1.7 rad
    bus.servos[2].present_position_ticks = su.joint_to_ticks(1.7, 1.0, -1)
    assert link.read().ok
    assert link.write_velocity(np.array([0.5, 0.5, 0.5]))
    time.sleep(0.01)
    assert bus.servos[2].goal_velocity_units == 0  # outward: refused
    assert link.write_velocity(np.array([0.5, -0.5, 0.5]))
    time.sleep(0.01)
    assert bus.servos[2].goal_velocity_units == 21  # back inside: allowed (direction -1)


def test_integrated_motion_round_trip():
    b = BusEmulator(ids=IDS, timing=False, integrate=True).start()
    # offsets pi: the emulator's start position (tick 2048) is joint zero, inside the joint limits
    lk = DynamixelArmLink(make_cfg(b.path, offsets_rad=(math.pi,) * 3))
    try:
        lk.open()
        lk.configure(on_ground=True)
        q0 = lk.read().q
        np.testing.assert_allclose(q0, 0.0)
        assert lk.write_velocity(np.array([0.5, -0.5, 0.25]))
        time.sleep(0.1)  # shorter than the 200 ms Bus Watchdog
        s = lk.read()
        lk.write_velocity(np.zeros(3))
        assert s.ok
        np.testing.assert_allclose(s.dq, [0.5, -0.5, 0.25], atol=0.5 * su.RAD_S_PER_VELOCITY_UNIT)
        moved = s.q - q0
        assert np.all(np.sign(moved) == [1, -1, 1])  # the joint directions survive the round trip
    finally:
        lk.close()
        b.stop()


# ---------------------------------------------------------------- faults


def test_silent_servo_fails_fast_naming_the_id(bus):
    link = DynamixelArmLink(make_cfg(bus.path, latency_timer_ms=1.0))  # the product default
    link.open()
    link.configure(on_ground=True)
    bus.silence(2)
    times, samples = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        samples.append(link.read())
        times.append((time.perf_counter() - t0) * 1e3)
    print(f"\nfailed read with LATENCY_TIMER=1: min {min(times):.2f} ms, all {[round(t, 2) for t in times]}")
    s = samples[0]
    assert not s.ok
    assert "servo 2: [TxRxResult] There is no status packet!" in s.error
    # The emulator's default: servo 3 waits for servo 2's answer in the Sync Read and stays silent.
    assert "servo 3:" in s.error and "servo 1" not in s.error
    assert np.isfinite(s.q[0]) and np.isnan(s.q[1]) and np.isnan(s.q[2])
    assert min(times) < 10.0  # the SDK's timeout: 57 bytes x 10 us + 2 x 1 ms + 2 ms = 4.6 ms
    bus.silence(2, False)
    assert link.read().ok or link.read().ok  # (one retry: a loaded machine may delay the emulator)
    assert link.write_velocity(np.zeros(3))
    link.close()


def test_silent_servo_alone_is_named_when_the_others_answer():
    b = BusEmulator(ids=IDS, timing=False, sync_read_gap="skip").start()
    lk = DynamixelArmLink(make_cfg(b.path))
    try:
        lk.open()
        b.silence(2)
        s = lk.read()
        assert s.error == "servo 2: [TxRxResult] There is no status packet!"
        assert np.isfinite(s.q[[0, 2]]).all()
    finally:
        lk.close()
        b.stop()


def test_corrupt_status_packet_names_the_id(bus, link):
    bus.corrupt_next_crc(1)
    s = link.read()
    assert not s.ok and s.error == "servo 1: [TxRxResult] Incorrect status packet!"
    assert np.isnan(s.q[0]) and np.isfinite(s.q[1:]).all()  # the others were still read
    assert link.read().ok


def test_hardware_error_is_reported(bus, link):
    link.configure(on_ground=True)
    bus.set_hardware_error(2, db.HW_OVERLOAD | db.HW_INPUT_VOLTAGE)
    s = link.read()
    assert s.ok  # the data are good; the runtime decides what a hardware error means
    assert s.hardware_error == (0, 0x21, 0)
    h = link.read_health()
    assert h is not None and h.hardware_error == (0, 0x21, 0)
    assert not bus.servos[2].torque_enabled  # overload is in Shutdown: the servo cut its torque


def test_read_health_values(bus, link):
    link.configure(on_ground=True)
    s = bus.servos[3]
    s.poke("present_temperature", 45)
    s.poke("present_input_voltage", 121)
    s.poke("present_current", -10)  # on the wire 0xFFF6: -10 x 2.69 mA
    bus.servos[1].poke("present_current", 1193)  # the factory Current Limit: 1193 x 2.69 mA = 3.209 A
    h = link.read_health()
    assert h is not None and h.ids == IDS
    assert h.temperature_c[2] == 45.0 and h.voltage_v[2] == pytest.approx(12.1)
    assert h.current_a == pytest.approx((3.20917, 0.0, -0.0269))
    assert h.temperature_c[0] == 30.0 and h.hardware_error == (0, 0, 0)
    bus.silence(1)
    assert link.read_health() is None
    assert "servo 1:" in link.last_health_error


def test_expired_watchdog_is_found_and_rearmed():
    b = BusEmulator(ids=IDS, timing=False, integrate=True).start()
    lk = DynamixelArmLink(make_cfg(b.path, bus_watchdog_ms=60, offsets_rad=(math.pi,) * 3))
    try:
        lk.open()
        lk.configure(on_ground=True)
        assert all(b.servos[i].bus_watchdog == 3 for i in IDS)
        assert lk.write_velocity(np.array([0.5, 0.5, 0.5]))
        time.sleep(0.12)  # the process "stalls" longer than 60 ms
        assert all(b.servos[i].watchdog_latched for i in IDS)
        assert lk.write_velocity(np.array([0.5, 0.5, 0.5]))  # sent, but silently refused by the servos
        time.sleep(0.01)
        assert [b.servos[i].goal_velocity_units for i in IDS] == [0, 0, 0]
        assert lk.read_health() is not None
        assert lk.watchdog_expiries == 3
        notes = lk.drain_notes()
        assert len(notes) == 3 and "Bus Watchdog had expired" in notes[0]
        assert lk.write_velocity(np.array([0.5, 0.5, 0.5]))
        time.sleep(0.01)
        assert [b.servos[i].goal_velocity_units for i in IDS] == [21, -21, 21]
        lk.write_velocity(np.zeros(3))
    finally:
        lk.close()
        b.stop()


def test_read_never_raises(bus, link):
    link._port.ser.close()  # the adapter vanished under the SDK
    s = link.read()
    assert not s.ok and s.error.startswith("arm bus:")
    assert not link.write_velocity(np.zeros(3))
    assert link.read_health() is None
    link.close()
    s = link.read()
    assert not s.ok and s.error == "arm bus: not open"


def test_concurrent_use_is_refused_not_interleaved(bus, link):
    with link._lock:  # another thread is inside a transaction
        s = link.read()
        assert not s.ok and "another thread" in s.error
        assert not link.write_velocity(np.zeros(3))
        with pytest.raises(ArmLinkError):
            link.configure(on_ground=True)
    assert link.read().ok


def test_torque_off(bus, link):
    link.configure(on_ground=True)
    assert all(bus.servos[i].torque_enabled for i in IDS)
    assert link.torque_off()
    assert not any(bus.servos[i].torque_enabled for i in IDS)


# ---------------------------------------------------------------- timing


def test_round_trip_time_at_1_mbps():
    b = BusEmulator(ids=IDS, baud=1_000_000, timing=True, integrate=True).start()
    # LATENCY_TIMER 16 (make_cfg) only changes how long a missing answer is waited for, not a good cycle.
    lk = DynamixelArmLink(make_cfg(b.path, offsets_rad=(math.pi,) * 3))
    try:
        lk.open()
        lk.configure(on_ground=True)
        times, failures = [], 0
        for k in range(500):
            t0 = time.perf_counter_ns()
            ok_w = lk.write_velocity(np.array([0.1, -0.1, 0.05]) * math.sin(k / 50))
            s = lk.read()
            times.append((time.perf_counter_ns() - t0) / 1e6)
            failures += (not ok_w) or (not s.ok)
        lk.write_velocity(np.zeros(3))
        t = np.array(times)
        p50, p99 = np.percentile(t, [50, 99])
        # Bus time: Sync Write 29 B + Sync Read request 17 B + 3 x 19 B status = 103 B = 1.03 ms at 1 Mbps.
        print(
            f"\nGroupSyncWrite + GroupSyncRead, 3 servos, 1 Mbps emulated: p50 {p50:.3f} ms, p99 {p99:.3f} ms, "
            f"max {t.max():.3f} ms, failures {failures}/500 (ideal bus time 1.03 ms)"
        )
        assert 1.0 < p50 < 3.0
        assert failures <= 2
    finally:
        lk.close()
        b.stop()


# ---------------------------------------------------------------- the per-cycle packet path (no SDK packet code)


class _CapturePort:
    """Stands in for a PortHandler: keeps what the SDK's txPacket writes."""

    is_using = False
    tx_time_per_byte = 0.01

    def __init__(self):
        self.sent = []

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.sent.append(bytes(packet))
        return len(packet)

    def setPacketTimeout(self, n):
        pass


def test_packets_equal_the_sdks():
    import dynamixel_sdk

    from companion.links import arm_dynamixel as ad

    ph = dynamixel_sdk.PacketHandler(2.0)
    rng = np.random.default_rng(0)
    for start, length in ((128, 8), (126, 21), (98, 1)):
        port = _CapturePort()
        g = dynamixel_sdk.GroupSyncRead(port, ph, start, length)
        for i in IDS:
            g.addParam(i)
        assert g.txPacket() == dynamixel_sdk.COMM_SUCCESS
        assert ad.sync_read_packet(start, length, IDS) == port.sent[-1]
    for _ in range(300):
        values = [int(v) for v in rng.integers(-1023, 1024, 3)]
        if rng.random() < 0.2:  # every byte pattern, stuffing included (FF FF FD inside the values)
            values = [int(v) for v in rng.integers(-(2**31), 2**31, 3)]
        port = _CapturePort()
        g = dynamixel_sdk.GroupSyncWrite(port, ph, 104, 4)
        for i, v in zip(IDS, values, strict=True):
            g.addParam(i, su.int32_to_bytes(v))
        assert g.txPacket() == dynamixel_sdk.COMM_SUCCESS
        assert ad.sync_write_packet(104, IDS, values) == port.sent[-1], values
    # FF FF FD inside the values: the protocol inserts an FD (the emulator, written from the e-manual, agrees).
    # dynamixel-sdk 4.1.0 would send it unstuffed: its txPacket drops addStuffing's result when the length grows.
    stuffed = [0x00FDFFFF, -1, 0]
    params = bytes([104, 0, 4, 0]) + b"".join(
        bytes([i]) + (v & 0xFFFFFFFF).to_bytes(4, "little") for i, v in zip(IDS, stuffed, strict=True)
    )
    want = db.instruction_packet(0xFE, db.INST_SYNC_WRITE, params)
    assert ad.sync_write_packet(104, IDS, stuffed) == want
    assert len(want) == 30 and db.parse_packet(want)[2] == params
    assert ad.crc16(b"\xff\xff\xfd\x00\x01\x03\x00\x01") == ph.updateCRC(
        0, list(b"\xff\xff\xfd\x00\x01\x03\x00\x01"), 8
    )


def test_take_status_by_the_sdks_rules():
    from companion.links import arm_dynamixel as ad

    a = db.build_packet(1, bytes([db.INST_STATUS, 0x80]) + bytes([0xFF, 0xFF, 0xFD, 0x00, 5, 6, 7, 8]))  # stuffed
    b = db.build_packet(2, bytes([db.INST_STATUS, 0]) + bytes(range(8)))
    c = db.build_packet(3, bytes([db.INST_STATUS, 0]) + bytes(range(8)), corrupt_crc=True)
    buf = bytearray(b"\x00\xff\xfe" + a + b"\xff\xff\xfd\x01" + b + c[:-3])
    assert ad.take_status(buf) == ("ok", 1, 0x80, bytes([0xFF, 0xFF, 0xFD, 0x00, 5, 6, 7, 8]))
    assert ad.take_status(buf) == ("ok", 2, 0, bytes(range(8)))  # FF FF FD 01: a bad reserved byte, skipped
    assert ad.take_status(buf)[0] == "need"  # c is not complete yet
    buf += c[-3:]
    assert ad.take_status(buf)[:2] == ("corrupt", 3)
    assert ad.take_status(buf)[0] == "need" and not buf


def test_scalar_units_equal_the_array_ones():
    rng = np.random.default_rng(1)
    dq = np.concatenate(
        [
            rng.normal(0, 3, 2000),
            (np.arange(-50, 50) + 0.5) * su.RAD_S_PER_VELOCITY_UNIT,  # halves: round half to even
            [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e12, -1e12],
        ]
    )
    for d in (1, -1):
        for lim in (0, 200, 1023):
            want = su.rad_s_to_velocity_units(dq, d, lim)
            got = [su.goal_velocity_unit(float(x), d, lim) for x in dq]
            assert got == want.tolist()
    ticks = rng.integers(-(2**31), 2**31, 500)
    vel = rng.integers(-1023, 1024, 500)
    for off, d in ((math.pi, 1), (0.5, -1)):
        q, w = zip(*(su.present_to_joint(int(t), int(v), off, d) for t, v in zip(ticks, vel, strict=True)), strict=True)
        assert np.array_equal(np.array(q), su.ticks_to_joint(ticks, off, d))
        assert np.array_equal(np.array(w), su.velocity_units_to_rad_s(vel, d))


def test_a_late_answer_of_another_length_is_not_taken(bus, link):
    # a 21-byte answer (a health read's) from servo 1 that reaches the port after the position request went out
    link.configure(on_ground=True)
    s0 = link.read()
    assert s0.ok
    late = db.build_packet(1, bytes([db.INST_STATUS, 0]) + bytes(range(21)))
    injected = []

    def plant(b, now):
        if not injected:
            injected.append(now)
            os.write(b._master, late)

    bus.plant = plant
    s = link.read()
    bus.plant = None
    assert injected
    assert s.ok and np.allclose(s.q, s0.q)


def _bulk_entries(log_rows) -> list[list[tuple[int, int, int]]]:
    """(id, start, length) of each Bulk Read request in the emulator's log rows."""
    out = []
    for _t, _i, inst, p in log_rows:
        if inst == 0x92:
            out.append([(p[k], p[k + 1] | (p[k + 2] << 8), p[k + 3] | (p[k + 4] << 8)) for k in range(0, len(p), 5)])
    return out


def _sync_reads(log_rows) -> list[tuple[int, int]]:
    return [(p[0] | (p[1] << 8), p[2] | (p[3] << 8)) for _t, _i, inst, p in log_rows if inst == 0x82]


def test_health_registers_ride_on_the_cycle_read_one_servo_at_a_time(bus, link):
    from companion.links import arm_dynamixel as ad
    from companion.links.config import BUS_BYTES_PER_CYCLE, WIDEST_CYCLE_BYTES

    link.configure(on_ground=True)
    bus.servos[2].poke("present_temperature", 61)
    bus.servos[3].poke("present_input_voltage", 111)
    n0 = len(bus.log)
    samples = []
    for _ in range(3):  # a slice read is due at each (the first read of a run is one): servos 1, 2, 3 in turn
        link._t_wide = -math.inf
        samples.append(link.read())
    assert all(s.ok for s in samples)
    rows = list(bus.log)[n0:]
    assert _sync_reads(rows) == []
    assert _bulk_entries(rows) == [
        [(1, 126, 21), (2, 128, 8), (3, 128, 8)],
        [(1, 128, 8), (2, 126, 21), (3, 128, 8)],
        [(1, 128, 8), (2, 128, 8), (3, 126, 21)],
    ]
    # the positions of the servo whose health rode along are read from inside 126..146
    assert np.allclose(samples[1].q, samples[0].q, atol=1e-3) and np.allclose(samples[2].q, samples[0].q, atol=1e-3)
    # the widest cycle's bytes: that Bulk Read (request and answers) plus the Sync Write of Goal Velocity
    req = ad.bulk_read_packet(((1, 126, 21), (2, 128, 8), (3, 128, 8)))
    assert len(req) + (11 + 21) + 2 * (11 + 8) + 29 == WIDEST_CYCLE_BYTES
    assert len(ad.sync_read_packet(128, 8, (1, 2, 3))) + 3 * (11 + 8) + 29 == BUS_BYTES_PER_CYCLE
    assert WIDEST_CYCLE_BYTES * 10 / 1_000_000 <= 0.5 / 400  # fits half a 400 Hz period at 1 Mbps
    n1 = len(bus.log)
    link._t_wide = time.monotonic()  # no slice read due
    assert link.read().ok  # the narrow position read
    h = link.read_health()
    rows = list(bus.log)[n1:]
    assert _sync_reads(rows) == [(128, 8), (98, 1)] and not _bulk_entries(rows)  # the health call: only the Watchdog
    assert h is not None and h.temperature_c[1] == 61.0 and h.voltage_v[2] == pytest.approx(11.1)
    assert h.t <= samples[0].t  # stamped with the oldest share's read
    # a share older than the whole turn is not used: the call reads all three itself
    _t, v = link._health_by[1]
    link._health_by[1] = (time.monotonic() - ad.WIDE_READ_S - 0.01, v)
    n2 = len(bus.log)
    bus.servos[2].poke("present_temperature", 62)
    h2 = link.read_health()
    assert _sync_reads(list(bus.log)[n2:]) == [(126, 21), (98, 1)] and h2.temperature_c[1] == 62.0


def test_bulk_read_packet_is_the_sdks():
    import dynamixel_sdk

    from companion.links import arm_dynamixel as ad

    ph = dynamixel_sdk.PacketHandler(2.0)
    for entries in (((1, 128, 8), (2, 126, 21), (3, 128, 8)), ((1, 126, 21), (2, 128, 8), (3, 128, 8))):
        port = _CapturePort()
        g = dynamixel_sdk.GroupBulkRead(port, ph)
        for i, start, n in entries:
            assert g.addParam(i, start, n)
        assert g.txPacket() == dynamixel_sdk.COMM_SUCCESS
        assert ad.bulk_read_packet(entries) == port.sent[-1]
