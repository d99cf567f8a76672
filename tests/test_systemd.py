"""systemd/: the unit's settings, `systemd-analyze verify`, the sysusers user, the udev rule.

`systemd-analyze verify` runs on the unit file as it is, byte for byte, inside a
temporary root (``--root``) that holds what the unit needs: the ExecStart path
(a fake executable at /opt/aerial-companion/venv/bin/companion), the system's
own unit directory (sysinit.target, multi-user.target, ...) and the service user
created from systemd/aerial-companion.sysusers by ``systemd-sysusers --root``.
verify itself does not resolve ``User=`` (it passes with the user absent, checked
on systemd 252); the user is checked against the temporary root's /etc/passwd and
/etc/group instead. verify exits 0 on unknown keys and unparsable values (it only
warns), so any line it prints about the unit fails the test.

Skipped only when systemd-analyze is absent and CI is not set; in CI (CI=true) a
missing systemd-analyze fails: .ci/install-systemd.sh installs it.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SYSTEMD = ROOT / "systemd"
UNIT = SYSTEMD / "aerial-companion.service"
SYSUSERS = SYSTEMD / "aerial-companion.sysusers"
RULES = SYSTEMD / "99-aerial-companion.rules"
EXEC = "/opt/aerial-companion/venv/bin/companion"
CONFIG = "/etc/aerial-companion/config.toml"
IN_CI = os.environ.get("CI", "").lower() == "true"


# ---------------------------------------------------------------------- a small unit-file parser


def parse_unit(text: str) -> dict[str, list[tuple[str, str]]]:
    """``{section: [(key, value), ...]}`` in file order; duplicate keys kept (DeviceAllow=, Environment=).

    systemd's syntax: ``#``/``;`` comment lines, ``[Section]`` headers, ``Key=value``
    with whitespace around ``=`` ignored, a trailing backslash continues the line.
    """
    out: dict[str, list[tuple[str, str]]] = {}
    section = None
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not pending and (not line or line[0] in "#;"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line, pending = pending + line, ""
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            out.setdefault(section, [])
            continue
        assert section is not None, f"setting outside a section: {line!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not a Key=value line: {line!r}"
        out[section].append((key.strip(), value.strip()))
    return out


def values(unit: dict, section: str, key: str) -> list[str]:
    """Every value of ``key`` (an empty assignment resets the list, as systemd does)."""
    vals: list[str] = []
    for k, v in unit.get(section, []):
        if k == key:
            vals = [] if v == "" else vals + [v]
    return vals


def last(unit: dict, section: str, key: str) -> str | None:
    found = [v for k, v in unit.get(section, []) if k == key]
    return found[-1] if found else None


def seconds(span: str) -> float:
    """A systemd time span ("2", "90s", "500ms", "2min") [s]."""
    m = re.fullmatch(r"\s*([\d.]+)\s*(ms|s|sec|min|m)?\s*", span)
    assert m, f"unparsable time span {span!r}"
    return float(m.group(1)) * {"ms": 1e-3, "s": 1, "sec": 1, "min": 60, "m": 60, None: 1}[m.group(2)]


@pytest.fixture(scope="module")
def unit() -> dict:
    return parse_unit(UNIT.read_text())


# ---------------------------------------------------------------------- the settings the issue asks for


def test_start_up_and_notify(unit):
    s = "Service"
    assert last(unit, s, "Type") == "notify"
    assert last(unit, s, "NotifyAccess") == "main"
    assert last(unit, s, "ExecStart") == f"{EXEC} run --config {CONFIG}"
    # long enough for the imports on a Pi; READY=1 does not wait for the flight controller
    assert 30 <= seconds(last(unit, s, "TimeoutStartSec")) <= 300
    assert 10 <= seconds(last(unit, s, "TimeoutStopSec")) <= 60


def test_watchdog(unit):
    wd = seconds(last(unit, "Service", "WatchdogSec"))
    assert wd == 2.0
    # above the longest pause the process may have (a full GC: 73 ms) with a wide margin
    assert wd >= 10 * 0.073
    assert last(unit, "Service", "WatchdogSignal") in (None, "SIGABRT")  # tracebacks via faulthandler
    assert "PYTHONFAULTHANDLER=1" in values(unit, "Service", "Environment")


def test_restart_policy(unit):
    s = "Service"
    assert last(unit, s, "Restart") == "on-failure"
    assert seconds(last(unit, s, "RestartSec")) == 2.0
    # longer than PX4's default COM_OF_LOSS_T (1 s): PX4 has left offboard before the new process streams
    assert seconds(last(unit, s, "RestartSec")) > 1.0
    assert values(unit, s, "RestartPreventExitStatus") == ["2"]
    # the start limit is read from [Unit] (StartLimitIntervalSec= in [Service] is not a setting there)
    assert last(unit, s, "StartLimitIntervalSec") is None and last(unit, s, "StartLimitBurst") is None
    interval = seconds(last(unit, "Unit", "StartLimitIntervalSec"))
    burst = int(last(unit, "Unit", "StartLimitBurst"))
    assert interval >= 60 and 2 <= burst <= 10


def test_ordering_after_the_arm_device_without_binding_to_it(unit):
    u = "Unit"
    assert "dev-dynamixel.device" in " ".join(values(unit, u, "After")).split()
    assert "dev-dynamixel.device" in " ".join(values(unit, u, "Wants")).split()
    for hard in ("BindsTo", "Requires", "Requisite", "PartOf"):
        assert not values(unit, u, hard), f"{hard}= would stop the service on a USB glitch mid-flight"
    # serial flight controller by default: no network ordering (only for UDP, in a drop-in)
    assert "network-online.target" not in " ".join(values(unit, u, "After") + values(unit, u, "Wants"))
    assert values(unit, "Install", "WantedBy") == ["multi-user.target"]


def test_user_and_privileges(unit):
    s = "Service"
    assert last(unit, s, "User") == "aerial-companion"
    assert last(unit, s, "Group") == "aerial-companion"
    assert values(unit, s, "SupplementaryGroups") == ["dialout"]
    assert last(unit, s, "DynamicUser") in (None, "no")
    # empty bounding set: systemd applies Nice/OOMScoreAdjust/rlimits as root before changing user
    assert last(unit, s, "CapabilityBoundingSet") == ""
    assert values(unit, s, "CapabilityBoundingSet") == []
    assert values(unit, s, "AmbientCapabilities") == []
    assert last(unit, s, "NoNewPrivileges") == "yes"


def test_paths_follow_the_fhs(unit):
    s = "Service"
    assert last(unit, s, "ConfigurationDirectory") == "aerial-companion"  # /etc/aerial-companion
    assert last(unit, s, "LogsDirectory") == "aerial-companion"  # /var/log/aerial-companion
    assert last(unit, s, "StateDirectory") == "aerial-companion"  # /var/lib/aerial-companion
    assert not values(unit, s, "ReadWritePaths"), "only the log and state directories are writable"
    assert "PYTHONUNBUFFERED=1" in values(unit, s, "Environment")
    # the shipped airframe config writes its logs where LogsDirectory= points and opens /dev/dynamixel
    cfg = tomllib.loads((ROOT / "companion" / "configs" / "airframe.toml").read_text())
    assert cfg["log"]["dir"] == "/var/log/aerial-companion"
    assert cfg["arm"]["port"] == "/dev/dynamixel"
    # ExecStart's program is the package's console script
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert Path(EXEC).name in scripts


def test_hardening(unit):
    s = "Service"
    want = {
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "PrivateDevices": "no",  # the serial devices must be visible
        "DevicePolicy": "closed",
        "ProtectKernelTunables": "yes",
        "ProtectKernelModules": "yes",
        "ProtectControlGroups": "yes",
        "RestrictRealtime": "no",  # the control thread's SCHED_FIFO
        "RestrictSUIDSGID": "yes",
        "LockPersonality": "yes",
        "MemoryDenyWriteExecute": "no",  # ctypes callbacks of mavsdk
    }
    for key, value in want.items():
        assert last(unit, s, key) == value, f"{key}={last(unit, s, key)}, expected {value}"
    assert sorted(last(unit, s, "RestrictAddressFamilies").split()) == ["AF_INET", "AF_INET6", "AF_UNIX"]
    allow = values(unit, s, "DeviceAllow")
    for dev in ("/dev/dynamixel", "char-ttyUSB", "char-ttyACM", "char-ttyAMA", "char-ttyTHS"):
        assert f"{dev} rw" in allow, f"DeviceAllow={dev} rw missing"
    assert len(allow) == 5, f"unexpected device access: {allow}"
    assert last(unit, s, "PrivateNetwork") in (None, "no")  # MAVLink over UDP
    assert last(unit, s, "PrivateUsers") in (None, "no")


def test_scheduling(unit):
    s = "Service"
    assert int(last(unit, s, "Nice")) == -10
    # the control thread asks for SCHED_FIFO priority 10 (companion/runtime/loop.py): RLIMIT_RTPRIO allows it
    # without a capability, and stays below the kernel's interrupt threads (FIFO 50 on PREEMPT_RT)
    rtprio = int(last(unit, s, "LimitRTPRIO"))
    assert 10 <= rtprio < 50
    # no process-wide real-time policy: the control thread would lower itself below its siblings
    # (see the comment in the unit); CPUAffinity is left to the board (commented out)
    assert last(unit, s, "CPUSchedulingPolicy") is None
    assert last(unit, s, "CPUAffinity") is None
    assert "#CPUAffinity=3" in UNIT.read_text()
    assert last(unit, s, "LimitMEMLOCK") == "infinity"


def test_every_setting_is_commented():
    """Each run of consecutive settings follows a comment line: the unit documents every setting."""
    lines = [x.strip() for x in UNIT.read_text().splitlines()]
    for i, line in enumerate(lines):
        is_setting = bool(line) and line[0] not in "#;[" and "=" in line
        starts_run = i == 0 or not lines[i - 1] or lines[i - 1].startswith("[")
        if is_setting and starts_run:
            raise AssertionError(f"line {i + 1}: {line!r} has no comment above it")


def test_sysusers_file():
    entries = [ln.split() for ln in SYSUSERS.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    kinds = {(e[0], e[1]) for e in entries}
    assert ("u", "aerial-companion") in kinds
    assert ("m", "aerial-companion") in kinds
    m = next(e for e in entries if e[0] == "m")
    assert m[2] == "dialout"
    u = next(e for e in entries if e[0] == "u")
    assert u[-1] == "/var/lib/aerial-companion"  # home = the unit's StateDirectory


# ---------------------------------------------------------------------- systemd's own tools


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        if IN_CI:
            pytest.fail(f"{name} is missing in CI: .ci/install-systemd.sh installs it (apt-get install systemd)")
        pytest.skip(f"{name} not installed (apt-get install systemd, or run .ci/install-systemd.sh)")
    return path


def _host_unit_dir() -> Path:
    for d in ("/usr/lib/systemd/system", "/lib/systemd/system"):
        if (Path(d) / "sysinit.target").exists():
            return Path(d)
    pytest.fail("no systemd unit directory with sysinit.target on this machine")


def _make_root(tmp_path: Path, unit_text: str, *, executable: bool = True) -> tuple[Path, Path]:
    """A temporary root with the unit in /etc/systemd/system, the system's units, and the ExecStart program."""
    root = tmp_path / "root"
    (root / "etc" / "systemd" / "system").mkdir(parents=True)
    shutil.copytree(_host_unit_dir(), root / "usr" / "lib" / "systemd" / "system", symlinks=True)
    if executable:
        exe = root / EXEC.lstrip("/")
        exe.parent.mkdir(parents=True)
        exe.write_text("#!/bin/sh\nexit 0\n")
        exe.chmod(0o755)
    path = root / "etc" / "systemd" / "system" / "aerial-companion.service"
    path.write_text(unit_text)
    return root, path


def _verify(root: Path, path: Path) -> tuple[int, list[str]]:
    exe = _tool("systemd-analyze")
    p = subprocess.run(
        [exe, "verify", "--man=no", f"--root={root}", str(path)], capture_output=True, text=True, timeout=120
    )
    out = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.strip()]
    ours = [ln for ln in out if "aerial-companion" in ln]
    return p.returncode, ours


def test_systemd_analyze_verify(tmp_path):
    root, path = _make_root(tmp_path, UNIT.read_text())
    rc, ours = _verify(root, path)
    assert rc == 0 and not ours, "systemd-analyze verify:\n" + "\n".join(ours)


def test_systemd_analyze_verify_would_catch_mistakes(tmp_path):
    """The check above is not vacuous: a missing ExecStart program fails; a misspelt key warns."""
    root, path = _make_root(tmp_path / "a", UNIT.read_text(), executable=False)
    rc, ours = _verify(root, path)
    assert rc != 0 and any("not executable" in ln for ln in ours), ours
    bad = UNIT.read_text().replace("ProtectHome=yes", "ProtectHome=yes\nProtectHomz=yes")
    root, path = _make_root(tmp_path / "b", bad)
    rc, ours = _verify(root, path)
    assert any("ProtectHomz" in ln for ln in ours), ours


def test_systemd_analyze_security_exposure(tmp_path):
    """`systemd-analyze security --offline` rates the unit's exposure; keep it at 2.5 or below ("OK")."""
    exe = _tool("systemd-analyze")
    root, path = _make_root(tmp_path, UNIT.read_text())
    p = subprocess.run(
        [exe, "security", "--offline=true", f"--root={root}", "--threshold=25", "--no-pager", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if "Unknown option" in p.stderr or "unrecognized option" in p.stderr:
        pytest.skip("systemd-analyze security --offline needs systemd >= 250")
    m = re.search(r"Overall exposure level for aerial-companion\.service:\s*([\d.]+)", p.stdout)
    assert m, p.stdout[-2000:] + p.stderr
    assert p.returncode == 0 and float(m.group(1)) <= 2.5, f"exposure {m.group(1)}\n{p.stdout[-3000:]}"


def test_sysusers_creates_the_user_in_dialout(tmp_path, unit):
    exe = _tool("systemd-sysusers")
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "usr" / "lib" / "sysusers.d").mkdir(parents=True)
    # a Debian-like start: root and the dialout group exist
    (root / "etc" / "passwd").write_text("root:x:0:0:root:/root:/bin/sh\n")
    (root / "etc" / "group").write_text("root:x:0:\ndialout:x:20:\n")
    shutil.copy(SYSUSERS, root / "usr" / "lib" / "sysusers.d" / "aerial-companion.conf")
    p = subprocess.run([exe, f"--root={root}"], capture_output=True, text=True, timeout=60)
    if p.returncode != 0 and os.geteuid() != 0:
        pytest.skip(f"systemd-sysusers --root needs root here: {p.stderr.strip()}")
    assert p.returncode == 0, p.stderr
    passwd = {ln.split(":")[0]: ln.split(":") for ln in (root / "etc" / "passwd").read_text().splitlines()}
    group = {ln.split(":")[0]: ln.split(":") for ln in (root / "etc" / "group").read_text().splitlines()}
    user = last(unit, "Service", "User")
    assert user in passwd
    entry = passwd[user]
    assert int(entry[2]) < 1000, "a system user"
    assert entry[5] == "/var/lib/aerial-companion"
    assert entry[6].endswith("nologin")
    assert last(unit, "Service", "Group") in group
    assert group[user][2] == entry[3], "primary group of the same name"
    assert group["dialout"][2] == "20", "the existing dialout group is kept"
    assert user in group["dialout"][3].split(",")
    for g in values(unit, "Service", "SupplementaryGroups"):
        assert g in group


# ---------------------------------------------------------------------- the udev rule

_TOKEN = re.compile(r'\s*([A-Z_]+)(?:\{([^}]*)\})?\s*(==|!=|\+=|-=|:=|=)\s*"((?:[^"\\]|\\.)*)"\s*(?:,|$)')
_MATCH_ONLY = {
    "ACTION",
    "DEVPATH",
    "KERNEL",
    "KERNELS",
    "SUBSYSTEM",
    "SUBSYSTEMS",
    "DRIVER",
    "DRIVERS",
    "ATTRS",
    "TAGS",
    "TEST",
    "PROGRAM",
    "RESULT",
    "CONST",
    "SYSCTL",
}
_ASSIGN_OK = {"SYMLINK", "TAG", "GROUP", "MODE", "OWNER", "ENV", "ATTR", "RUN", "NAME", "OPTIONS", "LABEL", "GOTO"}


def parse_rules(text: str) -> list[list[tuple[str, str | None, str, str]]]:
    """Rules as lists of ``(key, attr, op, value)``; fails on anything the grammar does not cover."""
    rules = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line, pending = (pending + line).strip(), ""
        if not line or line.startswith("#"):
            continue
        pos, toks = 0, []
        while pos < len(line):
            m = _TOKEN.match(line, pos)
            assert m, f"cannot parse the rule at {line[pos : pos + 40]!r}"
            toks.append((m.group(1), m.group(2), m.group(3), m.group(4)))
            pos = m.end()
        rules.append(toks)
    return rules


def test_udev_rule():
    rules = parse_rules(RULES.read_text())
    assert len(rules) == 1
    rule = rules[0]
    for key, _attr, op, _value in rule:
        assert key in _MATCH_ONLY | _ASSIGN_OK, f"unknown udev key {key}"
        if key in _MATCH_ONLY:
            assert op in ("==", "!="), f"{key} can only be matched, not assigned ({op})"
    toks = {(k, a, op, v) for k, a, op, v in rule}
    for t in [
        ("SUBSYSTEM", None, "==", "tty"),
        ("ATTRS", "idVendor", "==", "0403"),  # FTDI
        ("ATTRS", "idProduct", "==", "6014"),  # FT232H (the U2D2)
        ("SYMLINK", None, "+=", "dynamixel"),
        ("TAG", None, "+=", "systemd"),  # -> dev-dynamixel.device
        ("GROUP", None, "=", "dialout"),
        ("MODE", None, "=", "0660"),
        ("ATTR", "device/latency_timer", "=", "1"),  # on the usb-serial parent of the tty
        ("ENV", "ID_MM_DEVICE_IGNORE", "=", "1"),
    ]:
        assert t in toks, f"missing {t}"
    # an "add"-only rule loses the symlink and the systemd tag on the first "change" event
    assert ("ACTION", None, "==", "add") not in toks
    assert ("ACTION", None, "!=", "remove") in toks


def test_udev_rule_with_udevadm_verify(tmp_path):
    udevadm = shutil.which("udevadm")
    if udevadm is None or subprocess.run([udevadm, "verify", "--help"], capture_output=True).returncode != 0:
        pytest.skip("udevadm verify needs systemd >= 254 (the rule is parsed by test_udev_rule)")
    p = subprocess.run(
        [udevadm, "verify", "--resolve-names=never", str(RULES)], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0, p.stdout + p.stderr
