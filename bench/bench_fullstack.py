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
from companion.links.arm_dynamixel import WIDE_READ_S, DynamixelArmLink, set_sdk_latency_timer  # noqa: E402
from companion.links.config import BAUD_RATES, BUS_BYTES_PER_CYCLE, WIDEST_CYCLE_BYTES  # noqa: E402
from companion.record import read_log  # noqa: E402
from hil.sitl import derived_config, dump_toml, steal_seconds  # noqa: E402
from hil.world import World, WorldConfig, make_realtime  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from _threads import GilWatch, name_threads, threads_sched  # noqa: E402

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


def fly(
    world: World,
    tmp: Path,
    rate_hz: int,
    track_s: float,
    inline: bool = False,
    baud: int | None = None,
    gil_watch: bool = False,
) -> dict:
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
        env={**os.environ, "BENCH_GIL_WATCH": "1"} if gil_watch else None,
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
    gil = GilWatch()
    if gil_watch:
        with gil:
            time.sleep(track_s)
    else:
        time.sleep(track_s)
    onboard_threads = threads_sched(proc.pid)
    dt_cpu = time.monotonic() - t_cpu0
    cpu, world_cpu = (_cpu_s(proc.pid) - cpu0) / dt_cpu, (_cpu_s(os.getpid()) - wcpu0) / dt_cpu
    t_stop = time.monotonic()
    world_threads = threads_sched()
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
        "parts": _cycle_parts(
            st,
            t_mono[window],
            a["lateness_s"][window],
            1.0 / rate_hz,
            np.array(list(world.bus.answer_times)),
            (t_mono, a["lateness_s"], a["state"], t_mono[window][0]),
            st.get("gil_events") or [],
        ),
        "overruns": overruns,
        "threads": (onboard_threads, world_threads),
        "gil": gil.top(),
        "onboard_gil": st.get("gil", ""),
        "events": [
            (float(e.get("t", np.nan)), str(e.get("kind", "")), str(e.get("reason", ""))[:90]) for e in log.events
        ],
        "t_window0": float(a["t"][window][0]),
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


_CHILD_CPUS: set[int] | None = None
"""With ``--split-cores``: the CPUs of the onboard process and the bare sender (the world keeps the others)."""


def _normal_priority() -> None:
    """In the onboard child: leave the world's SCHED_FIFO (inherited through fork), as under systemd."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if _CHILD_CPUS is not None:
        os.sched_setaffinity(0, _CHILD_CPUS)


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


def _cycle_parts(
    st: dict,
    t_cycles: np.ndarray,
    lateness: np.ndarray,
    period_s: float,
    answers: np.ndarray | None = None,
    whole: tuple | None = None,
    gil_events: list | None = None,
) -> dict:
    """Where the control thread's time and CPU go per cycle, and what the cycles before the skipped deadlines did.

    ``st``: the onboard stamps (``parts``: per cycle start, CPU, read start, read done, CPU, wide, end, CPU;
    ``idles``: per idle start, end, CPU, health reads); ``t_cycles``: the logged cycles' starts (monotonic [s]);
    ``answers``: the bus emulator's ``answer_times`` (request read, answer due, answer written); ``whole``: (cycle
    starts, lateness, state, tracking window start) of the whole flight, for the skipped deadlines outside the window.
    """
    parts_all = np.array(st.get("parts") or np.zeros((0, 8)), dtype=float).reshape(-1, 8)
    parts = np.array(st.get("parts") or np.zeros((0, 8)), dtype=float).reshape(-1, 8)
    idles = np.array(st.get("idles") or np.zeros((0, 4)), dtype=float).reshape(-1, 4)
    if len(parts) < 3 or not len(t_cycles):
        return {}
    parts = parts[(parts[:, 0] >= t_cycles[0] - 1e-3) & (parts[:, 0] <= t_cycles[-1] + 1e-3)]
    idles = idles[(idles[:, 0] >= t_cycles[0]) & (idles[:, 0] <= t_cycles[-1] + 1e-3)]
    n = len(parts)
    if n < 3:
        return {}
    start, read0, read1, wide, end = parts[:, 0], parts[:, 2], parts[:, 3], parts[:, 5] > 0, parts[:, 6]
    cpu_read = parts[:, 4] - parts[:, 1]  # cycle start -> read done: latest() + the arm read
    cpu_rest = parts[:, 7] - parts[:, 4]  # read done -> cycle end: compute, send, log, status
    total = (parts[-1, 1] - parts[0, 1]) / (n - 1)
    # the idle after each cycle (the first idle that starts at or after its end)
    j = np.clip(np.searchsorted(idles[:, 0], end - 1e-6), 0, max(len(idles) - 1, 0))
    has_idle = len(idles) > 0
    idle_dur = idles[j, 1] - idles[j, 0] if has_idle else np.zeros(n)
    idle_cpu = idles[j, 2] if has_idle else np.zeros(n)
    idle_health = idles[j, 3] > 0 if has_idle else np.zeros(n, dtype=bool)
    out = {
        "n": n,
        "wide_share": float(np.mean(wide)),
        "read_p50_wide_s": float(np.median((read1 - read0)[wide])) if wide.any() else float("nan"),
        "read_p50_narrow_s": float(np.median((read1 - read0)[~wide])),
        "cpu_read_us": 1e6 * float(np.mean(cpu_read)),
        "cpu_rest_us": 1e6 * float(np.mean(cpu_rest)),
        "cpu_idle_us": 1e6 * float(np.mean(idle_cpu[:-1])),
        "cpu_total_us": 1e6 * total,
        "cycle_p50_s": float(np.median(end - start)),
        "idle_health_p50_s": float(np.median(idle_dur[idle_health])) if idle_health.any() else float("nan"),
        "idle_health_max_s": float(np.max(idle_dur[idle_health])) if idle_health.any() else float("nan"),
        "health_share": float(np.mean(idle_health)),
    }
    # each read's request as the emulator saw it: read start -> request read by the bus thread, -> last answer
    # written, and answer written -> read done (the onboard side picking it up)
    m = np.zeros(n, dtype=bool)
    wake, written, pickup = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    if answers is not None and len(answers):
        answers = answers[np.argsort(answers[:, 0])]
        j = np.clip(np.searchsorted(answers[:, 0], read0), 0, len(answers) - 1)
        m = (answers[j, 0] >= read0) & (answers[j, 0] <= read1)
        wake[m] = answers[j[m], 0] - read0[m]
        written[m] = answers[j[m], 2] - read0[m]
        pickup[m] = read1[m] - answers[j[m], 2]
        out.update(
            bus_wake_s=np.nanpercentile(wake, [50, 99]),
            bus_written_s=np.nanpercentile(written, [50, 99]),
            bus_pickup_s=np.nanpercentile(pickup, [50, 99]),
        )
    if whole is not None:  # every skipped deadline of the flight: when, in which state, how long the gap was
        t_all, late_all, state_all, t_w0 = whole
        d_all = t_all - late_all
        g = np.flatnonzero(np.diff(d_all) > 1.5 * period_s)
        out["all_gaps"] = [(float(t_all[i] - t_w0), str(state_all[i]), float(d_all[i + 1] - d_all[i])) for i in g]
        if len(g) and len(parts_all):
            ka = np.clip(np.searchsorted(parts_all[:, 0], t_all[g] - 3e-4), 0, len(parts_all) - 1)
            out["all_gap_parts"] = [
                (float(parts_all[i, 6] - parts_all[i, 0]), float(parts_all[i, 3] - parts_all[i, 2])) for i in ka
            ]
    # the cycles before the skipped deadlines: a gap of >= 1.5 periods between logged deadlines
    deadline = t_cycles - lateness
    gap = np.flatnonzero(np.diff(deadline) > 1.5 * period_s)
    k = np.searchsorted(start, t_cycles[gap] - 3e-4)
    k = k[(k < n) & (np.abs(start[np.minimum(k, n - 1)] - t_cycles[gap]) < 1e-3)]
    if len(k):
        out.update(
            gap_n=int(len(k)),
            gap_wide=int(np.sum(wide[k])),
            gap_health=int(np.sum(idle_health[k])),
            gap_cycle_p50_s=float(np.median(end[k] - start[k])),
            gap_read_p50_s=float(np.median(read1[k] - read0[k])),
            gap_idle_p50_s=float(np.median(idle_dur[k])),
            gap_to_next_p50_s=float(np.median(start[np.minimum(k + 1, n - 1)] - end[k])),
            gap_gil=[
                [
                    (round(float(1e3 * (t - read0[i])), 2), round(1e3 * late, 2), where)
                    for t, late, where in gil_events or []
                    if read0[i] - 1e-3 <= t <= end[i] + 6e-3
                ]
                for i in k[:12]
            ],
            gap_bus=[
                (float(wake[i]), float(written[i]), float(pickup[i]), float(read1[i] - read0[i]), bool(m[i]))
                for i in k[:12]
            ],
        )
    return out


def main() -> int:
    name_threads()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="tracking time of the 100 Hz flight [s]")
    ap.add_argument("--rate-seconds", type=float, default=15.0, help="tracking time per rate of the sweep [s]")
    ap.add_argument("--roundtrips", type=int, default=2000)
    ap.add_argument("--quick", action="store_true", help="20 s flight, 8 s per rate, 500 round trips")
    ap.add_argument("--no-sweep", action="store_true", help="only the 100 Hz flight")
    ap.add_argument(
        "--gil-watch",
        action="store_true",
        help="a thread in the onboard process and one in the world that count where the others are when they get the "
        "GIL late (each adds 1000 wake-ups a second: diagnostics, not for the figures)",
    )
    ap.add_argument(
        "--rates",
        type=lambda s: tuple(int(x) for x in s.split(",")),
        default=None,
        help="only these rates of the sweep, e.g. 400 (no round trips, no 100 Hz flights, no bare sender)",
    )
    ap.add_argument(
        "--baud",
        type=int,
        default=None,
        choices=BAUD_RATES,
        help="arm bus rate of the world and the onboard process (default: the SITL example's, 1 Mbps; the airframe "
        "may run 4 Mbps where its adapter allows, DESIGN.md)",
    )
    ap.add_argument(
        "--split-cores",
        action="store_true",
        help="the world (this process: plant, autopilot, bus emulator) on CPU 0, the onboard process and the bare "
        "sender on the others: as if the world were another machine, which on an airframe it is (Linux only)",
    )
    args = ap.parse_args()
    if args.split_cores:
        global _CHILD_CPUS
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            raise SystemExit("--split-cores needs at least 2 CPUs")
        _CHILD_CPUS = set(cpus[1:])
        os.sched_setaffinity(0, {cpus[0]})  # the world's threads, started later, inherit it
    if args.quick:
        args.seconds, args.rate_seconds, args.roundtrips = 20.0, 8.0, 500
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print(f"world: {make_realtime()}")
    if _CHILD_CPUS is not None:
        print(f"cores split: world on CPU {sorted(os.sched_getaffinity(0))}, onboard on CPU {sorted(_CHILD_CPUS)}")
    cfg = load_config(example_path("sitl"))
    if args.baud is not None:
        cfg = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, baud=args.baud))
    steal0, t0 = steal_seconds(), time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench-fullstack-") as d:
        tmp = Path(d)

        def one(rate: int, seconds: float, inline: bool = False) -> tuple[dict, dict]:
            with World(WorldConfig.from_companion_config(cfg, seed=0, boot_ready_s=0.5)) as world:
                r = fly(world, tmp, rate, seconds, inline, args.baud, args.gil_watch)
                return r, world.stats()

        if args.rates:
            _print_rates([one(rate, args.rate_seconds, inline=True) for rate in args.rates], args.rate_seconds, cfg)
            return _print_steal(steal0, t0)
        with World(WorldConfig.from_companion_config(cfg, seed=0, boot_ready_s=0.5)) as world:
            rt = roundtrips(world, args.roundtrips, args.baud)
            print(f"\n1. GroupSyncRead + GroupSyncWrite through the pty at {cfg.arm.baud} baud, {len(rt)} round trips")
            print(f"   p50/p99/max [ms] {pct(rt)}; failed {int(np.sum(~np.isfinite(rt)))}")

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
        _print_rates(runs, args.rate_seconds, cfg)
    return _print_steal(steal0, t0)


def _print_steal(steal0: float | None, t0: float) -> int:
    steal1 = steal_seconds()
    if steal0 is not None and steal1 is not None:
        print(
            "\nhypervisor steal during the benchmark: "
            f"{100 * (steal1 - steal0) / (time.monotonic() - t0):.1f}% of a CPU"
        )
    return 0


def _print_rates(runs: list[tuple[dict, dict]], rate_seconds: float, cfg) -> None:
    """Section 3: per rate, the overruns and what the cycles are made of."""
    bus_s, widest_s = BUS_BYTES_PER_CYCLE * 10 / cfg.arm.baud, WIDEST_CYCLE_BYTES * 10 / cfg.arm.baud
    print(f"\n3. rates, {rate_seconds:g} s of tracking each, inline (100 Hz: the flight above)")
    print(
        f"   arm bus per cycle: {BUS_BYTES_PER_CYCLE} bytes = {bus_s * 1e3:.2f} ms at {cfg.arm.baud} baud (10 bits "
        f"a byte): {100 * bus_s * max(RATES):.0f} % of a {max(RATES)} Hz cycle, so it fits the wire (the bus "
        f"is full at {1 / bus_s:.0f} Hz); the widest cycle (one servo's health registers too, every "
        f"{1e3 * WIDE_READ_S / 3:.0f} ms) {WIDEST_CYCLE_BYTES} bytes = {widest_s * 1e3:.2f} ms, "
        f"{100 * widest_s * max(RATES):.0f} %: the config refuses a rate whose widest cycle is over half its period"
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
        print(f"          arm reads failed {r['read_failures']} (whole flight)")
        _print_parts(r["parts"])
        if r["onboard_gil"]:
            print(f"          world GIL watch (tracking window): {r['gil']}")
            print(f"          onboard GIL watch (SCHED_FIFO 8, whole run): {r['onboard_gil']}")
        gaps = r["parts"].get("all_gaps") or []
        if gaps:
            tg0, tg1 = gaps[0][0] + r["t_window0"], gaps[-1][0] + r["t_window0"]
            near = [e for e in r["events"] if tg0 - 2.0 <= e[0] <= tg1 + 0.5]
            print(
                f"          events from 2 s before the first skipped deadline ({tg0:.2f} s) to the last ({tg1:.2f} s): "
                + "; ".join(f"{t:.2f} {k} {why}" for t, k, why in near[:15])
            )
        for who, th in zip(("onboard", "world"), r["threads"], strict=True):
            busy = sorted(th, key=lambda x: -x[2])[:6]
            print(
                f"          {who} threads since start (name, policy, CPU s, run-queue wait s, slices): "
                + ", ".join(f"{n} {pol} {run * 1e-9:.2f} {wait * 1e-9:.2f} {sl}" for n, pol, run, wait, sl in busy)
            )
        if r["overruns"] == 0 and (best is None or r["rate_hz"] > best):
            best = r["rate_hz"]
    held = f"{best} Hz" if best else "none"
    print(f"   highest rate with zero overruns: {held} (target >= 400 Hz); load average {os.getloadavg()[0]:.2f}")


def _print_parts(p: dict) -> None:
    """The control thread's time and CPU per cycle by part, and the cycles before the skipped deadlines."""
    if not p:
        return
    ms = 1e3
    print(
        f"          control thread CPU/cycle {p['cpu_total_us']:.0f} us = read {p['cpu_read_us']:.0f} + rest of the "
        f"cycle {p['cpu_rest_us']:.0f} + idle {p['cpu_idle_us']:.0f} + sleep/spin/warm "
        f"{p['cpu_total_us'] - p['cpu_read_us'] - p['cpu_rest_us'] - p['cpu_idle_us']:.0f}; cycle p50 "
        f"{p['cycle_p50_s'] * ms:.3f} ms; arm read p50 {p['read_p50_narrow_s'] * ms:.3f} ms, with the health "
        f"registers of one servo {p['read_p50_wide_s'] * ms:.3f} ms ({100 * p['wide_share']:.1f} % of cycles); "
        f"idle with a read_health p50/max {p['idle_health_p50_s'] * ms:.3f}/{p['idle_health_max_s'] * ms:.3f} ms "
        f"({100 * p['health_share']:.1f} % of cycles)"
    )
    if p.get("gap_n"):
        print(
            f"          of the {p['gap_n']} cycles before a skipped deadline: {p['gap_wide']} read the health "
            f"registers, {p['gap_health']} were followed by a read_health; their cycle p50 "
            f"{p['gap_cycle_p50_s'] * ms:.3f} ms (arm read {p['gap_read_p50_s'] * ms:.3f}), idle after p50 "
            f"{p['gap_idle_p50_s'] * ms:.3f} ms, end -> next cycle start p50 {p['gap_to_next_p50_s'] * ms:.3f} ms"
        )
        print(
            "          their reads (read start -> request read by the emulator / answer written / answer written -> "
            "read done / read [ms]; '-' no answer in the read): "
            + ", ".join(
                f"{a * ms:.2f}/{b * ms:.2f}/{c * ms:.2f}/{d * ms:.2f}" if ok else f"-/{d * ms:.2f}"
                for a, b, c, d, ok in p["gap_bus"]
            )
        )
    for i, ev in enumerate(p.get("gap_gil") or []):
        if ev:
            print(f"          gap cycle {i}: onboard GIL watch late (ms after read start, late ms, others): {ev[:3]}")
    if p.get("all_gaps"):
        print(
            f"          every skipped deadline of the flight ({len(p['all_gaps'])}; t from the window's start [s], "
            "state, gap between logged deadlines [ms], that cycle / its arm read [ms]): "
            + ", ".join(
                f"{t:.2f} {s[:5]} {gp * ms:.1f} ({c * ms:.2f}/{r * ms:.2f})"
                for (t, s, gp), (c, r) in zip(
                    p["all_gaps"][:20], p.get("all_gap_parts", [(np.nan, np.nan)] * 20), strict=False
                )
            )
        )
    if "bus_wake_s" in p:
        w, b, c = p["bus_wake_s"] * ms, p["bus_written_s"] * ms, p["bus_pickup_s"] * ms
        print(
            f"          every read p50/p99 [ms]: read start -> request read by the emulator {w[0]:.3f}/{w[1]:.3f}, -> "
            f"answer written {b[0]:.3f}/{b[1]:.3f}; answer written -> read done {c[0]:.3f}/{c[1]:.3f}"
        )


if __name__ == "__main__":
    sys.exit(main())
