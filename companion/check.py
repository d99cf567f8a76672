"""``companion check --config FILE``: the preflight, item by item, with the fix.

Connects to the flight controller and to the arm without moving anything
(no arming, no mode change, no servo EEPROM or torque writes) and reports
each item as PASS or FAIL with what to do about a failure. Exit 0 only if
every item passes: flight is safe to attempt.
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MIN_FREE_BYTES = 500 * 1024 * 1024  # a 10-minute log is ~100-150 MB


@dataclass
class Item:
    """One line of the preflight: what, whether it passed, what was found, how to fix it."""

    name: str
    ok: bool
    detail: str
    fix: str = ""


def check_log_dir(path: str) -> list[Item]:
    """The log directory exists (or can be created), is writable and has room."""
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".companion-check-{os.getpid()}"
        probe.write_bytes(b"x")
        probe.unlink()
    except OSError as e:
        return [
            Item(
                "log directory writable",
                False,
                f"{d}: {e.strerror or e}",
                f"create {d} writable by the service user (systemd: LogsDirectory=aerial-companion)",
            )
        ]
    free = shutil.disk_usage(d).free
    return [
        Item("log directory writable", True, str(d)),
        Item(
            "log disk space",
            free >= MIN_FREE_BYTES,
            f"{free / 2**30:.1f} GiB free in {d}",
            f"free at least {MIN_FREE_BYTES / 2**20:.0f} MiB (old logs: {d}/*.mcap)",
        ),
    ]


def check_clock() -> list[Item]:
    """The wall clock is plausible (logs are named and aligned by it)."""
    year = time.gmtime().tm_year
    ok = year >= 2024
    return [
        Item(
            "system clock",
            ok,
            time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
            "set the clock (NTP, or GPS time via the flight controller); logs are named by it",
        )
    ]


def check_arm(cfg, link_factory) -> list[Item]:
    """Port, every servo, velocity mode, joint limits, hardware errors, FTDI latency (read-only)."""
    from companion.links import ArmLinkError

    items: list[Item] = []
    link = link_factory(cfg.arm)
    try:
        try:
            link.open()
        except ArmLinkError as e:
            msg = str(e)
            name = "every servo answers" if "does not answer" in msg else "arm port"
            return [Item(name, False, msg, msg.split(": ", 1)[-1])]
        items.append(Item("arm port", True, f"{cfg.arm.port} at {cfg.arm.baud} baud"))
        items.append(Item("every servo answers", True, f"ids {list(cfg.arm.ids)}"))
        warn = [w for w in getattr(link, "warnings", []) if "latency_timer" in w]
        items.append(
            Item(
                "FTDI latency_timer 1 ms",
                not warn,
                warn[0] if warn else "1 ms (or not an FTDI adapter)",
                "install systemd/99-aerial-companion.rules (sets latency_timer to 1) and replug the U2D2",
            )
        )
        info = link.inspect() if hasattr(link, "inspect") else {}
        bad_mode = [i for i, v in info.items() if v["operating_mode"] != 1]
        items.append(
            Item(
                "servos in velocity mode",
                not bad_mode,
                "all in Operating Mode 1" if not bad_mode else f"servo {bad_mode} not in velocity mode",
                "start `companion run` once on the ground (it sets Operating Mode 1 with torque off)",
            )
        )
        hw = {i: v["hardware_error"] for i, v in info.items() if v["hardware_error"]}
        items.append(
            Item(
                "no servo hardware error",
                not hw,
                "none" if not hw else f"Hardware Error Status {hw}",
                "find the cause (overload, overheating, voltage) and power-cycle or REBOOT the servo",
            )
        )
        s = link.read()
        if not s.ok:
            items.append(Item("joints within limits", False, f"arm read failed: {s.error}", "check the bus"))
        else:
            lo, hi = np.asarray(cfg.arm.joint_min_rad), np.asarray(cfg.arm.joint_max_rad)
            out = [k + 1 for k in range(3) if not lo[k] <= s.q[k] <= hi[k]]
            items.append(
                Item(
                    "joints within limits",
                    not out,
                    "q = [" + ", ".join(f"{math.degrees(v):.1f}" for v in s.q) + "] deg",
                    f"move joint {out} inside [arm.joint_min_rad, arm.joint_max_rad] by hand (torque off)",
                )
            )
    finally:
        try:
            link.close()
        except Exception:  # noqa: BLE001
            pass
    return items


async def check_flight(cfg, link_factory, timeout_s: float = 10.0) -> list[Item]:
    """Flight controller found, offboard-related parameters, local position valid (read-only)."""
    url = cfg.flight_controller.url
    link = link_factory(cfg.flight_controller)
    items: list[Item] = []
    try:
        if not await link.connect(timeout_s):
            return [
                Item(
                    "flight controller found",
                    False,
                    f"no autopilot at {url} within {timeout_s:g} s",
                    "check the cable/UART, the baud rate in the URL, MAV_x_CONFIG on PX4, mavlink-router",
                )
            ]
        items.append(Item("flight controller found", True, url))
        loss = await link.read_param("COM_OF_LOSS_T")
        items.append(
            Item(
                "COM_OF_LOSS_T (offboard loss timeout)",
                loss is not None and 0 < loss <= 1.0,
                "unreadable" if loss is None else f"{loss:g} s",
                "set COM_OF_LOSS_T to 1.0 s or less on the flight controller",
            )
        )
        act = await link.read_param("COM_OBL_RC_ACT")
        items.append(
            Item(
                "COM_OBL_RC_ACT (offboard loss action)",
                act is not None,
                "unreadable"
                if act is None
                else {0: "0 Position", 1: "1 Altitude", 2: "2 Manual", 3: "3 Return", 4: "4 Land", 5: "5 Hold"}.get(
                    int(act), f"{act:g}"
                ),
                "check the parameter on the flight controller (0 Position, 4 Land or 5 Hold)",
            )
        )
        ovr = await link.read_param("COM_RC_OVERRIDE")
        # informational ("where readable"): the pilot's takeover is the mode switch, not stick movement
        items.append(
            Item(
                "COM_RC_OVERRIDE",
                True,
                "not readable on this autopilot" if ovr is None else f"{ovr:g} (bit 1: sticks take over offboard)",
            )
        )
        await link.start_telemetry(cfg.flight_controller.telemetry_rate_hz)
        t_end = time.monotonic() + 3.0
        s = link.latest()
        while time.monotonic() < t_end:
            s = link.latest()
            if np.all(np.isfinite(s.position)) and time.monotonic() - s.t_position < cfg.timeouts.telemetry_max_age_s:
                break
            await asyncio.sleep(0.05)
        age = time.monotonic() - s.t_position
        ok = bool(np.all(np.isfinite(s.position))) and age < cfg.timeouts.telemetry_max_age_s
        items.append(
            Item(
                "local position valid",
                ok,
                f"ENU [{', '.join(f'{v:.2f}' for v in s.position)}] m, age {age * 1e3:.0f} ms"
                if ok
                else "no fresh local position",
                "wait for the estimator (GPS/flow/mocap), check EKF2 in QGroundControl",
            )
        )
    finally:
        await link.close()
    return items


def print_report(items: list[Item], stream=None) -> bool:
    """Print PASS/FAIL per item (with the fix for each failure); True when all pass."""
    stream = stream if stream is not None else sys.stdout
    for it in items:
        stream.write(f"{'PASS' if it.ok else 'FAIL'}  {it.name:40s} {it.detail}\n")
        if not it.ok and it.fix:
            stream.write(f"      fix: {it.fix}\n")
    ok = all(i.ok for i in items)
    stream.write(
        "preflight passed: flight is safe to attempt\n"
        if ok
        else f"preflight FAILED: {sum(not i.ok for i in items)} item(s) to fix before flight\n"
    )
    return ok


def run_check(config_path: str, flight_factory=None, arm_factory=None, timeout_s: float = 10.0) -> int:
    """The whole preflight; returns the exit code (0 safe, 1 an item failed, 2 bad config)."""
    from companion.config import ConfigError, load_config

    try:
        cfg = load_config(config_path)
    except ConfigError as e:
        print_report([Item("config valid", False, str(e), "edit the file: the message names the key")])
        return 2
    items = [Item("config valid", True, str(config_path))]
    items += check_log_dir(cfg.log.dir)
    items += check_clock()
    if flight_factory is None:
        from companion.links.flight_mavsdk import MavsdkFlightLink

        def flight_factory(fc):
            return MavsdkFlightLink(fc.url, command_timeout_s=fc.command_timeout_s)

    if arm_factory is None:
        from companion.links.arm_dynamixel import DynamixelArmLink

        arm_factory = DynamixelArmLink
    items += check_arm(cfg, arm_factory)
    items += asyncio.run(check_flight(cfg, flight_factory, timeout_s))
    return 0 if print_report(items) else 1
