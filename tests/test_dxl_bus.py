"""The Protocol 2.0 bus emulator, driven by the real dynamixel-sdk through its pseudo-terminal."""

import math
import random
import time

import dynamixel_sdk as sdk
import dynamixel_sdk.port_handler as sdk_port_handler
import pytest
import serial

from hil import dxl_bus as db
from hil.dxl_bus import BusEmulator

IDS = (1, 2, 3)


@pytest.fixture
def sdk_timeouts(monkeypatch):
    """The SDK's default LATENCY_TIMER (16 ms), whatever another test left in the module global.

    A generous timeout keeps these tests deterministic on a loaded machine: the emulator thread
    can be scheduled late by a few ms (measured here: ping p99 0.4-3 ms, max 5-8 ms, on 2 vCPUs
    with other load), which LATENCY_TIMER = 1 (timeout ~4.6 ms) would turn into false timeouts.
    """
    monkeypatch.setattr(sdk_port_handler, "LATENCY_TIMER", 16)


def _open(bus):
    port = sdk.PortHandler(bus.path)
    assert port.openPort()
    assert port.setBaudRate(bus.baud)
    return port


@pytest.fixture
def rig(sdk_timeouts):
    """(bus, port, packet handler): untimed emulator, integrator off (tests set the plant fields)."""
    bus = BusEmulator(ids=IDS, timing=False, integrate=False).start()
    port = _open(bus)
    yield bus, port, sdk.PacketHandler(2.0)
    port.closePort()
    bus.stop()


@pytest.fixture
def raw_bus():
    """An emulator and a plain serial port on its pty, for hand-made packets."""
    bus = BusEmulator(ids=IDS, timing=False).start()
    ser = serial.Serial(bus.path, 1_000_000, timeout=0.05)
    yield bus, ser
    ser.close()
    bus.stop()


def _read_reply(ser, wait_s=0.05) -> bytes:
    t_end, data = time.monotonic() + wait_s, b""
    while time.monotonic() < t_end:
        data += ser.read(256)
    return data


# ---------------------------------------------------------------- packet format


def test_crc_and_stuffing_match_the_sdk():
    ph = sdk.PacketHandler(2.0)
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.choice([0xFF, 0xFD, 0x00, rng.randrange(256)]) for _ in range(rng.randrange(1, 40)))
        assert db.crc16(data) == ph.updateCRC(0, list(data), len(data))
    # The e-manual's example: PING ID 1 is FF FF FD 00 01 03 00 01 19 4E.
    assert db.instruction_packet(1, db.INST_PING) == bytes.fromhex("FFFFFD0001030001194E")
    # Stuffing as the SDK's addStuffing does it, and our unstuffing undoes it.
    for _ in range(200):
        params = [rng.choice([0xFF, 0xFD, rng.randrange(256)]) for _ in range(rng.randrange(0, 30))]
        body = [db.INST_WRITE] + params
        n = len(body) + 2
        pkt = [0xFF, 0xFF, 0xFD, 0x00, 7, n & 0xFF, n >> 8] + body + [0, 0]
        stuffed = ph.addStuffing(list(pkt))
        ours = db.build_packet(7, bytes(body))
        assert list(ours[:-2]) == stuffed[:-2]
        assert db.parse_packet(ours) == (7, db.INST_WRITE, bytes(params))


def test_stuffed_sequence_on_the_wire():
    pkt = db.build_packet(1, bytes([db.INST_STATUS, 0, 0xFF, 0xFF, 0xFD, 0x01]))
    assert b"\xff\xff\xfd\xfd\x01" in pkt
    assert db.parse_packet(pkt)[2] == bytes([0, 0xFF, 0xFF, 0xFD, 0x01])


# ---------------------------------------------------------------- SDK round trips


def test_ping_returns_model_1020(rig):
    bus, port, ph = rig
    for i in IDS:
        model, result, error = ph.ping(port, i)
        assert (model, result, error) == (1020, sdk.COMM_SUCCESS, 0)
    _, result, _ = ph.ping(port, 9)
    assert result == sdk.COMM_RX_TIMEOUT


def test_write_read_round_trips(rig):
    bus, port, ph = rig
    assert ph.read2ByteTxRx(port, 2, 0) == (1020, sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 7) == (2, sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 11) == (3, sdk.COMM_SUCCESS, 0)  # factory: position mode
    assert ph.read1ByteTxRx(port, 2, 9) == (250, sdk.COMM_SUCCESS, 0)  # factory: 500 us
    assert ph.write1ByteTxRx(port, 2, 11, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, 9, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 11)[0] == 1
    assert bus.servos[2].operating_mode == 1 and bus.servos[2].return_delay_s == 0
    assert ph.write4ByteTxRx(port, 3, 104, (-42) & 0xFFFFFFFF) == (sdk.COMM_SUCCESS, 0)
    assert bus.servos[3].goal_velocity_units == -42
    assert ph.read4ByteTxRx(port, 3, 104) == (0xFFFFFFD6, sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, 146) == (30, sdk.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, 144) == (120, sdk.COMM_SUCCESS, 0)


def test_write_errors(rig):
    bus, port, ph = rig
    assert ph.write1ByteTxRx(port, 1, 11, 2) == (sdk.COMM_SUCCESS, db.ERR_DATA_RANGE)  # no mode 2
    assert ph.write1ByteTxRx(port, 1, 132, 0) == (sdk.COMM_SUCCESS, db.ERR_ACCESS)  # read-only
    assert ph.write2ByteTxRx(port, 1, 104, 0) == (sdk.COMM_SUCCESS, db.ERR_DATA_LENGTH)  # half an item
    assert ph.write4ByteTxRx(port, 1, 104, 201) == (sdk.COMM_SUCCESS, db.ERR_DATA_LIMIT)  # > Velocity Limit 200
    assert ph.write4ByteTxRx(port, 1, 104, 200) == (sdk.COMM_SUCCESS, 0)
    _, result, error = ph.readTxRx(port, 1, 140, 10)  # runs past the last item (147)
    assert (result, error) == (sdk.COMM_SUCCESS, db.ERR_ACCESS)
    assert bus.servos[1].last_error == db.ERR_ACCESS


def test_eeprom_write_with_torque_on_is_an_access_error(rig):
    bus, port, ph = rig
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (sdk.COMM_SUCCESS, 0)
    result, error = ph.write1ByteTxRx(port, 1, 11, 1)
    assert (result, error) == (sdk.COMM_SUCCESS, db.ERR_ACCESS)
    assert "not available" in ph.getRxPacketError(error)
    assert bus.servos[1].operating_mode == 3  # unchanged
    assert ph.write1ByteTxRx(port, 1, 9, 0) == (sdk.COMM_SUCCESS, db.ERR_ACCESS)
    assert ph.write1ByteTxRx(port, 1, 64, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 1) == (sdk.COMM_SUCCESS, 0)


def test_sync_read_present_velocity_and_position(rig):
    bus, port, ph = rig
    plant = {1: (-42, 2048), 2: (262, -4096), 3: (0, 123456)}
    for i, (vel, pos) in plant.items():
        bus.servos[i].present_velocity_units = vel
        bus.servos[i].present_position_ticks = pos
    g = sdk.GroupSyncRead(port, ph, 128, 8)
    for i in IDS:
        assert g.addParam(i)
    assert g.txRxPacket() == sdk.COMM_SUCCESS
    for i, (vel, pos) in plant.items():
        assert g.isAvailable(i, 128, 8)
        assert g.getData(i, 128, 4) == vel & 0xFFFFFFFF  # the SDK hands back unsigned values
        assert g.getData(i, 132, 4) == pos & 0xFFFFFFFF
    # One status packet per id, in the order of the list.
    assert [entry[2] for entry in list(bus.log)[-1:]] == [db.INST_SYNC_READ]


def test_bulk_read_each_servo_its_own_range(rig):
    """The SDK's GroupBulkRead: servo 1 reads 126..146 (21 bytes), servos 2 and 3 Present Velocity + Position."""
    bus, port, ph = rig
    plant = {1: (-42, 2048), 2: (262, -4096), 3: (0, 123456)}
    for i, (vel, pos) in plant.items():
        bus.servos[i].present_velocity_units = vel
        bus.servos[i].present_position_ticks = pos
    bus.servos[1].poke("present_temperature", 47)
    g = sdk.GroupBulkRead(port, ph)
    assert g.addParam(1, 126, 21)
    assert g.addParam(2, 128, 8)
    assert g.addParam(3, 128, 8)
    assert g.txRxPacket() == sdk.COMM_SUCCESS
    assert g.isAvailable(1, 126, 21) and not g.isAvailable(2, 126, 21)
    assert g.getData(1, 146, 1) == 47
    for i, (vel, pos) in plant.items():
        assert g.getData(i, 128, 4) == vel & 0xFFFFFFFF
        assert g.getData(i, 132, 4) == pos & 0xFFFFFFFF
    assert list(bus.log)[-1][2] == db.INST_BULK_READ


def test_sync_write_goal_velocity(rig):
    bus, port, ph = rig
    g = sdk.GroupSyncWrite(port, ph, 104, 4)
    goals = {1: 100, 2: -42, 3: -200}
    for i, v in goals.items():
        assert g.addParam(i, list((v & 0xFFFFFFFF).to_bytes(4, "little")))
    assert g.txPacket() == sdk.COMM_SUCCESS
    time.sleep(0.01)
    assert {i: bus.servos[i].goal_velocity_units for i in IDS} == goals
    assert ph.read4ByteTxRx(port, 2, 104)[0] == (-42) & 0xFFFFFFFF


def test_byte_stuffing_in_both_directions(rig):
    bus, port, ph = rig
    # Status packet: Present Velocity -1 (FF FF FF FF) followed by Present Position 0x0FFD (FD 0F 00 00).
    bus.servos[2].present_velocity_units = -1
    bus.servos[2].present_position_ticks = 0x0FFD
    data, result, error = ph.readTxRx(port, 2, 128, 8)
    assert (result, error) == (sdk.COMM_SUCCESS, 0)
    assert data == [0xFF, 0xFF, 0xFF, 0xFF, 0xFD, 0x0F, 0x00, 0x00]
    g = sdk.GroupSyncRead(port, ph, 128, 8)
    for i in IDS:
        g.addParam(i)
    assert g.txRxPacket() == sdk.COMM_SUCCESS
    assert g.getData(2, 128, 4) == 0xFFFFFFFF and g.getData(2, 132, 4) == 0x0FFD
    # Instruction packet: Goal PWM -1 (FF FF) then Goal Current 253 (FD 00): the SDK stuffs, we unstuff.
    assert ph.writeTxRx(port, 3, 100, 4, [0xFF, 0xFF, 0xFD, 0x00]) == (sdk.COMM_SUCCESS, 0)
    assert bus.servos[3].peek("goal_pwm") == -1 and bus.servos[3].peek("goal_current") == 253
    params = list(bus.log)[-1][3]
    assert params == bytes([100, 0, 0xFF, 0xFF, 0xFD, 0x00])


def test_bad_crc_is_dropped_without_answer(raw_bus):
    bus, ser = raw_bus
    good = db.instruction_packet(1, db.INST_READ, bytes([11, 0, 1, 0]))
    bad = good[:-1] + bytes([good[-1] ^ 0x5A])
    ser.write(bad)
    assert _read_reply(ser) == b""
    assert bus.crc_errors == 1
    ser.write(good)  # the emulator resynchronises on the next header
    assert db.parse_packet(_read_reply(ser)) == (1, db.INST_STATUS, bytes([0, 3]))


def test_bad_crc_answered_with_crc_error_when_asked():
    bus = BusEmulator(ids=IDS, timing=False, crc_error_reply=True).start()
    try:
        with serial.Serial(bus.path, 1_000_000, timeout=0.05) as ser:
            good = db.instruction_packet(2, db.INST_PING)
            ser.write(good[:-2] + bytes([good[-2] ^ 1, good[-1]]))
            assert db.parse_packet(_read_reply(ser)) == (2, db.INST_STATUS, bytes([db.ERR_CRC]))
    finally:
        bus.stop()


def test_garbage_and_partial_packets_are_skipped(raw_bus):
    bus, ser = raw_bus
    ser.write(b"\x00\x13\xff\xff\xfd\x00\x01\x07")  # garbage, then a header whose packet never ends
    time.sleep(0.15)
    ser.write(db.instruction_packet(3, db.INST_PING))
    assert db.parse_packet(_read_reply(ser)) == (3, db.INST_STATUS, bytes([0, 0xFC, 0x03, 52]))


def test_silenced_servo_times_out(rig, monkeypatch):
    bus, port, ph = rig
    bus.silence(2)
    t0 = time.perf_counter()
    _, result, _ = ph.ping(port, 2)
    elapsed_16 = (time.perf_counter() - t0) * 1e3
    monkeypatch.setattr(sdk_port_handler, "LATENCY_TIMER", 1)
    elapsed_1 = math.inf
    for _ in range(3):  # best of 3: a loaded machine only adds to the timeout
        t0 = time.perf_counter()
        _, result_1, _ = ph.ping(port, 2)
        elapsed_1 = min(elapsed_1, (time.perf_counter() - t0) * 1e3)
    monkeypatch.setattr(sdk_port_handler, "LATENCY_TIMER", 16)
    print(f"silent servo: ping costs {elapsed_16:.1f} ms with LATENCY_TIMER 16, {elapsed_1:.1f} ms with 1")
    assert result == result_1 == sdk.COMM_RX_TIMEOUT
    assert 33 < elapsed_16 < 45  # 11 bytes + 2 x 16 + 2 ms
    assert elapsed_1 < 10  # 11 bytes + 2 x 1 + 2 ms
    assert ph.read1ByteTxRx(port, 1, 7)[1] == sdk.COMM_SUCCESS
    bus.silence(2, False)
    assert ph.ping(port, 2)[1] == sdk.COMM_SUCCESS


@pytest.mark.parametrize("kind", ["sync", "bulk"])
def test_sync_read_gap_policies(sdk_timeouts, kind):
    """A silent servo in a Sync (or Bulk) Read list: by default the servos after it stay silent too."""
    for gap, answered in (("stop", [1]), ("skip", [1, 3])):
        bus = BusEmulator(ids=IDS, timing=False, sync_read_gap=gap).start()
        port = _open(bus)
        ph = sdk.PacketHandler(2.0)
        try:
            bus.silence(2)
            if kind == "sync":
                g = sdk.GroupSyncRead(port, ph, 132, 4)
                for i in IDS:
                    g.addParam(i)
            else:
                g = sdk.GroupBulkRead(port, ph)
                for i, (addr, n) in zip(IDS, ((126, 21), (132, 4), (132, 4)), strict=True):
                    g.addParam(i, addr, n)
            assert g.txPacket() == sdk.COMM_SUCCESS
            got = []
            while True:
                rx, result = ph.rxPacket(port, False)
                if result != sdk.COMM_SUCCESS:
                    break
                got.append((rx[4], len(rx) - 11))
            assert got == [(i, 21 if kind == "bulk" and i == 1 else 4) for i in answered], gap
        finally:
            port.closePort()
            bus.stop()


def test_corrupt_next_crc(rig):
    bus, port, ph = rig
    bus.corrupt_next_crc(1)
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_CORRUPT
    assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS


def test_hardware_error_alert_bit(rig):
    bus, port, ph = rig
    assert ph.write1ByteTxRx(port, 1, 11, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (sdk.COMM_SUCCESS, 0)
    bus.set_hardware_error(1, db.HW_OVERLOAD)
    model, result, error = ph.ping(port, 1)
    assert result == sdk.COMM_SUCCESS and error == db.ERR_ALERT
    assert "Hardware error" in ph.getRxPacketError(error)
    assert ph.read1ByteTxRx(port, 1, 70) == (db.HW_OVERLOAD, sdk.COMM_SUCCESS, db.ERR_ALERT)
    assert ph.read1ByteTxRx(port, 1, 64)[0] == 0  # overload is in Shutdown (63): torque went off
    assert ph.read1ByteTxRx(port, 2, 70) == (0, sdk.COMM_SUCCESS, 0)
    assert ph.reboot(port, 1) == (sdk.COMM_SUCCESS, db.ERR_ALERT)  # answered before the restart
    assert ph.read1ByteTxRx(port, 1, 70) == (0, sdk.COMM_SUCCESS, 0)  # REBOOT cleared it


def test_bus_watchdog_expiry_stops_and_latches(sdk_timeouts):
    bus = BusEmulator(ids=IDS, timing=False, integrate=True).start()
    port = _open(bus)
    ph = sdk.PacketHandler(2.0)
    try:
        assert ph.write1ByteTxRx(port, 1, 11, 1) == (sdk.COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 1, 98, 5) == (sdk.COMM_SUCCESS, 0)  # 100 ms
        assert ph.write4ByteTxRx(port, 1, 104, 100) == (sdk.COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 1, 64, 1) == (sdk.COMM_SUCCESS, 0)
        for _ in range(6):  # packets every 40 ms keep it fed
            time.sleep(0.04)
            assert ph.read1ByteTxRx(port, 1, 98) == (5, sdk.COMM_SUCCESS, 0)
        moving = bus.servos[1].present_position_ticks
        assert bus.servos[1].present_velocity_units == 100
        time.sleep(0.16)  # silence longer than 100 ms
        assert ph.read1ByteTxRx(port, 1, 98) == (0xFF, sdk.COMM_SUCCESS, 0)  # -1: expired
        s = bus.servos[1]
        assert s.watchdog_latched and s.goal_velocity_units == 0 and s.present_velocity_units == 0
        p0 = s.present_position_ticks
        assert p0 > moving
        # Goal Velocity is read-only while latched; other items are not.
        assert ph.write4ByteTxRx(port, 1, 104, 50) == (sdk.COMM_SUCCESS, db.ERR_DATA_RANGE)
        assert ph.write1ByteTxRx(port, 1, 98, 5) == (sdk.COMM_SUCCESS, db.ERR_DATA_RANGE)
        assert ph.write1ByteTxRx(port, 1, 65, 1) == (sdk.COMM_SUCCESS, 0)
        time.sleep(0.05)
        assert bus.servos[1].present_position_ticks == p0  # stopped
        assert ph.write1ByteTxRx(port, 1, 98, 0) == (sdk.COMM_SUCCESS, 0)  # clears the latch
        assert ph.write4ByteTxRx(port, 1, 104, 50) == (sdk.COMM_SUCCESS, 0)
        assert bus.servos[1].goal_velocity_units == 50
        # Servos 2 and 3 never had torque on: their watchdogs never ran.
        assert bus.servos[2].bus_watchdog == 0
    finally:
        port.closePort()
        bus.stop()


def test_integrator_follows_goal_velocity(sdk_timeouts):
    bus = BusEmulator(ids=(1,), timing=False, integrate=True).start()
    port = _open(bus)
    ph = sdk.PacketHandler(2.0)
    try:
        ph.write1ByteTxRx(port, 1, 11, 1)
        ph.write4ByteTxRx(port, 1, 104, (-100) & 0xFFFFFFFF)
        ph.write1ByteTxRx(port, 1, 64, 1)
        t0 = time.monotonic()
        p0 = ph.read4ByteTxRx(port, 1, 132)[0]
        time.sleep(0.2)
        p1 = ph.read4ByteTxRx(port, 1, 132)[0]
        dt = time.monotonic() - t0
        ticks_per_s = -100 * 0.229 / 60 * 4096
        assert (p1 - p0) == pytest.approx(ticks_per_s * dt, rel=0.1)
        assert p1 - p0 < 0 or p1 > 2**31  # moving down (may wrap below 0 as an unsigned value)
    finally:
        port.closePort()
        bus.stop()


def test_status_return_level_and_baud_mismatch(rig):
    bus, port, ph = rig
    assert ph.write1ByteTxRx(port, 3, 68, 1) == (sdk.COMM_SUCCESS, 0)  # the answer to this write still comes
    assert ph.write1ByteTxRx(port, 3, 65, 1)[0] == sdk.COMM_RX_TIMEOUT  # no answer to writes any more
    assert bus.servos[3].peek("led") == 1  # but it was applied
    assert ph.read1ByteTxRx(port, 3, 65) == (1, sdk.COMM_SUCCESS, 0)
    bus.servos[2].poke("baud_rate", 1)  # servo 2 now listens at 57600
    assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT


def test_fast_sync_read_and_its_missing_unstuffing(rig):
    bus, port, ph = rig
    for i in IDS:
        bus.servos[i].present_position_ticks = 1000 * i
        bus.servos[i].present_velocity_units = -5 * i
    g = sdk.GroupSyncRead(port, ph, 128, 8)
    for i in IDS:
        g.addParam(i)
    assert g.fastSyncRead() == sdk.COMM_SUCCESS
    for i in IDS:
        assert g.getData(i, 132, 4) == 1000 * i
        assert g.getData(i, 128, 4) == (-5 * i) & 0xFFFFFFFF
    # SDK quirk: the fast option skips removeStuffing, so a reply containing FF FF FD is misread.
    bus.servos[1].present_velocity_units = -1
    bus.servos[1].present_position_ticks = 0x0FFD
    result = g.fastSyncRead()
    misread = result != sdk.COMM_SUCCESS or g.getData(2, 132, 4) != 2000 or g.getData(3, 132, 4) != 3000
    assert misread
    # The classic Sync Read gets it right.
    assert g.txRxPacket() == sdk.COMM_SUCCESS
    assert g.getData(1, 132, 4) == 0x0FFD and g.getData(3, 132, 4) == 3000


def _ping_times_ms(ph, port, n=20):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS
        times.append((time.perf_counter() - t0) * 1e3)
    return sorted(times)


def test_reply_timing_follows_the_baud_rate(sdk_timeouts):
    # Minimum over 20 pings: a loaded machine can only add delay, never remove bus time.
    results = {}
    for baud, timing in ((57600, True), (57600, False), (1_000_000, True)):
        bus = BusEmulator(ids=(1,), baud=baud, timing=timing).start()
        port = _open(bus)
        ph = sdk.PacketHandler(2.0)
        try:
            assert ph.write1ByteTxRx(port, 1, 9, 0)[1] == 0  # Return Delay Time 0
            t = _ping_times_ms(ph, port)
            results[(baud, timing)] = (t[0], t[len(t) // 2])
        finally:
            port.closePort()
            bus.stop()
    print("ping min/p50 [ms]:", {f"{b} baud timing={tm}": [round(x, 3) for x in v] for (b, tm), v in results.items()})
    # PING: 10 bytes out + 14 bytes back = 240 bits: 4.17 ms at 57600, 0.24 ms at 1 Mbps.
    assert 4.1 < results[(57600, True)][0] < 5.5
    assert results[(57600, False)][0] < 1.0
    assert 0.2 < results[(1_000_000, True)][0] < 1.2


def test_return_delay_time_is_waited(sdk_timeouts):
    bus = BusEmulator(ids=(1,), baud=1_000_000, timing=True).start()
    port = _open(bus)
    ph = sdk.PacketHandler(2.0)
    try:
        slow = _ping_times_ms(ph, port)[0]  # factory Return Delay Time 250 = 500 us
        assert ph.write1ByteTxRx(port, 1, 9, 0)[1] == 0
        fast = _ping_times_ms(ph, port)[0]
        print(f"ping min: RDT 500 us {slow:.3f} ms, RDT 0 {fast:.3f} ms")
        assert slow - fast == pytest.approx(0.5, abs=0.3)
    finally:
        port.closePort()
        bus.stop()
