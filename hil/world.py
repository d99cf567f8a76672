"""The world process of the full-stack SITL: the plant, a PX4-like autopilot and a servo bus.

One process owns the plant (``hil.plant.make_plant``: the model ``Plant`` or the
``RigidPlant``, ``WorldConfig.plant``) and advances it in real
time; the simulated autopilot (``hil.autopilot``) talks MAVLink over UDP on
loopback and flies the plant's vehicle; the bus emulator (``hil.dxl_bus``)
answers Dynamixel Protocol 2.0 on a pseudo-terminal and drives the plant's
joints. The onboard process is started separately with its normal config;
only the URL and the port path differ, and both are announced in a small
JSON file (``--endpoints``)::

    {"mavlink_url": "udpin://127.0.0.1:40123", "gcs_port": 40125,
     "arm_port": "/dev/pts/7", "pid": 1234, ...}

Run it alone with ``python -m hil.world --endpoints out/world.json``; stop
it with SIGINT/SIGTERM.

Units and signs on the bus are the servos' own (ticks, 0.229 rpm, the
mounting offset and direction of each joint as the airframe has them),
converted here from their definitions, not with ``companion.links``: a
sign error on the onboard side shows up instead of cancelling out.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hil.autopilot import AltitudeBias, Autopilot, PlantVehicle
from hil.autopilot.estimate import EstimateSource, EstimatorSource, PlantEstimatorSource, estimator_rng
from hil.dxl_bus import BusEmulator
from hil.estimator import EstimatorConfig
from hil.plant import PlantConfig, make_plant
from hil.plant.base import PLANTS, VEHICLES, check_plant, describe_plant, rigid_config
from hil.plant.dynamics import warm_up
from hil.sensors import SensorConfig
from hil.wind import FROM_WIND, WindConfig
from hil.wind import warm_up as wind_warm_up

TICKS_PER_REV = 4096
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0  # one Goal/Present Velocity unit [rad/s]
GROUND_GAIN = 3.0  # [1/s]: the fastest descent allowed is this times the height above the ground


def free_udp_port() -> int:
    """A UDP port on loopback that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class WorldConfig:
    """What the simulated airframe is.

    Attributes
    ----------
    seed : int
        Gusts and sensor noise.
    wind_kmh, wind_from_deg, turbulence : float, float, str
        Mean wind [km/h], the heading it blows from [deg], Dryden intensity (default
        ``from_wind``: W20 from the mean wind, ``hil.wind.WindConfig``).
    servo_ids : tuple of int
    baud : int
        Bus rate the servos answer at [baud].
    offsets_rad, directions : tuple of 3
        Mounting of each servo: servo angle = offset + direction * joint angle.
    bus_timing : bool
        Reproduce the bus's byte times.
    boot_ready_s : float, optional
        Autopilot estimator ready after this long [s]; None (the default): the real PX4 1.14 SIH's boot
        timeline (armable 7.54 s after boot, ``hil.autopilot.commander.BootTimeline``); a value: a fast boot
        for tests that are not about the boot.
    gcs : bool
        Open a ground-station link too (STATUSTEXT goes there).
    autopilot : bool
        False: no simulated autopilot (a real PX4 SITL flies its own vehicle);
        the servo bus then integrates its Goal Velocity by itself.
    params : dict
        Autopilot parameter overrides.
    period_s : float
        Plant step in real time [s].
    estimator : bool
        True (default): the autopilot streams what PX4's EKF publishes, ``hil.estimator``'s calibrated model
        (``estimator_config``), the lockstep rigid world's: on the model plant applied to its truth
        (``hil.autopilot.estimate.EstimatorSource``, seeded from ``seed``), on the rigid plant the plant's own
        estimator (same model, the plant's seed); ODOMETRY's ``reset_counter`` is the sum of its reset counters
        as on PX4. False: ideal telemetry, the truth (the rigid plant's estimator ``EstimatorConfig.ideal()``,
        no counters; the altitude bias ideal unless ``altitude_bias`` says otherwise).
    estimator_config : hil.estimator.EstimatorConfig, optional
        The estimator's error model (default ``EstimatorConfig()``, the SIH calibration).
    altitude_bias : hil.autopilot.AltitudeBias, optional
        The autopilot's altitude-estimate error on top of the estimator's (default: with the estimator
        ``AltitudeBias.with_estimator()``, the home 0.40 m below the estimate's origin; without,
        ``AltitudeBias.ideal()``). ``AltitudeBias.px4_sih()`` with ``estimator=False``: the hook's replay of the
        real PX4's take-off and landing readings.
    signing_key : bytes, optional
        The autopilot's MAVLink 2 signing key (the companion config's key file when its
        ``flight_controller.signing`` is ``"on"``): it then signs and verifies like PX4 with a key.
    plant : str
        ``"model"`` (the library's default, fast: tests) or ``"rigid"`` (``hil.plant.make_plant``). On the
        rigid plant the autopilot's telemetry is the plant's estimate (``PlantVehicle``). `companion sitl` and
        ``python -m hil.world`` fly ``"rigid"`` with ``vehicle = "airframe"`` unless told otherwise.
    vehicle : str
        Rigid plant only: ``"sih"`` or ``"airframe"``.
    payload_kg : float
        Rigid plant only: mass at the end effector [kg].
    """

    seed: int = 0
    wind_kmh: float = 8.3
    wind_from_deg: float = 270.0
    turbulence: str = FROM_WIND
    servo_ids: tuple[int, ...] = (1, 2, 3)
    baud: int = 1_000_000
    offsets_rad: tuple[float, float, float] = (math.pi, math.pi, math.pi)
    directions: tuple[int, int, int] = (1, 1, 1)
    bus_timing: bool = True
    boot_ready_s: float | None = None
    gcs: bool = True
    params: dict = field(default_factory=dict)
    period_s: float = 0.01
    autopilot: bool = True
    signing_key: bytes | None = None
    estimator: bool = True
    estimator_config: EstimatorConfig | None = None
    altitude_bias: AltitudeBias | None = None
    plant: str = "model"
    vehicle: str = "sih"
    payload_kg: float = 0.0

    def __post_init__(self) -> None:
        check_plant(self.plant, self.vehicle, self.payload_kg)

    @property
    def plant_label(self) -> str:
        """The plant in words (``hil.plant.describe_plant``)."""
        return describe_plant(self.plant, self.vehicle, self.payload_kg)

    @classmethod
    def from_companion_config(cls, cfg, **changes) -> WorldConfig:
        """The airframe a companion config describes (servo ids, baud, mounting, signing key).

        Raises ``companion.links.signing.KeyFileError`` when signing is on and the key file is not usable.
        """
        key = None
        if cfg.flight_controller.signing == "on":
            from companion.links.signing import read_key_file

            key = read_key_file(cfg.flight_controller.signing_key_file)
        kw = dict(
            servo_ids=tuple(cfg.arm.ids),
            baud=cfg.arm.baud,
            offsets_rad=tuple(cfg.arm.offsets_rad),
            directions=tuple(cfg.arm.directions),
            signing_key=key,
        )
        kw.update(changes)
        return cls(**kw)


class World:
    """Plant + autopilot + servo bus, advanced in real time by one thread.

    Parameters
    ----------
    cfg : WorldConfig
    mavlink_port : int, optional
        Where the onboard process listens (``udpin://127.0.0.1:<port>``); a free one by default.
    """

    def __init__(self, cfg: WorldConfig | None = None, mavlink_port: int | None = None) -> None:
        self.cfg = cfg if cfg is not None else WorldConfig()
        c = self.cfg
        wind = (
            WindConfig.calm()
            if c.wind_kmh == 0
            else WindConfig(mean_speed=c.wind_kmh / 3.6, from_heading_deg=c.wind_from_deg, turbulence=c.turbulence)
        )
        if c.plant == "model":
            warm_up()  # compile the plant's kernels now, not in the middle of a flight
        wind_warm_up()  # the gusts' kernel too (either plant): `start`'s threads must not compile
        pcfg = PlantConfig(wind=wind, sensors=SensorConfig(), seed=c.seed)
        if c.plant == "model":
            self.plant = make_plant(c.plant, pcfg, vehicle=c.vehicle, payload_kg=c.payload_kg)
        else:  # the rigid plant's estimator: the world's (calibrated, given, or ideal)
            from hil.plant.rigid import RigidPlant

            est_cfg = c.estimator_config if c.estimator else EstimatorConfig.ideal()
            self.plant = RigidPlant(replace(rigid_config(pcfg, c.vehicle, c.payload_kg), estimator=est_cfg))
        if c.plant != "model" and c.autopilot:
            # the rigid plant compiles its physics loop on its first step (2-13 s): here, not in the plant thread
            self.plant.reset(np.zeros(7), np.zeros(7), seed=c.seed)
            self.plant.step(np.zeros(7), self.plant.t, c.period_s)
            self.plant.measure()
        self.plant.reset(np.zeros(7), np.zeros(7), seed=c.seed)
        self.lock = threading.RLock()
        self.vehicle = PlantVehicle(self.plant, self.lock)
        self.estimator: EstimateSource | None = None
        """The autopilot's estimate source (None: ideal telemetry, ``WorldConfig.estimator`` False)."""
        if c.estimator:
            self.estimator = (
                PlantEstimatorSource(self.plant, self.lock)
                if self.vehicle.telemetry == "estimate"
                else EstimatorSource(c.estimator_config, estimator_rng(c.seed))
            )
        bias = c.altitude_bias
        if bias is None and not c.estimator:
            bias = AltitudeBias.ideal()
        self.mavlink_port = mavlink_port if mavlink_port is not None else free_udp_port()
        gcs_port = free_udp_port() if c.gcs else None
        self.autopilot = (
            Autopilot(
                self.vehicle,
                self.mavlink_port,
                gcs_port=gcs_port,
                params=c.params,
                boot_ready_s=c.boot_ready_s,
                signing_key=c.signing_key,
                altitude_bias=bias,
                estimator=self.estimator,
            )
            if c.autopilot
            else None
        )
        self.bus = BusEmulator(
            ids=c.servo_ids,
            baud=c.baud,
            timing=c.bus_timing,
            integrate=not c.autopilot,
            plant=self._bus_sync if c.autopilot else None,
        )
        self._offsets = np.asarray(c.offsets_rad, dtype=float)
        self._dirs = np.asarray(c.directions, dtype=float)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = 0
        self.late_steps = 0
        self.max_step_gap_s = 0.0  # longest time between two plant steps (real time) [s]
        self.t0_monotonic = time.monotonic()  # set again by start()
        if c.autopilot:
            self._bus_sync(self.bus, time.monotonic())

    # -- the servo side: ticks and 0.229 rpm units, from their definitions ------------------
    def _bus_sync(self, bus: BusEmulator, now: float) -> None:
        """Present Position/Velocity from the plant's true joints (called with bus.lock held)."""
        with self.lock:
            q, mu = self.plant.true_state()
        for k, i in enumerate(self.cfg.servo_ids):
            servo = bus.servos[i]
            angle = self._offsets[k] + self._dirs[k] * q[4 + k]
            servo.present_position_ticks = int(round(angle / (2.0 * math.pi) * TICKS_PER_REV))
            servo.present_velocity_units = int(round(self._dirs[k] * mu[4 + k] / VELOCITY_UNIT_RAD_S))

    def _joint_refs(self) -> np.ndarray:
        out = np.zeros(3)
        with self.bus.lock:
            for k, i in enumerate(self.cfg.servo_ids):
                s = self.bus.servos[i]
                if s.torque_enabled:
                    out[k] = self._dirs[k] * s.goal_velocity_units * VELOCITY_UNIT_RAD_S
        return out

    # -- real time ---------------------------------------------------------------------------
    def _run(self) -> None:
        period = self.cfg.period_s
        t0 = time.monotonic()
        k = 0
        t_prev = t0  # read only from the second step on (k > 1)
        mu_ref = np.zeros(7)
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:
                self.late_steps += 1
            now = time.monotonic()
            if k > 1:
                self.max_step_gap_s = max(self.max_step_gap_s, now - t_prev)
            t_prev = now
            self.vehicle.fill_mu_ref(mu_ref)
            mu_ref[4:] = self._joint_refs()
            with self.lock:
                # The ground (the plant has none): a descent is commanded no faster than
                # GROUND_GAIN x height, so the vehicle settles on z = take-off height instead of
                # sinking through it, and the autopilot's land detector sees it come to rest.
                height = self.plant.true_state()[0][2] - self.vehicle.ground_up
                mu_ref[2] = max(mu_ref[2], -GROUND_GAIN * max(height, 0.0))
                self.plant.step(mu_ref, self.plant.t, period)
            self.steps += 1
            if self.steps % 50 == 0:
                gc.collect(1)

    def start(self) -> World:
        self.t0_monotonic = time.monotonic()
        # Three Python threads share the GIL here (plant, autopilot, bus). With the default 5 ms
        # switch interval the bus thread can miss the SDK's ~4 ms read timeout and the onboard
        # process sees a servo that does not answer: hand the GIL over every 0.2 ms instead.
        sys.setswitchinterval(0.0002)
        # A full garbage collection of this process (pymavlink messages, the autopilot's setpoint
        # record) paused every thread ~60 ms about 2.7 s after start: the onboard process saw the
        # servos and the telemetry go silent. Freeze what start-up made, collect only the young
        # generations, from the plant thread, between steps.
        gc.freeze()
        gc.disable()
        self.bus.start()
        if self.autopilot is not None:
            self.autopilot.start()
            self._thread = threading.Thread(target=self._run, name="world-plant", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        gc.enable()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.autopilot is not None:
            self.autopilot.stop()
        self.bus.stop()

    def stats(self) -> dict:
        """How well the world kept real time.

        Returns
        -------
        dict
            ``plant_steps``, ``late_steps`` (more than one period behind), ``max_step_gap_s``
            (longest real time between two plant steps), ``bus_max_answer_s`` (longest time from
            a request read to its answer written), ``bus_answer_late_p50_s`` / ``_p99_s`` (how long after
            its last byte would have arrived on a real bus an answer was written), ``bus_max_pause_s`` and
            ``bus_max_pause_at_s``
            (longest time the bus thread did not run while the servos were armed, and when,
            from ``start``), ``bus_goal_writes`` and ``bus_max_goal_gap_s`` (Sync Writes of Goal
            Velocity received, longest time between two).
        """
        gap, at = self.bus.max_loop_gap_s
        late = np.array(self.bus.answer_late_s)
        return {
            "plant": self.cfg.plant_label,
            "plant_steps": self.steps,
            "late_steps": self.late_steps,
            "max_step_gap_s": self.max_step_gap_s,
            "bus_max_answer_s": self.bus.max_answer_delay_s,
            "bus_answer_late_p50_s": float(np.percentile(late, 50)) if len(late) else float("nan"),
            "bus_answer_late_p99_s": float(np.percentile(late, 99)) if len(late) else float("nan"),
            "bus_max_pause_s": gap,
            "bus_max_pause_at_s": at - self.t0_monotonic if gap > 0 else None,
            "bus_goal_writes": self.bus.goal_writes,
            "bus_max_goal_gap_s": self.bus.max_goal_gap_s,
        }

    def stats_line(self) -> str:
        """`stats` in one line (`format_stats`)."""
        return format_stats(self.stats())

    def __enter__(self) -> World:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def endpoints(self) -> dict:
        """What the onboard process needs to connect, and the ground station's port."""
        ports = self.autopilot.ports if self.autopilot is not None else {}
        return {
            "mavlink_url": f"udpin://127.0.0.1:{self.mavlink_port}" if self.autopilot is not None else None,
            "autopilot_listen_port": ports.get("onboard_listen"),
            "gcs_port": ports.get("gcs_out"),
            "arm_port": self.bus.path,
            "plant": self.cfg.plant_label,
            "pid": os.getpid(),
        }

    def write_endpoints(self, path: str | Path) -> None:
        """Write ``endpoints()`` as JSON atomically (a reader never sees half a file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.endpoints(), indent=1))
        os.replace(tmp, path)


def format_stats(st: dict) -> str:
    """`World.stats` (or its JSON) in one line, milliseconds."""
    at = f" at {st['bus_max_pause_at_s']:.2f} s" if st["bus_max_pause_at_s"] is not None else ""
    plant = f"plant {st['plant']}: " if "plant" in st else ""
    return (
        f"{plant}{st['plant_steps']} plant steps, {st['late_steps']} more than one period late, longest gap between "
        f"steps {st['max_step_gap_s'] * 1e3:.1f} ms; servo bus: longest answer {st['bus_max_answer_s'] * 1e3:.1f} "
        f"ms after its request was read, longest pause {st['bus_max_pause_s'] * 1e3:.1f} ms{at}; "
        f"{st['bus_goal_writes']} Goal Velocity writes, longest gap {st['bus_max_goal_gap_s'] * 1e3:.1f} ms"
    )


WORLD_FIFO_PRIORITY = 15
"""SCHED_FIFO priority of the world process: above the onboard control thread's 10 (the world
stands in for hardware that never waits for the companion computer), below 20 (the systemd unit's
LimitRTPRIO ceiling) and the kernel's interrupt threads (50)."""


def make_realtime(priority: int = WORLD_FIFO_PRIORITY) -> str:
    """Put the calling thread, and every thread it starts afterwards, on SCHED_FIFO.

    The emulated servos must answer a Sync Read within the SDK's ~4.6 ms timeout. At normal
    priority, on a machine with other work (measured: two busy-looping processes on 2 cores), the
    bus thread, or whichever thread of this process holds the GIL, waited for the CPU long enough
    that the onboard process saw 5 reads in a row go unanswered 7 s into tracking and failed safe.
    A real servo answers in microseconds whatever the companion computer does; this process is
    given real-time priority so that it behaves like one. Every thread here sleeps between
    its events, so it cannot starve the machine (and the kernel's RT throttling caps it at 95%).

    Call it from the main thread before ``World.start`` (threads inherit the policy).

    Returns
    -------
    str
        What happened, for the log ("SCHED_FIFO priority 15", or why not and what to do).
    """
    if not hasattr(os, "sched_setscheduler"):
        return "normal priority (no SCHED_FIFO on this OS)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as err:
        return (
            f"normal priority (SCHED_FIFO {priority} not permitted: {err.strerror or err}); on a busy machine the "
            "emulated servos may answer late. Run as root, or allow it with `ulimit -r 20` "
            "(/etc/security/limits.conf rtprio)"
        )
    return f"SCHED_FIFO priority {priority} (every thread)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.world", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--endpoints", type=Path, required=True, help="JSON file to announce the endpoints in")
    ap.add_argument("--stats", type=Path, default=None, help="JSON file to write World.stats() to at exit")
    ap.add_argument(
        "--config", type=Path, default=None, help="companion config whose arm (ids, baud, mounting) to emulate"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wind", type=float, default=8.3, help="mean wind [km/h]")
    ap.add_argument("--no-bus-timing", action="store_true", help="answer the servo bus at once")
    ap.add_argument(
        "--boot-ready", type=float, default=None, help="autopilot ready after [s] (default: the real PX4's 7.54 s)"
    )
    ap.add_argument("--no-autopilot", action="store_true", help="only the servo bus (a real PX4 SITL flies)")
    ap.add_argument(
        "--no-estimator",
        action="store_true",
        help="ideal telemetry: the truth (default: hil.estimator's calibrated EKF model, the lockstep world's)",
    )
    ap.add_argument(
        "--plant",
        choices=PLANTS,
        default="rigid",
        help="the simulated plant (hil.plant.make_plant), as companion sitl's",
    )
    ap.add_argument("--vehicle", choices=VEHICLES, default="airframe", help="rigid plant only: the vehicle")
    ap.add_argument("--payload", type=float, default=0.0, help="rigid plant only: mass at the end effector [kg]")
    ap.add_argument(
        "--no-realtime",
        action="store_true",
        help=f"stay at normal priority (default: SCHED_FIFO {WORLD_FIFO_PRIORITY} for every thread, if permitted)",
    )
    args = ap.parse_args(argv)
    if not args.no_realtime:
        print(f"world: {make_realtime()}", flush=True)
    kw = dict(
        seed=args.seed,
        wind_kmh=args.wind,
        bus_timing=not args.no_bus_timing,
        boot_ready_s=args.boot_ready,
        autopilot=not args.no_autopilot,
        estimator=not args.no_estimator,
        plant=args.plant,
        vehicle=args.vehicle,
        payload_kg=args.payload,
    )
    if args.config is not None:
        from companion.config import ConfigError, load_config
        from companion.links.signing import KeyFileError

        try:
            wc = WorldConfig.from_companion_config(load_config(args.config), **kw)
        except ConfigError as e:
            print(e, file=sys.stderr)
            return 2
        except KeyFileError as e:
            print(f"world: flight_controller.signing_key_file: {e}", file=sys.stderr)
            return 2
        except ValueError as e:
            print(f"world: {e}", file=sys.stderr)
            return 2
    else:
        try:
            wc = WorldConfig(**kw)
        except ValueError as e:
            print(f"world: {e}", file=sys.stderr)
            return 2
    world = World(wc).start()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    world.write_endpoints(args.endpoints)
    print(
        f"world: plant {wc.plant_label}, {'estimated' if wc.estimator else 'ideal'} telemetry, "
        f"autopilot on {world.endpoints()['mavlink_url']}, servo bus on {world.bus.path}",
        flush=True,
    )
    try:
        while not stop.wait(0.5):
            pass
    finally:
        world.stop()
        print(f"world: {world.stats_line()}", flush=True)
        if args.stats is not None:
            args.stats.write_text(json.dumps(world.stats()))
        try:
            args.endpoints.unlink()
        except OSError:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
