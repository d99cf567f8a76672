"""The onboard process: asyncio main, links, flight log, control thread, arming policy, signals.

``App(cfg, flight, arm).run()`` is one linear coroutine (MAVSDK-example
style: short awaits, each with a timeout):

1. check that ``log.dir`` is writable and has room for the configured flight
   (`check_log_space`, ``log.min_free_factor``; exit 2 otherwise), open the arm
   (``ArmLinkError``: one line on stderr, exit 2, nothing moved). The arm is
   opened before the flight controller is looked for, so that a missing
   device fails at once instead of behind a connection retried for ever;
2. connect the flight link, retrying for ever (state ``standby``, status line
   "flight controller not found at URL, retrying every N s");
3. start telemetry, wait for the first status (landed state), configure the
   arm (``configure(on_ground=landed_state == "on_ground")``: EEPROM writes
   only on the ground);
4. open the flight log: one MCAP file per run in ``log.dir``, named by the
   UTC start time, with the config, the software version and the flight
   link's ``time_offset()`` in its meta;
5. start the control thread (``companion.runtime.loop``);
6. the arming policy: ``"pilot"`` never arms, takes off or enters offboard
   (it only streams); ``"sitl"`` - once per process and only if the vehicle
   started disarmed on the ground - arm, take off to ``arming.takeoff_alt_m``,
   wait until in the air (streaming hold meanwhile: state ``ready``), enter
   offboard (refused: retried ``arming.offboard_retries`` times,
   ``arming.offboard_retry_s`` apart, then it lands, saying why); at the end
   of the mission (``holding`` after "done") and with ``arming.land_at_end``,
   land;
7. supervise: the status line about once a second, the loop's events on the
   console, until SIGINT/SIGTERM (or `App.request_stop`) or a dead control thread.
   A flight log that cannot be written (disk full, I/O error) is noticed within
   0.1 s of the failed write: an ``error`` event (console, STATUSTEXT to the ground
   station; `log_failure_event`) and ``LOG FAILED (ENOSPC)`` on the status line at
   once; the flight goes on, and the shutdown says what the file holds and what was lost;
8. shut down. On the ground: hold, stow (at most ``SHUTDOWN_STOW_S``), torque
   off if disarmed, close the log. In the air: stream hold, request PX4 Hold
   mode and wait for its ACK, keep arm torque (Goal Velocity 0), close the log.

Beside the sequence: from the start to the end of ``run``, the Unix socket of
``companion status`` (``status.socket``, ``companion.runtime.status_server``) on this event
loop; with ``status.live`` or ``live=True``, the live view (``companion.record.live``), fed by
the flight log's writer thread.

Exit codes: 0 clean, 1 runtime failure (control thread died, PX4 Hold not
acknowledged in the air, log writer failed), 2 config error or missing device.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from companion import __version__, logging_setup
from companion.config import Config
from companion.control.kernels import describe
from companion.control.precompile import warm_up
from companion.links.base import ArmLink, ArmLinkError, FlightLink, VehicleSample
from companion.logging_setup import WIDTH, fit, wrap
from companion.notify import Notifier
from companion.record import EventRecord, FlightLogWriter
from companion.record.writer import log_bytes, log_options
from companion.runtime.loop import ControlLoop, LoopOptions, LoopStatus
from companion.states import ExitCode, LandedState, OpState

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from companion.record.live import LiveView
    from companion.runtime.status_server import StatusServer

EXIT_OK, EXIT_RUNTIME, EXIT_CONFIG = ExitCode.OK, ExitCode.RUNTIME, ExitCode.CONFIG

STATUS_PERIOD_S = 1.0
"""Status line period [s]."""
FIRST_TELEMETRY_TIMEOUT_S = 5.0
"""Wait for the first status (landed state) after connecting [s]; then configure as if airborne."""
SHUTDOWN_STOW_S = 3.0
"""On the ground, shutdown waits at most this long for the arm to stow [s]."""
READY_TIMEOUT_S = 30.0
"""The SITL policy waits this long for ``ready`` [s]."""
TAKEOFF_TIMEOUT_S = 60.0
"""The SITL policy waits this long for ``in_air`` after the take-off command [s]."""
ARM_RETRY_S = 30.0
"""How long the SITL policy retries arming while PX4 refuses it (estimator not ready) [s]."""
TRACKING_TIMEOUT_S = 10.0
"""The SITL policy waits this long for ``tracking`` after entering offboard (heartbeat delay) [s]."""


class App:
    """The process (see the module docstring).

    Parameters
    ----------
    cfg : Config
    flight : FlightLink
    arm : ArmLink
    links : str
        What the links are (``"real"``, ``"sim"``), for the log.
    print_status : bool
        Print the status line and events on stdout.
    on_status : callable, optional
        Called with every status line (e.g. systemd ``STATUS=``).
    loop_options : LoopOptions, optional
    live : bool
        Serve the live view (Foxglove WebSocket, ``companion.record.live``) even if
        ``status.live`` is off.

    Attributes
    ----------
    status : str
        The newest status line.
    loop : ControlLoop or None
    log_path : Path or None
    """

    def __init__(
        self,
        cfg: Config,
        flight: FlightLink,
        arm: ArmLink,
        *,
        links: str = "real",
        print_status: bool = True,
        on_status: Callable[[str], None] | None = None,
        loop_options: LoopOptions | None = None,
        live: bool = False,
    ) -> None:
        self.cfg = cfg
        self.flight = flight
        self.arm = arm
        self.links = links
        self.print_status = print_status
        self.on_status = on_status
        self.notifier = Notifier.from_env()  # no-op unless started by systemd (Type=notify)
        self.loop_options = loop_options
        self.status = "standby: starting"
        self.loop: ControlLoop | None = None
        self.log: FlightLogWriter | None = None
        self.log_path: Path | None = None
        self.stop_reason = ""
        self._aio: asyncio.AbstractEventLoop | None = None
        self._stop_ev: asyncio.Event | None = None
        self._started = threading.Event()
        # what `companion status` shows beside the loop's status (companion/runtime/status_server.py)
        self.started_monotonic = time.monotonic()
        self.last_failsafe: EventRecord | None = None
        self.last_failsafe_utc: str | None = None
        self.live = live or cfg.status.live
        self.live_url: str | None = None
        self._live: LiveView | None = None  # while the live view serves

    # ------------------------------------------------------------------ built by run() / _run()

    @property
    def _ctl(self) -> ControlLoop:
        """The control loop; every caller runs after ``_run`` built it."""
        if self.loop is None:
            raise RuntimeError("the control loop is not built yet")
        return self.loop

    @property
    def _writer(self) -> FlightLogWriter:
        """The flight log; every caller runs after ``_run`` opened it."""
        if self.log is None:
            raise RuntimeError("the flight log is not open yet")
        return self.log

    @property
    def _stop(self) -> asyncio.Event:
        """The stop request; made by ``run`` before anything waits on it."""
        if self._stop_ev is None:
            raise RuntimeError("run() has not started")
        return self._stop_ev

    # ------------------------------------------------------------------ public

    async def run(self) -> int:
        """Run until stopped; returns the exit code."""
        if self.print_status:
            logging_setup.configure()  # MAVSDK's and the companion's log lines: one format, one time base
        self._aio = asyncio.get_running_loop()
        self._stop_ev = asyncio.Event()
        self._started.set()
        signals = self._install_signals(self._aio)
        status = await self._start_status_server()
        try:
            return await self._run()
        except Exception as err:  # noqa: BLE001 - one line and exit 1, after stopping what runs
            print(f"companion run: runtime failure: {type(err).__name__}: {err}", file=sys.stderr)
            self._emergency_stop()
            return EXIT_RUNTIME
        finally:
            if status is not None:
                await status.close()
            if self._live is not None:
                self._live.close()
            for sig in signals:
                self._aio.remove_signal_handler(sig)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the process to shut down (thread-safe; what SIGINT/SIGTERM do)."""
        self._started.wait(5.0)
        if self._aio is not None:
            self._aio.call_soon_threadsafe(self._set_stop, reason)

    # ------------------------------------------------------------------ the sequence

    async def _run(self) -> int:
        cfg = self.cfg
        problem = _check_log_dir(cfg.log.dir) or check_log_space(cfg)
        if problem:
            print(f"companion run: log.dir: {problem}", file=sys.stderr)
            return EXIT_CONFIG
        try:
            self.arm.open()
        except ArmLinkError as err:
            print(f"companion run: arm: {err}", file=sys.stderr)
            return EXIT_CONFIG
        # The compiled control step is compiled (or loaded from numba's cache, which the unit's
        # ExecStartPre `companion precompile` fills) here, before READY=1, then frozen: never in the loop.
        warm = warm_up((cfg.control.compensator,), freeze=True)
        log.info("%s; warm-up %s", describe(), ", ".join(f"{k} {v:.2f} s" for k, v in warm.items()) or "none")
        # READY=1 once the process is up, not when the links are healthy: a flight controller that
        # boots late must not make systemd time the start out. Until the control loop runs, the
        # asyncio side feeds the watchdog (the only loop there is); from then on only the loop does.
        self.notifier.ready("standby: connecting to the flight controller")
        feeder = asyncio.create_task(self._feed_watchdog_until_the_loop_runs())

        if not await self._connect():
            feeder.cancel()
            self.arm.close()
            return EXIT_OK  # stopped while still in standby: nothing was started
        await asyncio.wait_for(
            self.flight.start_telemetry(cfg.flight_controller.telemetry_rate_hz),
            cfg.flight_controller.command_timeout_s,
        )
        first = await self._first_status(FIRST_TELEMETRY_TIMEOUT_S)
        on_ground = first.landed_state == LandedState.ON_GROUND
        changed = self.arm.configure(on_ground=on_ground)
        loss_t = await self._param("COM_OF_LOSS_T")

        t0_ns, t0_wall_ns = time.perf_counter_ns(), time.time_ns()
        before = logging_setup.rel_time()
        logging_setup.set_time_origin(t0_ns)  # console times from here on: the flight log's t
        log.info("times from here on count from the flight log's start (%.3f s after the process's)", before)
        self.log_path = _log_path(cfg.log.dir, t0_wall_ns)
        meta = {
            "source": "runtime",
            "links": self.links,
            "config_file": cfg.source,
            "fc_time_offset": self.flight.time_offset(),
            "t0_monotonic_s": time.monotonic() - (time.perf_counter_ns() - t0_ns) * 1e-9,
            "px4_COM_OF_LOSS_T": loss_t,
            "arm_configured_on_ground": on_ground,
            "arm_configure_changes": list(changed),
        }
        self._start_live()
        self.log = FlightLogWriter(
            self.log_path,
            tap=self._live.tap if self._live is not None else None,
            blocking=False,
            metadata=meta,
            config=cfg.to_dict(),
            start_epoch_ns=t0_wall_ns,
            **log_options(cfg.log),
        )
        self.loop = ControlLoop(cfg, self.flight, self.arm, self.log, t0_ns=t0_ns, options=self.loop_options)
        self.loop.notifier = self.notifier
        self._writer.write_event(
            EventRecord(
                0.0,
                "info",
                "standby",
                f"companion {__version__} run starts ({self.links} links, policy {cfg.arming.policy})",
                {"arm_configure_changes": list(changed), "on_ground": on_ground},
            )
        )
        self._ctl.start()
        feeder.cancel()  # from now on the control loop's own tick feeds systemd's watchdog
        self._writer.write_event(EventRecord(0.0, "info", "standby", "control loop: " + "; ".join(self._ctl.notes)))

        policy = asyncio.create_task(self._sitl_policy()) if cfg.arming.policy == "sitl" else None
        code = await self._supervise()
        if policy is not None:
            policy.cancel()
            await asyncio.gather(policy, return_exceptions=True)
        return await self._shutdown(code)

    async def _feed_watchdog_until_the_loop_runs(self) -> None:
        """WATCHDOG=1 from the asyncio side while there is no control loop yet (standby, start-up)."""
        while True:  # the same schedule the control loop then continues (watchdog_tick)
            self.notifier.watchdog_tick(time.perf_counter_ns())
            await asyncio.sleep(0.02)

    async def _connect(self) -> bool:
        """Find the autopilot, retrying for ever; False if stopped first."""
        fc = self.cfg.flight_controller
        attempt = 0
        self._set_status(f"standby: connecting to the flight controller at {fc.url}")
        while not self._stop.is_set():
            attempt += 1
            found = await self._until_stop(self.flight.connect(timeout_s=fc.connect_retry_s))
            if found:
                self._set_status(f"standby: flight controller found at {fc.url}")
                return True
            if self._stop.is_set():
                break
            self._set_status(
                f"standby: flight controller not found at {fc.url}, retrying every "
                f"{fc.connect_retry_s:g} s (attempt {attempt})"
            )
            await self._until_stop(asyncio.sleep(0.01))
        return False

    async def _first_status(self, timeout_s: float) -> VehicleSample:
        """The first sample with a status (landed state), or the newest one after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        s = self.flight.latest()
        while not math.isfinite(s.t_status) and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
            s = self.flight.latest()
        return s

    async def _param(self, name: str) -> float | None:
        try:
            return await asyncio.wait_for(self.flight.read_param(name), self.cfg.flight_controller.command_timeout_s)
        except (TimeoutError, Exception):  # noqa: BLE001 - informational only
            return None

    async def _supervise(self) -> int:
        """Status and events until a stop request or a dead control thread; returns the exit code so far."""
        next_status = 0.0
        log_failed = False
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._stop.wait(), 0.1)
            except TimeoutError:
                pass
            self._print_events()
            if self._ctl.error is not None:
                print(f"companion run: control thread died: {self._ctl.error!r}", file=sys.stderr)
                self.stop_reason = "control thread died"
                return EXIT_RUNTIME
            if not log_failed and self._writer.failure is not None:
                log_failed = True
                self._log_failed()
                next_status = 0.0  # the status line says so now, not in up to a second
            now = time.monotonic()
            if now >= next_status:
                self._set_status(self._status_line())
                next_status = now + STATUS_PERIOD_S
        return EXIT_OK

    def _log_failed(self) -> None:
        """The flight log cannot be written: an event (console, ground station) and the status line; fly on."""
        self._event("error", *log_failure_event(self._writer))

    async def _sitl_policy(self) -> None:
        """arm -> take off -> (hold streams) -> offboard, once; land when the mission is done."""
        cfg = self.cfg
        first = self.flight.latest()
        if first.armed or first.landed_state != LandedState.ON_GROUND:
            self._event(
                "info",
                f"sitl policy: not flying by itself (vehicle {'armed' if first.armed else 'disarmed'}, "
                f"landed state {first.landed_state}); only the pilot may fly",
            )
            return
        if not await self._wait_for(lambda s: s.state == OpState.READY, READY_TIMEOUT_S):
            self._event("error", f"sitl policy: not ready after {READY_TIMEOUT_S:g} s ({self._ctl.status.reason})")
            return
        # PX4 refuses to arm (TEMPORARILY_REJECTED) until its estimator is ready (~8 s after boot on a
        # real PX4 SITL): retry once a second, in 'ready' and disarmed on the ground only
        t_end = time.monotonic() + ARM_RETRY_S
        while not await self._command("arm", self.flight.arm()):
            st = self._ctl.status
            if time.monotonic() > t_end or st.state != OpState.READY or self._stop.is_set():
                self._event("error", f"sitl policy: could not arm within {ARM_RETRY_S:g} s")
                return
            await asyncio.sleep(1.0)
        if not await self._command(
            f"take off to {cfg.arming.takeoff_alt_m:g} m", self.flight.takeoff(cfg.arming.takeoff_alt_m)
        ):
            return
        if not await self._wait_for(
            lambda s: s.landed_state == LandedState.IN_AIR or s.state == OpState.FAILSAFE, TAKEOFF_TIMEOUT_S
        ):
            self._event("error", f"sitl policy: not in the air {TAKEOFF_TIMEOUT_S:g} s after take-off")
            return
        if not await self._enter_offboard():
            return
        if not cfg.arming.land_at_end:
            return
        # the end of the mission, or a failsafe (hold in the air): either way the SITL flight lands
        await self._wait_for(
            lambda s: (s.state == OpState.HOLDING and s.hold_cause == "done") or s.state == OpState.FAILSAFE, math.inf
        )
        why = "mission done" if self._ctl.status.state == OpState.HOLDING else f"failsafe: {self._ctl.status.reason}"
        await self._command(f"land ({why})", self.flight.land())

    async def _enter_offboard(self) -> bool:
        """Enter offboard from ``ready`` in the air, retried; when PX4 keeps refusing, land, saying why.

        Up to ``1 + arming.offboard_retries`` requests, ``arming.offboard_retry_s`` apart (hold streams
        meanwhile, so PX4 sees a live setpoint stream). A request counts as failed when PX4 refuses it
        (or gives no ACK) or when the loop has not left ``ready`` `TRACKING_TIMEOUT_S` after an
        accepted one. After the last failure: an ``error`` event and a log line with the reason, and
        a land command (the vehicle would otherwise hover in Hold for ever).

        Returns
        -------
        bool
            True once the loop left ``ready`` (tracking, or a failsafe); False if it did not enter
            offboard (then it landed, or the state was not ``ready``, or a stop was requested).
        """
        a = self.cfg.arming
        attempts = 1 + a.offboard_retries
        why = ""
        for k in range(attempts):
            if k:
                await self._until_stop(asyncio.sleep(a.offboard_retry_s))
            if self._stop.is_set():
                return False
            state = self._ctl.status.state
            if state != OpState.READY:
                self._event("error", f"sitl policy: not entering offboard in state {state}")
                return False
            if not await self._command("enter offboard (hold streaming)", self.flight.start_offboard()):
                why = "PX4 refused offboard"
                continue
            if await self._wait_for(lambda s: s.state != OpState.READY, TRACKING_TIMEOUT_S):
                return True
            why = f"no tracking {TRACKING_TIMEOUT_S:g} s after entering offboard"
        reason = (
            f"sitl policy: offboard not entered after {attempts} request(s), {a.offboard_retry_s:g} s apart "
            f"(last: {why}): landing"
        )
        self._event("error", reason, {"cause": "offboard_refused", "attempts": attempts})
        log.error("%s", reason)
        await self._command("land (offboard refused)", self.flight.land())
        return False

    async def _shutdown(self, code: int) -> int:
        reason = self.stop_reason or "stop"
        self.notifier.stopping(f"stopping ({reason})")
        loop = self._ctl
        loop.request_shutdown()
        await asyncio.sleep(3 * loop.period_s)  # the loop leaves tracking for holding
        s = self.flight.latest()
        in_air = s.landed_state in (LandedState.IN_AIR, LandedState.TAKING_OFF, LandedState.LANDING) or (
            s.landed_state == LandedState.UNKNOWN and s.armed
        )
        if in_air:
            self._event(
                "info", f"shutdown ({reason}) in the air: streaming hold, requesting PX4 Hold mode, arm keeps torque"
            )
            ok = await self._command("PX4 Hold mode", self.flight.hold_mode())
            if not ok:
                code = max(code, EXIT_RUNTIME)
            await asyncio.sleep(2 * loop.period_s)
            loop.stop(torque_off=False)
            after = "PX4 Hold acknowledged" if ok else "PX4 Hold NOT acknowledged (offboard-loss failsafe follows)"
        else:
            self._event("info", f"shutdown ({reason}) on the ground: hold, stow, torque off once disarmed")
            await self._wait_for(
                lambda st: st.stowed or st.state not in (OpState.READY, OpState.LANDED), SHUTDOWN_STOW_S
            )
            disarmed = not self.flight.latest().armed
            loop.stop(torque_off=disarmed)
            after = "arm torque off" if disarmed else "armed: arm torque stays on"
        self._print_events()
        t = loop.t_now()
        self._writer.write_event(
            EventRecord(
                t,
                "info",
                loop.status.state,
                f"shutdown complete: {after}",
                {
                    "timing": loop.timing.summary(),
                    "notes": loop.notes + [n for n in (getattr(self.flight, "sender_note", ""),) if n],
                    "arm_read_failures": loop.arm_read_failures,
                    "arm_read_failures_longest": loop.arm_read_failures_longest,
                },
            )
        )
        try:
            self.arm.close()
            await asyncio.wait_for(self.flight.close(), self.cfg.flight_controller.command_timeout_s)
        except Exception as err:  # noqa: BLE001 - the log must still be closed
            print(f"companion run: closing the links: {err!r}", file=sys.stderr)
        try:
            self._writer.close()
        except RuntimeError as err:  # the file could not be written: since when, what it holds, what was lost
            print(f"companion run: {err}", file=sys.stderr)
            code = max(code, EXIT_RUNTIME)
        self._set_status(f"stopped ({reason}): {after}")
        if self.print_status:  # the details, one topic a line (the status line stays short)
            for line in (
                f"timing: {loop.timing.summary_line()}",
                f"arm reads failed: {loop.arm_read_failures} (longest run {loop.arm_read_failures_longest})",
                f"log: {self.log_path} ({self._writer.dropped} records dropped"
                + (
                    f", {self._writer.lost_after_failure} of them after it failed: {self._writer.failure}"
                    if self._writer.failure
                    else ""
                )
                + ")",
            ):
                print(wrap(STATUS_PREFIX + line), flush=True)
        return code

    def _emergency_stop(self) -> None:
        """After an unexpected error: stop the loop (arm Goal Velocity 0, torque kept), close the log."""
        try:
            if self.loop is not None and self.loop.running:
                self._ctl.stop(torque_off=False)
            self.arm.close()
            if self.log is not None:
                self._writer.close()
        except Exception as err:  # noqa: BLE001
            print(f"companion run: while stopping: {err!r}", file=sys.stderr)

    # ------------------------------------------------------------------ helpers

    async def _wait_for(self, cond: Callable[[LoopStatus], bool], timeout_s: float) -> bool:
        """Poll the loop's status every 50 ms until ``cond`` holds; False on timeout or stop."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cond(self._ctl.status):
                return True
            await asyncio.sleep(0.05)
        return False

    async def _command(self, what: str, coro) -> bool:
        """One autopilot command with the configured timeout; logs the outcome."""
        timeout = self.cfg.flight_controller.command_timeout_s
        try:
            ok = bool(await asyncio.wait_for(coro, timeout))
        except TimeoutError:
            ok, why = False, f"no ACK within {timeout:g} s"
        except Exception as err:  # noqa: BLE001 - MAVSDK raises its own errors: log them, do not die
            ok, why = False, f"{type(err).__name__}: {err}"
        else:
            why = "accepted" if ok else "refused"
        self._event("info" if ok else "error", f"command {what}: {why}")
        return ok

    async def _until_stop(self, coro):
        """Await ``coro`` unless a stop request comes first (then cancel it and return None)."""
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self._stop.wait())
        done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        stop.cancel()
        if task in done:
            return task.result()
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return None

    def _event(self, kind: str, reason: str, detail: dict | None = None) -> None:
        """An event from the asyncio side: through the loop while it runs (one log producer)."""
        loop = self.loop
        state = loop.status.state if loop is not None else OpState.STANDBY
        ev = EventRecord(loop.t_now() if loop is not None else 0.0, kind, state, reason, detail or {})
        if loop is not None and loop.running:
            loop.post_event(ev)  # written by the control thread, echoed by _print_events
            return
        if self.log is not None:
            self.log.write_event(ev)
        self._echo(ev)

    def _print_events(self) -> None:
        loop = self.loop
        while loop is not None and loop.events:
            self._echo(loop.events.popleft())

    def _echo(self, ev: EventRecord) -> None:
        if ev.kind == "failsafe":
            self.last_failsafe, self.last_failsafe_utc = ev, datetime.now(UTC).isoformat(timespec="seconds")
        if self.print_status:
            print(wrap(f"companion: [{ev.t:8.3f}] {ev.kind} -> {ev.state}: {ev.reason}"), flush=True)

    def _status_line(self) -> str:
        log_failed = self.log.failure_code if self.log is not None else ""
        return status_line(
            self._ctl.status, self._ctl.timing.lateness.percentile(99), self._ctl.timing.overruns, log_failed=log_failed
        )

    async def _start_status_server(self) -> StatusServer | None:
        """The socket of `companion status` (``status.socket``); None if off or it cannot be served."""
        if not self.cfg.status.socket:
            return None
        from companion.runtime.status_server import StatusServer, snapshot

        server = StatusServer(self.cfg.status.socket, lambda: snapshot(self, self.live_url))
        problem = await server.start()
        if problem:
            print(f"companion run: no status socket: {problem}", file=sys.stderr)
            return None
        return server

    def _start_live(self) -> None:
        """The live view (``status.live`` or ``--live``), before the log opens: it taps the log's messages."""
        if not self.live:
            return
        from companion.record.live import LiveView

        st = self.cfg.status
        try:
            self._live = LiveView(st.live_host, st.live_port)
        except Exception as err:  # noqa: BLE001 - a viewer that cannot start must not stop the flight
            print(f"companion run: no live view on {st.live_host}:{st.live_port}: {err}", file=sys.stderr)
            return
        self.live_url = self._live.url
        self._event("info", f"live view: {self._live.url} (Foxglove: open a WebSocket connection)")

    def _set_status(self, line: str) -> None:
        self.status = line
        self.notifier.status(line)
        if self.print_status:
            print(fit(f"companion: {line}"), flush=True)
        if self.on_status is not None:
            self.on_status(line)

    def _set_stop(self, reason: str) -> None:
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    def _install_signals(self, aio: asyncio.AbstractEventLoop) -> list[signal.Signals]:
        installed = []
        for sig, name in ((signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")):
            try:
                aio.add_signal_handler(sig, self._set_stop, name)
                installed.append(sig)
            except (RuntimeError, ValueError, NotImplementedError):  # not the main thread (tests)
                pass
        return installed


def _check_log_dir(directory: str) -> str:
    """'' if ``directory`` exists (or can be created) and is writable, else the problem."""
    try:
        Path(directory).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return f"cannot create {directory}: {err.strerror}"
    if not os.access(directory, os.W_OK | os.X_OK):
        return f"{directory} is not writable by this user"
    return ""


def log_failure_event(w: FlightLogWriter) -> tuple[str, dict]:
    """Reason and detail of the ``error`` event for a flight log that cannot be written.

    The reason starts ``log write failed (ENOSPC), flight goes on`` (what the ground station's
    50-character STATUSTEXT shows), then the writer's `FlightLogWriter.failure`, when it failed
    (record time) and what the file holds.
    """
    code = w.failure_code
    reason = (
        f"log write failed{f' ({code})' if code else ''}, flight goes on: {w.failure}"
        + (f" at t = {w.failed_t:.3f} s" if w.failed_t is not None else "")
        + (f"; the file holds the records up to t = {w.saved_t:.3f} s" if w.saved_t is not None else "")
        + "; further records are counted, not written"
    )
    since = time.monotonic() - (w.failed_monotonic or time.monotonic())
    detail = {"log": str(w.path), "error": w.failure, "failed_t": w.failed_t, "saved_t": w.saved_t}
    return reason, detail | {"noticed_after_s": since}


def flight_seconds(cfg: Config) -> float:
    """How long the configured flight is logged [s], for the free-space check (``log.min_free_factor``).

    The approach's bound (the geofence's diagonal at ``approach_speed``, minimum-jerk peak 1.875) +
    the trajectory's duration (``log.endless_mission_s`` if endless) + ``station_time`` + ``log.margin_s``.
    """
    mission = cfg.trajectory.mission()
    diagonal = float(np.linalg.norm(np.subtract(cfg.geofence.max_m, cfg.geofence.min_m)))
    approach = 1.875 * diagonal / mission.approach_speed if mission.approach else 0.0
    track = mission.trajectory.duration
    if not math.isfinite(track):
        track = cfg.log.endless_mission_s
    return approach + track + mission.station_time + cfg.log.margin_s


def check_log_space(cfg: Config) -> str:
    """'' if ``log.dir`` has room for the configured flight (``log.min_free_factor``), else the problem."""
    seconds = flight_seconds(cfg)
    per_flight = log_bytes(cfg.control.compensator, cfg.control.rate_hz, seconds, cfg.log.compression)
    needed = cfg.log.min_free_factor * per_flight
    try:
        free = shutil.disk_usage(cfg.log.dir).free
    except OSError as err:
        return f"cannot tell the free space of {cfg.log.dir}: {err.strerror}"
    if free >= needed:
        return ""
    return (
        f"{cfg.log.dir} has {free / 1e6:.1f} MB free, the configured flight needs {needed / 1e6:.1f} MB "
        f"({seconds:.0f} s logged at {cfg.control.rate_hz:g} Hz with {cfg.control.compensator}: "
        f"{per_flight / 1e6:.1f} MB, x log.min_free_factor {cfg.log.min_free_factor:g}); free space or lower "
        "log.margin_s / the mission"
    )


def _log_path(directory: str, t_wall_ns: int) -> Path:
    """``<dir>/<UTC start time>.mcap``, e.g. ``20250101T120000.123Z.mcap`` (a suffix if taken)."""
    t = datetime.fromtimestamp(t_wall_ns / 1e9, UTC)
    stem = t.strftime("%Y%m%dT%H%M%S") + f".{t.microsecond // 1000:03d}Z"
    path = Path(directory) / f"{stem}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = Path(directory) / f"{stem}-{n}.mcap"
    return path


STATUS_PREFIX = "companion: "
"""What the console puts before a status line (`App._set_status`)."""


def status_line(
    st: LoopStatus,
    lateness_p99_s: float,
    overruns: int,
    width: int = WIDTH - len(STATUS_PREFIX),
    log_failed: str = "",
) -> str:
    """The once-a-second status line, at most ``width`` characters.

    ``state (hold cause): reason | phase P | mode, armed, landed state | tel age | arm | ee error | p99``,
    with ``LOG FAILED (ENOSPC)`` first after the reason once the flight log cannot be written (never left out).
    When too long, the lateness, the ee error, the telemetry age and the phase are left out, then the reason
    is shortened (``...``): the whole status is in the log's events and `LoopStatus` (``companion status``).

    Parameters
    ----------
    st : LoopStatus
    lateness_p99_s : float
        99th percentile of the control cycle's lateness so far [s].
    overruns : int
        Control cycles that missed their deadline so far.
    width : int
        The longest line [characters].
    log_failed : str
        Why the flight log cannot be written (e.g. ``"ENOSPC"``), "" while it can.
    """
    head = st.state + (f" ({st.hold_cause})" if st.hold_cause else "")
    reason = st.reason if st.state in (OpState.FAILSAFE, OpState.HOLDING, OpState.STANDBY) and st.reason else ""
    age = f"{st.telemetry_age_s * 1e3:.0f} ms" if math.isfinite(st.telemetry_age_s) else "none"
    arm = ("ok" if st.arm_ok else "not answering") + ("" if st.torque_on else ", torque off")
    # (priority, text): the highest numbers are left out first when the line is too long
    fields = [
        (0, f"LOG FAILED ({log_failed})" if log_failed else ""),
        (1, f"phase {st.phase}" if st.phase else ""),
        (0, f"{st.flight_mode}, {'armed' if st.armed else 'disarmed'}, {st.landed_state}"),
        (2, f"tel {age}"),
        (0, f"arm {arm}"),
        (3, f"ee {st.ee_error_m:.3f} m" if math.isfinite(st.ee_error_m) else ""),
        (4, f"p99 {lateness_p99_s * 1e3:.2f} ms" + (f", {overruns} late" if overruns else "")),
    ]
    fields = [(p, f) for p, f in fields if f]  # no phase outside the mission, no error while there is none

    def join(reason: str, fields: list[tuple[int, str]]) -> str:
        return head + (f": {reason}" if reason else "") + "".join(f" | {f}" for _, f in fields)

    line = join(reason, fields)
    while len(line) > width and max(p for p, _ in fields) > 0:
        worst = max(range(len(fields)), key=lambda i: (fields[i][0], i))
        fields.pop(worst)
        line = join(reason, fields)
    if len(line) > width and reason:
        line = join(fit(reason, max(width - (len(line) - len(reason)), 4)), fields)
    return fit(line, width)
