"""Time the full stack: the unchanged onboard process against the world over the real wire.

The world (plant, PX4-like autopilot on UDP, Dynamixel bus emulator on a pty timed at the
configured 1 Mbps) runs in this process on SCHED_FIFO where permitted, as ``python -m
hil.world`` does; ``companion run`` with the SITL example (LSMC, 100 Hz) runs as a subprocess
through ``bench/_onboard_timed.py``, which only adds timestamps (cycle start, arm read done,
setpoint handed to MAVSDK's mavlink_direct) written to a JSON file at exit. The autopilot
stamps every setpoint's arrival (``time.monotonic()``, one clock for all processes).

1. A GroupSyncRead + GroupSyncWrite round trip through the pty (the arm link's ``read`` and
   ``write_velocity``), ``--roundtrips`` times, before any flight.
2. One flight at 100 Hz: take-off by the SITL policy, ``--seconds`` of tracking (default 60).
   Loop start lateness p50/p99/max; arm read done -> setpoint arrived at the autopilot; cycle
   start -> setpoint arrived; age of the newest telemetry at cycle start; CPU use of the
   onboard process; overruns.
3. The highest rate that holds with zero overruns: 100, 200, 250, 400 Hz for
   ``--rate-seconds`` (default 15) of tracking each.

0. A bare MAVSDK sender (``bench/_bare_send.py``: the same link, inline send, a plain sleep
   loop at 100 Hz) against the same kind of world: send -> arrival, the floor of the path.

Targets (issue 5): p99 lateness < 1 ms at 100 Hz; read done -> arrival p99 < 1 ms; cycle start
-> arrival p99 < 3 ms. Issue 14: read done -> arrival p99 within 2x of the bare sender's send ->
arrival p99 (same run); >= 400 Hz sustained with zero overruns.

Usage: python bench/bench_fullstack.py [--quick] [--seconds S] [--rate-seconds S] [--baud B]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.config import example_path, load_config  # noqa: E402
from companion.links.arm_dynamixel import DynamixelArmLink, set_sdk_latency_timer  # noqa: E402
from companion.links.config import BAUD_RATES  # noqa: E402
from companion.record import read_log  # noqa: E402
from hil.sitl import derived_config, dump_toml, steal_seconds  # noqa: E402
from hil.world import World, WorldConfig, make_realtime  # noqa: E402

BUS_BYTES_PER_CYCLE = 29 + 17 + 3 * 19  # Sync Write of Goal Velocity, Sync Read request, 3 status packets
RATES = (100, 200, 250, 400)  # 500 Hz: the config refuses it at 1 Mbps (3 servos need ~1 ms of bus per cycle)


def pct(x) -> str:
    x = np.asarray(x, dtype=float) * 1e3
    x = x[np.isfinite(x)]
    if not len(x):
        return "n/a"
    return f"{np.percentile(x, 50):7.3f} {np.percentile(x, 99):7.3f} {x.max():8.3f}"


def roundtrips(world: World, n: int, baud: int | None = None) -> np.ndarray:
    cfg = load_config(example_path("sitl"))
    if baud is not None:
        cfg = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, baud=baud))
    set_sdk_latency_timer(cfg.arm.latency_timer_ms)
    link = DynamixelArmLink(dataclasses.replace(cfg.arm, port=world.bus.path))
    link.open()
    try:
        link.configure(on_ground=True)
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            s = link.read()
            link.write_velocity(np.zeros(3))
            out.append(time.perf_counter() - t0 if s.ok else np.nan)
            time.sleep(0.002)
        return np.array(out)
    finally:
        link.close()


def fly(world: World, tmp: Path, rate_hz: int, track_s: float, inline: bool = False, baud: int | None = None) -> dict:
    """One flight of the onboard process; returns its timing figures (``baud``: the arm bus rate, default the SITL
    example's)."""
    ep = world.endpoints()
    data = derived_config(example_path("sitl"), ep["mavlink_url"], ep["arm_port"])
    data["control"]["rate_hz"] = rate_hz
    if baud is not None:
        data["arm"]["baud"] = baud
    data["flight_controller"]["setpoint_send"] = "inline" if inline else "thread"
    data["trajectory"]["trajectory"]["duration"] = track_s + 30.0
    tag = f"{rate_hz}{'i' if inline else ''}"
    data["log"]["dir"] = str(tmp / f"logs{tag}")
    config = tmp / f"bench{tag}.toml"
    config.write_text(dump_toml(data))
    stamps = tmp / f"stamps{tag}.json"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "bench" / "_onboard_timed.py"), str(stamps), "run", "--config", str(config)],
        cwd=tmp,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=_normal_priority,
    )
    lines: list[str] = []
    tracking_at = [None]

    def reader():
        for ln in iter(proc.stdout.readline, ""):
            lines.append(ln)
            if tracking_at[0] is None and "state -> tracking" in ln:
                tracking_at[0] = time.monotonic()

    threading.Thread(target=reader, daemon=True).start()
    deadline = time.monotonic() + 60.0
    while tracking_at[0] is None and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    if tracking_at[0] is None:
        proc.kill()
        raise SystemExit("onboard process never tracked:\n" + "".join(lines[-30:]))
    cpu0, wcpu0 = _cpu_s(proc.pid), _cpu_s(os.getpid())
    t_cpu0 = time.monotonic()
    time.sleep(track_s)
    dt_cpu = time.monotonic() - t_cpu0
    cpu, world_cpu = (_cpu_s(proc.pid) - cpu0) / dt_cpu, (_cpu_s(os.getpid()) - wcpu0) / dt_cpu
    t_stop = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    proc.wait(60)
    time.sleep(0.2)
    st = json.loads(stamps.read_text())
    log = read_log(next((tmp / f"logs{tag}").glob("*.mcap")))
    a = log.arrays()
    track = np.array([s == "tracking" for s in a["state"]])
    t_mono = log.meta["t0_monotonic_s"] + a["t"]
    window = track & (t_mono < t_stop - 0.5)
    overruns = next(
        (e["detail"]["timing"]["overruns"] for e in log.events if "timing" in (e.get("detail") or {})), None
    )
    # setpoint arrivals, matched to the cycle that sent them by time_boot_ms (= its send time in ms)
    sends = np.array(st["send"])  # (cycle start, read done, send) monotonic [s], per send_velocity call
    arr = [(d["time_boot_ms"], d["t_monotonic"]) for _, d in list(world.autopilot.setpoint_arrivals)]
    by_ms: dict[int, float] = {ms: t for ms, t in arr}
    cyc = np.array(st.get("cycles") or np.zeros((0, 2)), dtype=float).reshape(-1, 2)
    in_w = cyc[(cyc[:, 0] >= t_mono[window][0]) & (cyc[:, 0] <= t_mono[window][-1])]
    # the control thread's CPU per cycle over the window: its cycles, spin, idle work and waits
    control_cpu_per_cycle = (in_w[-1, 1] - in_w[0, 1]) / (len(in_w) - 1) if len(in_w) > 1 else float("nan")
    from_read, from_start, from_send, compute = [], [], [], []
    t0w, t1w = t_mono[window][0], t_mono[window][-1]
    for start, read_done, send in sends:
        if not (t0w <= start <= t1w):
            continue
        ms = int(send * 1000.0) & 0xFFFFFFFF  # send_velocity reads the clock again just after
        t_arr = by_ms.get(ms, by_ms.get(ms + 1))
        if t_arr is None or t_arr < send:
            continue
        from_read.append(t_arr - read_done)
        from_start.append(t_arr - start)
        from_send.append(t_arr - send)
        compute.append(send - read_done)
    return {
        "rate_hz": rate_hz,
        "inline": inline,
        "cycles": int(window.sum()),
        "lateness": a["lateness_s"][window],
        "loop_compute": a["compute_s"][window],
        "loop_io": a["io_s"][window],
        "telemetry_age": a["telemetry_age_s"][window],
        "from_read": np.array(from_read),
        "from_start": np.array(from_start),
        "from_send": np.array(from_send),
        "compute": np.array(compute),
        "matched": len(from_read),
        "cpu": cpu,
        "world_cpu": world_cpu,
        "control_cpu_per_cycle": control_cpu_per_cycle,
        "before_overrun": _before_overruns(a, window, 1.0 / rate_hz),
        "overruns": overruns,
        "read_failures": next(
            (e["detail"].get("arm_read_failures") for e in log.events if "timing" in (e.get("detail") or {})), None
        ),
    }


def bare(world: World, tmp: Path, seconds: float, rate_hz: int = 100) -> np.ndarray:
    """Send -> arrival of a bare MAVSDK sender (bench/_bare_send.py) against the same world [s]."""
    stamps = tmp / "bare.json"
    url = world.endpoints()["mavlink_url"]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "_bare_send.py"), url, str(seconds), str(rate_hz), str(stamps)],
        cwd=tmp,
        capture_output=True,
        text=True,
        preexec_fn=_normal_priority,
        timeout=seconds + 60.0,
    )
    if proc.returncode != 0:
        raise SystemExit("bare sender failed:\n" + proc.stderr[-2000:])
    sends = json.loads(stamps.read_text())["send"]
    by_ms = {d["time_boot_ms"]: d["t_monotonic"] for _, d in list(world.autopilot.setpoint_arrivals)}
    out = []
    for send in sends:
        ms = int(send * 1000.0) & 0xFFFFFFFF
        t_arr = by_ms.get(ms, by_ms.get(ms + 1))
        if t_arr is not None and t_arr >= send:
            out.append(t_arr - send)
    return np.array(out)


def _normal_priority() -> None:
    """In the onboard child: leave the world's SCHED_FIFO (inherited through fork), as under systemd."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _before_overruns(a: dict, window: np.ndarray, period_s: float) -> dict:
    """What the cycle before each overrun (a skipped deadline: a gap of >= 2 periods in the log) looked like."""
    deadline = a["t"][window] - a["lateness_s"][window]  # an overrun skips at least one deadline
    gap = np.flatnonzero(np.diff(deadline) > 1.5 * period_s)
    io, comp, late = a["io_s"][window], a["compute_s"][window], a["lateness_s"][window]
    if not len(gap):
        return {"n": 0}
    return {
        "n": int(len(gap)),
        "io_p50_s": float(np.median(io[gap])),
        "compute_p50_s": float(np.median(comp[gap])),
        "lateness_p50_s": float(np.median(late[gap])),
        "io_over_period": int(np.sum(io[gap] + comp[gap] > period_s)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="tracking time of the 100 Hz flight [s]")
    ap.add_argument("--rate-seconds", type=float, default=15.0, help="tracking time per rate of the sweep [s]")
    ap.add_argument("--roundtrips", type=int, default=2000)
    ap.add_argument("--quick", action="store_true", help="20 s flight, 8 s per rate, 500 round trips")
    ap.add_argument("--no-sweep", action="store_true", help="only the 100 Hz flight")
    ap.add_argument(
        "--baud",
        type=int,
        default=None,
        choices=BAUD_RATES,
        help="arm bus rate of the world and the onboard process (default: the SITL example's, 1 Mbps; the airframe "
        "may run 4 Mbps where its adapter allows, DESIGN.md)",
    )
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.rate_seconds, args.roundtrips = 20.0, 8.0, 500
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print(f"world: {make_realtime()}")
    cfg = load_config(example_path("sitl"))
    if args.baud is not None:
        cfg = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, baud=args.baud))
    steal0, t0 = steal_seconds(), time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench-fullstack-") as d:
        tmp = Path(d)
        with World(WorldConfig.from_companion_config(cfg, seed=0, boot_ready_s=0.5)) as world:
            rt = roundtrips(world, args.roundtrips, args.baud)
            print(f"\n1. GroupSyncRead + GroupSyncWrite through the pty at {cfg.arm.baud} baud, {len(rt)} round trips")
            print(f"   p50/p99/max [ms] {pct(rt)}; failed {int(np.sum(~np.isfinite(rt)))}")

        def one(rate: int, seconds: float, inline: bool = False) -> tuple[dict, dict]:
            with World(WorldConfig.from_companion_config(cfg, seed=0, boot_ready_s=0.5)) as world:
                r = fly(world, tmp, rate, seconds, inline, args.baud)
                return r, world.stats()

        with World(WorldConfig.from_companion_config(cfg, seed=0, boot_ready_s=0.5)) as world:
            base = bare(world, tmp, min(args.seconds, 20.0))
        flights = [one(100, args.seconds), one(100, args.seconds, inline=True)]
        print(
            f"\n2. flights at 100 Hz, {args.seconds:g} s of tracking each, LSMC; flight_controller.setpoint_send "
            '"thread" (the airframe default) | "inline" (the SITL config)'
        )
        print(
            "                                        p50     p99      max |     p50     p99      max  [ms]  target p99"
        )
        rows = [
            ("loop start lateness", "lateness", "< 1"),
            ("arm read done -> setpoint arrival", "from_read", "< 1"),
            ("cycle start -> setpoint arrival", "from_start", "< 3"),
            ("  of which read done -> send call", "compute", ""),
            ("  and send call -> arrival", "from_send", ""),
            ("telemetry age at cycle start", "telemetry_age", ""),
        ]
        for label, key, target in rows:
            print(f"   {label:34s}{pct(flights[0][0][key])} | {pct(flights[1][0][key])}  {target}")
        print(f"   bare MAVSDK send -> arrival (baseline)  {pct(base)}  ({len(base)} setpoints)")
        b99 = np.percentile(base, 99) if len(base) else float("nan")
        for (r, _st), what in zip(flights, ("sender thread", "inline"), strict=True):
            ratio = np.percentile(r["from_read"], 99) / b99 if len(r["from_read"]) else float("nan")
            print(
                f"   {what}: arm read done -> arrival p99 = {ratio:.2f}x the bare send -> arrival p99 (target <= 2); "
                f"load average {os.getloadavg()[0]:.2f}"
            )
        for (r, st), what in zip(flights, ("sender thread", "inline"), strict=True):
            print(
                f"   {what}: {r['cycles']} cycles, setpoints matched {r['matched']}, overruns {r['overruns']}, "
                f"arm reads failed {r['read_failures']}, onboard CPU {100 * r['cpu']:.0f}% of one core, "
                "world paused at most "
                f"{max(st['max_step_gap_s'], st['bus_max_pause_s']) * 1e3:.0f} ms"
            )
        runs = [flights[1]]
        if not args.no_sweep:
            runs += [one(rate, args.rate_seconds, inline=True) for rate in RATES[1:]]
        bus_s = BUS_BYTES_PER_CYCLE * 10 / cfg.arm.baud
        print(f"\n3. rates, {args.rate_seconds:g} s of tracking each, inline (100 Hz: the flight above)")
        print(
            f"   arm bus per cycle: {BUS_BYTES_PER_CYCLE} bytes = {bus_s * 1e3:.2f} ms at {cfg.arm.baud} baud (10 bits "
            f"a byte): {100 * bus_s * max(RATES):.0f} % of a {max(RATES)} Hz cycle, so it fits the wire (the bus "
            f"is full at {1 / bus_s:.0f} Hz; the config refuses a rate whose bus time is over half its period)"
        )
        print(
            "   rate   cycles  overruns  lateness p99  start->arrival p99  CPU  CPU/cycle  loop compute p50/p99"
            "  loop io p50/p99  servo answers late p50/p99  world CPU  control thread CPU/cycle  [ms; CPU/cycle in us]"
        )
        best = None
        for r, st in runs:
            p99 = np.percentile(r["lateness"], 99) * 1e3
            arr99 = np.percentile(r["from_start"], 99) * 1e3 if len(r["from_start"]) else float("nan")
            c50, c99 = np.percentile(r["loop_compute"], [50, 99]) * 1e3
            i50, i99 = np.percentile(r["loop_io"], [50, 99]) * 1e3
            la50, la99 = st["bus_answer_late_p50_s"] * 1e3, st["bus_answer_late_p99_s"] * 1e3
            print(
                f"   {r['rate_hz']:4d} {r['cycles']:8d} {r['overruns']!s:>9} {p99:13.3f} {arr99:19.3f} "
                f"{100 * r['cpu']:4.0f}% {1e6 * r['cpu'] / r['rate_hz']:7.0f} us {c50:9.3f} {c99:7.3f} "
                f"{i50:13.3f} {i99:7.3f} {la50:15.3f} {la99:7.3f} {100 * r['world_cpu']:8.0f}% "
                f"{1e6 * r['control_cpu_per_cycle']:15.0f} us"
            )
            b = r["before_overrun"]
            if b["n"]:
                print(
                    f"          the cycle before each of its {b['n']} skipped-deadline gaps: link I/O p50 "
                    f"{b['io_p50_s'] * 1e3:.3f} ms, compute p50 {b['compute_p50_s'] * 1e3:.3f} ms, lateness p50 "
                    f"{b['lateness_p50_s'] * 1e3:.3f} ms; I/O + compute over one period in {b['io_over_period']}"
                )
            if r["overruns"] == 0 and (best is None or r["rate_hz"] > best):
                best = r["rate_hz"]
        held = f"{best} Hz" if best else "none"
        print(f"   highest rate with zero overruns: {held} (target >= 400 Hz); load average {os.getloadavg()[0]:.2f}")
    steal1 = steal_seconds()
    if steal0 is not None and steal1 is not None:
        print(
            "\nhypervisor steal during the benchmark: "
            f"{100 * (steal1 - steal0) / (time.monotonic() - t0):.1f}% of a CPU"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
