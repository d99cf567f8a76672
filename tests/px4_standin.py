"""A minimal PX4 stand-in over UDP, written with pymavlink, for the flight-link tests only.

It speaks NED, degrees-free MAVLink and PX4's custom modes on its own, from the
protocol's definitions (not through ``companion.links.frames``), so that a sign
error in the link shows up here instead of cancelling out. The full simulated
autopilot lives in ``hil/``; this one is deliberately small:

- like PX4 SITL it sends to a fixed client port without waiting to be
  contacted (``client_port``) and answers whoever last talked to it;
- HEARTBEAT (type 13 hexarotor, autopilot 12 PX4, base_mode with
  CUSTOM_MODE_ENABLED, custom_mode = main << 16 | sub << 24) at
  ``heartbeat_hz`` (1 Hz like PX4, faster for test speed);
- LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE, SYS_STATUS,
  BATTERY_STATUS, SYSTEM_TIME at configurable rates; SET_MESSAGE_INTERVAL
  honoured for LOCAL_POSITION_NED and ATTITUDE;
- AUTOPILOT_VERSION on request, COMMAND_ACK for ARM_DISARM, DO_SET_MODE
  (offboard only accepted after a SET_POSITION_TARGET_LOCAL_NED arrived within
  the last second, else TEMPORARILY_REJECTED like PX4), NAV_TAKEOFF, NAV_LAND;
  commands listed in ``withhold_ack`` get no answer at all;
- PARAM_VALUE for PARAM_REQUEST_READ and PARAM_SET (INT32 values bytewise,
  as PX4 does);
- every SET_POSITION_TARGET_LOCAL_NED is recorded with its arrival time.
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

MAV_TYPE_HEXAROTOR = 13
MAV_AUTOPILOT_PX4 = 12
BASE_CUSTOM_MODE_ENABLED = 1
BASE_AUTO_ENABLED = 4
BASE_GUIDED_ENABLED = 8
BASE_STABILIZE_ENABLED = 16
BASE_SAFETY_ARMED = 128

MAIN_OFFBOARD = 6
MAIN_AUTO = 4
SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 2, 3, 6

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_UNSUPPORTED = 3


from hil.world import free_udp_port  # noqa: E402,F401 (re-exported for the tests)


@dataclass
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as it arrived."""

    t: float  # time.monotonic() at arrival
    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int
    type_mask: int
    vx: float
    vy: float
    vz: float
    yaw_rate: float
    src: tuple[int, int]


@dataclass
class StandInState:
    """What the stand-in reports (NED, radians, as PX4 has it internally)."""

    position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0  # NED: clockwise from north
    rollspeed: float = 0.0
    pitchspeed: float = 0.0
    yawspeed: float = 0.0  # FRD body z (down): clockwise positive
    armed: bool = False
    main_mode: int = MAIN_AUTO
    sub_mode: int = SUB_LOITER
    landed_state: int = 1  # MAV_LANDED_STATE_ON_GROUND
    battery_v: float = 16.2
    battery_remaining_pct: int = 87


@dataclass
class _Stream:
    msg_id: int
    hz: float
    next_t: float = 0.0


class Px4StandIn:
    """A thread that behaves like a (very small) PX4 on the companion link.

    Parameters
    ----------
    client_port : int
        Port where the MAVSDK client listens (``udpin://127.0.0.1:<client_port>``).
    heartbeat_hz, position_hz, attitude_hz, status_hz, battery_hz : float
        Stream rates. PX4: 1, ~30, ~66-100, 5, 0.5.
    params : dict
        Parameter name -> (value, "float" | "int").
    """

    def __init__(
        self,
        client_port: int,
        *,
        heartbeat_hz: float = 1.0,
        position_hz: float = 30.0,
        attitude_hz: float = 50.0,
        status_hz: float = 5.0,
        battery_hz: float = 0.5,
        params: dict[str, tuple[float, str]] | None = None,
    ) -> None:
        self.client_addr = ("127.0.0.1", int(client_port))
        self.state = StandInState()
        self.params = dict(
            params
            or {
                "COM_OF_LOSS_T": (1.0, "float"),
                "COM_OBL_RC_ACT": (0, "int"),
                "MIS_TAKEOFF_ALT": (2.5, "float"),
                "MPC_XY_VEL_MAX": (12.0, "float"),
            }
        )
        self.withhold_ack: set[int] = set()
        self.setpoints: list[Setpoint] = []
        self.commands: list[tuple[float, int, tuple[float, ...]]] = []
        self.received: dict[str, int] = {}
        self.lock = threading.Lock()
        self._streams = {
            "HEARTBEAT": _Stream(mavlink.MAVLINK_MSG_ID_HEARTBEAT, heartbeat_hz),
            "LOCAL_POSITION_NED": _Stream(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, position_hz),
            "ATTITUDE": _Stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, attitude_hz),
            "EXTENDED_SYS_STATE": _Stream(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, status_hz),
            "SYS_STATUS": _Stream(mavlink.MAVLINK_MSG_ID_SYS_STATUS, status_hz),
            "BATTERY_STATUS": _Stream(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, battery_hz),
            "SYSTEM_TIME": _Stream(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0),
        }
        self._mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._mav.robust_parsing = True
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self.port = self._sock.getsockname()[1]
        self._peer: tuple[str, int] | None = None
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> Px4StandIn:
        self._thread = threading.Thread(target=self._run, name="px4-standin", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> Px4StandIn:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- helpers for tests -------------------------------------------------------------------

    def boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000.0)

    def setpoints_since(self, t: float) -> list[Setpoint]:
        with self.lock:
            return [s for s in self.setpoints if s.t >= t]

    def set_mode(self, main: int, sub: int = 0) -> None:
        with self.lock:
            self.state.main_mode, self.state.sub_mode = main, sub

    def custom_mode(self) -> int:
        return (self.state.main_mode << 16) | (self.state.sub_mode << 24)

    # -- the loop ----------------------------------------------------------------------------

    def _run(self) -> None:
        now = time.monotonic()
        for s in self._streams.values():
            s.next_t = now
        while not self._stop.is_set():
            now = time.monotonic()
            for name, s in self._streams.items():
                if s.hz > 0 and now >= s.next_t:
                    self._send_stream(name)
                    s.next_t = max(s.next_t + 1.0 / s.hz, now)
            wake = min((s.next_t for s in self._streams.values() if s.hz > 0), default=now + 0.05)
            timeout = min(max(wake - time.monotonic(), 0.0), 0.05)
            try:
                readable, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError):
                return
            if not readable:
                continue
            try:
                data, addr = self._sock.recvfrom(4096)
            except OSError:
                continue
            t_rx = time.monotonic()
            self._peer = addr
            try:
                msgs = self._mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a garbled datagram is dropped
                continue
            for m in msgs:
                self._handle(m, t_rx)

    def _send(self, msg) -> None:
        buf = msg.pack(self._mav)
        addrs = {self.client_addr}
        if self._peer is not None:
            addrs.add(self._peer)
        for a in addrs:
            try:
                self._sock.sendto(buf, a)
            except OSError:
                pass

    def _base_mode(self) -> int:
        st = self.state
        base = BASE_CUSTOM_MODE_ENABLED
        if st.main_mode == MAIN_AUTO:
            base |= BASE_AUTO_ENABLED | BASE_GUIDED_ENABLED | BASE_STABILIZE_ENABLED
        else:
            base |= BASE_STABILIZE_ENABLED
        if st.armed:
            base |= BASE_SAFETY_ARMED
        return base

    def _send_stream(self, name: str) -> None:
        st = self.state
        tb = self.boot_ms()
        if name == "HEARTBEAT":
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    MAV_TYPE_HEXAROTOR,
                    MAV_AUTOPILOT_PX4,
                    self._base_mode(),
                    self.custom_mode(),
                    4 if st.armed else 3,
                    3,
                )
            )
        elif name == "LOCAL_POSITION_NED":
            x, y, z = st.position_ned
            vx, vy, vz = st.velocity_ned
            self._send(mavlink.MAVLink_local_position_ned_message(tb, x, y, z, vx, vy, vz))
        elif name == "ATTITUDE":
            self._send(
                mavlink.MAVLink_attitude_message(
                    tb, st.roll, st.pitch, st.yaw, st.rollspeed, st.pitchspeed, st.yawspeed
                )
            )
        elif name == "EXTENDED_SYS_STATE":
            self._send(mavlink.MAVLink_extended_sys_state_message(0, st.landed_state))
        elif name == "SYS_STATUS":
            sensors = 0x3FFFFFFF & ~(1 << 30)
            mv = int(st.battery_v * 1000)
            self._send(
                mavlink.MAVLink_sys_status_message(
                    sensors, sensors, sensors, 100, mv, -1, st.battery_remaining_pct, 0, 0, 0, 0, 0, 0
                )
            )
        elif name == "BATTERY_STATUS":
            mv = int(st.battery_v * 1000)
            cells = [mv // 4] * 4 + [65535] * 6
            self._send(
                mavlink.MAVLink_battery_status_message(0, 0, 0, 2500, cells, -1, -1, -1, st.battery_remaining_pct)
            )
        elif name == "SYSTEM_TIME":
            self._send(mavlink.MAVLink_system_time_message(int(time.time() * 1e6), tb))

    # -- incoming ----------------------------------------------------------------------------

    def _handle(self, m, t_rx: float) -> None:
        name = m.get_type()
        self.received[name] = self.received.get(name, 0) + 1
        if name == "SET_POSITION_TARGET_LOCAL_NED":
            sp = Setpoint(
                t_rx,
                m.time_boot_ms,
                m.target_system,
                m.target_component,
                m.coordinate_frame,
                m.type_mask,
                m.vx,
                m.vy,
                m.vz,
                m.yaw_rate,
                (m.get_srcSystem(), m.get_srcComponent()),
            )
            with self.lock:
                self.setpoints.append(sp)
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            if name == "COMMAND_LONG":
                params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            else:
                params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
            with self.lock:
                self.commands.append((t_rx, m.command, params))
            if m.command in self.withhold_ack:
                return
            result = self._command(m.command, params, t_rx)
            if result is not None:
                self._send(
                    mavlink.MAVLink_command_ack_message(
                        m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                    )
                )
        elif name == "PARAM_REQUEST_READ":
            pid = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id
            if pid in self.params:
                self._send_param(pid)
        elif name == "PARAM_SET":
            pid = m.param_id.rstrip("\x00")
            kind = "int" if m.param_type in (1, 2, 3, 4, 5, 6) else "float"
            value = struct.unpack("<i", struct.pack("<f", m.param_value))[0] if kind == "int" else m.param_value
            self.params[pid] = (value, kind)
            self._send_param(pid)
        elif name == "TIMESYNC":
            if m.tc1 == 0:
                self._send(mavlink.MAVLink_timesync_message(time.monotonic_ns(), m.ts1))

    def _send_param(self, pid: str) -> None:
        value, kind = self.params[pid]
        names = list(self.params)
        if kind == "int":
            # PX4 sends INT32 parameters bytewise: the int's bytes in the float field.
            raw = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = mavlink.MAV_PARAM_TYPE_INT32
        else:
            raw, ptype = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        self._send(mavlink.MAVLink_param_value_message(pid.encode(), raw, ptype, len(names), names.index(pid)))

    def _command(self, command: int, p: tuple[float, ...], t_rx: float) -> int | None:
        st = self.state
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            with self.lock:
                st.armed = p[0] > 0.5
            return MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & BASE_CUSTOM_MODE_ENABLED):
                return MAV_RESULT_UNSUPPORTED
            main = int(round(p[1]))
            sub = 0 if math.isnan(p[2]) else int(round(p[2]))
            if main == MAIN_OFFBOARD:
                with self.lock:
                    fresh = bool(self.setpoints) and t_rx - self.setpoints[-1].t < 1.0
                if not fresh:
                    return MAV_RESULT_TEMPORARILY_REJECTED
            self.set_mode(main, sub if main == MAIN_AUTO else 0)
            return MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not st.armed:
                return MAV_RESULT_TEMPORARILY_REJECTED
            self.set_mode(MAIN_AUTO, SUB_TAKEOFF)
            st.landed_state = 3
            return MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_NAV_LAND:
            self.set_mode(MAIN_AUTO, SUB_LAND)
            st.landed_state = 4 if st.landed_state == 2 else st.landed_state
            return MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            for s in self._streams.values():
                if s.msg_id == msg_id and s.msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                    if interval_us > 0:
                        s.hz = 1e6 / interval_us
                    elif interval_us == -1:
                        s.hz = 0.0
            return MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if int(p[0]) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._send_autopilot_version()
                return MAV_RESULT_ACCEPTED
            return MAV_RESULT_UNSUPPORTED
        if command == 520:  # MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (deprecated form)
            self._send_autopilot_version()
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    def _send_autopilot_version(self) -> None:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        self._send(
            mavlink.MAVLink_autopilot_version_message(
                caps,
                (1 << 24) | (14 << 16) | (0 << 8) | 0xFF,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                0x4242,
            )
        )
