"""The simulated PX4 (hil.autopilot) against what a real PX4 1.14 did (tests/data/px4-wire-traces).

Two kinds of tests:

- fake clock, no thread: the autopilot's ``step(now)`` and ``handle(link, msg)`` driven by the
  test, so PX4's timings (COM_OF_LOSS_T, COM_DISARM_PRFLT, landing) are checked exactly and fast;
- real time, real mavsdk 4.x as a companion computer on free UDP ports (never 14540/14580/14550),
  plus raw pymavlink peers for the ground station and for setpoints MAVSDK would otherwise resend.

Signs are worked out by hand in the comments: the autopilot does NED itself, so a sign error in the
companion's frames would show up here.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from hil.autopilot import (
    AltitudeBias,
    Autopilot,
    KinematicVehicle,
    KinematicVehicleConfig,
    PlantVehicle,
    px4,
)
from hil.world import free_udp_port

FACTS = json.loads((Path(__file__).parent / "data" / "px4-wire-traces" / "px4_1.14_facts.json").read_text())
FAST_FLIGHT = {"MIS_TAKEOFF_ALT": 1.5, "COM_SPOOLUP_TIME": 0.3, "MPC_TKO_RAMP_T": 0.5}
"""Parameters that shorten a take-off (the PX4 defaults are 2.5 m, 1 s, 3 s)."""


# ============================================================================================ helpers
class FakeClock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Sink:
    """A UDP socket where the autopilot sends (the companion's or the GCS's port); parses what came."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.msgs: list = []

    def drain(self) -> list:
        new = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            new += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        self.msgs += new
        return new

    def of(self, name: str) -> list:
        self.drain()
        return [m for m in self.msgs if m.get_type() == name]

    def close(self) -> None:
        self.sock.close()


def wire(msg, src=(1, 195)):
    """The message as it would arrive: packed by a sender (system, component) and parsed back."""
    sender = mavlink.MAVLink(None, src[0], src[1])
    return mavlink.MAVLink(None, 1, 1).parse_buffer(msg.pack(sender))[0]


def cmd_long(command, *params, target=(1, 1)):
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target[0], target[1], command, 0, *p)


def set_mode_msg(main, sub=0, base=1):
    return cmd_long(px4.CMD_DO_SET_MODE, base, main, sub)


def velocity_setpoint(vx, vy, vz, yaw_rate=0.0, frame=px4.FRAME_BODY_NED, mask=0x05C7):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, 0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, yaw_rate
    )


class FakeRig:
    """An autopilot on a fake clock flying a KinematicVehicle; the companion's port is a Sink."""

    def __init__(self, params=None, vehicle_kw=None, gcs=True, **ap_kw) -> None:
        self.clock = FakeClock()
        self.cc = Sink()
        self.gcs = Sink() if gcs else None
        self.vehicle = KinematicVehicle(clock=self.clock, **(vehicle_kw or {}))
        ap_kw.setdefault("boot_ready_s", 0.0)
        self.ap = Autopilot(
            self.vehicle,
            self.cc.port,
            gcs_port=self.gcs.port if gcs else None,
            params=params,
            clock=self.clock,
            **ap_kw,
        )
        if gcs:  # a ground station says hello, so STATUSTEXT goes there
            self.ap.handle("gcs", wire(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), (255, 190)))
        self.step(0.0)

    def step(self, dt: float = 0.01) -> None:
        self.clock.t += dt
        self.ap.step(self.clock.t)
        self.cc.drain()  # keep the sockets' buffers from overflowing
        if self.gcs:
            self.gcs.drain()

    def run(self, seconds: float, until=None, dt: float = 0.01, setpoint=None, setpoint_period: float = 0.05):
        """Advance in ``dt`` steps; optionally stream ``setpoint`` (a message) every ``setpoint_period``."""
        t_end = self.clock.t + seconds
        next_sp = self.clock.t
        while self.clock.t < t_end - 1e-9:
            if setpoint is not None and self.clock.t >= next_sp - 1e-9:
                self.send(setpoint)
                next_sp += setpoint_period
            self.step(dt)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def send(self, msg, link="onboard", src=(1, 195)):
        self.ap.handle(link, wire(msg, src), now=self.clock.t)

    def acks(self, sink=None):
        return [(m.command, m.result) for m in (sink or self.cc).of("COMMAND_ACK")]

    def texts(self):
        """The ground station's STATUSTEXTs, chunks joined, PX4's trailing tab removed."""
        out, last_id = [], None
        for m in self.gcs.of("STATUSTEXT"):
            if m.chunk_seq > 0 and m.id == last_id:
                out[-1] += m.text
            else:
                out.append(m.text)
            last_id = m.id
        return [t.rstrip("\t") for t in out]

    def fly_to_hover(self):
        """Arm and take off (MIS_TAKEOFF_ALT), until PX4 reports Hold and IN_AIR."""
        self.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
        self.send(cmd_long(px4.CMD_NAV_TAKEOFF, *[math.nan] * 7))
        assert self.run(
            20.0, until=lambda: self.ap.state.mode == "AUTO_LOITER" and self.ap.state.landed_state == "IN_AIR"
        )

    def close(self) -> None:
        self.ap.stop()
        self.cc.close()
        if self.gcs:
            self.gcs.close()


# ============================================================================================ fake clock
def test_heartbeat_encoding_matches_px4(rig):
    """HEARTBEAT fields for idle Hold, offboard disarmed/armed, take-off, land, the POSCTL failsafe: as measured."""
    seen = {(h["base_mode"], h["custom_mode"], h["system_status"]) for h in FACTS["heartbeats"]}
    r = rig(params=FAST_FLIGHT)
    ap = r.ap

    def hb():
        m = r.ap.telemetry.msg_heartbeat(r.clock.t)
        assert (m.autopilot, m.mavlink_version) == (12, 3)
        return m.base_mode, m.custom_mode, m.system_status

    got = {"idle hold": hb()}
    r.send(velocity_setpoint(0, 0, 0))
    r.send(set_mode_msg(6))
    got["offboard disarmed"] = hb()
    r.send(set_mode_msg(4, 3))
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
    got["hold armed"] = hb()
    r.send(cmd_long(px4.CMD_NAV_TAKEOFF, *[math.nan] * 7))
    got["takeoff armed"] = hb()
    assert r.run(20, until=lambda: ap.state.mode == "AUTO_LOITER")
    r.send(velocity_setpoint(0, 0, 0))
    r.send(set_mode_msg(6))
    got["offboard armed"] = hb()
    assert r.run(1.5, until=lambda: ap.state.failsafe)  # no more setpoints
    got["posctl failsafe"] = hb()
    r.send(cmd_long(px4.CMD_NAV_LAND))
    got["land armed"] = hb()
    for label, triple in got.items():
        assert triple in seen, f"{label}: {triple} never seen on a real PX4 (seen: {sorted(seen)})"
    assert got["idle hold"] == (29, 0x03040000, 3)
    assert got["offboard armed"] == (0x91, 0x00060000, 4)
    assert got["land armed"][1] == 0x06040000
    assert r.ap.telemetry.msg_heartbeat(r.clock.t).type == px4.MAV_TYPE_HEXAROTOR


def test_offboard_loss_failsafe_timing_descent_landing_disarm(rig):
    """COM_OF_LOSS_T 1.0 -> "Failsafe activated" at ~+1.09 s, POSCTL, descent ~0.65 m/s, land, disarm, OFFBOARD."""
    r = rig()  # PX4 defaults: COM_OF_LOSS_T 1.0, COM_OBL_RC_ACT 0, MIS_TAKEOFF_ALT 2.5, COM_DISARM_LAND 2
    ap = r.ap
    r.fly_to_hover()
    r.run(1.0, setpoint=velocity_setpoint(0, 0, 0))
    r.send(set_mode_msg(6))
    r.run(2.0, setpoint=velocity_setpoint(0, 0, 0))
    assert ap.state.mode == "OFFBOARD" and ap.state.armed
    t_last = ap.setpoint_arrivals[-1][1]["t"]
    assert r.run(3.0, until=lambda: ap.state.failsafe)
    fs = ap.events_of("failsafe")[0]
    real = next(e["t"] for e in FACTS["loss_after_last_setpoint"] if e.get("text") == "Failsafe activated\t")
    assert fs.t - t_last == pytest.approx(real, abs=0.03)  # 1.09 s on PX4 1.14
    assert fs.data["fallback"] == "POSCTL"
    assert "Failsafe activated" in r.texts()
    assert ap.state.mode == "POSCTL" and ap.state.system_status == px4.MAV_STATE_CRITICAL
    hb = ap.telemetry.msg_heartbeat(r.clock.t)
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (209, 0x30000, 5)
    # the descent: PX4 commands MPC_LAND_SPEED 0.7; the loop's steady gain 0.91 makes it ~0.64 (measured 0.65)
    r.run(1.5)
    assert ap.state.vehicle.velocity_ned[2] == pytest.approx(0.65, abs=0.04)
    assert ap.state.landed_state == "IN_AIR"  # not LANDING: POSCTL, not AUTO.LAND (as in the trace)
    assert r.run(10.0, until=lambda: ap.state.landed)
    t_land = ap.events_of("landing_detected")[0].t
    assert r.run(3.0, until=lambda: not ap.state.armed)
    disarm = ap.events_of("disarm")[0]
    assert disarm.data["reason"] == "landing" and disarm.t - t_land == pytest.approx(2.0, abs=0.02)
    # disarmed, the failsafe is over and PX4 shows the intended mode again: OFFBOARD (base_mode 17)
    hb = ap.telemetry.msg_heartbeat(r.clock.t)
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (17, 0x60000, 3)
    assert r.texts()[-2:] == ["Landing detected", "Disarmed by landing"]
    # nothing of this went to the companion
    assert r.cc.of("STATUSTEXT") == []


def test_auto_disarm_preflight_default_10s(rig):
    """Armed on the ground without take-off: PX4 disarms after COM_DISARM_PRFLT = 10 s."""
    r = rig()
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
    t_arm = r.clock.t
    assert r.run(12.0, until=lambda: not r.ap.state.armed)
    d = r.ap.events_of("disarm")[0]
    assert d.data["reason"] == "auto preflight disarming"
    assert d.t - t_arm == pytest.approx(10.0, abs=0.02)
    assert "Disarmed by auto preflight disarming" in r.texts()


def test_mode_rules_disarmed_accepts_armed_checks(rig):
    """Disarmed: any mode change accepted (PX4 1.14); arming then refused if the mode cannot run."""
    r = rig()
    r.send(set_mode_msg(6))  # offboard without any setpoint, disarmed: accepted
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))  # ... but it cannot run: no arming
    r.send(set_mode_msg(3))  # POSCTL without RC, disarmed: accepted
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))  # refused again
    r.send(set_mode_msg(4, 3))
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))  # Hold: armed
    r.send(set_mode_msg(3))  # armed, POSCTL without RC: refused with PX4's text
    r.send(set_mode_msg(6))  # armed, offboard without setpoints: refused
    r.send(set_mode_msg(4, 7))  # unknown AUTO sub mode
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))  # already armed: accepted
    assert r.acks() == [
        (176, 0),
        (400, 1),
        (176, 0),
        (400, 1),
        (176, 0),
        (400, 0),
        (176, 1),
        (176, 1),
        (176, 1),
        (400, 0),
    ]
    assert "Switching to POSCTL is currently not available" in r.texts()
    real = next(a for a in FACTS["refused_commands"] if a["command"] == 176)
    assert real["statustext"].rstrip("\t") == "Switching to POSCTL is currently not available"
    assert r.ap.state.mode == "AUTO_LOITER" and r.ap.state.armed


def test_arming_refused_until_estimator_ready(rig):
    r = rig(boot_ready_s=2.0)
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
    sys_status = r.ap.telemetry.msg_sys_status(r.clock.t)
    assert not sys_status.onboard_control_sensors_health & px4.S_PREARM
    assert not sys_status.onboard_control_sensors_health & px4.S_GPS
    r.run(2.05)
    sys_status = r.ap.telemetry.msg_sys_status(r.clock.t)
    assert sys_status.onboard_control_sensors_health & px4.S_PREARM
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
    assert r.acks() == [(400, 1), (400, 0)]
    assert r.texts() == ["Armed by external command"]  # the refusal says nothing, as on PX4
    # forced arm skips the checks
    r2 = rig(boot_ready_s=5.0)
    r2.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0, px4.ARM_FORCE_MAGIC))
    assert r2.acks() == [(400, 0)] and r2.ap.state.armed


def test_takeoff_and_land_landed_state_sequence(rig):
    """ON_GROUND -> TAKING_OFF (~1-2 s) -> IN_AIR with Hold; land: LANDING -> ON_GROUND -> disarm 2 s later."""
    r = rig()
    ap = r.ap
    seq = []

    def watch():
        s = ap.state
        if not seq or seq[-1][1:] != (s.landed_state, s.mode):
            seq.append((r.clock.t, s.landed_state, s.mode))
        return False

    t0 = r.clock.t
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
    r.send(cmd_long(px4.CMD_NAV_TAKEOFF, *[math.nan] * 7))
    assert "Using minimum takeoff altitude: 2.50 m" in r.texts()
    r.run(15.0, until=lambda: watch() or (ap.state.mode == "AUTO_LOITER"))
    watch()
    states = [x[1] for i, x in enumerate(seq) if i == 0 or seq[i - 1][1] != x[1]]
    assert states == ["ON_GROUND", "TAKING_OFF", "IN_AIR"]
    t_taking_off = seq[1][0] - t0
    assert 1.0 < t_taking_off < 2.5  # PX4: "Takeoff detected" 1.8 s after arm + take-off
    t_in_air = seq[2][0] - t0
    assert 5.0 < t_in_air < 9.0  # PX4: 8 s for 3 m (arm + take-off together), 7 s when armed before
    assert ap.state.vehicle.position_ned[2] == pytest.approx(-2.5, abs=0.15)
    r.run(2.0)
    assert ap.state.vehicle.position_ned[2] == pytest.approx(-2.5, abs=0.05)  # Hold holds
    seq.clear()
    r.send(cmd_long(px4.CMD_NAV_LAND))
    assert r.texts()[-1] == "Landing at current position"
    r.run(15.0, until=lambda: watch() or not ap.state.armed)
    watch()
    landed_states = [x[1] for i, x in enumerate(seq) if i == 0 or seq[i - 1][1] != x[1]]
    assert landed_states == ["LANDING", "ON_GROUND"]  # LANDING right after the command, as PX4
    assert ap.state.mode == "AUTO_LOITER"  # after the landing disarm PX4 shows Hold (trace: 29 / 0x03040000)
    d = ap.events_of("disarm")[0]
    assert d.data["reason"] == "landing"
    assert d.t - ap.events_of("landing_detected")[0].t == pytest.approx(2.0, abs=0.02)


def test_setpoint_frames_and_type_mask(rig):
    """Body frame follows the heading; local NED does not; position targets and yaw are honoured."""
    r = rig(params=FAST_FLIGHT, vehicle_kw={"yaw": math.pi / 2, "config": KinematicVehicleConfig.ideal(0.2)})
    ap = r.ap
    r.fly_to_hover()
    p0 = ap.state.vehicle.position_ned
    # facing east (yaw +90 deg NED): body forward 1 m/s -> east
    r.run(0.5, setpoint=velocity_setpoint(1.0, 0.0, 0.0))
    r.send(set_mode_msg(6))
    r.run(2.0, setpoint=velocity_setpoint(1.0, 0.0, 0.0))
    v = ap.state.vehicle.velocity_ned
    assert v[1] == pytest.approx(1.0, abs=0.05) and abs(v[0]) < 0.05 and abs(v[2]) < 0.05
    # body right (vy) -> south when facing east; body down -> down
    r.run(2.0, setpoint=velocity_setpoint(0.0, 1.0, 0.3))
    v = ap.state.vehicle.velocity_ned
    assert v[0] == pytest.approx(-1.0, abs=0.05) and abs(v[1]) < 0.05 and v[2] == pytest.approx(0.3, abs=0.03)
    # local NED velocity (MAVSDK's set_velocity_ned mask 0x09C7 with yaw 90 deg): north is north
    r.run(
        2.0,
        setpoint=mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, px4.FRAME_LOCAL_NED, 0x09C7, 0, 0, 0, 0.5, -0.5, 0.0, 0, 0, 0, math.pi / 2, 0.0
        ),
    )
    v = ap.state.vehicle.velocity_ned
    assert v[0] == pytest.approx(0.5, abs=0.05) and v[1] == pytest.approx(-0.5, abs=0.05)
    # yaw rate: +0.5 rad/s NED = clockwise seen from above
    yaw0 = ap.state.vehicle.yaw
    r.run(1.0, setpoint=velocity_setpoint(0.0, 0.0, 0.0, yaw_rate=0.5))
    assert px4.wrap_pi(ap.state.vehicle.yaw - yaw0) == pytest.approx(0.5, abs=0.12)
    # a position target with yaw (velocities, accelerations, yaw rate ignored: mask 0x09F8) is reached
    target = (p0[0] + 2.0, p0[1] - 1.0, -2.0)
    r.run(
        8.0,
        setpoint=mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, px4.FRAME_LOCAL_NED, 0x09F8, *target, 0, 0, 0, 0, 0, 0, 0.0, 0.0
        ),
    )
    assert np.allclose(ap.state.vehicle.position_ned, target, atol=0.05)
    assert ap.state.vehicle.yaw == pytest.approx(0.0, abs=0.02)  # yaw 0 asked: north
    # an unsupported frame is not a setpoint (and PX4 complains to the GCS)
    n_ok = sum(1 for _, d in ap.setpoint_arrivals if d["applied"] == "ok")
    r.send(velocity_setpoint(1, 0, 0, frame=mavlink.MAV_FRAME_GLOBAL_INT))
    assert ap.setpoint_arrivals[-1][1]["applied"].startswith("frame")
    assert sum(1 for _, d in ap.setpoint_arrivals if d["applied"] == "ok") == n_ok
    assert any("coordinate frame 5 unsupported" in t for t in r.texts())


def test_commands_answered_like_px4(rig):
    """Every command gets a COMMAND_ACK on the link it came from; unknown ones UNSUPPORTED (3)."""
    r = rig()
    r.send(cmd_long(183, 1, 1500))  # MAV_CMD_DO_SET_SERVO: not supported here
    r.send(cmd_long(31000))  # MAV_CMD_USER_1
    r.send(cmd_long(px4.CMD_SET_MESSAGE_INTERVAL, 0, 100000), link="gcs", src=(255, 190))  # HEARTBEAT: FAILED
    r.send(cmd_long(px4.CMD_SET_MESSAGE_INTERVAL, 32, 20000))  # LOCAL_POSITION_NED at 50 Hz
    r.send(cmd_long(px4.CMD_REQUEST_MESSAGE, 148))
    r.send(cmd_long(px4.CMD_REQUEST_MESSAGE, 397))  # COMPONENT_METADATA: we have none
    r.send(cmd_long(px4.CMD_REQUEST_MESSAGE, 242))
    r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0), link="gcs", src=(255, 190))
    assert r.acks() == [(183, 3), (31000, 3), (511, 0), (512, 0), (512, 2), (512, 0)]
    assert r.acks(r.gcs) == [(511, 4), (400, 0)]
    real = next(a for a in FACTS["refused_commands"] if a["command"] == 511)
    assert real["result"] == 4 and real["params"][0] == 0.0
    assert r.ap.links["onboard"].streams["LOCAL_POSITION_NED"].hz == pytest.approx(50.0)
    assert r.ap.links["gcs"].streams["HEARTBEAT"].hz == 1.0
    names = [m.get_type() for m in r.cc.msgs]
    i_ack = next(i for i, m in enumerate(r.cc.msgs) if m.get_type() == "COMMAND_ACK" and m.command == 512)
    assert "AUTOPILOT_VERSION" in names[i_ack : i_ack + 2]  # the ACK, then the message
    assert r.cc.of("AUTOPILOT_VERSION")[0].flight_sw_version >> 16 == 0x010E  # 1.14
    assert r.cc.of("HOME_POSITION")


def test_params_read_and_set(rig):
    r = rig(params={"COM_OF_LOSS_T": 0.5})
    r.send(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    r.send(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))
    r.send(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_RC_OVERRIDE", -1))
    r.send(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OBL_ACT", -1))  # not a 1.14 param: no answer
    pv = {m.param_id: m for m in r.cc.of("PARAM_VALUE")}
    assert set(pv) == {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_OVERRIDE"}
    assert pv["COM_OF_LOSS_T"].param_value == pytest.approx(0.5) and pv["COM_OF_LOSS_T"].param_type == 9
    assert pv["COM_OBL_RC_ACT"].param_type == 6
    # PARAM_SET (MAVSDK's set_takeoff_altitude): answered, and announced on the other link too
    r.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 3.0, 9))
    assert r.ap.params["MIS_TAKEOFF_ALT"] == 3.0
    assert [m.param_value for m in r.cc.of("PARAM_VALUE") if m.param_id == "MIS_TAKEOFF_ALT"] == [3.0, 3.0]
    assert [m.param_value for m in r.gcs.of("PARAM_VALUE") if m.param_id == "MIS_TAKEOFF_ALT"] == [3.0]
    # INT32 bytewise, as PX4 and MAVSDK do it
    raw, _ = px4.param_wire_value(4, "int")
    r.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", raw, 6))
    assert r.ap.params["COM_OBL_RC_ACT"] == 4


def test_offboard_loss_with_land_action_and_reentry(rig):
    """COM_OBL_RC_ACT 4 (Land): AUTO.LAND with landed state LANDING; re-entering offboard ends a failsafe."""
    r = rig(params={**FAST_FLIGHT, "COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 0.5})
    ap = r.ap
    r.fly_to_hover()
    r.run(0.3, setpoint=velocity_setpoint(0, 0, 0))
    r.send(set_mode_msg(6))
    r.run(0.3, setpoint=velocity_setpoint(0, 0, 0))
    assert r.run(1.0, until=lambda: ap.state.failsafe)
    assert ap.state.mode == "AUTO_LAND" and ap.state.landed_state == "LANDING"
    # setpoints coming back alone do not end the failsafe ...
    r.run(0.5, setpoint=velocity_setpoint(0, 0, 0))
    assert ap.state.failsafe and ap.state.mode == "AUTO_LAND"
    # ... the companion selecting offboard again does (ACK 0)
    r.send(set_mode_msg(6))
    assert r.acks()[-1] == (176, 0)
    assert not ap.state.failsafe and ap.state.mode == "OFFBOARD"
    # the pilot's switch to Position (RC present now): held, no failsafe when setpoints stop
    assert ap.pilot_set_mode("POSITION")
    r.run(2.0)
    s = ap.state
    assert s.mode == "POSCTL" and not s.failsafe and s.rc_present
    assert abs(s.vehicle.velocity_ned[2]) < 0.05


def test_kinematic_vehicle_and_plant_adapter_conversions():
    """ENU/FLU of the plant to NED/FRD, written out by hand."""
    from hil.plant import Plant, PlantConfig

    plant = Plant(PlantConfig())
    psi = 0.3  # ENU yaw: counter-clockwise from east
    q0 = np.array([1.0, 2.0, 3.0, psi, 0.0, 0.0, 0.0])  # east 1, north 2, up 3
    mu0 = np.array([1.0, 0.5, 0.2, 0.1, 0.0, 0.0, 0.0])  # forward 1, left 0.5, up 0.2, omega 0.1 (CCW)
    plant.reset(q0, mu0)
    pv = PlantVehicle(plant, ground_up=0.0)
    s = pv.state()
    assert s.position_ned == pytest.approx((2.0, 1.0, -3.0))
    # world velocity: east = cos(psi)*1 - sin(psi)*0.5, north = sin(psi)*1 + cos(psi)*0.5
    assert s.velocity_ned == pytest.approx(
        (math.sin(psi) + 0.5 * math.cos(psi), math.cos(psi) - 0.5 * math.sin(psi), -0.2)
    )
    assert s.yaw == pytest.approx(math.pi / 2 - psi)  # NED: clockwise from north
    assert s.angular_rates[2] == pytest.approx(-0.1)  # CCW seen from above = negative NED yaw rate
    assert not s.on_ground
    # facing north in ENU (psi = pi/2) is yaw 0 in NED, and forward velocity is north
    plant.reset(np.array([0, 0, 0, math.pi / 2, 0, 0, 0.0]), np.array([1.0, 0, 0, 0, 0, 0, 0]))
    s = pv.state()
    assert s.yaw == pytest.approx(0.0, abs=1e-12) and s.velocity_ned == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    # references: forward, right, down, yawspeed (NED) -> mu_ref[0:4] = forward, left, up, omega (CCW)
    pv.set_velocity_reference_body_frd(1.0, 0.5, -0.2, 0.3)
    assert pv.vehicle_mu_ref() == pytest.approx((1.0, -0.5, 0.2, -0.3))
    mu = np.full(7, 9.0)
    pv.fill_mu_ref(mu)
    assert mu[4:] == pytest.approx(9.0)  # the joints are someone else's
    # KinematicVehicle: body forward with yaw 90 deg NED goes east
    clk = FakeClock(0.0)
    kv = KinematicVehicle(position_ned=(0, 0, -5), yaw=math.pi / 2, clock=clk, config=KinematicVehicleConfig.ideal(0.1))
    kv.set_velocity_reference_body_frd(1.0, 0.0, 0.0, 0.0)
    clk.t = 3.0
    s = kv.state()
    assert s.velocity_ned == pytest.approx((0.0, 1.0, 0.0), abs=1e-6) and s.position_ned[1] == pytest.approx(
        2.9, abs=0.01
    )


def test_plant_vehicle_flies_takeoff_and_hold(rig):
    """The autopilot flying hil.plant.Plant (the world's role played here: step the plant with mu_ref[0:4])."""
    from hil.plant import Plant, PlantConfig

    clock = FakeClock()
    plant = Plant(PlantConfig(seed=3))
    plant.reset(np.array([0, 0, 0, math.pi / 2, 0, -1.2, 0.0]), np.zeros(7))
    pv = PlantVehicle(plant)
    cc = Sink()
    ap = Autopilot(
        pv,
        cc.port,
        clock=clock,
        boot_ready_s=0.0,
        params=FAST_FLIGHT,
        onboard_rates={k: 0.0 for k in ("ATTITUDE", "HIGHRES_IMU", "ODOMETRY", "GLOBAL_POSITION_INT")},
    )
    try:
        ap.handle("onboard", wire(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0)), now=clock.t)
        ap.handle("onboard", wire(cmd_long(px4.CMD_NAV_TAKEOFF, *[math.nan] * 7)), now=clock.t)
        dt = 0.01
        mu = np.zeros(7)
        for _ in range(1200):  # 12 s
            pv.fill_mu_ref(mu)
            plant.step(mu, plant.t, dt)
            clock.t += dt
            ap.step(clock.t)
        s = ap.state
        assert s.mode == "AUTO_LOITER" and s.landed_state == "IN_AIR"
        assert s.vehicle.position_ned[2] == pytest.approx(-1.5, abs=0.15)
        assert math.hypot(*s.vehicle.position_ned[:2]) < 0.3  # held against the wind
        assert s.vehicle.yaw == pytest.approx(0.0, abs=0.05)
    finally:
        ap.stop()
        cc.close()


# ============================================================================================ MAVSDK
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402


def run(coro, timeout=40.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


@contextlib.asynccontextmanager
async def px4_with_mavsdk(vehicle=None, gcs_port=None, **ap_kw):
    """A real-time autopilot and a MAVSDK companion computer on free ports.

    The autopilot starts after MAVSDK listens, so the first HEARTBEAT finds it (discovery in ms
    instead of up to the 1 s heartbeat period).
    """
    cport = free_udp_port()
    vehicle = vehicle or KinematicVehicle()
    ap = Autopilot(vehicle, cport, gcs_port=gcs_port, **ap_kw)
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    try:
        async with Mavsdk(cfg) as ms:
            await ms.add_any_connection(f"udpin://127.0.0.1:{cport}")
            ap.start()
            system = await ms.first_autopilot(timeout_s=5.0)
            assert system is not None, "MAVSDK did not discover the simulated autopilot"
            yield ap, system
    finally:
        ap.stop()
        assert ap.loop_errors == []


async def first(agen, pred=lambda v: True, timeout=5.0):
    """The first value of a MAVSDK subscription that satisfies ``pred``."""

    async def go():
        async for v in agen:
            if pred(v):
                return v

    try:
        return await asyncio.wait_for(go(), timeout)
    finally:
        await agen.aclose()


async def wait_until(pred, timeout=5.0, dt=0.01):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        await asyncio.sleep(dt)
    return pred()


async def fly_to_hover(ap, system):
    action = ActionAsync(system)
    tel = TelemetryAsync(system)
    await first(tel.subscribe_health(), lambda h: h.is_armable, timeout=5.0)
    await action.arm()
    await action.takeoff()
    assert await wait_until(lambda: ap.state.mode == "AUTO_LOITER" and ap.state.landed_state == "IN_AIR", 15.0)
    return action, tel


class GcsPeer(threading.Thread):
    """A ground station with pymavlink: listens where the autopilot's GCS link sends, heartbeats 1 Hz.

    ``port``: the port to listen on (0: a free one, see ``self.port``).
    """

    def __init__(self, port: int = 0) -> None:
        super().__init__(daemon=True, name="test-gcs")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.msgs: list[tuple[float, object]] = []
        self.peer = None
        self._halt = threading.Event()

    def run(self) -> None:
        next_hb = 0.0
        while not self._halt.is_set():
            now = time.monotonic()
            if self.peer is not None and now >= next_hb:
                self.sock.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(self.mav), self.peer)
                next_hb = now + 1.0
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.peer = addr
            t = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                self.msgs.append((t, m))

    def of(self, name):
        return [(t, m) for t, m in list(self.msgs) if m.get_type() == name]

    def stop(self) -> None:
        self._halt.set()
        self.join(1.0)
        self.sock.close()


DISCOVERY_REQUIRED = {(512, 148), (511, 245)}
"""MAVSDK 4 always asks for AUTOPILOT_VERSION, and EXTENDED_SYS_STATE at 1 Hz. HOME_POSITION (512, 242)
it asks for about every second only until one arrives: when our 0.5 Hz stream sent one before its
telemetry plugin got to asking (seen twice in CI, on a clean clone), it never asks."""


def test_mavsdk_discovery_and_first_messages_like_the_trace():
    """What MAVSDK asks for on connect and what the onboard link carries, against PX4's boot trace."""

    async def main():
        t0 = time.monotonic()
        async with px4_with_mavsdk(boot_ready_s=0.5) as (ap, system):
            t_found = time.monotonic() - t0
            tel = TelemetryAsync(system)
            _action = ActionAsync(system)  # held: MAVSDK's action plugin asks for EXTENDED_SYS_STATE at 1 Hz
            await first(tel.subscribe_health_all_ok(), bool, timeout=5.0)

            # MAVSDK sends its discovery requests when its plugins get to them (on a loaded machine
            # HOME_POSITION came later than 2 s after health): wait for them, then 2 s of streams
            def requested():
                return DISCOVERY_REQUIRED <= {
                    (e.data["command"], int(e.data["params"][0])) for e in ap.events_of("command")
                }

            await wait_until(requested, timeout=10.0)
            await asyncio.sleep(2.0)
            ep = ap.links["onboard"]
            log = list(ep.sent_log)
            cmds = [(e.data["command"], int(e.data["params"][0])) for e in ap.events_of("command")]
        return t_found, log, cmds, ap

    t_found, log, cmds, ap = run(main())
    assert t_found < 3.0
    names = [n for _, n in log]
    # the order: our heartbeat first, MAVSDK's commands answered, AUTOPILOT_VERSION right after its ACK
    assert names[0] == "HEARTBEAT"
    real_cmds = {(c["command"], int(c["param1"])) for c in FACTS["discovery_commands"] if c["type"] == "COMMAND_LONG"}
    discovery = {c for c in cmds if c[0] in (511, 512)}
    assert DISCOVERY_REQUIRED <= discovery <= real_cmds | {(520, 1)}
    if (512, 242) not in discovery:  # then the stream's HOME_POSITION came before the request would have
        t_home = next(t for t, n in log if n == "HOME_POSITION")
        assert t_home < min(e.t for e in ap.events_of("command") if e.data["command"] == 512) + 1.0
    assert ap.links["onboard"].streams["EXTENDED_SYS_STATE"].hz == pytest.approx(1.0)  # MAVSDK's 511(245, 1e6)
    i_av = names.index("AUTOPILOT_VERSION")
    assert "COMMAND_ACK" in names[max(0, i_av - 3) : i_av]
    # what the real PX4 sent on the onboard link during boot, minus what we leave out on purpose
    not_simulated = {
        "COMPONENT_METADATA",
        "FILE_TRANSFER_PROTOCOL",
        "EVENT",
        "CURRENT_EVENT_SEQUENCE",
        "LINK_NODE_STATUS",
        "TIME_ESTIMATE_TO_TARGET",
        "OPEN_DRONE_ID_LOCATION",
        "OPEN_DRONE_ID_SYSTEM",
        "UTM_GLOBAL_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "SERVO_OUTPUT_RAW",
        "DISTANCE_SENSOR",
        "SCALED_PRESSURE",
        "VIBRATION",
        "PING",
    }
    real = set(FACTS["boot_onboard_types"])
    assert not (not_simulated - real), "the list of left-out messages names a message PX4 does not send"
    assert real - not_simulated <= set(names)
    # rates over the last 1.5 s of the log, against the trace's (ESS: after MAVSDK's 1 Hz request)
    t_end = log[-1][0]
    window = [n for t, n in log if t > t_end - 1.5]
    for name, real_hz in FACTS["boot_onboard_rates_hz"].items():
        if real_hz is None or name in not_simulated or name == "COMMAND_ACK" or real_hz < 4.0:
            continue
        assert window.count(name) / 1.5 == pytest.approx(real_hz, rel=0.25), name


def test_mavsdk_telemetry_matches_vehicle_params_and_message_interval():
    """position_velocity_ned / attitude are the vehicle's (NED, degrees); params read; 30 -> 50 Hz."""

    async def main():
        veh = KinematicVehicle(position_ned=(3.0, -2.0, 0.0), yaw=math.radians(30.0))
        # the truth streamed (AltitudeBias.ideal): this test holds the telemetry to the vehicle's state
        async with px4_with_mavsdk(vehicle=veh, boot_ready_s=0.2, altitude_bias=AltitudeBias.ideal()) as (ap, system):
            tel = TelemetryAsync(system)
            pv = await first(tel.subscribe_position_velocity_ned())
            e = await first(tel.subscribe_attitude_euler())
            hd = await first(tel.subscribe_heading())
            param = ParamAsync(system)
            loss_t = await param.get_param_float("COM_OF_LOSS_T")
            obl = await param.get_param_int("COM_OBL_RC_ACT")
            ovr = await param.get_param_int("COM_RC_OVERRIDE")
            tko = await param.get_param_float("MIS_TAKEOFF_ALT")

            async def rate(seconds=1.5):
                agen = tel.subscribe_position_velocity_ned()
                await agen.__anext__()
                n, t_end = 0, time.monotonic() + seconds
                while time.monotonic() < t_end:
                    await agen.__anext__()
                    n += 1
                await agen.aclose()
                return n / seconds

            hz_default = await rate()
            await tel.set_rate_position_velocity_ned(50.0)
            hz_50 = await rate()
            return pv, e, hd, (loss_t, obl, ovr, tko), hz_default, hz_50, ap

    pv, e, hd, params, hz_default, hz_50, ap = run(main())
    assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == pytest.approx((3.0, -2.0, 0.0), abs=1e-4)
    assert e.yaw_deg == pytest.approx(30.0, abs=1e-3) and hd.heading_deg == pytest.approx(30.0, abs=0.01)
    assert params == (pytest.approx(1.0), 0, 1, pytest.approx(2.5))
    assert hz_default == pytest.approx(30.0, rel=0.1)
    assert hz_50 == pytest.approx(50.0, rel=0.1)
    assert ap.links["onboard"].streams["LOCAL_POSITION_NED"].hz == pytest.approx(50.0)


def test_mavsdk_arm_refused_before_ready_then_accepted():
    async def main():
        async with px4_with_mavsdk(boot_ready_s=2.0) as (ap, system):
            action, tel = ActionAsync(system), TelemetryAsync(system)
            t0 = time.monotonic()
            with pytest.raises(ActionError) as err:
                await action.arm()
            refused_after = time.monotonic() - t0
            assert err.value.result.name == "COMMAND_DENIED"
            assert not ap.state.armed and not ap.state.ready
            h = await first(tel.subscribe_health(), lambda h: h.is_armable, timeout=5.0)
            assert h.is_global_position_ok and h.is_local_position_ok and h.is_home_position_ok
            await action.arm()
            assert await first(tel.subscribe_armed(), bool, timeout=2.0)
            assert ap.state.armed
            return refused_after, ap

    refused_after, ap = run(main())
    assert refused_after < 0.5  # PX4: COMMAND_DENIED within 20 ms, no text
    assert [e.data["result"] for e in ap.events_of("command") if e.data["command"] == 400] == [1, 0]


def test_mavsdk_takeoff_landed_states():
    """MAVSDK sees ON_GROUND -> TAKING_OFF -> IN_AIR and TAKEOFF -> HOLD."""

    async def main():
        async with px4_with_mavsdk(boot_ready_s=0.2, params=FAST_FLIGHT) as (ap, system):
            action, tel = ActionAsync(system), TelemetryAsync(system)
            states, modes = [], []

            async def collect(agen, out):
                async for v in agen:
                    if not out or out[-1] != v.name:
                        out.append(v.name)

            tasks = [
                asyncio.ensure_future(collect(tel.subscribe_landed_state(), states)),
                asyncio.ensure_future(collect(tel.subscribe_flight_mode(), modes)),
            ]
            await first(tel.subscribe_health(), lambda h: h.is_armable)
            await action.set_takeoff_altitude(1.5)
            await action.arm()
            await action.takeoff()
            await wait_until(lambda: "IN_AIR" in states and modes[-1:] == ["HOLD"], 15.0)
            for t in tasks:
                t.cancel()
            return states, modes

    states, modes = run(main())
    assert states[-3:] == ["ON_GROUND", "TAKING_OFF", "IN_AIR"]
    assert "TAKEOFF" in modes and modes[-1] == "HOLD"


def _record_heartbeats(ap) -> list[tuple[float, str]]:
    """(time.monotonic(), PX4 mode name) of every HEARTBEAT the autopilot sends on its onboard link from now on."""
    ep = ap.links["onboard"]
    sent: list[tuple[float, str]] = []
    send = ep.send

    def recording_send(msg) -> None:
        if msg.get_type() == "HEARTBEAT":
            mode = px4.mode_from_custom((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            sent.append((time.monotonic(), mode.name if mode is not None else "?"))
        send(msg)

    ep.send = recording_send
    return sent


def _assert_seen_with_first_heartbeat(heartbeats: list[tuple[float, str]], mode: str, t_seen: float) -> None:
    """MAVSDK reported ``mode`` at ``t_seen``: after the first HEARTBEAT carrying it, before the second."""
    carrying = [t for t, name in heartbeats if name == mode]
    assert carrying, f"no HEARTBEAT carried {mode}: {heartbeats[-5:]}"
    assert carrying[0] <= t_seen, (mode, carrying[0], t_seen)
    assert len(carrying) < 2 or t_seen < carrying[1], (
        f"{mode} seen {t_seen - carrying[0]:.2f} s after its first HEARTBEAT"
    )


def test_mavsdk_offboard_body_velocity_moves_north_and_pilot_leaves_offboard():
    async def main():
        veh = KinematicVehicle(yaw=0.0)  # facing north
        async with px4_with_mavsdk(vehicle=veh, boot_ready_s=0.2, params=FAST_FLIGHT) as (ap, system):
            action, tel = await fly_to_hover(ap, system)
            heartbeats = _record_heartbeats(ap)
            off = OffboardAsync(system)
            with pytest.raises(OffboardError) as err:
                await off.start()  # no setpoint yet: MAVSDK refuses by itself, nothing is sent
            assert err.value.result.name == "NO_SETPOINT_SET"
            assert not any(e.data["command"] == 176 for e in ap.events_of("command"))
            p0 = ap.state.vehicle.position_ned
            await off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
            await off.start()
            t_start = time.monotonic()
            await first(tel.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", timeout=2.0)
            t_seen = time.monotonic()
            seen_after = t_seen - t_start
            await asyncio.sleep(3.0)
            pv = await first(tel.subscribe_position_velocity_ned())
            s = ap.state
            # the pilot flips the RC switch to Position mode
            t_pilot = time.monotonic()
            assert ap.pilot_set_mode("POSCTL")
            await first(tel.subscribe_flight_mode(), lambda m: m.name == "POSCTL", timeout=2.0)
            t_pilot_seen = time.monotonic()
            pilot_seen = t_pilot_seen - t_pilot
            await asyncio.sleep(1.5)  # MAVSDK keeps streaming; PX4 does not go back to offboard by itself
            mode_later = ap.state.mode
            with contextlib.suppress(OffboardError):
                await off.stop()
            return p0, s, pv, seen_after, pilot_seen, mode_later, ap, heartbeats, t_seen, t_pilot_seen

    p0, s, pv, seen_after, pilot_seen, mode_later, ap, heartbeats, t_seen, t_pilot_seen = run(main())
    # MAVSDK reports a mode from the first 1 Hz HEARTBEAT that carries it (the PX4 traces' behaviour), judged on
    # the heartbeats the autopilot sent, not on a wall-clock bound that load breaks (a loaded CI run: 1.76 s)
    _assert_seen_with_first_heartbeat(heartbeats, "OFFBOARD", t_seen)
    _assert_seen_with_first_heartbeat(heartbeats, "POSCTL", t_pilot_seen)
    assert seen_after < 2.5 and pilot_seen < 2.5  # and not never: the third heartbeat at the latest
    dn, de = s.vehicle.position_ned[0] - p0[0], s.vehicle.position_ned[1] - p0[1]
    assert dn > 1.5 and abs(de) < 0.05, (dn, de)  # forward with heading 0 (NED) = north
    assert s.vehicle.velocity_ned[0] == pytest.approx(0.8, abs=0.05)  # steady gain 0.8 of the PX4 fit
    assert s.mode == "OFFBOARD" and s.last_setpoint["frame"] == px4.FRAME_BODY_NED
    assert s.last_setpoint["type_mask"] == 0x05C7  # MAVSDK's set_velocity_body on the wire
    # MAVSDK's telemetry is the vehicle's state
    assert pv.velocity.north_m_s == pytest.approx(s.vehicle.velocity_ned[0], abs=0.02)
    assert abs(pv.velocity.east_m_s) < 0.01
    assert mode_later == "POSCTL"
    # the arrivals: stamped (perf_counter_ns, monotonic), MAVSDK resending at ~20 Hz
    arr = [(t_ns, d) for t_ns, d in ap.setpoint_arrivals]
    assert len(arr) > 40 and all(isinstance(t_ns, int) for t_ns, _ in arr)
    dt = np.diff([d["t_monotonic"] for _, d in arr[-20:]])
    assert np.median(dt) == pytest.approx(0.05, abs=0.01)


def test_mavsdk_offboard_loss_failsafe_statustext_only_to_gcs():
    """Setpoints (raw pymavlink: MAVSDK would resend them) stop: failsafe at COM_OF_LOSS_T, text to the GCS only."""
    gcs = GcsPeer()
    gcs.start()

    async def main():
        async with px4_with_mavsdk(
            boot_ready_s=0.2, gcs_port=gcs.port, params={**FAST_FLIGHT, "COM_DISARM_LAND": 0.5}
        ) as (ap, system):
            tel = TelemetryAsync(system)
            texts = []

            async def collect():
                async for st in tel.subscribe_status_text():
                    texts.append(st.text)

            collector = asyncio.ensure_future(collect())
            await fly_to_hover(ap, system)
            # a raw companion-side sender on its own socket (the onboard link's partner stays MAVSDK)
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            raw.bind(("127.0.0.1", 0))
            rmav = mavlink.MAVLink(None, 1, 191)
            dest = ("127.0.0.1", ap.ports["onboard_listen"])
            try:
                for i in range(30):  # 1.5 s at 20 Hz, offboard entered after the first few
                    raw.sendto(velocity_setpoint(0.0, 0.0, 0.0).pack(rmav), dest)
                    if i == 5:
                        raw.sendto(set_mode_msg(6).pack(rmav), dest)
                    await asyncio.sleep(0.05)
            finally:
                raw.close()
            assert ap.state.mode == "OFFBOARD"
            t_last = ap.setpoint_arrivals[-1][1]["t_monotonic"]
            assert await wait_until(lambda: ap.state.failsafe, 3.0)
            fm = await first(tel.subscribe_flight_mode(), lambda m: m.name == "POSCTL", timeout=2.0)
            t_fm = time.monotonic()
            assert await wait_until(lambda: not ap.state.armed, 10.0)
            await asyncio.sleep(0.3)
            collector.cancel()
            return ap, t_last, t_fm, fm, texts

    try:
        ap, t_last, t_fm, fm, mavsdk_texts = run(main())
    finally:
        gcs.stop()
    fs = ap.events_of("failsafe")[0]
    assert fs.t - t_last == pytest.approx(1.0, abs=0.2)  # COM_OF_LOSS_T (+0.09 as PX4)
    gcs_texts = [(t, m.text.rstrip("\t")) for t, m in gcs.of("STATUSTEXT")]
    t_text = next(t for t, text in gcs_texts if text == "Failsafe activated")
    assert t_text - fs.t < 0.1
    assert t_fm - fs.t < 1.3  # the next 1 Hz heartbeat shows POSCTL
    assert [text for _, text in gcs_texts][-2:] == ["Landing detected", "Disarmed by landing"]
    assert mavsdk_texts == []  # the companion link never gets STATUSTEXT
    assert ap.links["onboard"].sent.get("STATUSTEXT", 0) == 0
    # forwarding as PX4 SITL: the GCS sees MAVSDK's heartbeat, MAVSDK's link got the GCS's
    assert any(m.get_srcComponent() == 195 for _, m in gcs.of("HEARTBEAT"))
    assert ap.links["gcs"].gcs_seen and not ap.links["onboard"].gcs_seen


def test_mavsdk_auto_disarm_on_the_ground():
    async def main():
        async with px4_with_mavsdk(boot_ready_s=0.2, params={"COM_DISARM_PRFLT": 1.5}) as (ap, system):
            action, tel = ActionAsync(system), TelemetryAsync(system)
            await first(tel.subscribe_health(), lambda h: h.is_armable)
            await action.arm()
            t_arm = time.monotonic()
            await first(tel.subscribe_armed(), bool, timeout=2.0)
            await first(tel.subscribe_armed(), lambda a: not a, timeout=4.0)
            return time.monotonic() - t_arm, ap

    seen_after, ap = run(main())
    d = ap.events_of("disarm")[0]
    assert d.data["reason"] == "auto preflight disarming"
    assert d.t - ap.events_of("arm")[0].t == pytest.approx(1.5, abs=0.05)
    assert 1.5 <= seen_after < 2.7  # plus up to one heartbeat period


def test_raw_unsupported_command_and_gcs_mode_refusal_over_udp():
    """Over real sockets: UNSUPPORTED for an unknown command; POSCTL from the GCS refused with its text."""
    gcs = GcsPeer()
    gcs.start()
    cport = free_udp_port()
    ap = Autopilot(KinematicVehicle(), cport, gcs_port=gcs.port, boot_ready_s=0.0).start()
    try:
        assert _wait(lambda: gcs.peer is not None and ap.links["gcs"].gcs_seen, 3.0)

        def send(msg) -> None:
            gcs.sock.sendto(msg.pack(gcs.mav), gcs.peer)

        send(cmd_long(183, 1, 1500))
        send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
        assert _wait(lambda: ap.state.armed, 2.0)
        send(set_mode_msg(3))
        assert _wait(lambda: len(gcs.of("COMMAND_ACK")) == 3, 2.0)
        assert [(m.command, m.result) for _, m in gcs.of("COMMAND_ACK")] == [(183, 3), (400, 0), (176, 1)]
        assert _wait(lambda: any(m.text.startswith("Switching to POSCTL") for _, m in gcs.of("STATUSTEXT")), 1.0)
        st = next(m for _, m in gcs.of("STATUSTEXT") if m.text.startswith("Switching"))
        assert st.severity == px4.SEVERITY_CRITICAL and st.text.endswith("\t")
        assert all(m.target_system == 255 and m.target_component == 190 for _, m in gcs.of("COMMAND_ACK"))
    finally:
        ap.stop()
        gcs.stop()
    assert ap.loop_errors == []


def _wait(pred, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()
