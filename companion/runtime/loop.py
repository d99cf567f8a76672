"""The fixed-rate control loop: one dedicated thread, absolute deadlines, a watchdog.

Timing architecture (chosen by measurement; numbers from ``bench/bench_loop.py`` on
the 2-vCPU x86 VM, shared with other jobs, LSMC in tracking against the simulated links)
-------------------------------------------------------------------------------------
- **A dedicated control thread, not an asyncio task.** An asyncio task
  sleeping to the same deadlines starts 1.2-1.4 ms late at the median (p99
  2.4-4.5 ms): the default loop rounds its waits up to whole milliseconds. The
  thread sleeps (``time.sleep``, a system call: no GIL held) until ``spin_s``
  (300 us) before its deadline and spins the rest: median lateness < 0.1 us,
  p99 ~1 us; sleeping without the spin gives a median of 53-170 us. The
  asyncio side (MAVSDK commands, the arming policy, status) never runs on the
  hot path.
- **Absolute deadlines**: ``deadline_k = start + k * period`` on
  ``time.perf_counter_ns()``; lateness never accumulates into drift. A cycle
  that wakes more than one period late counts an *overrun* and skips to the
  next deadline (no burst of catch-up cycles). The cycle counter in the log
  counts cycles run, so it has no gaps.
- **The GIL and the switch interval**: after waking, the control thread needs
  the GIL. Well-behaved threads (the log writer's <= 0.5 ms bursts, the
  asyncio thread, the simulated plant) hand it over by themselves, and then the
  switch interval hardly matters (p99 lateness <= 0.01 ms for 5, 1, 0.5 and
  0.2 ms when the machine is quiet). A thread doing CPU-bound Python work only
  gives it up when forced, after the switch interval: with Python's 5 ms the
  loop then started 2.6 ms late at the median (p99 4.9 ms, one overrun in
  1000 cycles); 1 ms: 0.8 / 4.8 ms; 0.5 ms: 0.28 / 1.1 ms; 0.2 ms: 0 / 0.18 ms.
  The interval must be shorter than the spin, so that the forced hand-over
  happens before the deadline: ``sys.setswitchinterval(2e-4)`` while the loop
  runs (restored by `ControlLoop.stop`).
- **Priority**: the thread asks for ``SCHED_FIFO`` (needs CAP_SYS_NICE; the
  systemd unit can grant it). Against other processes' load on the same
  CPUs, normal priority had p99 lateness 0.24-0.76 ms and maxima of 2.6-7.7 ms.
- **Garbage collection**: the full collection at start-up (108k objects) took
  65 ms here, 0.0 ms once they were frozen (``gc.freeze()``).
  ``gc_mode="manual"`` (default) also disables automatic collection and runs
  ``gc.collect(0)`` every ``gc_every`` cycles, ``gc.collect(1)`` once a second
  and a full collection once a minute, each in the idle time after a cycle and
  only with enough time left before the next deadline, so no collection can
  start in the middle of a cycle; measured idle work (health reads and
  collections) p99 0.04 ms, max 0.2 ms. After the freeze the process creates
  little garbage, so ``"freeze"`` (automatic collection on) measured the same
  within the noise; ``"manual"`` is kept for the guarantee.
- At 100 Hz for 60 s: lateness p50 0.000 / p99 0.001 / max 0.71 ms, compute
  0.38 / 0.63 / 0.98 ms, link I/O 0.09 / 0.18 / 0.43 ms, 0 overruns; zero
  overruns up to 500 Hz (11 overruns in 10 s at 1000 Hz).

One cycle
---------
``ControlLoop._cycle`` is a short sequence of named steps; the computing ones live in
``companion.runtime.steps`` (pure wherever they can be, each tested on its own):

1. ``FlightLink.latest()`` (never blocks) and one ``ArmLink.read()`` (the
   control thread owns the arm port);
2. the state (``steps.measured_state``): ``q`` (position ENU relative to the take-off point,
   yaw, joints) and ``mu`` (ENU velocity rotated by -yaw into forward/left, up, yaw rate,
   joint rates: the inverse of ``T(q)``, DESIGN.md "Frames"), carried forward by the
   telemetry's age;
3. the safety observation and checks (``steps.observe``, ``companion.runtime.safety``) and
   the state machine;
4. the command (``steps.Commander``): in ``tracking`` only, the mission reference and
   ``Controller.run`` (the compiled step on buffers allocated once, saturation inside, no Python
   object built: its ``ControlOutput`` waits for step 6); the vehicle part is then kept inside the geofence
   (``safety.fence_clamp``: outward components zeroed within ``FENCE_MARGIN_M`` of a wall, which
   only removes components, so the command stays saturated). Every other state sends *hold*
   (zero velocity and yaw rate, Goal Velocity 0, controller reset), except that ``ready`` and
   ``landed`` drive the joints to the stow pose (saturated P law) and ``standby`` sends
   nothing at all;
5. ``FlightLink.send_velocity(mu_ref[0:4])`` (FLU), then
   ``ArmLink.write_velocity(mu_ref[4:7])``;
6. after the send: the controller's ``ControlOutput``, the command in ENU for the next cycle's
   gates (from the command as sent: zero when the watchdog's hold replaced it) and whether the
   arm is stowed (`ControlLoop._after_send`); the torque policy on the ground (``steps.ArmPower``), the
   ``CycleRecord`` (``steps.cycle_record``) to the ``FlightLogWriter`` (non-blocking queue), the
   events and two values to the ground station (``companion.runtime.gcs_status``: merged STATUSTEXT,
   NAMED_VALUE_FLOAT at 2 Hz, queued to the flight link's sender), then,
   in the idle time before the next deadline, a due servo-health read
   (``arm.health_rate_hz``; postponed while the slack left is shorter than the
   longest recent health read, so it never costs a cycle) and, with
   ``gc_mode="manual"``, a collection.

Stalled loop (DESIGN.md: a stall must not leave the last non-zero setpoint flowing)
-----------------------------------------------------------------------------------
Two mechanisms:

1. The real flight link sends setpoints with MAVLink-direct messages, which
   nobody resends: if the process stops sending, PX4's own offboard-loss
   failsafe (``COM_OF_LOSS_T``, 1 s by default) takes over.
2. A watchdog thread (`ControlLoop._watchdog`: sleeps in a lock wait, a
   system call, and wakes every ``loop_stall_s / 4``, clamped to 2..50 ms)
   sends a hold setpoint through ``FlightLink.send_velocity`` when no cycle has completed for
   ``period + loop_stall_s``, and repeats it at 20 Hz for at most
   ``WATCHDOG_HOLD_MAX_S`` (a control thread that never comes back then
   leaves the vehicle to PX4's offboard-loss failsafe). When the control
   thread resumes, its cycle sees the watchdog's flag and enters
   ``failsafe`` ("stalled loop") before anything else is sent; a send racing
   the watchdog is replaced by hold under the send lock.

**Bound**: the last non-zero setpoint is the newest one PX4 holds for at most
``period + loop_stall_s + loop_stall_s / 4`` after the last completed cycle
(72.5 ms at 100 Hz with the default ``loop_stall_s = 0.05``; the simulated
autopilot adds its 10 ms step). The watchdog can only run when the stalled
thread releases the GIL (blocked in a system call, or running Python code,
which hands it over within the 0.2 ms switch interval); a thread stuck in C code that holds the GIL
stops the watchdog too, and then mechanism 1 applies (~1 s). The servos' Bus
Watchdog (``arm.bus_watchdog_ms``) stops the arm by itself in either case.
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.config import Config
from companion.links.base import ArmLink, ArmSample, FlightLink, VehicleSample
from companion.model import ModelParams
from companion.notify import Notifier
from companion.record import EventRecord, FlightLogWriter, ServoHealth
from companion.runtime import safety
from companion.runtime.gates import ArmGate, GateLimits, TrackingErrorMonitor, VehicleGate
from companion.runtime.gcs_status import reporter_for
from companion.runtime.state_machine import Inputs, StateMachine
from companion.runtime.steps import (
    ArmPower,
    ArmReads,
    Commander,
    CycleStep,
    Home,
    command_enu,
    cycle_record,
    is_stowed,
    links_healthy,
    measured_state,
    observe,
    tilted_tip,
)
from companion.runtime.timing import LoopTiming
from companion.states import FlightMode, OpState

SPIN_S = 300e-6
"""The control thread sleeps until this long before its deadline, then spins [s]."""
SWITCH_INTERVAL_S = 2e-4
"""``sys.setswitchinterval`` while the loop runs [s] (Python's default is 5 ms)."""
WATCHDOG_HOLD_PERIOD_S = 0.05
"""Period of the watchdog's hold setpoints during a stall [s] (20 Hz, as MAVSDK's offboard)."""
WATCHDOG_HOLD_MAX_S = 5.0
"""The watchdog stops streaming hold after this long; PX4's offboard-loss failsafe follows [s]."""
GC_FULL_PERIOD_S = 60.0
"""With ``gc_mode="manual"``: a full collection this often, in idle time [s]."""
HEALTH_SLACK_S = 5e-4
"""Idle time kept free after a servo-health read before the next deadline [s]."""
WARM_MARGIN_NS = 10_000
"""With ``LoopOptions.warm`` ``"late"`` or ``"spin"``: a warm ends at least this long before the deadline [ns]."""


@dataclass(frozen=True)
class LoopOptions:
    """Tuning of the control thread (defaults chosen by ``bench/bench_loop.py``).

    Attributes
    ----------
    spin_s : float
        Busy-wait before each deadline [s].
    switch_interval_s : float or None
        ``sys.setswitchinterval`` while running; None leaves it alone.
    gc_mode : str
        ``"freeze"``: ``gc.freeze()`` at start, automatic collection stays on.
        ``"manual"``: freeze, disable automatic collection, collect generation 0
        in idle time every ``gc_every`` cycles and generation 1 once a second.
        ``"off"``: leave the collector alone.
    gc_every : int
        Cycles between the manual young-generation collections.
    realtime : bool
        Try ``SCHED_FIFO`` for the control thread (needs CAP_SYS_NICE; silently
        stays normal otherwise, and says so in `ControlLoop.notes`).
    warm : str
        When the spin runs ``Controller.warm`` (the compiled step on the last cycle's inputs, no
        effect on its state): ``"wake"`` once as the thread wakes, ``spin_s`` before the deadline;
        ``"late"`` once, as late in the spin as its recent duration allows; ``"spin"`` again and
        again through the spin while one more fits before the deadline; ``"off"`` never.
    """

    spin_s: float = SPIN_S
    switch_interval_s: float | None = SWITCH_INTERVAL_S
    gc_mode: str = "manual"
    gc_every: int = 10
    realtime: bool = True
    warm: str = "wake"


@dataclass(frozen=True, slots=True)
class LoopStatus:
    """Snapshot of the loop for the asyncio side (replaced every cycle, never mutated)."""

    cycle: int = -1
    t: float = 0.0
    state: str = OpState.STANDBY
    reason: str = "not started"
    hold_cause: str = ""
    phase: str = ""
    ee_error_m: float = float("nan")
    telemetry_age_s: float = float("inf")
    flight_mode: str = FlightMode.UNKNOWN
    armed: bool = False
    landed_state: str = "unknown"
    arm_ok: bool = False
    stowed: bool = False
    torque_on: bool = True
    running: bool = False


@dataclass(slots=True)
class IdleSchedule:
    """When the idle work after a cycle is due (`ControlLoop._idle`); times on ``perf_counter_ns``.

    Attributes
    ----------
    health_period_ns : int
        Period of the servo-health reads (``arm.health_rate_hz``).
    next_health_ns : int
        The next health read is due at this time.
    health_est_ns : int
        Decaying maximum of recent health-read durations (a read waits for this much slack).
    gc_count : int
        Cycles since the last manual collection.
    next_gc1_ns, next_gc2_ns : int
        The next generation-1 (once a second) and full (``GC_FULL_PERIOD_S``) collection.
    """

    health_period_ns: int
    next_health_ns: int = 0
    health_est_ns: int = 2_000_000
    gc_count: int = 0
    next_gc1_ns: int = 0
    next_gc2_ns: int = 0


@dataclass(slots=True)
class WatchdogFlags:
    """What the control thread and the watchdog thread tell each other (plain attribute writes).

    Attributes
    ----------
    last_done_ns : int
        ``perf_counter_ns`` when the newest cycle's commands were out.
    stall_ns : int
        Set by the watchdog when it sent hold (how long the loop was stalled); consumed by the
        control thread, which then enters failsafe.
    holds : int
        Hold setpoints the watchdog sent.
    streaming : bool
        The last cycle streamed to the vehicle (not ``standby``): only then does the watchdog hold.
    ground_op : bool
        A multi-transaction bus sequence on the ground is running (not a stall).
    ignore_next_stall : bool
        The next cycle's lateness comes from that sequence: not a stalled loop.
    """

    last_done_ns: int = 0
    stall_ns: int = 0
    holds: int = 0
    streaming: bool = False
    ground_op: bool = False
    ignore_next_stall: bool = False


class ControlLoop:
    """The control thread and its watchdog (see the module docstring).

    Parameters
    ----------
    cfg : Config
    flight : FlightLink
        ``latest()`` and ``send_velocity()`` are called from the control
        thread (and ``send_velocity`` from the watchdog, under a lock).
    arm : ArmLink
        Opened and configured by the caller; from `start` to `stop` only the
        control thread touches it.
    log : FlightLogWriter, optional
        Non-blocking writer; ``None`` logs nothing (benchmarks).
    t0_ns : int, optional
        ``time.perf_counter_ns()`` of the run's ``t = 0`` (default: now). The
        log's ``start_epoch_ns`` should be the wall time of the same instant.
    options : LoopOptions, optional
    params : ModelParams, optional
        Geometry for the logged end-effector positions (default ``ModelParams()``,
        as the controller's).

    Attributes
    ----------
    timing : LoopTiming
        Running statistics (written by the control thread).
    status : LoopStatus
        Newest snapshot.
    error : BaseException or None
        What stopped the control thread, if it died.
    notes : list of str
        What the thread set up (priority, switch interval, gc), for the log.
    events : deque of EventRecord
        Events of the loop, newest last (the app prints them).
    sm : StateMachine
    commander : Commander
        The mission and the controller.
    reads : ArmReads
        Arm-read failures and the servo-health alarm.
    home : Home
        The take-off point.
    power : ArmPower
        The arm's torque.
    """

    def __init__(
        self,
        cfg: Config,
        flight: FlightLink,
        arm: ArmLink,
        log: FlightLogWriter | None = None,
        *,
        t0_ns: int | None = None,
        options: LoopOptions | None = None,
        params: ModelParams | None = None,
    ) -> None:
        self.cfg = cfg
        self.flight = flight
        self.arm = arm
        self.log = log
        self.notifier: Notifier | None = None  # WATCHDOG=1 from this loop's own tick
        self.options = options or LoopOptions()
        self.params = params or ModelParams()
        self.t0_ns = time.perf_counter_ns() if t0_ns is None else int(t0_ns)
        # monotonic() - perf_counter() (both CLOCK_MONOTONIC on Linux; measured, not assumed)
        self._mono_offset_s = time.monotonic() - time.perf_counter()
        self.period_s = 1.0 / cfg.control.rate_hz
        self._period_ns = int(round(1e9 / cfg.control.rate_hz))
        self.limits = safety.SafetyLimits.from_config(cfg)
        gate_limits = GateLimits.from_config(cfg)
        self.vehicle_gate = VehicleGate(gate_limits)
        self.arm_gate = ArmGate(gate_limits)
        self.tracking_error = TrackingErrorMonitor(gate_limits)
        self._cmd_enu: np.ndarray | None = None  # the last command, for the gates' prediction
        self._cmd_yaw_rate: float | None = None
        self._cmd_dq: np.ndarray | None = None
        self.sm = StateMachine()
        self.commander = Commander(cfg, self.params)
        self.reads = ArmReads()
        self.home = Home()
        self.power = ArmPower()
        self._sched = IdleSchedule(
            int(1e9 / cfg.arm.health_rate_hz), next_gc2_ns=time.perf_counter_ns() + int(GC_FULL_PERIOD_S * 1e9)
        )
        self._wd = WatchdogFlags()
        self.timing = LoopTiming()
        self.status = LoopStatus()
        self.error: BaseException | None = None
        self.notes: list[str] = []
        self.events: collections.deque[EventRecord] = collections.deque(maxlen=1000)
        self.gcs = reporter_for(flight)  # events as STATUSTEXT to the ground station (gcs_status.py)
        self._posted: collections.deque[EventRecord] = collections.deque()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._shutdown = False
        self._thread: threading.Thread | None = None
        self._wd_thread: threading.Thread | None = None
        self._prev_mode: str = FlightMode.UNKNOWN
        self._old_switch: float | None = None
        self._warm_est_ns = 100_000  # decaying maximum of Controller.warm's duration in the spin

    @property
    def arm_read_failures(self) -> int:
        """Arm reads that failed, over the whole run."""
        return self.reads.failures

    @property
    def arm_read_failures_longest(self) -> int:
        """The longest run of consecutive failed arm reads."""
        return self.reads.longest_failures

    # ------------------------------------------------------------------ the caller's side

    def start(self) -> None:
        """Start the control thread and the watchdog (returns at once)."""
        if self._thread is not None:
            raise RuntimeError("ControlLoop.start: already started")
        o = self.options
        if o.switch_interval_s is not None:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(o.switch_interval_s)
            self.notes.append(f"switch interval {o.switch_interval_s * 1e3:g} ms")
        if o.gc_mode in ("freeze", "manual"):
            t = time.perf_counter()
            gc.collect()
            before = time.perf_counter() - t
            gc.freeze()
            t = time.perf_counter()
            gc.collect()
            after = time.perf_counter() - t
            if o.gc_mode == "manual":
                gc.disable()
            self.notes.append(
                f"gc {o.gc_mode}: {gc.get_freeze_count()} objects frozen, full collection "
                f"{before * 1e3:.1f} ms before the freeze, {after * 1e3:.2f} ms after"
            )
        self._wd.last_done_ns = time.perf_counter_ns()
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)
        self._wd_thread = threading.Thread(target=self._watchdog, name="control-watchdog", daemon=True)
        self._thread.start()
        self._wd_thread.start()

    def request_shutdown(self) -> None:
        """Leave ``tracking`` for ``holding`` and never enter it again (SIGINT/SIGTERM)."""
        self._shutdown = True

    def post_event(self, event: EventRecord) -> None:
        """Queue an event from another thread; the control thread writes it to the log."""
        self._posted.append(event)

    def stop(self, *, torque_off: bool = False, timeout_s: float = 2.0) -> None:
        """Stop both threads, then (in the caller's thread) send the arm its last command.

        Parameters
        ----------
        torque_off : bool
            Cut the servos' torque (only when disarmed on the ground).
        timeout_s : float
            How long to wait for the control thread to finish its cycle [s].
        """
        self._stop.set()
        for th in (self._thread, self._wd_thread):
            if th is not None:
                th.join(timeout_s)
        if self._thread is not None and self._thread.is_alive():
            self.notes.append("control thread did not stop in time")
            return  # it still owns the arm port: do not touch it
        if self.commander.last_state != OpState.STANDBY and self.power.torque_on:
            self.arm.write_velocity(np.zeros(3))  # hold: the arm keeps its pose (Goal Velocity 0)
            if torque_off:
                self.arm.torque_off()
                self.power.torque_on = False
        if self.options.gc_mode == "manual":
            gc.enable()
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
        self.status = _replace_status(self.status, running=False, torque_on=self.power.torque_on)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def t_now(self) -> float:
        """The run clock [s] (seconds since ``t0_ns``)."""
        return (time.perf_counter_ns() - self.t0_ns) * 1e-9

    def monotonic_to_t(self, t_mono: float) -> float:
        """A ``time.monotonic()`` time (as the links stamp samples) on the run clock [s]."""
        return t_mono - self._mono_offset_s - self.t0_ns * 1e-9

    # ------------------------------------------------------------------ control thread

    def _run(self) -> None:
        try:
            self._thread_setup()
            period = self._period_ns
            spin = int(self.options.spin_s * 1e9)
            start = time.perf_counter_ns() + period
            k = 0
            cycle = 0
            stall_ns = 0
            stall_limit = int(self.limits.loop_stall_s * 1e9)
            clock = time.perf_counter_ns
            wd = self._wd
            warm_mode = self.options.warm
            while not self._stop.is_set():
                deadline = start + k * period
                remaining = deadline - clock() - spin
                if remaining > 0:
                    time.sleep(remaining * 1e-9)
                    # in the spin: the compiled control step's code and data back into the caches
                    # (no effect on its state). Measured (bench_control_step.py --in-loop, load 6-9):
                    # p50 of Controller.run in the loop 14-16.5 us with it, 31-32.5 us without; run
                    # 50 or 20 us before the deadline instead of 300: no better; touching only its
                    # buffers: no better; right before the step: 6.3 us, but that costs a step.
                    # Again at load 2-3.4, LoopOptions.warm interleaved cycle by cycle in one run:
                    # p50 "wake" 25.8 us, "late" 36.2, "spin" 35.9, "off" 38.6. The same calls replayed
                    # at 100 Hz with only this sleep, warm and spin between them: 17-18 us, 2.2x the
                    # tight loop's 7.7-8.0: most of the gap is the thread leaving the core (the VM)
                    if warm_mode != "off":
                        self._warm_in_spin(warm_mode, deadline)
                while clock() < deadline:
                    pass
                now = clock()
                late = now - deadline
                ignore, wd.ignore_next_stall = wd.ignore_next_stall, False
                if late > stall_limit and not ignore:
                    stall_ns = max(stall_ns, late)  # a stall between cycles (the watchdog sees those inside)
                if late > period:  # overrun: count it, skip to the next deadline
                    self.timing.overruns += 1
                    k = (now - start) // period + 1
                    continue
                self._cycle(cycle, deadline, now, stall_ns)
                if self.notifier is not None:
                    # systemd's watchdog is fed by the cycle itself: a stalled loop stops feeding it
                    self.notifier.watchdog_tick(now)
                stall_ns = 0
                cycle += 1
                k += 1
                self._idle(start + k * period)
        except BaseException as exc:  # noqa: BLE001 - reported through .error; the watchdog holds
            self.error = exc
            self.status = _replace_status(self.status, running=False, reason=f"control thread died: {exc!r}")

    def _warm_in_spin(self, mode: str, deadline: int, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        """``Controller.warm`` in the spin before ``deadline`` [ns] (`LoopOptions.warm`).

        ``"late"`` and ``"spin"`` keep a decaying maximum of the warm's duration and start one only
        while it ends before the deadline with ``WARM_MARGIN_NS`` to spare, so the spin's lateness is
        unchanged. The estimate also decays in a spin where none fits, so one warm made long by a
        preemption does not stop the warm-up for good. ``clock``: ``time.perf_counter_ns`` (tests).
        """
        warm = self.commander.controller.warm
        if mode == "wake":
            warm()
            return
        late = mode == "late"
        warmed = False
        while True:
            t0 = clock()
            last = deadline - self._warm_est_ns - WARM_MARGIN_NS  # the latest start of one more warm
            if t0 > last:
                if not warmed:
                    self._warm_est_ns = int(self._warm_est_ns * 0.9)
                return
            if late and t0 < last - WARM_MARGIN_NS:
                continue  # spin on towards the latest start
            warm()
            warmed = True
            self._warm_est_ns = max(int(self._warm_est_ns * 0.9), clock() - t0)
            if late:
                return

    def _thread_setup(self) -> None:
        if self.options.realtime and hasattr(os, "sched_setscheduler"):
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
                self.notes.append("control thread SCHED_FIFO priority 10")
            except (PermissionError, OSError):
                self.notes.append("control thread: normal priority (SCHED_FIFO not permitted)")

    def _cycle(self, cycle: int, deadline: int, now: int, stall_ns: int) -> None:
        """One cycle (module docstring): read, compute, send, then everything that can wait."""
        clock = time.perf_counter_ns
        t = (now - self.t0_ns) * 1e-9
        # 1. read the links
        io0 = clock()
        v = self.flight.latest()
        a = self.arm.read()
        io_read = clock() - io0
        c0 = clock()
        mono = clock() * 1e-9 + self._mono_offset_s
        # 2.-4. the state, the safety observation, the state machine, the command (no I/O)
        stalled = max(stall_ns, self._take_watchdog_stall())
        s = self._compute(t, v, a, mono - v.t_position, mono - v.t_attitude, stalled * 1e-9, mono=mono, defer=True)
        compute = clock() - c0
        # 5. send
        io1 = clock()
        self._send(s.state, s.mu_ref)
        io_write = clock() - io1
        self._wd.streaming = s.state != OpState.STANDBY
        self._wd.last_done_ns = clock()
        # 6. after the commands are out
        self._after_send(s)
        self._note_mode_change(t, v, mono)
        self._ground_arm(s.state, v, t, s.stowed)
        lateness = now - deadline
        io = io_read + io_write
        self.timing.add_cycle(lateness, compute, io)
        for ev in s.events:
            self._emit(ev)
        while self._posted:
            self._emit(self._posted.popleft())
        rec = cycle_record(cycle, t, s, tilted_tip(self.params, s.q, v.roll, v.pitch), lateness, compute, io)
        if self.log is not None:
            self.log.write_cycle(rec)
        self._publish_status(cycle, t, s, v, a)
        if self.gcs is not None:
            self.gcs.on_cycle(t, self.status.ee_error_m, lateness * 1e-9)

    def _take_watchdog_stall(self) -> int:
        """The stall the watchdog saw since the last cycle [ns] (0: none), and clear it."""
        wd = self._wd.stall_ns
        if wd:
            self._wd.stall_ns = 0
        return wd

    def _compute(
        self,
        t: float,
        v: VehicleSample,
        a: ArmSample,
        age_position: float,
        age_attitude: float,
        stall_s: float,
        mono: float | None = None,
        defer: bool = False,
    ) -> CycleStep:
        """Steps 2-4 of a cycle, without I/O (only the take-off-point note goes to the log at once).

        What the send does not need waits for `_after_send` with ``defer`` (the loop's own cycle):
        the controller's ``ControlOutput`` (the command comes from ``Controller.run``), the command
        in ENU for the next cycle's gates, and ``stowed``. The gates, the finiteness checks, the
        safety checks, the state machine and the fence clamp all run here, before the send.

        Parameters
        ----------
        t : float
            Run time of the cycle [s].
        v : VehicleSample
        a : ArmSample
            This cycle's reads.
        age_position, age_attitude : float
            Age of ``v``'s position/velocity and attitude at this cycle [s].
        stall_s : float
            How long the loop was stalled before this cycle [s] (0: it was not).
        mono : float, optional
            ``time.monotonic()`` of the cycle (the clock of the samples' stamps) [s]; default from
            ``age_position`` (or ``t``).
        defer : bool
            Leave the work after the send to `_after_send` (default: done here, a complete step).
        """
        if mono is None:
            mono = v.t_position + age_position
            if not math.isfinite(mono):
                mono = t + self.t0_ns * 1e-9 + self._mono_offset_s
        # the plausibility gates: what is used from here on is the gated sample
        g = self.vehicle_gate.step(v, mono, self._cmd_enu, self._cmd_yaw_rate)
        if g.sample is not v:
            v = g.sample
            age_position, age_attitude = mono - v.t_position, mono - v.t_attitude
        if g.reanchor is not None:
            self.home.position = self.home.position + g.reanchor
        for reason, detail in g.notes:
            self._posted.append(EventRecord(t, "info", self.sm.state, reason, detail))
        arm, arm_glitch = self.arm_gate.step(self.reads.update(a, self.cfg.arm.ids), mono, self._cmd_dq)
        if self.reads.alarms.events:
            self._post_alarm_events(t)
        if self.home.latch(v):
            self._post_now(t, "info", f"take-off point latched at {np.round(v.position, 2).tolist()} m (local ENU)")
        q, mu, xi = measured_state(self.params, v, arm, self.home.position, age_position, age_attitude)
        obs = observe(v, a, arm, q, xi, self.reads, age_position, age_attitude, stall_s)
        ref = self.commander.reference(self.sm.state, t)
        err = math.hypot(*(xi - ref.xi_d).tolist()) if ref is not None else None
        triggers = safety.merge_triggers(
            safety.check(self.limits, obs), (*g.triggers, arm_glitch, self.tracking_error.step(t, err))
        )
        healthy = links_healthy(self.limits, obs, v, a)
        state, events = self.sm.step(
            Inputs(
                t,
                healthy,
                v.armed,
                v.flight_mode,
                v.landed_state,
                ref.phase if ref is not None else "",
                triggers,
                self._shutdown,
                g.hold_cause,
            )
        )
        mu_ref, ref, out = self.commander.command(
            state,
            self.sm.entered_tracking,
            t,
            q,
            mu,
            xi,
            self.monotonic_to_t(v.t_position),
            ref,
            self.power.torque_on,
            lazy=defer,
        )
        tracked = state == OpState.TRACKING
        phase = ref.phase if tracked and ref is not None else ""
        pending = self.commander.controller.output if tracked and out is None else None
        s = CycleStep(state, events, q, mu, xi, obs, ref, out, mu_ref, phase, False, pending)
        if not defer:
            self._after_send(s)
        return s

    def _after_send(self, s: CycleStep) -> None:
        """What a cycle computes once its commands are out: the command in ENU and the joint rates for
        the next cycle's gates, ``stowed``, and the controller's output (``CycleStep.output``)."""
        self._cmd_enu, self._cmd_yaw_rate = command_enu(s.q, s.mu_ref)
        self._cmd_dq = s.mu_ref[4:7].copy()
        s.stowed = is_stowed(s.q[4:7], self.commander.stow)
        s.output()

    def _send(self, state: OpState, mu_ref: np.ndarray) -> None:
        """Step 5: the vehicle's setpoint, then the joints' (``standby`` sends nothing).

        A hold the watchdog sent during this cycle is not overwritten: ``mu_ref`` is zeroed in place.
        """
        if state == OpState.STANDBY:
            return
        with self._send_lock:
            if self._wd.stall_ns:
                mu_ref[:] = 0.0
            self.flight.send_velocity(float(mu_ref[0]), float(mu_ref[1]), float(mu_ref[2]), float(mu_ref[3]))
        if self.power.torque_on:
            self.arm.write_velocity(mu_ref[4:7].copy())

    def _note_mode_change(self, t: float, v: VehicleSample, mono: float) -> None:
        """An info event when the reported flight mode changed (with how long ago the link learnt of it)."""
        if v.flight_mode != self._prev_mode:
            if self._prev_mode != FlightMode.UNKNOWN:
                age = mono - v.t_mode
                self._post_now(
                    t,
                    "info",
                    f"flight mode {self._prev_mode} -> {v.flight_mode} (reported {age * 1e3:.1f} ms "
                    "before this cycle's read)",
                    {"t_mode_monotonic_s": v.t_mode, "from": self._prev_mode, "to": v.flight_mode},
                )
            self._prev_mode = v.flight_mode

    def _publish_status(self, cycle: int, t: float, s: CycleStep, v: VehicleSample, a: ArmSample) -> None:
        out = s.output()
        ee_err = float(np.linalg.norm(out.xi_tilde)) if out is not None else float("nan")
        self.status = LoopStatus(
            cycle,
            t,
            s.state,
            self.sm.reason,
            self.sm.hold_cause,
            s.phase,
            ee_err,
            s.obs.position_age_s,
            v.flight_mode,
            v.armed,
            v.landed_state,
            a.ok,
            s.stowed,
            self.power.torque_on,
            True,
        )

    def _idle(self, next_deadline: int) -> None:
        """Work that may wait: a due servo-health read, a young-generation collection."""
        clock = time.perf_counter_ns
        sc = self._sched
        now = t_idle = clock()
        if now >= sc.next_health_ns and self.commander.last_state != OpState.STANDBY:
            overdue = now - sc.next_health_ns > sc.health_period_ns
            if overdue or next_deadline - now > sc.health_est_ns + HEALTH_SLACK_S * 1e9:
                self._read_health()
                dur = clock() - now
                sc.health_est_ns = max(int(sc.health_est_ns * 0.9), dur)
                sc.next_health_ns = now + sc.health_period_ns
        if self.options.gc_mode == "manual":
            sc.gc_count += 1
            now = clock()
            half = self._period_ns // 2
            if now >= sc.next_gc2_ns and next_deadline - now > half:
                gc.collect(2)  # after gc.freeze() only what was allocated since start-up is traversed
                sc.next_gc2_ns = now + int(GC_FULL_PERIOD_S * 1e9)
                sc.gc_count = 0
            elif now >= sc.next_gc1_ns and next_deadline - now > half:
                gc.collect(1)
                sc.next_gc1_ns = now + 1_000_000_000
                sc.gc_count = 0
            elif sc.gc_count >= self.options.gc_every and next_deadline - now > self._period_ns // 3:
                gc.collect(0)
                sc.gc_count = 0
        self.timing.idle.add(clock() - t_idle)

    def _read_health(self) -> None:
        h = self.arm.read_health()
        if h is None:
            return
        t = self.t_now()
        alarms = self.reads.alarms
        self.reads.health_alarm = alarms.on_health(self.limits, h.ids, h.temperature_c, h.voltage_v, h.hardware_error)
        self._post_alarm_events(t)
        if self.log is not None:
            self.log.write_servo_health(
                ServoHealth(
                    t,
                    np.asarray(h.ids, dtype=int),
                    np.asarray(h.temperature_c, dtype=float),
                    np.asarray(h.voltage_v, dtype=float),
                    np.asarray(h.current_a, dtype=float),
                    np.asarray(h.hardware_error, dtype=int),
                )
            )

    def _post_alarm_events(self, t: float) -> None:
        """The servo-health alarms raised or cleared since the last call (``servo_alarms``), as events."""
        for kind, reason, detail in self.reads.alarms.drain():
            self._post_now(t, kind, reason, detail)

    def _ground_arm(self, state: str, v: VehicleSample, t: float, stowed: bool) -> None:
        """Torque off once disarmed on the ground after a flight; back on when armed again (`ArmPower`)."""
        action = self.power.decide(state, v, t, stowed)
        if action == "off":
            self.arm.torque_off()
            self.power.torque_on = False
            self._post_now(t, "info", "arm torque off: disarmed on the ground" + ("" if stowed else " (not stowed)"))
        elif action == "on":
            # A bus sequence of several transactions, on the ground, not streaming anything that
            # matters: not a stalled loop (the watchdog and the lateness check look away).
            self._wd.ground_op = True
            try:
                changed = self.arm.configure(on_ground=True)
            finally:
                self._wd.last_done_ns = time.perf_counter_ns()
                self._wd.ground_op = False
                self._wd.ignore_next_stall = True
            self.power.torque_on = True
            self._post_now(t, "info", "armed again: arm configured, torque on", {"changed": changed})

    def _emit(self, ev: EventRecord) -> None:
        self.events.append(ev)
        if self.gcs is not None:
            self.gcs.on_event(ev.t, ev)
        if self.log is not None:
            self.log.write_event(ev)

    def _post_now(self, t: float, kind: str, reason: str, detail: dict | None = None) -> None:
        self._emit(EventRecord(t, kind, self.sm.state, reason, detail or {}))

    # ------------------------------------------------------------------ watchdog thread

    def _watchdog(self) -> None:
        """Hold the vehicle when the control thread stops completing cycles (module docstring)."""
        stall_ns = self._period_ns + int(self.limits.loop_stall_s * 1e9)
        poll = min(max(self.limits.loop_stall_s / 4.0, 0.002), 0.05)
        hold_period_ns = int(WATCHDOG_HOLD_PERIOD_S * 1e9)
        hold_max_ns = int(WATCHDOG_HOLD_MAX_S * 1e9)
        last_hold = 0
        wd = self._wd
        while not self._stop.wait(poll):
            now = time.perf_counter_ns()
            gap = now - wd.last_done_ns
            if gap <= stall_ns or not wd.streaming or gap > hold_max_ns or wd.ground_op:
                continue
            if now - last_hold < hold_period_ns:
                continue
            if self._send_lock.acquire(timeout=poll):
                try:
                    self.flight.send_velocity(0.0, 0.0, 0.0, 0.0)
                finally:
                    self._send_lock.release()
                last_hold = now
                wd.holds += 1
                wd.stall_ns = max(gap, 1)


def _replace_status(st: LoopStatus, **changes) -> LoopStatus:
    return dataclasses.replace(st, **changes)
