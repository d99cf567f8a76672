"""`companion check`: the preflight against an emulated arm bus and a PX4 stand-in."""

import io
import re
import subprocess
import sys
from contextlib import redirect_stdout

import pytest
from px4_standin import Px4StandIn, free_udp_port

from companion.check import run_check
from companion.config import example_path
from hil.dxl_bus import BusEmulator


def _config(tmp_path, url: str, port: str) -> str:
    text = example_path("sitl").read_text()
    text = re.sub(r'^url = ".*"$', f'url = "{url}"', text, count=1, flags=re.M)
    text = re.sub(r'^port = ".*"$', f'port = "{port}"', text, count=1, flags=re.M)
    text = re.sub(r'^dir = ".*"$', f'dir = "{tmp_path / "logs"}"', text, count=1, flags=re.M)
    p = tmp_path / "check.toml"
    p.write_text(text)
    return str(p)


def _run(path, timeout_s=5.0):
    out = io.StringIO()
    with redirect_stdout(out):
        code = run_check(path, timeout_s=timeout_s)
    return code, out.getvalue()


@pytest.fixture()
def world():
    udp = free_udp_port()
    with Px4StandIn(udp, heartbeat_hz=5.0, position_hz=50.0) as st, BusEmulator(ids=(1, 2, 3), timing=False) as bus:
        for servo in bus.servos.values():
            servo.poke("operating_mode", 1)  # as `companion run` leaves them (factory default is 3, position)
        yield st, bus, f"udpin://127.0.0.1:{udp}"


def test_check_passes_against_the_emulated_world(world, tmp_path):
    _, bus, url = world
    code, out = _run(_config(tmp_path, url, bus.path))
    print(out)
    assert "FAIL" not in out.replace("preflight FAILED", "")
    assert code == 0 and "preflight passed" in out
    for item in (
        "flight controller found",
        "COM_OF_LOSS_T",
        "local position valid",
        "every servo answers",
        "servos in velocity mode",
        "joints within limits",
        "log directory writable",
    ):
        assert re.search(rf"PASS\s+{re.escape(item)}", out), item


def test_check_fails_on_servos_in_position_mode(tmp_path):
    udp = free_udp_port()
    with Px4StandIn(udp, heartbeat_hz=5.0, position_hz=50.0) as _st, BusEmulator(ids=(1, 2, 3), timing=False) as bus:
        code, out = _run(_config(tmp_path, f"udpin://127.0.0.1:{udp}", bus.path))
    assert code == 1
    assert re.search(r"FAIL\s+servos in velocity mode\s+servo \[1, 2, 3\] not in velocity mode", out)


def test_check_fails_on_a_missing_servo(tmp_path):
    udp = free_udp_port()
    with Px4StandIn(udp, heartbeat_hz=5.0) as _st, BusEmulator(ids=(1, 2), timing=False) as bus:
        code, out = _run(_config(tmp_path, f"udpin://127.0.0.1:{udp}", bus.path))
    assert code == 1
    assert re.search(r"FAIL\s+every servo answers\s+servo 3 does not answer", out)


def test_check_fails_on_a_missing_port(tmp_path):
    udp = free_udp_port()
    with Px4StandIn(udp, heartbeat_hz=5.0) as _st:
        code, out = _run(_config(tmp_path, f"udpin://127.0.0.1:{udp}", "/dev/does-not-exist"))
    assert code == 1
    assert re.search(r"FAIL\s+arm port\s+arm port /dev/does-not-exist does not exist", out)
    assert "fix:" in out


def test_check_fails_on_a_bad_config_with_exit_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[control]\nrate_hz = 1000\n[flight_controller]\nurl = "udpin://127.0.0.1:1"\n')
    r = subprocess.run(
        [sys.executable, "-m", "companion", "check", "--config", str(p)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert "FAIL  config valid" in r.stdout and "control.rate_hz" in r.stdout


def test_check_passes_against_the_full_simulated_world(tmp_path):
    """The world process's autopilot and servo bus (hil.world), as `companion sitl` flies them."""
    from hil.world import World, WorldConfig

    with World(WorldConfig(wind_kmh=0.0, bus_timing=True)) as w:
        for servo in w.bus.servos.values():
            servo.poke("operating_mode", 1)
        ep = w.endpoints()
        code, out = _run(_config(tmp_path, ep["mavlink_url"], ep["arm_port"]), timeout_s=10.0)
    print(out)
    assert code == 0, out
    assert re.search(r"PASS\s+local position valid", out) and re.search(r"PASS\s+every servo answers", out)
