"""Cost of the plausibility gates per cycle, next to the control step, and glitch -> hold latency.

1. The gates of one cycle (``VehicleGate.step`` on a new sample, ``ArmGate.step``,
   ``TrackingErrorMonitor.step``, merging the triggers), median and p99 over N smooth cycles,
   next to one LSMC ``Controller.step`` timed in the same run.
2. 100 injected 5 m position glitches, each into a fresh ``ControlLoop`` driven to ``tracking`` with
   synthetic telemetry (no threads): the time from the glitched sample's arrival (its receive stamp)
   to the hold setpoint leaving (``FlightLink.send_velocity`` returning) when the cycle runs at once.
   In the running loop a sample waits up to one period for the next cycle on top of this.
3. The same in the running loop (`running_latency`): 100 jumps into the App on the in-process
   simulated links, from the jumped sample's receive stamp to the zero setpoint's arrival.

Usage: python bench/bench_gates.py [--cycles N]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from companion.config import controller_from_config, example_path, load_config
from companion.control import State
from companion.links.base import ArmSample, VehicleSample
from companion.model import ModelParams
from companion.runtime import safety
from companion.runtime.gates import ArmGate, GateLimits, TrackingErrorMonitor, VehicleGate
from companion.runtime.loop import ControlLoop
from companion.trajectory import Lemniscate


def pct(a, q):
    return float(np.percentile(np.asarray(a) * 1e6, q))


def gates_cost(cfg, n: int) -> list[float]:
    lim = GateLimits.from_config(cfg)
    vg, ag, tm = VehicleGate(lim), ArmGate(lim), TrackingErrorMonitor(lim)
    cmd = np.array([0.5, 0.2, 0.0])
    out = []
    for k in range(n):
        t = 100.0 + 0.01 * k
        v = VehicleSample(
            np.array([0.005 * k, 0.002 * k, 2.0]), np.array([0.5, 0.2, 0.0]), t, 0.001 * k, 0.1, 0.0, 0.0, t
        )
        a = ArmSample(np.array([0.0, 0.3, -0.3]), np.zeros(3), t)
        t0 = time.perf_counter()
        r = vg.step(v, t + 0.001, cmd, 0.1)
        _, atr = ag.step(a, t + 0.001, np.zeros(3))
        ttr = tm.step(t, 0.1)
        safety.merge_triggers((), (*r.triggers, atr, ttr))
        out.append(time.perf_counter() - t0)
    return out


def control_cost(cfg, n: int) -> list[float]:
    ctl = controller_from_config(cfg, ModelParams())
    traj = Lemniscate(time_scale=5.0)
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        ref = traj.sample(0.01 * k)
        q = np.concatenate([ref.xi_d + rng.normal(0, 0.1, 3) - [0.38, 0, -0.52], rng.normal(0, 0.3, 4)])
        s = State(q, rng.normal(0, 0.2, 7), 0.01 * k)
        t0 = time.perf_counter()
        ctl.step(s, ref, 0.01)
        out.append(time.perf_counter() - t0)
    return out


class Flight:
    def __init__(self) -> None:
        self.sent: list[tuple[float, tuple]] = []

    def send_velocity(self, *v) -> None:
        self.sent.append((time.monotonic(), v))

    def send_status(self, *a) -> None: ...

    def send_named_value(self, *a) -> None: ...


class Arm:
    def write_velocity(self, dq) -> bool:
        return True


def glitch_latency(cfg) -> tuple[float, str]:
    """One glitch into a fresh loop driven to tracking; (arrival -> hold sent [s], state)."""
    flight = Flight()
    loop = ControlLoop(cfg, flight, Arm(), None)  # type: ignore[arg-type]
    t0 = time.monotonic()
    p = np.array([0.0, 0.0, 2.0])
    for k in range(40):
        now = time.monotonic()
        mode = "hold" if k < 20 else "offboard"
        v = VehicleSample(p.copy(), np.zeros(3), now, 0.0, 0.0, 0.0, 0.0, now, True, mode, "in_air", now, now)
        a = ArmSample(np.array([0.0, 0.3, -0.3]), np.zeros(3), now)
        s = loop._compute(now - t0, v, a, 0.0, 0.0, 0.0, mono=now)
        loop._send(s.state, s.mu_ref)
    assert s.state == "tracking", s.state
    arrival = time.monotonic()
    v = VehicleSample(p + [5.0, 0, 0], np.zeros(3), arrival, 0.0, 0.0, 0.0, 0.0, arrival, True, "offboard", "in_air")
    v.t_status = arrival
    s = loop._compute(arrival - t0, v, a, 0.0, 0.0, 0.0, mono=time.monotonic())
    loop._send(s.state, s.mu_ref)
    t_sent, sp = flight.sent[-1]
    assert sp == (0.0, 0.0, 0.0, 0.0)
    return t_sent - arrival, str(s.state)


def running_latency(n: int = 100) -> tuple[list[float], int]:
    """``n`` announced 3 m position resets into the running loop (App + in-process SimWorld, 100 Hz).

    Each jump holds in the cycle that reads it (the same path as an unannounced glitch, which holds
    at once and fails safe ``reset_wait_s`` later), then tracking resumes after ``reset_stable_s``
    (0.1 s here) and the next jump comes 0.2 s later. The latency is from the jumped sample's receive
    stamp to the first zero setpoint the simulated autopilot received after it.
    """
    import asyncio
    import tempfile
    import threading

    from companion.config import parse_config
    from companion.runtime.app import App
    from hil.links import SimWorld

    with tempfile.TemporaryDirectory() as tmp:
        cfg = parse_config(
            {
                "flight_controller": {"url": "udpin://127.0.0.1:9"},
                "arm": {"port": "/dev/sim-arm"},
                # station keeping (a lemniscate restarted a hundred times wanders into the fence's floor)
                "trajectory": {
                    "approach": True,
                    "approach_speed": 0.5,
                    "trajectory": {"kind": "station", "point": [0.4, 0.0, 1.5], "duration": 600.0},
                },
                "log": {"dir": tmp},
                "status": {"socket": ""},
                "safety": {"reset_stable_s": 0.1},
            },
            "bench",
        )
        world = SimWorld(cfg, start_in_air=True, joints0=(0.0, 0.3, -0.3))
        app = App(cfg, world.flight, world.arm, links="sim", print_status=False)
        th = threading.Thread(target=lambda: asyncio.run(app.run()), daemon=True)
        th.start()

        def wait(state: str, timeout: float) -> bool:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if app.loop is not None and app.loop.status.state == state:
                    return True
                time.sleep(0.002)
            return False

        assert wait("ready", 10)
        time.sleep(0.1)
        world.flight.pilot_set_mode("offboard")
        assert wait("tracking", 3)
        world.flight.enable_reset_counter()
        time.sleep(0.5)
        lat, failsafes = [], 0
        for k in range(n):
            t_before = world.flight.latest().t_position
            world.flight.announce_reset(position_offset=[3.0 if k % 2 == 0 else -3.0, 0.0, 0.0])
            while world.flight.latest().t_position == t_before:
                time.sleep(0.001)
            arrival = world.flight.latest().t_position
            wait("holding", 1.0)
            wait("tracking", 2.0)
            zero = next((t for t, *sp in list(world.flight.sent) if t >= arrival and not any(sp)), None)
            if zero is not None:
                lat.append(zero - arrival)
            failsafes += app.loop is not None and app.loop.status.state == "failsafe"
            time.sleep(0.2)
        app.request_stop("bench")
        th.join(20)
        world.stop()
    return lat, failsafes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20000)
    args = ap.parse_args()
    cfg = load_config(example_path("sitl"))
    print(f"machine: {platform.machine()} {platform.processor() or ''}, python {platform.python_version()}")
    g = gates_cost(cfg, args.cycles)
    c = control_cost(cfg, args.cycles)
    print(f"gates per cycle:        p50 {pct(g, 50):7.1f} us  p99 {pct(g, 99):7.1f} us")
    print(f"control step ({cfg.control.compensator}):  p50 {pct(c, 50):7.1f} us  p99 {pct(c, 99):7.1f} us")
    print(f"gates / control step (p50): {pct(g, 50) / pct(c, 50):.2f}; gates / 10 ms cycle: {pct(g, 50) / 1e4:.2%}")
    lat, states = [], set()
    for _ in range(100):
        dt, st = glitch_latency(cfg)
        lat.append(dt)
        states.add(st)
    print(
        f"glitch arrival -> hold setpoint sent (100 glitches, cycle run at once): p50 {pct(lat, 50):.0f} us, "
        f"p99 {pct(lat, 99):.0f} us, max {pct(lat, 100):.0f} us; states {sorted(states)}; "
        "in the running loop add up to one period waiting for the next cycle"
    )
    run, fs = running_latency(100)
    print(
        f"glitch arrival -> hold setpoint at the autopilot (running loop, 100 Hz, {len(run)} jumps): "
        f"p50 {pct(run, 50) / 1e3:.2f} ms, p99 {pct(run, 99) / 1e3:.2f} ms, max {pct(run, 100) / 1e3:.2f} ms; "
        f"{fs} failsafes"
    )


if __name__ == "__main__":
    main()
