"""In-process simulated links: ``FlightLink`` and ``ArmLink`` backed by the plant, in real time.

``SimWorld`` runs ``hil.plant.Plant`` in a background thread, advancing it by
the elapsed wall time in 10 ms steps, and puts a small PX4 stand-in and a
servo bus in front of it. ``SimWorld.flight`` (`SimFlightLink`) and
``SimWorld.arm`` (`SimArmLink`) implement the interfaces of
``companion.links.base`` in the controller's frames (ENU/FLU, SI), so the
onboard runtime runs unchanged on them; the CLI injects them with
``companion run --sim`` (``companion.runtime`` never imports ``hil``).

What the simulated autopilot does (PX4 1.14 behaviour, DESIGN.md):

- **Setpoints**: the vehicle follows the newest velocity setpoint it
  received while in offboard, and keeps applying it until
  ``COM_OF_LOSS_T`` (1.0 s) passes without a new one; then its offboard-loss
  failsafe fires: mode ``"position"`` applying zero velocity (PX4 with
  ``COM_OBL_RC_ACT = 0`` and centred sticks). Nobody resends setpoints.
- **Offboard entry** (`SimFlightLink.start_offboard`, or the pilot's
  `SimFlightLink.pilot_set_mode`) is accepted only while setpoints stream
  (one received in the last ``OFFBOARD_STREAM_MAX_AGE_S``).
- **Other modes**: ``hold``, ``position`` and everything else apply zero
  velocity (PX4 holds position; with the plant's small disturbances zero
  velocity stands in for it). ``takeoff`` climbs to the requested altitude at
  up to ``TAKEOFF_SPEED``, then switches to ``hold`` and the landed state to
  ``in_air``; ``land`` descends at ``LAND_SPEED``, ``on_ground`` at the
  ground, disarms ``COM_DISARM_LAND`` later. Armed on the ground without a
  take-off, it disarms after ``COM_DISARM_PRFLT``. The plant has no ground
  contact: on the ground the autopilot holds the vehicle at its ground point
  with a stiff position law (what the ground does).
- **Status delay**: armed, flight mode and landed state ride on the 1 Hz
  heartbeat: a change becomes visible in ``latest()`` at the next whole-second
  heartbeat tick after it happened (``SimWorld.heartbeats`` lists what each
  tick showed, with its time). Command ACKs come back at once.
- **Telemetry**: the plant's sensor model (position/velocity 50 Hz with 20 ms
  latency, attitude 100 Hz with 10 ms, noise), converted here from the
  plant's ``q``/``mu`` into ``VehicleSample`` fields: ENU position, ENU
  velocity (``R_z(psi) [u_l, u_m]``, ``u_n``), yaw, yaw rate; roll and pitch
  are 0 (the plant has no tilt). Each part is stamped with
  ``time.monotonic()`` when it is published.

The servo bus (`SimArmLink`): ``read()`` returns the plant's joints as its
sensors deliver them (quantised to servo ticks and 0.229 rpm), ``write_velocity``
sets the Goal Velocity the plant's servos track. The Bus Watchdog is modelled:
with no write for ``arm.bus_watchdog_ms`` the servos stop (goal 0) until the
next write. Torque off makes the goal 0 (the plant cannot go limp).

Records for tests: every setpoint the flight link received
(`SimFlightLink.sent`), every goal the arm link received
(`SimArmLink.goals`), what the autopilot applied at every plant step
(`SimWorld.applied`), each heartbeat (`SimWorld.heartbeats`), and the fault
hooks: `SimFlightLink.stop_telemetry`, `SimFlightLink.inject_nan`,
`SimFlightLink.inject_position_offset`, `SimFlightLink.inject_yaw_offset`,
`SimFlightLink.announce_reset` (an estimator reset with its counter), `SimArmLink.fail_reads`,
`SimArmLink.health_alarm`, `SimArmLink.inject_joint_offset`; each records when
the link first *reports* the fault (``reported_at``).
"""

from __future__ import annotations

import asyncio
import collections
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from companion.config import Config
from companion.links.base import ArmLinkError, ArmSample, ServoHealthSample, VehicleSample
from companion.links.config import ArmConfig
from companion.links.frames import wrap_angle
from hil.plant import Plant, PlantConfig, PlantProtocol

STEP_S = 0.01
"""Plant step of the real-time thread [s]."""
COM_OF_LOSS_T = 1.0
"""PX4's offboard-loss timeout [s]."""
COM_DISARM_PRFLT = 10.0
"""PX4 disarms when armed on the ground this long without taking off [s]."""
COM_DISARM_LAND = 2.0
"""PX4 disarms this long after landing [s]."""
HEARTBEAT_PERIOD_S = 1.0
"""Status (armed, mode, landed state) becomes visible at these ticks [s]."""
OFFBOARD_STREAM_MAX_AGE_S = 0.5
"""Offboard is accepted only if a setpoint arrived within this [s] (PX4 wants > 2 Hz)."""
TAKEOFF_SPEED = 1.5
"""Climb rate limit of the take-off [m/s] (PX4's MPC_TKO_SPEED)."""
LAND_SPEED = 0.7
"""Descent rate of the landing [m/s] (PX4's MPC_LAND_SPEED)."""
GROUND_GAIN = 4.0
"""Gain of the ground's position hold [1/s]."""
RECORD_LEN = 200_000
"""Length of each record deque (~30 min at 100 Hz)."""


@dataclass
class Heartbeat:
    """What one heartbeat tick showed: monotonic time and the status at that instant."""

    t: float
    armed: bool
    mode: str
    landed_state: str


@dataclass
class _Autopilot:
    """The simulated PX4's true state (changes at once; published at heartbeat ticks)."""

    armed: bool = False
    mode: str = "hold"
    landed_state: str = "on_ground"
    takeoff_alt: float = 2.0
    ground_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t_armed: float = -math.inf
    t_touchdown: float | None = None
    failsafe_at: list[float] = field(default_factory=list)


class SimWorld:
    """The plant in real time with a simulated autopilot and servo bus.

    Parameters
    ----------
    cfg : Config, optional
        Used for the arm's ids, Bus Watchdog and the joint range (default: the
        config defaults).
    plant_config : PlantConfig, optional
        Default ``PlantConfig()`` (PX4-fitted loops, default wind, sensor noise).
    plant : PlantProtocol, optional
        Another plant of ``hil.plant``'s protocol instead of the model ``Plant(plant_config)`` (e.g.
        ``hil.plant.make_plant("rigid")``); it is reset here.
    start_in_air : bool
        Start armed, in the air at ``altitude``, in ``hold`` (for pilot-policy
        tests); default: disarmed on the ground at the origin.
    altitude : float
        Start altitude when ``start_in_air`` [m].
    joints0 : tuple of float, shape (3,)
        Initial joint angles [rad].
    start : bool
        Start the real-time thread now (else call `start`).

    Attributes
    ----------
    plant : PlantProtocol
    flight : SimFlightLink
    arm : SimArmLink
    applied : deque of tuple
        ``(t_monotonic, mode, forward, left, up, yaw_rate)`` the autopilot
        applied in each plant step.
    heartbeats : list of Heartbeat
    """

    def __init__(
        self,
        cfg: Config | None = None,
        plant_config: PlantConfig | None = None,
        *,
        start_in_air: bool = False,
        altitude: float = 2.0,
        joints0=(0.0, 0.0, 0.0),
        start: bool = True,
        plant: PlantProtocol | None = None,
    ) -> None:
        self.plant: PlantProtocol = plant if plant is not None else Plant(plant_config or PlantConfig())
        q0 = np.zeros(7)
        q0[4:7] = joints0
        if start_in_air:
            q0[2] = altitude
        self.plant.reset(q0, np.zeros(7))
        self.plant.step(np.zeros(7), 0.0, STEP_S)  # compile / warm the kernels before real time starts
        self.plant.reset(q0, np.zeros(7))
        self.ap = _Autopilot()
        if start_in_air:
            self.ap.armed, self.ap.mode, self.ap.landed_state = True, "hold", "in_air"
        self._lock = threading.Lock()
        self.applied: collections.deque[tuple] = collections.deque(maxlen=RECORD_LEN)
        self.heartbeats: list[Heartbeat] = []
        self.flight = SimFlightLink(self)
        self.arm = SimArmLink(self, cfg.arm if cfg is not None else ArmConfig())
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t_start = math.nan
        """``time.monotonic()`` of plant time 0."""
        self.error: BaseException | None = None
        if start:
            self.start()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the real-time thread (plant time 0 = now)."""
        self.t_start = time.monotonic()
        self._next_heartbeat = self.t_start
        self._publish(self.t_start)
        self._thread = threading.Thread(target=self._run, name="sim-world", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the real-time thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def now(self) -> float:
        """Simulated time on the monotonic clock (plant time + start) [s]."""
        return self.t_start + self.plant.t

    # ------------------------------------------------------------------ the real-time thread

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                target = time.monotonic() - self.t_start
                n = 0
                while self.plant.t + STEP_S <= target + 1e-9 and n < 50:
                    self._step()
                    n += 1
                if n == 50:  # far behind (machine stalled): drop the lost time instead of racing
                    self.t_start = time.monotonic() - self.plant.t
                wake = self.t_start + self.plant.t + STEP_S
                self._stop.wait(max(0.0, wake - time.monotonic()))
        except BaseException as exc:  # noqa: BLE001 - tests read .error
            self.error = exc

    def _step(self) -> None:
        t = self.now()
        q, _ = self.plant.true_state()
        with self._lock:
            vehicle = self._autopilot_command(t, q)
            self.applied.append((t, self.ap.mode, *vehicle))
        cmd = np.empty(7)
        cmd[0:4] = vehicle
        cmd[4:7] = self.arm._applied_goal(t)
        self.plant.step(cmd, self.plant.t, STEP_S)
        self._publish(self.now())

    def _autopilot_command(self, t: float, q: np.ndarray) -> tuple[float, float, float, float]:
        """PX4's mode logic for one step: the body velocity (FLU, yaw rate) the vehicle flies."""
        ap = self.ap
        sp_t, *sp = self.flight._setpoint
        if ap.mode == "offboard" and t - sp_t > COM_OF_LOSS_T:
            ap.mode = "position"  # offboard-loss failsafe (COM_OBL_RC_ACT = 0)
            ap.failsafe_at.append(t)
        z = q[2]
        if ap.landed_state == "on_ground":
            if ap.armed and ap.mode != "takeoff" and ap.t_touchdown is None and t - ap.t_armed > COM_DISARM_PRFLT:
                ap.armed = False
            if ap.t_touchdown is not None and ap.armed and t - ap.t_touchdown > COM_DISARM_LAND:
                ap.armed = False
            if ap.mode != "takeoff":
                return _world_to_body(GROUND_GAIN * (ap.ground_point - q[0:3]), q[3])
        if ap.mode == "offboard":
            return tuple(sp)
        if ap.mode == "takeoff":
            ap.landed_state = "taking_off"
            if z >= ap.takeoff_alt - 0.1:
                ap.mode, ap.landed_state = "hold", "in_air"
                return (0.0, 0.0, 0.0, 0.0)
            return (0.0, 0.0, float(np.clip(1.5 * (ap.takeoff_alt - z), 0.2, TAKEOFF_SPEED)), 0.0)
        if ap.mode == "land":
            if ap.landed_state != "on_ground" and z <= ap.ground_point[2] + 0.05:
                ap.landed_state = "on_ground"
                ap.t_touchdown = t
                ap.ground_point = np.array([q[0], q[1], ap.ground_point[2]])
                return (0.0, 0.0, 0.0, 0.0)
            return (0.0, 0.0, -LAND_SPEED, 0.0)
        return (0.0, 0.0, 0.0, 0.0)

    def _publish(self, t_sim: float) -> None:
        """Telemetry from the plant's sensors at the current plant time; heartbeat at its ticks."""
        m = self.plant.measure()
        now = time.monotonic()
        f = self.flight
        if t_sim >= self._next_heartbeat - 1e-9:
            with self._lock:
                beat = Heartbeat(now, self.ap.armed, self.ap.mode, self.ap.landed_state)
            self.heartbeats.append(beat)
            self._next_heartbeat += HEARTBEAT_PERIOD_S
            f._status = beat
        self.arm._publish(m, now)
        if not f.telemetry_on:
            return
        s = f._sample
        new_pos = m.t_position != f._last_t_position
        new_att = m.t_attitude != f._last_t_attitude
        f._last_t_position, f._last_t_attitude = m.t_position, m.t_attitude
        psi = float(m.q[3])
        c, sn = math.cos(psi), math.sin(psi)
        psi = wrap_angle(psi + f.yaw_offset) if f.yaw_offset else psi
        position = m.q[0:3] + f.position_offset if new_pos else s.position
        velocity = (
            np.array([c * m.mu[0] - sn * m.mu[1], sn * m.mu[0] + c * m.mu[1], m.mu[2]]) if new_pos else s.velocity
        )
        hb = f._status
        sample = VehicleSample(
            position=position,
            velocity=velocity,
            t_position=now if new_pos else s.t_position,
            yaw=psi if new_att else s.yaw,
            yaw_rate=float(m.mu[3]) if new_att else s.yaw_rate,
            roll=0.0,
            pitch=0.0,
            t_attitude=now if new_att else s.t_attitude,
            armed=hb.armed if hb else False,
            flight_mode=hb.mode if hb else "unknown",
            landed_state=hb.landed_state if hb else "unknown",
            t_status=hb.t if hb else -math.inf,
            t_mode=(s.t_mode if hb is None or hb.mode == s.flight_mode else hb.t),
            battery_v=15.2,
            battery_remaining=0.8,
            reset_counter=f.reset_counter,
            t_reset_counter=now if f.reset_counter is not None else -math.inf,
        )
        if f.nan_fields and (new_pos or new_att):
            for name in f.nan_fields:
                v = getattr(sample, name)
                setattr(sample, name, np.full(3, f.nan_value) if isinstance(v, np.ndarray) else f.nan_value)
            if f.nan_reported_at is None:
                f.nan_reported_at = now
        if new_pos and f.offset_reported_at is None and np.any(f.position_offset):
            f.offset_reported_at = now
        if new_att and f.yaw_reported_at is None and f.yaw_offset:
            f.yaw_reported_at = now
        if f.stamp_offset_s and (new_pos or new_att):
            sample.t_position += f.stamp_offset_s if new_pos else 0.0
            sample.t_attitude += f.stamp_offset_s if new_att else 0.0
            if f.stamp_reported_at is None:
                f.stamp_reported_at = now
        f._sample = sample
        if f.offset_reported_at is not None and f.offset_visible_at is None:
            # readers see the sample from here on: a control cycle that started between ``now`` and the store
            # above (this thread can lose the GIL in between) still read the sample before it
            f.offset_visible_at = time.monotonic()


def _world_to_body(w: np.ndarray, psi: float) -> tuple[float, float, float, float]:
    """ENU velocity -> (forward, left, up, yaw rate 0) of a vehicle with yaw ``psi``."""
    c, s = math.cos(psi), math.sin(psi)
    return (float(c * w[0] + s * w[1]), float(-s * w[0] + c * w[1]), float(w[2]), 0.0)


def _copy_sample(s: VehicleSample) -> VehicleSample:
    """A copy of ``s`` with its own arrays (its fields copied as they are: ``dataclasses.replace`` re-runs
    ``__init__``, several times slower per read)."""
    out = object.__new__(VehicleSample)
    d = out.__dict__
    d.update(s.__dict__)
    d["position"] = s.position.copy()
    d["velocity"] = s.velocity.copy()
    return out


class SimFlightLink:
    """``FlightLink`` onto the `SimWorld`'s autopilot (see the module docstring).

    Attributes
    ----------
    sent : deque of tuple
        ``(t_monotonic, forward, left, up, yaw_rate)`` of every ``send_velocity``.
    reachable : bool
        False makes ``connect`` fail (the "flight controller not found" path).
    telemetry_on : bool
        False: no telemetry is published (`stop_telemetry`).
    nan_fields : tuple of str
        ``VehicleSample`` fields published as NaN (`inject_nan`).
    position_offset : ndarray, shape (3,)
        Added to the published position (`inject_position_offset`).
    refusing_offboard : int
        Offboard requests left that the autopilot refuses (`refuse_offboard`; -1: all).
    offboard_refusals : list of float
        Monotonic times of the refused offboard requests.
    stopped_at, nan_reported_at, offset_reported_at : float or None
        Monotonic time of the last sample before `stop_telemetry`, of the first
        sample with NaN, of the first sample with the offset (when it was made).
    offset_visible_at : float or None
        Monotonic time from which a reader gets the first sample with the offset (after
        its store; `offset_reported_at` is when it was made, a little earlier).
    status_texts : deque of tuple
        ``(t_monotonic, severity, text)`` of every ``send_status``: what the ground station would
        read (the in-process stand-in has no ground-station link to forward it to).
    named_values : deque of tuple
        ``(t_monotonic, name, value)`` of every ``send_named_value``.
    """

    def __init__(self, world: SimWorld) -> None:
        self._w = world
        self.sent: collections.deque[tuple] = collections.deque(maxlen=RECORD_LEN)
        self.reachable = True
        self.telemetry_on = True
        self.telemetry_rate_hz = 50.0
        self.nan_fields: tuple[str, ...] = ()
        self.nan_value = math.nan
        self.stamp_offset_s = 0.0
        self.stamp_reported_at: float | None = None
        """Monotonic time of the first sample stamped ``stamp_offset_s`` late (`inject_stamp_offset`)."""
        self.position_offset = np.zeros(3)
        self.refusing_offboard = 0
        self.offboard_refusals: list[float] = []
        self.stopped_at: float | None = None
        self.nan_reported_at: float | None = None
        self.offset_reported_at: float | None = None
        self.offset_visible_at: float | None = None
        self.yaw_offset = 0.0
        self.yaw_reported_at: float | None = None
        """Monotonic time of the first sample with the yaw offset."""
        self.reset_counter: int | None = None
        """Published as ``VehicleSample.reset_counter`` (None: a source without counters, the default)."""
        self.commands: list[tuple[float, str, bool]] = []
        """``(t_monotonic, command, accepted)`` of every command (arm, takeoff, modes)."""
        self.status_texts: collections.deque[tuple] = collections.deque(maxlen=RECORD_LEN)
        self.named_values: collections.deque[tuple] = collections.deque(maxlen=RECORD_LEN)
        self._setpoint: tuple = (-math.inf, 0.0, 0.0, 0.0, 0.0)
        self._sample = VehicleSample()
        self._status: Heartbeat | None = None
        self._last_t_position = math.nan
        self._last_t_attitude = math.nan

    # ------------------------------------------------------------------ FlightLink (control thread)

    def latest(self) -> VehicleSample:
        return _copy_sample(self._sample)

    def send_velocity(self, forward: float, left: float, up: float, yaw_rate: float) -> None:
        t = time.monotonic()
        sp = (t, float(forward), float(left), float(up), float(yaw_rate))
        self._setpoint = sp  # one reference assignment: atomic for the sim thread
        self.sent.append(sp)

    def send_status(self, severity: int, text: str) -> None:
        self.status_texts.append((time.monotonic(), int(severity), str(text)[:50]))

    def send_named_value(self, name: str, value: float) -> None:
        self.named_values.append((time.monotonic(), str(name)[:10], float(value)))

    # ------------------------------------------------------------------ FlightLink (asyncio side)

    async def connect(self, timeout_s: float) -> bool:
        if not self.reachable:
            await asyncio.sleep(timeout_s)
            return False
        await asyncio.sleep(0.01)
        return True

    async def start_telemetry(self, position_rate_hz: float) -> None:
        self.telemetry_rate_hz = position_rate_hz  # the plant's sensors run at 50 Hz whatever is asked
        await asyncio.sleep(0)

    async def start_offboard(self) -> bool:
        return await self._command("start_offboard", lambda t: self._enter_mode("offboard", t))

    async def arm(self) -> bool:
        def do(t: float) -> bool:
            ap = self._w.ap
            if ap.landed_state != "on_ground":
                return ap.armed
            ap.armed, ap.t_armed, ap.t_touchdown = True, t, None
            return True

        return await self._command("arm", do)

    async def takeoff(self, altitude_m: float) -> bool:
        def do(t: float) -> bool:
            ap = self._w.ap
            if not ap.armed or ap.landed_state != "on_ground":
                return False
            ap.mode, ap.takeoff_alt, ap.landed_state = "takeoff", float(altitude_m), "taking_off"
            return True

        return await self._command("takeoff", do)

    async def land(self) -> bool:
        def do(t: float) -> bool:
            ap = self._w.ap
            if not ap.armed or ap.landed_state == "on_ground":
                return False
            ap.mode, ap.landed_state = "land", "landing"
            return True

        return await self._command("land", do)

    async def hold_mode(self) -> bool:
        return await self._command("hold_mode", lambda t: self._enter_mode("hold", t))

    async def read_param(self, name: str) -> float | None:
        await asyncio.sleep(0)
        return {"COM_OF_LOSS_T": COM_OF_LOSS_T, "COM_OBL_RC_ACT": 0.0, "COM_DISARM_PRFLT": COM_DISARM_PRFLT}.get(name)

    def time_offset(self) -> dict:
        return {"source": "hil.links simulated autopilot", "autopilot_boot_monotonic_s": self._w.t_start}

    async def close(self) -> None:
        await asyncio.sleep(0)

    # ------------------------------------------------------------------ pilot and fault hooks (any thread)

    def pilot_set_mode(self, mode: str) -> bool:
        """The pilot switches the flight mode (visible in ``latest()`` at the next heartbeat)."""
        t = time.monotonic()
        with self._w._lock:
            ok = self._enter_mode(mode, t)
        self.commands.append((t, f"pilot {mode}", ok))
        return ok

    def stop_telemetry(self) -> None:
        """No more telemetry (position, attitude, status); ``latest()`` keeps the last sample."""
        self.stopped_at = self._sample.t_position
        self.telemetry_on = False

    def resume_telemetry(self) -> None:
        self.telemetry_on = True

    def inject_nan(self, *fields: str, value: float = math.nan) -> None:
        """Publish these ``VehicleSample`` fields as NaN (or ``value``, e.g. inf) from the next sample on (default:
        position)."""
        self.nan_fields = fields or ("position",)
        self.nan_value = float(value)

    def inject_stamp_offset(self, seconds: float) -> None:
        """Stamp the new samples ``seconds`` later than their reception (a clock step: samples from the future)."""
        self.stamp_offset_s = float(seconds)

    def inject_position_offset(self, offset) -> None:
        """Add ``offset`` [m] to the published position (a GPS glitch; e.g. to leave the geofence)."""
        self.position_offset = np.asarray(offset, dtype=float)

    def refuse_offboard(self, count: int = -1) -> None:
        """The autopilot refuses the next ``count`` offboard requests (`start_offboard`; -1: all)."""
        self.refusing_offboard = count

    def inject_yaw_offset(self, offset_rad: float) -> None:
        """Add ``offset_rad`` to the published yaw (a heading glitch; wrapped to [-pi, pi))."""
        self.yaw_offset = float(offset_rad)

    def enable_reset_counter(self) -> None:
        """Publish an estimator reset counter from now on (as ODOMETRY carries it), starting at 0."""
        if self.reset_counter is None:
            self.reset_counter = 0

    def announce_reset(self, position_offset=None, yaw_offset: float | None = None) -> None:
        """An estimator reset the autopilot announces: the offsets and the counter's increment at once."""
        self.enable_reset_counter()
        if position_offset is not None:
            self.position_offset = self.position_offset + np.asarray(position_offset, dtype=float)
        if yaw_offset is not None:
            self.yaw_offset += float(yaw_offset)
        self.reset_counter = ((self.reset_counter or 0) + 1) % 256

    def clear_faults(self) -> None:
        self.refusing_offboard = 0
        self.nan_fields = ()
        self.stamp_offset_s = 0.0
        self.position_offset = np.zeros(3)
        self.yaw_offset = 0.0
        self.telemetry_on = True

    # ------------------------------------------------------------------ internals

    def _enter_mode(self, mode: str, t: float) -> bool:
        ap = self._w.ap
        if mode == "offboard" and self.refusing_offboard:
            self.offboard_refusals.append(t)
            if self.refusing_offboard > 0:
                self.refusing_offboard -= 1
            return False
        if mode == "offboard" and t - self._setpoint[0] > OFFBOARD_STREAM_MAX_AGE_S:
            return False
        ap.mode = mode
        if mode == "land" and ap.landed_state != "on_ground":
            ap.landed_state = "landing"
        return True

    async def _command(self, name: str, fn) -> bool:
        await asyncio.sleep(0.005)  # ACK round trip
        t = time.monotonic()
        with self._w._lock:
            ok = bool(fn(t))
        self.commands.append((t, name, ok))
        return ok


def _nth(value, k: int):
    """``value`` itself, or its ``k``-th entry (cyclic) if it is a tuple."""
    return value[k % len(value)] if isinstance(value, tuple) else value


class SimArmLink:
    """``ArmLink`` onto the plant's servos (see the module docstring).

    Attributes
    ----------
    goals : deque of tuple
        ``(t_monotonic, dq1, dq2, dq3)`` of every ``write_velocity``.
    torque : bool
    port_missing : bool
        True makes ``open`` raise ``ArmLinkError`` (as a missing adapter).
    failing_reads : int
        Reads left that fail (`fail_reads`; -1 = until cleared).
    health : dict
        Overrides of the next health samples (`health_alarm`).
    health_reads : int
        Health samples reported since `health_alarm`.
    joint_offset : ndarray, shape (3,)
        Added to the reported joint angles (`inject_joint_offset`).
    read_failed_at, health_reported_at, offset_reported_at : float or None
        Monotonic time the fault was first reported.
    """

    def __init__(self, world: SimWorld, arm_cfg: ArmConfig) -> None:
        self._w = world
        self.cfg = arm_cfg
        self.goals: collections.deque[tuple] = collections.deque(maxlen=RECORD_LEN)
        self.torque = True
        self.port_missing = False
        self.opened = False
        self.failing_reads = 0
        self.health: dict = {}
        self.health_reads = 0
        self.joint_offset = np.zeros(3)
        self.read_failed_at: float | None = None
        self.failed_reads: list[float] = []
        """Monotonic times of the failed reads."""
        self.health_reported_at: float | None = None
        self.offset_reported_at: float | None = None
        self.torque_off_at: float | None = None
        self._goal: tuple = (-math.inf, np.zeros(3))
        self._joints: tuple = (np.zeros(3), np.zeros(3))

    @property
    def joint_offset(self) -> np.ndarray:
        """Added to the reported joint angles [rad], shape (3,) (`inject_joint_offset`)."""
        return self._joint_offset

    @joint_offset.setter
    def joint_offset(self, offset) -> None:
        self._joint_offset = np.asarray(offset, dtype=float)
        self._offset_nonzero = bool(np.any(self._joint_offset))  # judged once here, not on every read

    # ------------------------------------------------------------------ ArmLink

    def open(self) -> None:
        if self.port_missing:
            raise ArmLinkError(f"{self.cfg.port or '<sim>'}: no such device (simulated)")
        self.opened = True

    def configure(self, on_ground: bool) -> list[str]:
        self.torque = True
        return []

    def read(self) -> ArmSample:
        now = time.monotonic()
        q, dq = self._joints
        if self.failing_reads:
            if self.failing_reads > 0:
                self.failing_reads -= 1
            if self.read_failed_at is None:
                self.read_failed_at = now
            self.failed_reads.append(now)
            return ArmSample(
                np.full(3, np.nan),
                np.full(3, np.nan),
                now,
                ok=False,
                error=f"servo {self.cfg.ids[1]}: no status packet (simulated)",
            )
        if self.offset_reported_at is None and self._offset_nonzero:
            self.offset_reported_at = now
        hw = self.health.get("hardware_error", 0)
        if hw and self.health_reported_at is None:
            self.health_reported_at = now
        # a servo with Hardware Error Status bits sets the alert bit in every status packet: reads report them
        return ArmSample(q + self._joint_offset, dq.copy(), now, hardware_error=(0, hw, 0) if hw else (0, 0, 0))

    def write_velocity(self, dq: np.ndarray) -> bool:
        now = time.monotonic()
        dq = np.array(dq, dtype=float)
        if dq.shape != (3,) or not np.all(np.isfinite(dq)):
            return False
        self._goal = (now, dq)
        self.goals.append((now, float(dq[0]), float(dq[1]), float(dq[2])))
        return True

    def read_health(self) -> ServoHealthSample | None:
        now = time.monotonic()
        temp = [36.0, 37.0, 35.5]
        volt = [12.1, 12.1, 12.0]
        hw = [0, 0, 0]
        if self.health:
            k = self.health_reads
            temp[1] = _nth(self.health.get("temperature_c", temp[1]), k)
            volt[1] = _nth(self.health.get("voltage_v", volt[1]), k)
            hw[1] = self.health.get("hardware_error", hw[1])
            self.health_reads += 1
            if self.health_reported_at is None:
                self.health_reported_at = now
        current_a = (0.13, 0.32, 0.22)  # Present Current [A]: placeholders of an arm holding its pose
        return ServoHealthSample(now, tuple(self.cfg.ids), tuple(temp), tuple(volt), current_a, tuple(hw))

    def torque_off(self) -> None:
        self.torque = False
        self.torque_off_at = time.monotonic()

    def close(self) -> None:
        self.opened = False

    # ------------------------------------------------------------------ fault hooks

    def fail_reads(self, count: int = -1) -> None:
        """The next ``count`` reads fail (-1: until `clear_faults`)."""
        self.failing_reads = count

    def health_alarm(
        self,
        temperature_c: float | tuple[float, ...] | None = 85.0,
        voltage_v: float | tuple[float, ...] | None = None,
        hardware_error: int | None = None,
    ) -> None:
        """The next health samples report servo 2 with these values.

        A tuple of temperatures or voltages is cycled through, one value per health read (a value
        wandering around a limit). Hardware Error Status bits are also reported by every read
        (``ArmSample.hardware_error``), as a servo's alert bit is.
        """
        h = {"temperature_c": temperature_c, "voltage_v": voltage_v, "hardware_error": hardware_error}
        self.health = {k: v for k, v in h.items() if v is not None}
        self.health_reads = 0

    def inject_joint_offset(self, offset) -> None:
        """Add ``offset`` [rad] (shape (3,)) to the reported joint angles (a slipped horn)."""
        self.joint_offset = np.asarray(offset, dtype=float)

    def clear_faults(self) -> None:
        self.failing_reads = 0
        self.health = {}
        self.joint_offset = np.zeros(3)

    # ------------------------------------------------------------------ sim thread side

    def _publish(self, m, now: float) -> None:
        self._joints = (m.q[4:7].copy(), m.mu[4:7].copy())

    def _applied_goal(self, t: float) -> np.ndarray:
        """What the servos track now: the goal, unless torque is off or the Bus Watchdog tripped."""
        t_goal, goal = self._goal
        if not self.torque or t - t_goal > self.cfg.bus_watchdog_ms * 1e-3:
            return np.zeros(3)
        return goal
