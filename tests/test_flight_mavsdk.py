"""MavsdkFlightLink against the pymavlink PX4 stand-in (tests/px4_standin.py), on free UDP ports.

What is checked is what the autopilot receives and what the link reports, with the
signs worked out by hand in the comments (NED / FRD on the wire, ENU / FLU inside).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import threading
import time

import numpy as np
import pytest
from px4_standin import Px4StandIn, free_udp_port

from companion.links import flight_mavsdk as fm
from companion.links.flight_mavsdk import MavsdkFlightLink

TIMEOUT = 1.5  # command timeout of the links under test [s]


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 30.0))


@contextlib.asynccontextmanager
async def linked(*, telemetry=True, link_kw=None, **standin_kw):
    """A stand-in on a free port and a connected link; both torn down afterwards."""
    port = free_udp_port()
    standin_kw.setdefault("heartbeat_hz", 10.0)  # PX4 says 1 Hz; faster only to keep the tests short
    st = Px4StandIn(port, **standin_kw).start()
    link = MavsdkFlightLink(f"udpin://127.0.0.1:{port}", command_timeout_s=TIMEOUT, **(link_kw or {}))
    try:
        assert await link.connect(5.0), link.last_error
        if telemetry:
            await link.start_telemetry(50.0)
        yield link, st
    finally:
        await link.close()
        st.stop()


async def wait_until(pred, timeout=3.0, dt=0.02):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        await asyncio.sleep(dt)
    return pred()


class Streamer(threading.Thread):
    """The control thread: calls send_velocity at a fixed rate to absolute deadlines."""

    def __init__(self, link, cmd=(1.0, 0.5, 0.2, 0.1), rate_hz=100.0, duration_s=1.0):
        super().__init__(name="test-control", daemon=True)
        self.link, self.cmd, self.period, self.duration = link, cmd, 1.0 / rate_hz, duration_s
        self.call_t: list[float] = []  # time.monotonic() at each call
        self.call_ns: list[int] = []  # duration of each call
        self.t_stop = math.nan

    def run(self):
        t0 = time.monotonic()
        k = 0
        while True:
            deadline = t0 + k * self.period
            if deadline - t0 > self.duration:
                break
            # Like the runtime's loop: sleep to ~300 us before the deadline, then spin
            # (DESIGN.md, "Timing"). A CPU woken straight from sleep runs the first tens
            # of microseconds of Python 10-20x slower on this VM, which says nothing
            # about the link.
            d = deadline - time.monotonic() - 3e-4
            if d > 0:
                time.sleep(d)
            while time.monotonic() < deadline:
                pass
            self.call_t.append(time.monotonic())
            a = time.perf_counter_ns()
            self.link.send_velocity(*self.cmd)
            self.call_ns.append(time.perf_counter_ns() - a)
            k += 1
        self.t_stop = time.monotonic()

    def stats_us(self):
        ns = np.array(self.call_ns, dtype=float) / 1e3
        return float(np.percentile(ns, 50)), float(np.percentile(ns, 99)), float(ns.max())


# ------------------------------------------------------------------------------------------


def test_connect_not_found_then_found():
    async def main():
        port = free_udp_port()
        link = MavsdkFlightLink(f"udpin://127.0.0.1:{port}", command_timeout_s=TIMEOUT)
        try:
            # Nobody there: False within the timeout, no exception (the runtime retries).
            t0 = time.monotonic()
            assert await link.connect(0.5) is False
            assert time.monotonic() - t0 < 2.0
            assert "no autopilot" in link.last_error
            handle = link._connection
            assert handle is not None
            # The autopilot comes up: the next try finds it over the same connection.
            with Px4StandIn(port, heartbeat_hz=10.0) as _st:
                assert await link.connect(5.0) is True
                assert link._connection is handle  # added once
                assert await link.connect(0.1) is True  # already found
                assert link._target_system == 1 and link._target_component == 1
        finally:
            await link.close()

    run(main())


def test_bad_url_returns_false():
    async def main():
        link = MavsdkFlightLink("udpin://:1", command_timeout_s=TIMEOUT)  # refused by mavsdk 4.1
        try:
            assert await link.connect(0.2) is False
            assert link.last_error
        finally:
            await link.close()

    run(main())


def test_latest_converts_to_enu_flu():
    async def main():
        async with linked() as (link, st):
            with st.lock:
                s = st.state
                s.position_ned = (1.0, 2.0, -3.0)  # 1 m north, 2 m east, 3 m up
                s.velocity_ned = (1.0, 0.0, -0.5)  # north 1 m/s, climbing 0.5 m/s
                s.yaw = math.radians(90.0)  # heading east
                s.yawspeed = math.radians(30.0)  # turning right (clockwise) at 30 deg/s
                s.roll, s.pitch = 0.1, 0.2  # right wing down, nose up
            t_set = time.monotonic()
            assert await wait_until(
                lambda: (
                    link.latest().t_position > t_set + 0.05
                    and link.latest().t_attitude > t_set + 0.05
                    and link.latest().battery_v == link.latest().battery_v
                )
            )
            v = link.latest()
            # ENU position (east, north, up) = (2, 1, 3).
            np.testing.assert_allclose(v.position, (2.0, 1.0, 3.0), atol=1e-6)
            # ENU velocity: east 0, north 1, up +0.5.
            np.testing.assert_allclose(v.velocity, (0.0, 1.0, 0.5), atol=1e-6)
            # Heading east: NED 90 deg -> ENU 0.
            assert v.yaw == pytest.approx(0.0, abs=1e-5)
            # Turning right: ENU yaw rate -30 deg/s = -0.5236 rad/s.
            assert v.yaw_rate == pytest.approx(-0.5235988, abs=1e-5)
            # Roll about the shared forward axis keeps its sign, pitch about left flips.
            assert v.roll == pytest.approx(0.1, abs=1e-5)
            assert v.pitch == pytest.approx(-0.2, abs=1e-5)
            assert v.flight_mode == "hold"  # idle PX4: AUTO.LOITER, custom_mode 0x03040000
            assert v.landed_state == "on_ground"
            assert v.armed is False
            assert v.battery_v == pytest.approx(16.2, abs=1e-3)
            assert v.battery_remaining == pytest.approx(0.87, abs=1e-6)
            now = time.monotonic()
            assert now - 0.5 < v.t_position <= now and now - 0.5 < v.t_attitude <= now
            assert v.t_status > -math.inf
            # A copy: mutating it does not touch the link's sample.
            v.position[:] = 99.0
            assert link.latest().position[0] == pytest.approx(2.0, abs=1e-6)
            assert link.rate_results == {"position_velocity_ned": "SUCCESS", "attitude_euler": "SUCCESS"}
            # The rate requests reached the autopilot as SET_MESSAGE_INTERVAL (511):
            # LOCAL_POSITION_NED (32) every 20000 us, ATTITUDE (30) every 10000 us.
            intervals = {(int(p[0]), int(p[1])) for _, c, p in st.commands if c == 511}
            assert (32, 20000) in intervals and (30, 10000) in intervals

    run(main())


def test_clock_is_injected():
    fake = {"t": 1000.0}

    async def main():
        async with linked(link_kw={"clock": lambda: fake["t"]}) as (link, _st):
            assert await wait_until(lambda: link.latest().t_position == 1000.0)
            fake["t"] = 2000.0
            assert await wait_until(lambda: link.latest().t_position == 2000.0)

    run(main())


def test_setpoint_on_the_wire_and_never_resent():
    async def main():
        async with linked(telemetry=False) as (link, st):
            ctl = Streamer(link, cmd=(1.0, 0.5, 0.2, 0.1), rate_hz=100.0, duration_s=0.5)
            ctl.start()
            while ctl.is_alive():
                await asyncio.sleep(0.02)
            assert await wait_until(lambda: len(st.setpoints) >= len(ctl.call_t), timeout=1.0)
            sp = st.setpoints[-1]
            assert sp.coordinate_frame == 8  # MAV_FRAME_BODY_NED
            assert sp.type_mask == 0x05C7  # velocities and yaw rate only
            # forward 1 -> vx 1; left 0.5 -> right = vy -0.5; up 0.2 -> down = vz -0.2;
            # yaw rate +0.1 rad/s counter-clockwise -> -0.1 rad/s (NED sign, rad/s not deg/s).
            assert sp.vx == pytest.approx(1.0)
            assert sp.vy == pytest.approx(-0.5)
            assert sp.vz == pytest.approx(-0.2)
            assert sp.yaw_rate == pytest.approx(-0.1)
            assert (sp.target_system, sp.target_component) == (1, 1)
            # our own component: MAV_COMP_ID_ONBOARD_COMPUTER (MAVSDK's COMPANION_COMPUTER default is 195, the traces')
            assert sp.src == (1, 191)
            assert sp.time_boot_ms > 0
            assert len(st.setpoints) == len(ctl.call_t)  # each call exactly once
            # The caller stopped: nothing more may arrive (MAVSDK's offboard plugin would
            # keep resending the last setpoint at 20 Hz here).
            n = len(st.setpoints)
            await asyncio.sleep(1.5)
            assert st.setpoints_since(ctl.t_stop + 0.05) == []
            assert len(st.setpoints) == n
            lat = np.array([s.t for s in st.setpoints[-len(ctl.call_t) :]]) - np.array(ctl.call_t)
            print(
                f"\ncall-to-arrival at the stand-in: p50 {np.percentile(lat, 50) * 1e3:.2f} ms, "
                f"p99 {np.percentile(lat, 99) * 1e3:.2f} ms"
            )

    run(main())


def test_mavsdk_offboard_plugin_does_resend():
    """The reason for mavlink_direct: one set_velocity_body keeps flowing at ~20 Hz."""

    async def main():
        from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed

        async with linked(telemetry=False) as (link, st):
            off = Offboard(link._system._system)
            off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
            t0 = time.monotonic()
            await asyncio.sleep(1.0)
            resent = st.setpoints_since(t0 + 0.1)
            assert len(resent) >= 10, len(resent)
            assert all(s.vx == pytest.approx(1.0) for s in resent)

    run(main())


def test_nonfinite_components_become_zero():
    async def main():
        async with linked(telemetry=False) as (link, st):
            link.send_velocity(float("nan"), float("inf"), 0.2, float("-inf"))
            assert await wait_until(lambda: len(st.setpoints) == 1, timeout=1.0)
            sp = st.setpoints[0]
            assert (sp.vx, sp.vy, sp.yaw_rate) == (0.0, 0.0, 0.0)
            assert sp.vz == pytest.approx(-0.2)
            assert link.nonfinite_count == 3

    run(main())


def test_start_offboard_only_after_setpoints_then_hold():
    async def main():
        async with linked() as (link, st):
            # No setpoint yet: PX4 (and the stand-in) refuse with TEMPORARILY_REJECTED (1).
            assert await link.start_offboard() is False
            assert link.command_results[-1][1:] == ("offboard", False, "MAV_RESULT 1")
            ctl = Streamer(link, cmd=(0.0, 0.0, 0.0, 0.0), rate_hz=50.0, duration_s=1.5)
            ctl.start()
            await asyncio.sleep(0.2)
            assert await link.start_offboard() is True
            # DO_SET_MODE(base 1 = custom mode enabled, main 6 = OFFBOARD).
            assert [p[:2] for _, c, p in st.commands if c == 176][-1] == (1.0, 6.0)
            assert st.custom_mode() == 0x00060000
            assert await wait_until(lambda: link.latest().flight_mode == "offboard", timeout=1.5)
            assert await link.hold_mode() is True
            assert [p[:3] for _, c, p in st.commands if c == 176][-1] == (1.0, 4.0, 3.0)
            assert st.custom_mode() == 0x03040000
            assert await wait_until(lambda: link.latest().flight_mode == "hold", timeout=1.5)
            ctl.join()

    run(main())


@pytest.mark.parametrize("inline_send", [False, True], ids=["sender-thread", "inline"])
def test_send_velocity_while_a_slow_command_waits(inline_send):
    """A control thread at 100 Hz keeps streaming while an ACK never comes and the loop's
    default executor is saturated; every call stays short and nothing is lost."""

    async def main():
        async with linked(link_kw={"inline_send": inline_send}) as (link, st):
            loop = asyncio.get_running_loop()
            st.withhold_ack.add(176)  # DO_SET_MODE goes unanswered
            # Fill the default executor the way six ACK-waiting mavsdk.asyncio calls would.
            blockers = [loop.run_in_executor(None, time.sleep, 2.0) for _ in range(8)]
            ctl = Streamer(link, cmd=(0.5, 0.0, 0.0, 0.0), rate_hz=100.0, duration_s=1.2)
            t0 = time.monotonic()
            ctl.start()
            ok = await link.hold_mode()
            waited = time.monotonic() - t0
            ctl.join()
            assert ok is False
            assert waited == pytest.approx(TIMEOUT, abs=0.3)
            assert link.command_results[-1][1] == "hold" and "TIMEOUT" in link.command_results[-1][3]
            assert await wait_until(lambda: len(st.setpoints_since(t0)) >= len(ctl.call_t), timeout=1.0)
            arrived = st.setpoints_since(t0)
            assert len(arrived) == len(ctl.call_t)
            gaps = np.diff([s.t for s in arrived])
            p50, p99, mx = ctl.stats_us()
            lat = (np.array([s.t for s in arrived]) - np.array(ctl.call_t)) * 1e3
            mode = "sender-thread" if not inline_send else "inline"
            print(
                f"\nsend_velocity [{mode}] during a pending command, {len(ctl.call_ns)} calls at 100 Hz: "
                f"p50 {p50:.1f} us, p99 {p99:.1f} us, max {mx:.1f} us; call-to-arrival p50 "
                f"{np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms; largest arrival gap "
                f"{gaps.max() * 1e3:.1f} ms; link's own timing {link.send_timing()}"
            )
            assert gaps.max() < 0.05
            if not inline_send:  # the sender thread runs on SCHED_FIFO where permitted, and says which
                policy = os.sched_getscheduler(link._sender.native_id)
                if "SCHED_FIFO priority" in link.sender_note:
                    assert policy == os.SCHED_FIFO
                    assert os.sched_getparam(link._sender.native_id).sched_priority == fm.SENDER_FIFO_PRIORITY
                else:
                    assert "normal priority" in link.sender_note and policy != os.SCHED_FIFO
                if os.geteuid() == 0:
                    assert policy == os.SCHED_FIFO
            # The failure this catches is a call queued behind the busy default executor: ~1-2 s
            # (DESIGN.md; the blockers sleep 2 s). Quiet, p99 is tens of microseconds, but a loaded CI
            # machine has put 4 ms in it (2026-12-17), so the bound is behavioural: p99 within one
            # control period (10 ms at 100 Hz), the worst call well under the stall. The microsecond
            # figures are bench_loop's (printed above too).
            assert p99 < 10_000.0
            assert mx < 250_000.0
            await asyncio.gather(*blockers)

    run(main())


def test_read_param():
    async def main():
        params = {"COM_OF_LOSS_T": (0.75, "float"), "COM_OBL_RC_ACT": (5, "int")}
        async with linked(telemetry=False, params=params) as (link, _st):
            assert await link.read_param("COM_OF_LOSS_T") == pytest.approx(0.75)
            assert await link.read_param("COM_OBL_RC_ACT") == 5.0  # INT32, sent bytewise like PX4
            t0 = time.monotonic()
            assert await link.read_param("NO_SUCH_PARAM") is None
            assert time.monotonic() - t0 < TIMEOUT + 0.5

    run(main())


def test_arm_takeoff_land_and_time_offset():
    async def main():
        async with linked() as (link, st):
            assert await link.arm() is True
            assert st.state.armed
            assert await wait_until(lambda: link.latest().armed, timeout=1.5)
            assert await link.takeoff(3.0) is True
            assert st.params["MIS_TAKEOFF_ALT"][0] == pytest.approx(3.0)
            assert await wait_until(lambda: link.latest().flight_mode == "takeoff", timeout=1.5)
            assert await link.land() is True
            assert await wait_until(lambda: link.latest().flight_mode == "land", timeout=1.5)
            assert await wait_until(lambda: link.time_offset()["system_time_boot_ms"] is not None, timeout=2.0)
            off = link.time_offset()
            assert off["attitude_boot_ms"] > 0
            # Our clock at the autopilot's boot: the stand-in's start time, plus a small delay.
            assert off["boot_offset_s"] == pytest.approx(st._t0, abs=0.05)
            assert off["boot_offset_s"] >= st._t0 - 0.002

    run(main())


def test_close_then_send_is_harmless():
    async def main():
        async with linked(telemetry=False) as (link, _st):
            pass
        link.send_velocity(1.0, 0.0, 0.0, 0.0)  # after close: dropped, counted, no exception
        assert link.dropped_count == 1

    run(main())
