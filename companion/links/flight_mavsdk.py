"""The flight controller through MAVSDK (mavsdk >= 4.1, the native ctypes binding).

How the pieces run (DESIGN.md, "mavsdk 4.1.0 as measured" and "Operational
decisions"):

- Telemetry: MAVSDK calls our callbacks on its own callback thread; each
  callback stamps the receive time with ``clock()`` right there, converts
  through :mod:`companion.links.frames` and stores into one
  :class:`VehicleSample` under a ``threading.Lock``, in the callback itself
  (a long-lived asyncio task per subscription only owns the subscription).
  The control thread reads a copy with :meth:`MavsdkFlightLink.latest`.
  Values used to go through the asyncio loop first; on a loaded machine that
  hop lagged by tens of ms, and a pilot's mode switch reached the control
  loop that much later (tests/test_sitl_faults.py).
- Setpoints: :meth:`MavsdkFlightLink.send_velocity` is called from the control
  thread at the loop rate. It does NOT use MAVSDK's offboard plugin, which
  resends the last setpoint at 20 Hz by itself, so a stalled loop would keep a
  non-zero setpoint flying. It sends one SET_POSITION_TARGET_LOCAL_NED per call
  through the MAVLink-direct plugin (``mavsdk.plugins.mavlink_direct``, the
  synchronous API, which may be called from any thread), and nothing is ever
  repeated: if the caller stops, the stream stops, and PX4's offboard-loss
  failsafe (COM_OF_LOSS_T) fires. By default the call only formats the message
  and hands it to a dedicated sender thread through a queue; the sender
  coalesces to the newest setpoint if it ever falls behind. The MAVSDK call
  writes to the transport synchronously in the calling thread: on loopback
  (SITL) it costs p50 0.1-0.27 ms, p99 0.25-0.55 ms on our 2-vCPU VM because
  the kernel wakes the receiver inside ``sendto``, and on a serial link a full
  TX buffer would block; the hand-off costs p50 40-65 us, p99 60-160 us there
  at 100 Hz (~2 us back to back: waking the sleeping sender thread and a CPU
  just back from sleep are most of it). ``inline_send=True`` sends from the caller's thread instead.
- Status to the ground station: :meth:`MavsdkFlightLink.send_status` (STATUSTEXT) and
  :meth:`MavsdkFlightLink.send_named_value` (NAMED_VALUE_FLOAT) queue to the same sender thread,
  which sends them after any waiting setpoint and never coalesces them. MAVSDK's identity is set to
  component 191 (MAV_COMP_ID_ONBOARD_COMPUTER; its companion-computer default is 195), so a ground
  station shows them as from the onboard computer (docs/sitl.md, "Status to the ground station").
- Commands that wait for an ACK (mode changes, arm, takeoff, land) use the
  callback forms of MAVSDK's API (``send_command_async``, ``arm_async``, ...):
  no thread waits, the callback resolves an asyncio future, and we wait for it
  with ``command_timeout_s``. Calls that only exist blocking (parameters) run on
  a small dedicated ThreadPoolExecutor. Neither touches the loop's default
  executor (where mavsdk.asyncio's own wrappers run; only ``connect()``'s one
  ``add_any_connection`` goes through it) nor the setpoint path.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import math
import os
import queue
import re
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from companion.links import frames
from companion.links.base import VehicleSample
from companion.states import FlightMode

log = logging.getLogger(__name__)

MAV_CMD_DO_SET_MODE = 176
MAV_FRAME_BODY_NED = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
"""The companion's own MAVLink component id (MAVSDK's COMPANION_COMPUTER default would be 195, the path planner)."""
STATUSTEXT_LEN = 50
NAMED_VALUE_NAME_LEN = 10
_RESET_COUNTER = re.compile(r'"reset_counter"\s*:\s*(\d+)')
"""ODOMETRY.reset_counter in MAVSDK mavlink_direct's ``fields_json``."""

# SET_POSITION_TARGET_LOCAL_NED.type_mask (POSITION_TARGET_TYPEMASK), bit set = field ignored:
#   0x0001 X, 0x0002 Y, 0x0004 Z ignored (no position)          -> set
#   0x0008 VX, 0x0010 VY, 0x0020 VZ                              -> clear: velocities used
#   0x0040 AX, 0x0080 AY, 0x0100 AZ ignored (no acceleration)    -> set
#   0x0200 FORCE_SET (afx..afz would be forces)                  -> clear
#   0x0400 YAW ignored (no absolute yaw)                         -> set
#   0x0800 YAW_RATE                                              -> clear: yaw rate used
# = 0x05C7 = 1479, the mask MAVSDK's set_velocity_body puts on the wire (DESIGN.md, traces).
VELOCITY_YAWRATE_TYPE_MASK = 0x0001 | 0x0002 | 0x0004 | 0x0040 | 0x0080 | 0x0100 | 0x0400
assert VELOCITY_YAWRATE_TYPE_MASK == 0x05C7

# The whole message as JSON for mavlink_direct (libmav parses it by field name). In
# MAV_FRAME_BODY_NED, vx is forward, vy right, vz down [m/s], yaw_rate about down [rad/s]
# (rad/s here, unlike MAVSDK's VelocityBodyYawspeed which takes deg/s).
_SETPOINT_JSON = (
    '{"time_boot_ms":%d,"target_system":%d,"target_component":%d,'
    '"coordinate_frame":8,"type_mask":1479,"x":0.0,"y":0.0,"z":0.0,'
    '"vx":%r,"vy":%r,"vz":%r,"afx":0.0,"afy":0.0,"afz":0.0,"yaw":0.0,"yaw_rate":%r}'
)

_STOP = object()


class _Message:
    """A non-setpoint message for the sender thread (never coalesced): name and JSON fields."""

    __slots__ = ("name", "fields")

    def __init__(self, name: str, fields: str) -> None:
        self.name = name
        self.fields = fields


SENDER_FIFO_PRIORITY = 9
"""SCHED_FIFO priority of the setpoint sender thread (the control thread asks for 10).

At normal priority the thread that the control thread wakes for each setpoint waits behind any other
process's work on a loaded machine. It only ever sleeps in its queue or sends one message.
0 leaves the thread at normal priority."""


def _try_fifo(priority: int) -> str:
    """Put the calling thread on SCHED_FIFO ``priority`` if permitted; what happened, in words."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "sender thread: normal priority"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return "sender thread: normal priority (SCHED_FIFO not permitted)"
    return f"sender thread SCHED_FIFO priority {priority}"


def _set_if_pending(fut: asyncio.Future, value: Any) -> None:
    if not fut.done():
        fut.set_result(value)


class MavsdkFlightLink:
    """:class:`companion.links.base.FlightLink` over MAVSDK.

    Parameters
    ----------
    url : str
        MAVSDK connection URL, e.g. ``"udpin://0.0.0.0:14540"`` (not
        ``"udpin://:14540"``, which mavsdk 4.1 refuses) or
        ``"serial:///dev/ttyAMA0:921600"``.
    command_timeout_s : float
        How long a command waits for its COMMAND_ACK (and a parameter read for
        its value) before it counts as failed [s].
    clock : callable
        Monotonic clock for receive times [s]; ``time.monotonic`` by default.
    inline_send : bool
        Send setpoints from the caller's thread instead of the sender thread.
    attitude_rate_hz : float
        Requested ATTITUDE rate [Hz].
    component_id : int
        Our own MAVLink component id: MAV_COMP_ID_ONBOARD_COMPUTER (191) by default, with MAVSDK's
        companion-computer identity otherwise (HEARTBEAT type 18, MAV_TYPE_ONBOARD_CONTROLLER, 1 Hz),
        so that a ground station shows our STATUSTEXT as from the onboard computer (docs/sitl.md).
    signing_key : bytes, optional
        MAVLink 2 signing key (32 bytes). MAVSDK cannot sign or verify, so the link then runs a
        :class:`~companion.links.signing.SigningProxy` on ``url`` and points MAVSDK at its loopback
        port: frames from the autopilot that do not verify never reach MAVSDK, and everything MAVSDK
        sends is signed.
    signing_link_id : int
        Our link id in the signatures (0..255).
    sender_priority : int or None
        SCHED_FIFO priority of the sender thread (default `SENDER_FIFO_PRIORITY`, just below the
        control thread's); None, or without CAP_SYS_NICE, normal priority (`sender_note` says which).
    """

    def __init__(
        self,
        url: str,
        *,
        command_timeout_s: float = 3.0,
        clock: Callable[[], float] = time.monotonic,
        inline_send: bool = False,
        attitude_rate_hz: float = 100.0,
        component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        signing_key: bytes | None = None,
        signing_link_id: int = 1,
        sender_priority: int | None = None,
    ) -> None:
        self.url = url
        self._sender_priority = SENDER_FIFO_PRIORITY if sender_priority is None else sender_priority
        self.sender_note = ""
        self._signing_key = signing_key
        self._signing_link_id = int(signing_link_id)
        self.signing: Any = None  # the SigningProxy, while connected with a key
        self.command_timeout_s = float(command_timeout_s)
        self._clock = clock
        self._inline_send = bool(inline_send)
        self._attitude_rate_hz = float(attitude_rate_hz)
        self.component_id = int(component_id)

        # MAVSDK's objects (untyped library)
        self._mavsdk: Any = None  # mavsdk.asyncio.Mavsdk
        self._connection: Any = None  # handle of the one connection we added
        self._system: Any = None  # mavsdk.asyncio.System
        self._telemetry: Any = None
        self._action_plugin: Any = None
        self._param: Any = None
        self._direct: Any = None  # mavsdk.plugins.mavlink_direct.MavlinkDirect (sync, thread-safe)
        self._MavlinkMessage: Any = None  # mavsdk's MavlinkMessage class, once connected
        self._target_system = 1
        self._target_component = MAV_COMP_ID_AUTOPILOT1

        self._lock = threading.Lock()
        self._s = VehicleSample()
        self._watchers: list[asyncio.Task] = []
        self._direct_subs: list[Any] = []
        self._slow = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mavsdk-slow")
        self._slow_inflight: set = set()

        self._sender: threading.Thread | None = None
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._send_ns: collections.deque = collections.deque(maxlen=20000)

        # Diagnostics, read by the runtime's status line and the log.
        self.last_error = ""
        self.callback_errors = 0  # exceptions caught in telemetry callbacks
        self.rate_results: dict[str, str] = {}
        self.command_results: collections.deque = collections.deque(maxlen=50)
        self.nonfinite_count = 0  # setpoint components replaced by 0
        self.sent_count = 0
        self.send_errors = 0
        self.coalesced_count = 0  # setpoints superseded in the outbox before they were sent
        self.dropped_count = 0  # send_velocity before connect()
        self.status_sent = 0  # STATUSTEXT and NAMED_VALUE_FLOAT sent by the sender thread
        self.status_dropped = 0  # send_status / send_named_value before connect()
        self.last_setpoint_t = -math.inf  # clock() of the newest send_velocity call
        self._time: dict[str, Any] = {
            "attitude_t_rx": math.nan,
            "attitude_boot_ms": None,
            "min_boot_offset_s": math.inf,
            "system_time_t_rx": math.nan,
            "system_time_boot_ms": None,
            "system_time_unix_us": None,
        }

    # ------------------------------------------------------------------------------------------
    # connection
    # ------------------------------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> bool:
        """Look for the autopilot once.

        The first call creates MAVSDK (component type companion computer) and adds
        the connection; later calls (the runtime retries for ever) only wait again.

        Parameters
        ----------
        timeout_s : float
            How long to wait for an autopilot [s].

        Returns
        -------
        bool
            True when an autopilot was found; False on timeout or a connection
            error (then ``last_error`` says why). Never raises for these.
        """
        if self._system is not None:
            return True
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        from companion.logging_setup import route_mavsdk

        route_mavsdk()  # MAVSDK's log lines through `logging` ("mavsdk" logger), not its coloured stdout
        if self._mavsdk is None:
            config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
            config.component_id = self.component_id  # keeps the onboard-controller heartbeat (type 18)
            self._mavsdk = Mavsdk(config)
        if self._connection is None:
            url = self.url
            if self._signing_key is not None:
                if self.signing is None:
                    from companion.links.signing import SigningProxy

                    try:
                        self.signing = SigningProxy(self.url, self._signing_key, self._signing_link_id).start()
                    except Exception as e:  # noqa: BLE001 - OSError (port in use), SerialException, ValueError (tcp)
                        self.last_error = f"cannot open {self.url} for MAVLink signing: {e}"
                        log.warning(self.last_error)
                        return False
                url = self.signing.mavsdk_url
            try:
                self._connection = await self._mavsdk.add_any_connection(url)
            except Exception as e:  # noqa: BLE001 - MavsdkConnectionError: bad URL, port in use
                self.last_error = f"cannot open {self.url}: {e}"
                log.warning(self.last_error)
                return False
        system = await self._mavsdk.first_autopilot(timeout_s=float(timeout_s))
        if system is None:
            self.last_error = f"no autopilot on {self.url} within {timeout_s:g} s"
            if self.signing is not None:
                st = self.signing.snapshot()
                dropped = st["dropped"] or "none"
                self.last_error += f" (signing on: {st['accepted']} frames verified, dropped {dropped})"
            return False
        self._attach(system)
        self.last_error = ""
        return True

    def _attach(self, system) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        raw = system._system  # the synchronous mavsdk.system.System behind the asyncio wrapper
        self._system = system
        self._target_system = int(raw.get_system_id())
        comps = raw.component_ids()
        self._target_component = MAV_COMP_ID_AUTOPILOT1 if (not comps or 1 in comps) else int(comps[0])
        self._telemetry = Telemetry(raw)
        self._action_plugin = Action(raw)
        self._param = Param(raw)
        self._direct = MavlinkDirect(raw)
        self._MavlinkMessage = MavlinkMessage
        if self._sender is None:  # setpoints (unless inline_send) and status messages
            self._sender = threading.Thread(target=self._sender_main, name="mavsdk-setpoint", daemon=True)
            self._sender.start()

    # ------------------------------------------------------------------------------------------
    # telemetry
    # ------------------------------------------------------------------------------------------

    async def start_telemetry(self, position_rate_hz: float) -> None:
        """Request stream rates and start the watchers that keep :meth:`latest` fresh.

        Rate requests that fail are not fatal (PX4 keeps its default rates); their
        results are kept in ``rate_results``.

        Parameters
        ----------
        position_rate_hz : float
            LOCAL_POSITION_NED rate to ask for (DESIGN.md: 50 Hz; PX4 sends ~30 otherwise).
        """
        if self._system is None:
            raise RuntimeError("start_telemetry() before connect() found the autopilot")
        if self._watchers:
            return
        tel = self._telemetry
        self._watchers = [
            asyncio.create_task(self._watch_position(), name="mavsdk-position"),
            asyncio.create_task(self._watch_attitude(), name="mavsdk-attitude"),
            asyncio.create_task(self._watch_rates(), name="mavsdk-rates"),
            asyncio.create_task(self._watch_armed(), name="mavsdk-armed"),
            asyncio.create_task(self._watch_flight_mode(), name="mavsdk-flight-mode"),
            asyncio.create_task(self._watch_landed(), name="mavsdk-landed"),
            asyncio.create_task(self._watch_battery(), name="mavsdk-battery"),
        ]
        self._subscribe_system_time()
        self._subscribe_odometry()
        for name, call, rate in (
            ("position_velocity_ned", tel.set_rate_position_velocity_ned_async, position_rate_hz),
            ("attitude_euler", tel.set_rate_attitude_euler_async, self._attitude_rate_hz),
        ):
            result = await self._await_callback(
                lambda cb, c=call, r=rate: c(float(r), lambda res, _ud: cb(res))  # type: ignore[misc]  # defaults bind the loop
            )
            self.rate_results[name] = "TIMEOUT" if result is None else getattr(result, "name", str(result))
            if self.rate_results[name] != "SUCCESS":
                log.warning("set_rate_%s(%g) -> %s (ignored)", name, rate, self.rate_results[name])

    async def _apply_in_callback(self, subscribe, unsubscribe, apply) -> None:
        """Keep one MAVSDK subscription until cancelled; each value is applied on MAVSDK's thread.

        ``apply(receive_time, value)`` runs in the callback itself, under nothing but
        ``self._lock`` (it takes it), so the control thread sees a value as soon as MAVSDK
        delivers it: no hop through the asyncio loop, which lagged by tens of ms on a loaded
        machine (a pilot's mode switch then reached the loop late).
        """
        clock = self._clock

        def on_value(value, _user_data) -> None:
            t = clock()
            try:
                apply(t, value)
            except Exception as e:  # noqa: BLE001 - never raise into MAVSDK's thread
                self.callback_errors += 1
                self.last_error = f"telemetry callback: {e!r}"

        handle = subscribe(on_value)
        try:
            await asyncio.Event().wait()
        finally:
            unsubscribe(handle)

    def _watch_position(self):
        tel = self._telemetry
        return self._apply_in_callback(
            tel.subscribe_position_velocity_ned, tel.unsubscribe_position_velocity_ned, self._on_position
        )

    def _on_position(self, t: float, pv) -> None:
        p, v = pv.position, pv.velocity
        pos = frames.ned_to_enu((p.north_m, p.east_m, p.down_m))
        vel = frames.ned_to_enu((v.north_m_s, v.east_m_s, v.down_m_s))
        with self._lock:
            self._s.position = pos
            self._s.velocity = vel
            self._s.t_position = t

    def _watch_attitude(self):
        tel = self._telemetry
        return self._apply_in_callback(tel.subscribe_attitude_euler, tel.unsubscribe_attitude_euler, self._on_attitude)

    def _on_attitude(self, t: float, e) -> None:
        yaw = frames.yaw_deg_ned_to_enu(e.yaw_deg)
        roll, pitch = frames.roll_pitch_frd_to_flu(math.radians(e.roll_deg), math.radians(e.pitch_deg))
        with self._lock:
            self._s.yaw, self._s.roll, self._s.pitch = yaw, roll, pitch
            self._s.t_attitude = t
        # MAVSDK fills timestamp_us from ATTITUDE.time_boot_ms: the autopilot's boot clock.
        boot_ms = int(e.timestamp_us) // 1000
        if boot_ms > 0:
            tm = self._time
            tm["attitude_t_rx"], tm["attitude_boot_ms"] = t, boot_ms
            tm["min_boot_offset_s"] = min(tm["min_boot_offset_s"], t - boot_ms / 1000.0)

    def _watch_rates(self):
        tel = self._telemetry
        return self._apply_in_callback(
            tel.subscribe_attitude_angular_velocity_body, tel.unsubscribe_attitude_angular_velocity_body, self._on_rates
        )

    def _on_rates(self, t: float, w) -> None:
        # Body z rate (FRD, down, clockwise positive) as the ENU yaw rate: exact when level,
        # the tilt terms of psi_dot are second order at the attitudes we fly.
        r = frames.yaw_rate_ned_to_enu(w.yaw_rad_s)
        with self._lock:
            self._s.yaw_rate = r

    def _watch_armed(self):
        tel = self._telemetry
        return self._apply_in_callback(tel.subscribe_armed, tel.unsubscribe_armed, self._on_armed)

    def _on_armed(self, t: float, armed) -> None:
        with self._lock:
            self._s.armed = bool(armed)
            self._s.t_status = t

    def _watch_flight_mode(self):
        tel = self._telemetry
        return self._apply_in_callback(tel.subscribe_flight_mode, tel.unsubscribe_flight_mode, self._on_flight_mode)

    def _on_flight_mode(self, t: float, mode) -> None:
        m = frames.mavsdk_flight_mode_to_mode(mode)
        with self._lock:
            if m != self._s.flight_mode:
                self._s.t_mode = t
            self._s.flight_mode = m
            self._s.t_status = t

    def _watch_landed(self):
        tel = self._telemetry
        return self._apply_in_callback(tel.subscribe_landed_state, tel.unsubscribe_landed_state, self._on_landed)

    def _on_landed(self, t: float, ls) -> None:
        s = frames.mavsdk_landed_state_to_landed(ls)
        with self._lock:
            self._s.landed_state = s
            self._s.t_status = t

    def _watch_battery(self):
        tel = self._telemetry
        return self._apply_in_callback(tel.subscribe_battery, tel.unsubscribe_battery, self._on_battery)

    def _on_battery(self, _t: float, b) -> None:
        v = float(b.voltage_v)
        rem = float(b.remaining_percent) / 100.0  # MAVSDK >= 2 reports 0..100
        with self._lock:
            self._s.battery_v = v if math.isfinite(v) else math.nan
            self._s.battery_remaining = rem if math.isfinite(rem) and rem >= 0.0 else math.nan

    def _subscribe_system_time(self) -> None:
        """SYSTEM_TIME (1 Hz from PX4) through mavlink_direct, for :meth:`time_offset`."""
        clock, tm = self._clock, self._time

        def on_msg(msg, _ud) -> None:
            t = clock()
            try:
                f = json.loads(msg.fields_json)
                tm["system_time_t_rx"] = t
                tm["system_time_boot_ms"] = int(f["time_boot_ms"])
                tm["system_time_unix_us"] = int(f["time_unix_usec"])
            except (ValueError, KeyError, TypeError):
                pass

        self._direct_subs.append(self._direct.subscribe_message("SYSTEM_TIME", on_msg))

    def _subscribe_odometry(self) -> None:
        """ODOMETRY (PX4 streams it at 30 Hz on the onboard link) through mavlink_direct, for its reset counter.

        MAVSDK 4.1's ``Telemetry.Odometry`` has no ``reset_counter``; the plausibility gates
        (``companion.runtime.gates``) need it to tell an estimator reset PX4 announces from a glitch.
        Only the counter is read (a regular expression on the JSON: no full parse on MAVSDK's thread).
        """
        clock = self._clock

        def on_msg(msg, _ud) -> None:
            t = clock()
            m = _RESET_COUNTER.search(msg.fields_json)
            if m is None:
                return
            with self._lock:
                self._s.reset_counter = int(m[1])
                self._s.t_reset_counter = t

        self._direct_subs.append(self._direct.subscribe_message("ODOMETRY", on_msg))

    def latest(self) -> VehicleSample:
        """A copy of the newest telemetry (ENU, FLU, SI, radians); never blocks for long.

        Returns
        -------
        VehicleSample
        """
        with self._lock:
            s = self._s
            return VehicleSample(
                position=s.position.copy(),
                velocity=s.velocity.copy(),
                t_position=s.t_position,
                yaw=s.yaw,
                yaw_rate=s.yaw_rate,
                roll=s.roll,
                pitch=s.pitch,
                t_attitude=s.t_attitude,
                armed=s.armed,
                flight_mode=s.flight_mode,
                landed_state=s.landed_state,
                t_status=s.t_status,
                t_mode=s.t_mode,
                battery_v=s.battery_v,
                battery_remaining=s.battery_remaining,
                reset_counter=s.reset_counter,
                t_reset_counter=s.t_reset_counter,
            )

    # ------------------------------------------------------------------------------------------
    # the hot path
    # ------------------------------------------------------------------------------------------

    def send_velocity(self, forward: float, left: float, up: float, yaw_rate: float) -> None:
        """Send one body velocity setpoint (FLU [m/s], yaw rate CCW [rad/s]); never resent.

        Goes out as SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED, type_mask
        0x05C7: vx = forward, vy = -left (right), vz = -up (down), yaw_rate =
        -yaw_rate (rad/s, clockwise positive). A NaN or inf component is sent as
        0 and counted in ``nonfinite_count``. Safe to call from any thread; costs
        tens of microseconds (the message is formatted here and queued to the
        sender thread).
        """
        t0 = time.perf_counter_ns()
        vx, vy, vz, r = frames.body_flu_to_frd_rad(forward, left, up, yaw_rate)
        isfinite = math.isfinite
        if not (isfinite(vx) and isfinite(vy) and isfinite(vz) and isfinite(r)):
            bad = [not isfinite(a) for a in (vx, vy, vz, r)]
            self.nonfinite_count += sum(bad)
            vx, vy, vz, r = (0.0 if b else a for a, b in zip((vx, vy, vz, r), bad, strict=True))
        direct = self._direct
        if direct is None:
            self.dropped_count += 1
            return
        boot_ms = int(time.monotonic() * 1000.0) & 0xFFFFFFFF
        msg = self._MavlinkMessage(
            "SET_POSITION_TARGET_LOCAL_NED",
            0,
            0,
            self._target_system,
            self._target_component,
            _SETPOINT_JSON
            % (boot_ms, self._target_system, self._target_component, vx + 0.0, vy + 0.0, vz + 0.0, r + 0.0),
        )
        self.last_setpoint_t = self._clock()
        if self._inline_send:
            self._send_now(direct, msg)
        else:
            self._outbox.put(msg)
        self._send_ns.append(time.perf_counter_ns() - t0)

    def _send_now(self, direct, msg) -> None:
        try:
            direct.send_message(msg)
            self.sent_count += 1
        except Exception as e:  # noqa: BLE001 - MavlinkDirectError (no system, connection error) or destroyed
            self.send_errors += 1
            self.last_error = f"setpoint not sent: {e}"

    def send_status(self, severity: int, text: str) -> None:
        """Queue one STATUSTEXT (MAV_SEVERITY ``severity``, ``text`` cut to 50 ASCII characters).

        From our own component (:attr:`component_id`), not addressed (STATUSTEXT has no target):
        PX4 forwards it to its ground-station link. Never blocks: the sender thread sends it,
        after any setpoint waiting (statuses are never coalesced away).
        """
        if self._direct is None:
            self.status_dropped += 1
            return
        raw = str(text).encode("ascii", "replace")[:STATUSTEXT_LEN].decode("ascii")
        fields = json.dumps({"severity": int(severity), "text": raw, "id": 0, "chunk_seq": 0})
        self._outbox.put(_Message("STATUSTEXT", fields))

    def send_named_value(self, name: str, value: float) -> None:
        """Queue one NAMED_VALUE_FLOAT (``name`` cut to 10 characters); never blocks."""
        if self._direct is None:
            self.status_dropped += 1
            return
        boot_ms = int(time.monotonic() * 1000.0) & 0xFFFFFFFF
        v = float(value)
        fields = json.dumps({"time_boot_ms": boot_ms, "name": str(name)[:NAMED_VALUE_NAME_LEN], "value": v})
        self._outbox.put(_Message("NAMED_VALUE_FLOAT", fields))

    def _sender_main(self) -> None:
        """Sender thread: each queued setpoint once (only the newest if several wait), then the statuses."""
        self.sender_note = _try_fifo(self._sender_priority)
        outbox = self._outbox
        while True:
            item = outbox.get()
            setpoint, others, stop = None, [], False
            while True:  # coalesce: only the newest pending setpoint is still meaningful
                if item is _STOP:
                    stop = True
                elif isinstance(item, _Message):
                    others.append(item)
                else:
                    if setpoint is not None:
                        self.coalesced_count += 1
                    setpoint = item
                try:
                    item = outbox.get_nowait()
                except queue.Empty:
                    break
            direct = self._direct
            if direct is not None:
                if setpoint is not None:
                    self._send_now(direct, setpoint)
                for m in others:
                    self._send_other(direct, m)
            if stop:
                return

    def _send_other(self, direct, m: _Message) -> None:
        try:
            # source system/component 0: MAVSDK's own identity; target 0: broadcast
            direct.send_message(self._MavlinkMessage(m.name, 0, 0, 0, 0, m.fields))
            self.status_sent += 1
        except Exception as e:  # noqa: BLE001 - as for setpoints: count it, never raise
            self.send_errors += 1
            self.last_error = f"{m.name} not sent: {e}"

    def send_timing(self) -> dict:
        """Call times of :meth:`send_velocity` so far (the last 20000 calls) [us].

        Returns
        -------
        dict
            ``n``, ``p50_us``, ``p99_us``, ``max_us``, plus the counters.
        """
        ns = np.array(self._send_ns, dtype=float)
        out: dict[str, Any] = {
            "n": int(ns.size),
            "mode": "inline" if self._inline_send else "sender-thread",
            "sent": self.sent_count,
            "send_errors": self.send_errors,
            "coalesced": self.coalesced_count,
            "nonfinite": self.nonfinite_count,
            "status_sent": self.status_sent,
        }
        if ns.size:
            out.update(
                p50_us=float(np.percentile(ns, 50)) / 1e3,
                p99_us=float(np.percentile(ns, 99)) / 1e3,
                max_us=float(ns.max()) / 1e3,
            )
        return out

    # ------------------------------------------------------------------------------------------
    # commands
    # ------------------------------------------------------------------------------------------

    async def _await_callback(self, start: Callable[[Callable[[Any], None]], None], timeout_s: float | None = None):
        """Start a MAVSDK callback-style call and await its one result (None on timeout)."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def done(value) -> None:
            try:
                loop.call_soon_threadsafe(_set_if_pending, fut, value)
            except RuntimeError:
                pass

        try:
            start(done)
        except Exception as e:  # noqa: BLE001 - whatever MAVSDK raises is reported in last_error
            self.last_error = str(e)
            return None
        try:
            return await asyncio.wait_for(fut, self.command_timeout_s if timeout_s is None else timeout_s)
        except TimeoutError:
            return None

    async def _command_long(self, name: str, command: int, params: tuple[float, ...]) -> bool:
        """COMMAND_LONG through mavlink_direct; True on COMMAND_ACK result 0 (ACCEPTED)."""
        if self._direct is None:
            return False
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        fields = {
            "target_system": self._target_system,
            "target_component": self._target_component,
            "command": int(command),
            "confirmation": 0,
            **{f"param{i + 1}": p[i] for i in range(7)},
        }
        msg = self._MavlinkMessage(
            "COMMAND_LONG", 0, 0, self._target_system, self._target_component, json.dumps(fields)
        )
        t0 = self._clock()
        res = await self._await_callback(
            lambda cb: self._direct.send_command_async(msg, lambda result, ack, _ud: cb((result, ack)))
        )
        ok, detail = False, f"TIMEOUT (no answer within {self.command_timeout_s:.1f} s)"
        if res is not None:
            result, ack = res
            detail = getattr(result, "name", str(result))
            if detail == "SUCCESS":  # a final COMMAND_ACK arrived: its result decides
                try:
                    mav_result = int(json.loads(ack.fields_json)["result"])
                except (ValueError, KeyError, TypeError):
                    mav_result = -1
                ok = mav_result == 0
                detail = f"MAV_RESULT {mav_result}"
        self.command_results.append((t0, name, ok, detail))
        if not ok:
            self.last_error = f"{name}: {detail}"
        return ok

    async def _action(self, name: str, start_name: str, *args) -> bool:
        if self._action_plugin is None:
            return False
        t0 = self._clock()
        call = getattr(self._action_plugin, start_name)
        res = await self._await_callback(lambda cb: call(*args, lambda result, _ud: cb(result)))
        detail = "TIMEOUT" if res is None else getattr(res, "name", str(res))
        ok = detail == "SUCCESS"
        self.command_results.append((t0, name, ok, detail))
        if not ok:
            self.last_error = f"{name}: {detail}"
        return ok

    async def start_offboard(self) -> bool:
        """Ask PX4 for offboard mode: MAV_CMD_DO_SET_MODE(1 = custom mode enabled, 6 = OFFBOARD).

        Sent ourselves through mavlink_direct, because MAVSDK's ``offboard.start()``
        refuses without a setpoint given to *its* plugin (which would then be
        resent for ever). PX4 accepts only while setpoints stream.

        Returns
        -------
        bool
            True on COMMAND_ACK result 0 within ``command_timeout_s``.
        """
        main, sub = frames.mode_to_px4(FlightMode.OFFBOARD)
        return await self._command_long("offboard", MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))

    async def hold_mode(self) -> bool:
        """Ask PX4 for Hold mode (AUTO.LOITER): MAV_CMD_DO_SET_MODE(1, 4, 3).

        Returns
        -------
        bool
            True on COMMAND_ACK result 0 within ``command_timeout_s``.
        """
        main, sub = frames.mode_to_px4(FlightMode.HOLD)
        return await self._command_long("hold", MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))

    async def arm(self) -> bool:
        """Arm (MAVSDK ``action.arm``); True when PX4 accepted."""
        return await self._action("arm", "arm_async")

    async def takeoff(self, altitude_m: float) -> bool:
        """Set MIS_TAKEOFF_ALT (``action.set_takeoff_altitude``) and take off (``action.takeoff``).

        Parameters
        ----------
        altitude_m : float
            Take-off altitude above the ground [m].
        """
        if not await self._action("set_takeoff_altitude", "set_takeoff_altitude_async", float(altitude_m)):
            return False
        return await self._action("takeoff", "takeoff_async")

    async def land(self) -> bool:
        """Land (MAVSDK ``action.land``); True when PX4 accepted."""
        return await self._action("land", "land_async")

    async def read_param(self, name: str) -> float | None:
        """A PX4 parameter as a float (INT32 parameters converted), None if it cannot be read.

        Runs the blocking MAVSDK parameter calls on the link's own executor, so a slow
        or silent autopilot cannot hold up anything else.

        Parameters
        ----------
        name : str
            Parameter name, e.g. ``"COM_OF_LOSS_T"``.
        """
        if self._param is None:
            return None
        param = self._param

        def read() -> float | None:
            from mavsdk.plugins.param import ParamError, ParamResult

            try:
                return float(param.get_param_float(name))
            except ParamError as e:
                if e.result not in (ParamResult.WRONG_TYPE, ParamResult.TYPE_MISMATCH):
                    return None
            except Exception:  # noqa: BLE001 - a parameter that cannot be read is unknown (None)
                return None
            try:
                return float(param.get_param_int(name))
            except Exception:  # noqa: BLE001 - as above
                return None

        loop = asyncio.get_running_loop()
        cfut = self._slow.submit(read)
        self._slow_inflight.add(cfut)
        cfut.add_done_callback(self._slow_inflight.discard)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(cfut, loop=loop), self.command_timeout_s)
        except TimeoutError:
            self.last_error = f"read_param({name}): timeout"
            return None

    def time_offset(self) -> dict:
        """What aligns our log with the autopilot's ULog.

        Returns
        -------
        dict
            ``attitude_t_rx`` [s, our clock] and ``attitude_boot_ms`` (the autopilot's
            ``time_boot_ms`` in the newest ATTITUDE, as MAVSDK passes it in
            ``attitude_euler.timestamp_us``); ``boot_offset_s`` = the smallest
            ``t_rx - time_boot_ms / 1000`` seen, i.e. our clock's reading at the
            autopilot's boot plus the smallest link delay (ULog timestamps are
            microseconds since the same boot); ``system_time_t_rx``,
            ``system_time_boot_ms``, ``system_time_unix_us`` from the newest
            SYSTEM_TIME (1 Hz; unix time only once PX4 has GPS or a set clock).
            MAVSDK 4.1 does not expose its TIMESYNC offset in Python.
        """
        tm = dict(self._time)
        off = tm.pop("min_boot_offset_s")
        tm["boot_offset_s"] = off if math.isfinite(off) else math.nan
        tm["source"] = "ATTITUDE.time_boot_ms (telemetry.attitude_euler.timestamp_us); SYSTEM_TIME (mavlink_direct)"
        return tm

    # ------------------------------------------------------------------------------------------

    async def close(self) -> None:
        """Stop the watchers and the sender, wait for running parameter reads, destroy MAVSDK.

        Stop the control thread's ``send_velocity`` calls first: with ``inline_send`` a
        call racing the destruction could reach a plugin being destroyed. Afterwards
        ``send_velocity`` only counts ``dropped_count``.
        """
        for task in self._watchers:
            task.cancel()
        if self._watchers:
            await asyncio.gather(*self._watchers, return_exceptions=True)
        self._watchers = []
        if self._sender is not None:
            self._outbox.put(_STOP)
            await asyncio.get_running_loop().run_in_executor(self._slow, self._sender.join, 2.0)
            self._sender = None
        inflight = [asyncio.wrap_future(f) for f in list(self._slow_inflight)]
        if inflight:  # a blocking MAVSDK call must not see its plugin destroyed under it
            await asyncio.wait(inflight, timeout=self.command_timeout_s + 2.0)
        self._slow.shutdown(wait=False, cancel_futures=True)
        direct, self._direct = self._direct, None
        if direct is not None:
            for h in self._direct_subs:
                direct.unsubscribe_message(h)
        self._direct_subs = []
        self._telemetry = self._action_plugin = self._param = None
        self._system = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        self._connection = None
        if self.signing is not None:
            self.signing.stop()
            self.signing = None


def flight_link_from_config(fc, **kw) -> MavsdkFlightLink:
    """The link of a ``[flight_controller]`` record, with its signing key read if signing is on.

    Raises
    ------
    companion.links.signing.KeyFileError
        ``signing = "on"`` and the key file is missing, unreadable, not owner-only or not a key.
    """
    key = None
    if fc.signing == "on":
        from companion.links.signing import read_key_file

        key = read_key_file(fc.signing_key_file)
    return MavsdkFlightLink(fc.url, command_timeout_s=fc.command_timeout_s, signing_key=key, **kw)
