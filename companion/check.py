"""``companion check --config FILE``: the preflight, item by item, with the fix.

Connects to the flight controller and to the arm without moving anything
(no arming, no mode change, no servo EEPROM or torque writes) and reports
each item as PASS or FAIL with what to do about a failure, and as SKIP (with
why) an item that could not be checked because one it depends on failed.
Each fix is printed once. A serial flight-controller URL is opened first
(`check_serial_port`), so that a missing device or a permission problem is
named as such instead of "no autopilot found". Exit 0 only if every item
passes: flight is safe to attempt.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MIN_FREE_BYTES = 500 * 1024 * 1024  # a 10-minute log is ~100-150 MB


ARM_ITEMS = (
    "arm port",
    "every servo answers",
    "FTDI latency_timer 1 ms",
    "servos in velocity mode",
    "no servo hardware error",
    "joints within limits",
)
"""The arm's items, in order (an item is checked only if those before it could be)."""
FLIGHT_ITEMS = (
    "flight controller found",
    "COM_OF_LOSS_T (offboard loss timeout)",
    "COM_OBL_RC_ACT (offboard loss action)",
    "COM_RC_OVERRIDE",
    "local position valid",
)
"""The flight controller's items, in order."""
LOG_ITEMS = ("log directory writable", "log disk space")
SIGNING_ITEMS = ("MAVLink signing key file", "MAVLink signing on the wire")
"""MAVLink 2 signing: the key file, and what the autopilot's frames themselves show (flags, signatures)."""
BIND_ITEM = "MAVLink bind address"
SIGNING_WINDOW_S = 2.0
"""How long `check` listens to the raw link to tell signed frames from unsigned ones [s]."""

PROVISION_FIX = (
    "provision the key on the autopilot with SETUP_SIGNING (firmware with PX4-Autopilot PR 25284; PX4 1.14 has "
    "no signing), then check again (docs/airframe.md, MAVLink signing)"
)


@dataclass
class Item:
    """One line of the preflight: what, whether it passed, what was found, how to fix it.

    ``skipped``: not checked (``detail`` says why); it is not a pass.
    """

    name: str
    ok: bool
    detail: str
    fix: str = ""
    skipped: bool = False

    @property
    def verdict(self) -> str:
        """``PASS``, ``FAIL`` or ``SKIP``."""
        return "SKIP" if self.skipped else ("PASS" if self.ok else "FAIL")


def skipped(names, why: str) -> list[Item]:
    """SKIP items for ``names``: not checked because ``why``."""
    return [Item(n, False, f"not checked: {why}", skipped=True) for n in names]


def _split_hint(msg: str, default_fix: str) -> tuple[str, str]:
    """An ArmLinkError message ``"what: hint"`` -> (what, hint); the hint is printed once, as the fix."""
    what, sep, hint = msg.rpartition(": ")
    return (what, hint) if sep else (msg, default_fix)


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
            ),
            *skipped(LOG_ITEMS[1:], "the log directory is not writable"),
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
            if "does not answer" in msg:
                what, hint = _split_hint(msg, "check the servo's id, baud rate, power and cable")
                return [
                    Item("arm port", True, f"{cfg.arm.port} at {cfg.arm.baud} baud"),
                    Item("every servo answers", False, what, hint),
                    *skipped(ARM_ITEMS[2:], "not every servo answers"),
                ]
            what, hint = _split_hint(msg, f"check arm.port ({cfg.arm.port}) and the U2D2's cable")
            return [Item("arm port", False, what, hint), *skipped(ARM_ITEMS[1:], "the arm port did not open")]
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
    port_problem = check_serial_port(url)
    if port_problem is not None:
        return [port_problem, *skipped(FLIGHT_ITEMS[1:], "no flight controller link")]
    link = link_factory(cfg.flight_controller)
    items: list[Item] = []
    mavsdk_errors = _MavsdkErrors()
    try:
        with mavsdk_errors:
            found = await link.connect(timeout_s)
        if not found:
            why = getattr(link, "last_error", "") or ""
            cause = "; ".join(dict.fromkeys(mavsdk_errors.messages)) or why
            return [
                Item(
                    "flight controller found",
                    False,
                    f"no autopilot at {url} within {timeout_s:g} s" + (f" ({cause})" if cause else ""),
                    "check the cable/UART, the baud rate in the URL, MAV_x_CONFIG on PX4, mavlink-router",
                ),
                *skipped(FLIGHT_ITEMS[1:], "no flight controller found"),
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


def check_bind(fc) -> Item:
    """A ``udpin`` URL on every interface (0.0.0.0) takes MAVLink from any host: FAIL unless signing is on."""
    scheme, _, rest = fc.url.partition("://")
    host = rest.rpartition(":")[0]
    if scheme not in ("udpin", "udp", "tcpin"):
        return Item(BIND_ITEM, True, "serial link" if scheme == "serial" else f"{scheme}: MAVSDK contacts {host}")
    if host not in ("0.0.0.0", "::", "[::]", ""):
        return Item(BIND_ITEM, True, f"listens on {host} only")
    if fc.signing == "on":
        return Item(BIND_ITEM, True, f"listens on every interface ({fc.url}), but only signed frames count")
    return Item(
        BIND_ITEM,
        False,
        f"{fc.url} takes MAVLink from any host on the network, unauthenticated (signing off)",
        "use the serial link, or listen on 127.0.0.1 (mavlink-router) or the autopilot's interface address "
        "(docs/airframe.md, Wiring)",
    )


def check_signing(cfg, window_s: float = SIGNING_WINDOW_S) -> tuple[list[Item], bytes | None]:
    """The key file (signing on) and the autopilot's frames: signed with our key, another, or not at all.

    PX4 with signing configured but no key accepts and sends everything unsigned, so whether the link
    is signed is told by the frames themselves (the incompatibility flag and the signature), listened
    to for ``window_s`` before MAVSDK opens the link.

    Returns
    -------
    items : list of Item
        :data:`SIGNING_ITEMS`.
    key : bytes or None
        The key, when signing is on and the file is good.
    """
    from companion.links.signing import KeyFileError, observe, read_key_file

    fc = cfg.flight_controller
    key = None
    if fc.signing == "on":
        try:
            key = read_key_file(fc.signing_key_file)
        except KeyFileError as e:
            fix = (
                f"chmod 600 {fc.signing_key_file} (owned by the service user)"
                if "mode" in str(e) or "owned" in str(e)
                else f"put the 32-byte key in {fc.signing_key_file} (docs/airframe.md, MAVLink signing)"
            )
            return [
                Item(SIGNING_ITEMS[0], False, str(e), fix),
                *skipped(SIGNING_ITEMS[1:], "no usable signing key"),
            ], None
        items = [Item(SIGNING_ITEMS[0], True, f"{fc.signing_key_file} (32-byte key, owner-only)")]
    else:
        items = [Item(SIGNING_ITEMS[0], True, 'not used (flight_controller.signing = "off")')]
    if check_serial_port(fc.url) is not None:
        return [*items, *skipped(SIGNING_ITEMS[1:], "the serial port does not open")], key
    obs = observe(fc.url, key, window_s)
    name = SIGNING_ITEMS[1]
    if obs.error:
        return [*items, Item(name, False, obs.error, "check flight_controller.url (port in use? MAVSDK running?)")], key
    if obs.frames == 0:
        return [*items, Item(name, False, f"no MAVLink frames within {window_s:g} s", skipped=True)], key
    why_bad = ", ".join(f"{r} {n}" for r, n in obs.bad_reasons.items())
    seen = (
        f"{obs.frames} frames: {obs.signed} signed"
        + (
            f" ({obs.good} with our key, {obs.bad} not" + (f": {why_bad})" if why_bad else ")")
            if key is not None
            else ""
        )
        + f", {obs.unsigned} unsigned"
        + (f", {obs.mavlink1} MAVLink 1" if obs.mavlink1 else "")
    )
    if key is None:
        if obs.signed:
            items.append(
                Item(
                    name,
                    False,
                    f"the autopilot signs ({seen}) but signing is off: it will drop the companion's commands",
                    'set flight_controller.signing = "on" with the autopilot\'s key in signing_key_file',
                )
            )
        else:
            items.append(Item(name, True, f"unsigned, as configured ({seen}): the link is not authenticated"))
        return items, key
    if obs.good == obs.frames:
        items.append(Item(name, True, f"signed ({seen})"))
    elif obs.signed == 0:
        items.append(
            Item(
                name,
                False,
                f"the autopilot does not sign ({seen}): no key on it (PX4 without a key accepts everything) "
                "or firmware without signing",
                PROVISION_FIX,
            )
        )
    else:
        items.append(
            Item(
                name,
                False,
                f"not every frame verifies ({seen})",
                "give both ends the same key; find the sender of unsigned frames"
                if obs.unsigned
                else "the autopilot's signing timestamps are more than a minute behind this board's clock: check both "
                "clocks (GPS time on the autopilot, NTP here)"
                if set(obs.bad_reasons) == {"stale"}
                else "give both ends the same key",
            )
        )
    return items, key


SERIAL_FIX = {
    errno.ENOENT: "check the device name in flight_controller.url, that the UART is enabled (Raspberry Pi: "
    "enable_uart=1 and the dtoverlay in config.txt) or that the USB cable is plugged in",
    errno.EACCES: "add the service user to the dialout group (sudo usermod -aG dialout USER, then log in again) "
    "or give the port to that group with a udev rule",
    errno.EBUSY: "stop the other process using the port (mavlink-router, a serial console: systemctl status)",
}


def check_serial_port(url: str) -> Item | None:
    """For a ``serial://`` URL, a FAIL item naming why the port cannot be opened; None if it can (or not serial).

    MAVSDK itself only says "Connection failed" for these (the cause goes to its log).
    """
    if not url.startswith("serial://"):
        return None
    path = url[len("serial://") :].rsplit(":", 1)[0] if url.count(":") > 1 else url[len("serial://") :]
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as e:
        code = e.errno or 0
        what = {errno.ENOENT: "no such file", errno.EACCES: "permission denied", errno.EBUSY: "busy"}.get(
            code, e.strerror or str(e)
        )
        return Item(
            "flight controller found",
            False,
            f"cannot open the serial port {path}: {what}",
            SERIAL_FIX.get(code, "check the port and its permissions"),
        )
    os.close(fd)
    return None


class _MavsdkErrors(logging.Handler):
    """Collects MAVSDK's error messages while active (``with``): the cause MAVSDK logs but does not raise."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())

    def __enter__(self) -> _MavsdkErrors:
        logging.getLogger("mavsdk").addHandler(self)
        return self

    def __exit__(self, *exc) -> None:
        logging.getLogger("mavsdk").removeHandler(self)


def print_report(items: list[Item], stream=None) -> bool:
    """Print PASS/FAIL/SKIP per item (each fix once, under the first failure needing it); True when all pass."""
    from companion.logging_setup import wrap

    stream = stream if stream is not None else sys.stdout
    said: set[str] = set()
    for it in items:
        stream.write(wrap(f"{it.verdict}  {it.name:40s} {it.detail}", indent=47) + "\n")
        if not it.ok and not it.skipped and it.fix and it.fix not in said:
            stream.write(wrap(f"      fix: {it.fix}", indent=11) + "\n")
            said.add(it.fix)
    ok = all(i.ok for i in items)
    fails, skips = sum(not i.ok and not i.skipped for i in items), sum(i.skipped for i in items)
    stream.write(
        "preflight passed: flight is safe to attempt\n"
        if ok
        else f"preflight FAILED: {fails} item(s) to fix before flight"
        + (f", {skips} not checked (SKIP)" if skips else "")
        + "\n"
    )
    return ok


def config_fix(err) -> str:
    """The fix for a config that does not load (a ``ConfigError``): one that fits the problem."""
    problem = getattr(err, "problem", str(err))
    if problem.startswith("no such file"):
        return (
            "give the path of an existing config (--config): start from an example in companion/configs/ "
            "(airframe.toml, sitl.toml); the service reads /etc/aerial-companion/config.toml"
        )
    if problem.startswith("cannot read"):
        return "give a readable TOML file (--config), not a directory or a file of another user"
    if problem.startswith("not valid TOML"):
        return "correct the TOML syntax at the line and column given"
    if getattr(err, "key", ""):
        return f"edit {err.key} in the file"
    return "edit the file"


def run_check(config_path: str, flight_factory=None, arm_factory=None, timeout_s: float = 10.0) -> int:
    """The whole preflight; returns the exit code (0 safe, 1 an item failed, 2 bad config)."""
    from companion import logging_setup
    from companion.config import ConfigError, load_config

    logging_setup.configure(sys.stderr, logging.WARNING)  # MAVSDK's warnings and errors, as the companion's
    try:
        cfg = load_config(config_path)
    except ConfigError as e:
        items = [Item("config valid", False, str(e), config_fix(e))]
        items += skipped(LOG_ITEMS, "no valid config")
        items += check_clock()
        items += skipped(ARM_ITEMS + FLIGHT_ITEMS, "no valid config")
        print_report(items)
        return 2
    items = [Item("config valid", True, str(config_path))]
    items += check_log_dir(cfg.log.dir)
    items += check_clock()
    signing_items, key = check_signing(cfg)
    if flight_factory is None:
        from companion.links.flight_mavsdk import MavsdkFlightLink

        def flight_factory(fc):
            return MavsdkFlightLink(fc.url, command_timeout_s=fc.command_timeout_s, signing_key=key)

    if arm_factory is None:
        from companion.links.arm_dynamixel import DynamixelArmLink

        arm_factory = DynamixelArmLink
    items += check_arm(cfg, arm_factory)
    items += [check_bind(cfg.flight_controller), *signing_items]
    if cfg.flight_controller.signing == "on" and key is None:
        items += skipped(FLIGHT_ITEMS, "signing is on but the key file is not usable")
    else:
        items += asyncio.run(check_flight(cfg, flight_factory, timeout_s))
    return 0 if print_report(items) else 1
