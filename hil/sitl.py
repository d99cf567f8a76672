"""``companion sitl``: a SITL dry run over the real wire.

Starts the world process (``hil.world``: plant, PX4-like autopilot on UDP,
Dynamixel bus emulator on a pty), then the unchanged onboard process
(``companion run``) with the SITL config, where only the autopilot URL and
the arm port differ (taken from the world's endpoints file). The SITL
arming policy arms, takes off and enters offboard once; the configured
trajectory is flown (default: the paper's lemniscate at 5x for 60 s) with
the onboard process's own status line as the progress display; at the end
it lands and both processes are stopped. `run_sitl` returns the flight log's
path; ``companion sitl`` (``companion.cli``) summarises it.

With ``--px4 URL`` a real PX4 SITL takes the simulated autopilot's place
(nothing of ours speaks MAVLink); the emulated arm is kept, with the bus
emulator's own integrator as the arm's plant.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ENDPOINT_TIMEOUT_S = 60.0
"""How long the world may take to announce its endpoints [s]: the rigid plant compiles its physics loop first
(7 s on a quiet 2-vCPU VM, more on a loaded one)."""


def dump_toml(d: dict, prefix: str = "") -> str:
    """A nested dict of scalars, lists and tables as TOML (enough for a companion config)."""
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = ("\n".join(lines) + "\n") if lines else ""
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n[{name}]\n" + dump_toml(v, name + ".")
    return out


def derived_config(cfg_path: str | Path, mavlink_url: str, arm_port: str) -> dict:
    """The config at ``cfg_path`` as a dict, with the world's MAVLink URL and arm port filled in
    (what the onboard process is started with; change more before ``dump_toml`` if needed)."""
    data = tomllib.loads(Path(cfg_path).read_text())
    data.setdefault("flight_controller", {})["url"] = mavlink_url
    data.setdefault("arm", {})["port"] = arm_port
    return data


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _wait_for_file(path: Path, proc: subprocess.Popen, timeout_s: float) -> dict:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if path.exists():
            return json.loads(path.read_text())
        if proc.poll() is not None:
            raise RuntimeError(f"the world process exited with code {proc.returncode} before announcing its endpoints")
        time.sleep(0.05)
    raise RuntimeError(f"the world process did not announce its endpoints within {timeout_s:g} s")


def _reader(stream, out: queue.Queue, echo: bool) -> None:
    for line in iter(stream.readline, ""):
        if echo:
            sys.stdout.write(line)
            sys.stdout.flush()
        out.put(line)
    out.put(None)


def _say(line: str, file=None) -> None:
    """One of ``companion sitl``'s own lines, folded to the console width (`companion.logging_setup.WIDTH`)."""
    from companion.logging_setup import wrap

    print(wrap(line), file=file if file is not None else sys.stdout, flush=True)


HOST_STALLED = "this machine did not keep real time"


def steal_seconds() -> float | None:
    """CPU time the hypervisor took from this VM, all CPUs, from /proc/stat [s] (None if unknown)."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def host_report(
    stats_path: Path, steal0: float | None, steal1: float | None, wall_s: float, stall_limit_s: float
) -> str:
    """One line on how well this machine kept time during the run ("" if nothing is known).

    Starts with `HOST_STALLED` when the world process itself paused longer than the onboard
    loop's stall limit: the emulated servos and autopilot went silent for that long, which no
    real servo or flight controller does.
    """
    parts = []
    try:
        st = json.loads(stats_path.read_text())
    except (OSError, ValueError):
        st = None
    if steal0 is not None and steal1 is not None and wall_s > 0:
        parts.append(f"hypervisor steal {100.0 * (steal1 - steal0) / wall_s:.1f}% of a CPU")
    if st is None:
        return "; ".join(parts)
    pause = max(st.get("max_step_gap_s", 0.0), st.get("bus_max_pause_s", 0.0))
    parts.insert(0, f"world paused at most {pause * 1e3:.0f} ms")
    line = "; ".join(parts)
    if pause > stall_limit_s:
        return f"{HOST_STALLED} ({line}; the onboard stall limit is {stall_limit_s * 1e3:.0f} ms)"
    return line


@dataclass(frozen=True)
class SitlRun:
    """Outcome of one SITL dry run, before its log is read.

    Attributes
    ----------
    exit_code : int
        0 the mission was tracked and the vehicle landed, 1 it was not (or the
        world failed, or no log was written), 2 a bad config.
    log_path : Path or None
        The flight log the onboard process wrote (None: none was written).
    host : str
        `host_report`'s line on how well this machine kept time ("" if unknown).
    """

    exit_code: int
    log_path: Path | None = None
    host: str = ""


def run_sitl(
    config: str | None,
    *,
    seed: int = 0,
    wind_kmh: float = 8.3,
    px4_url: str | None = None,
    timeout_s: float | None = None,
    quiet: bool = False,
    plant: str = "rigid",
    vehicle: str = "airframe",
    payload_kg: float = 0.0,
) -> SitlRun:
    """Fly one SITL dry run; the exit code so far and the flight log's path (summarised by the caller).

    ``plant``, ``vehicle``, ``payload_kg``: the world's plant (``hil.world.WorldConfig.plant``), by default
    the calibrated rigid airframe, as `companion sitl`'s; not used with ``px4_url`` (a real PX4 flies its own
    vehicle).
    """
    from hil.plant.base import check_plant, describe_plant

    try:
        check_plant(plant, vehicle, payload_kg)
    except ValueError as e:
        print(f"companion sitl: {e}", file=sys.stderr)
        return SitlRun(2)
    from companion.config import ConfigError, example_path, load_config

    cfg_path = Path(config) if config else example_path("sitl")
    try:
        cfg = load_config(cfg_path)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return SitlRun(2)
    tmp = Path(tempfile.mkdtemp(prefix="companion-sitl-"))
    endpoints = tmp / "world.json"
    world_stats = tmp / "world_stats.json"
    world_cmd = [
        sys.executable,
        "-m",
        "hil.world",
        "--endpoints",
        str(endpoints),
        "--config",
        str(cfg_path),
        "--seed",
        str(seed),
        "--wind",
        str(wind_kmh),
        "--stats",
        str(world_stats),
    ]
    if px4_url:
        world_cmd += ["--no-autopilot", "--plant", "model"]  # the world's plant is not flown: the fast one
    else:
        world_cmd += ["--plant", plant, "--vehicle", vehicle, "--payload", repr(float(payload_kg))]
    what = f"plant {describe_plant(plant, vehicle, payload_kg)}, autopilot, servo bus"
    _say(f"sitl: starting the world ({'emulated arm only, PX4 at ' + px4_url if px4_url else what})")
    world_log = open(tmp / "world.log", "w")  # a pipe nobody reads would fill and stall the world
    world = subprocess.Popen(world_cmd, stdout=world_log, stderr=subprocess.STDOUT, text=True)
    onboard = None
    t_start = time.monotonic()
    steal0 = steal_seconds()
    try:
        ep = _wait_for_file(endpoints, world, ENDPOINT_TIMEOUT_S)
        data = derived_config(cfg_path, px4_url or ep["mavlink_url"], ep["arm_port"])
        derived = tmp / "sitl.toml"
        derived.write_text(
            f"# derived from {cfg_path} by companion sitl: only the URL and the arm port differ\n" + dump_toml(data)
        )
        log_dir = Path(cfg.log.dir)
        before = set(log_dir.glob("*.mcap")) if log_dir.exists() else set()
        _say(f"sitl: autopilot {data['flight_controller']['url']}, arm {ep['arm_port']}; starting the onboard process")
        onboard = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(derived)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_reader, args=(onboard.stdout, lines, not quiet), daemon=True).start()
        flight_s = cfg.trajectory.mission().track_time
        limit = timeout_s if timeout_s is not None else flight_s + cfg.trajectory.table.get("station_time", 10.0) + 90.0
        tracked = landed = False
        while time.monotonic() - t_start < limit:
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            if re.match(r"companion: tracking\b", line):  # the status line (an event starts with "[t]")
                tracked = True
            if tracked and re.match(r"companion: landed\b", line) and "disarmed" in line:
                landed = True
                break
        status = "landed" if landed else ("did not land" if tracked else "never tracked")
        _say(f"sitl: flight {status} after {time.monotonic() - t_start:.0f} s; stopping the onboard process")
    except RuntimeError as e:
        _say(f"sitl: {e}", file=sys.stderr)
        return SitlRun(1)
    finally:
        if onboard is not None and onboard.poll() is None:
            onboard.send_signal(signal.SIGTERM)
            try:
                onboard.wait(timeout=30)
            except subprocess.TimeoutExpired:
                onboard.kill()
        if world.poll() is None:
            world.send_signal(signal.SIGTERM)
            try:
                world.wait(timeout=10)
            except subprocess.TimeoutExpired:
                world.kill()
        world_log.close()
    try:  # how well the world kept real time (explains a late servo)
        from hil.world import format_stats

        _say(f"sitl: world: {format_stats(json.loads(world_stats.read_text()))}")
    except (OSError, ValueError, KeyError):
        pass
    host = host_report(world_stats, steal0, steal_seconds(), time.monotonic() - t_start, cfg.timeouts.loop_stall_s)
    if host:
        _say(f"sitl: {host}")
    new = sorted(set(log_dir.glob("*.mcap")) - before, key=os.path.getmtime)
    if not new:
        print("sitl: no flight log was written", file=sys.stderr)
        return SitlRun(1, None, host)
    return SitlRun(0 if (tracked and landed) else 1, new[-1], host)
