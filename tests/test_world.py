"""The world process: plant + simulated autopilot + servo bus, met through the real links."""

import asyncio
import json
import subprocess
import sys
import time

import numpy as np

from companion.config import example_path, load_config, parse_config
from companion.links.arm_dynamixel import DynamixelArmLink
from companion.links.flight_mavsdk import MavsdkFlightLink
from hil.world import World, WorldConfig


def test_real_links_meet_the_world():
    # ideal telemetry: this is about the links (the estimator's errors on the ground reach 0.5 m: test_world_estimator)
    with World(WorldConfig(wind_kmh=0.0, estimator=False)) as w:
        ep = w.endpoints()
        assert ep["mavlink_url"].startswith("udpin://127.0.0.1:") and ep["arm_port"].startswith("/dev/")

        async def flight():
            link = MavsdkFlightLink(ep["mavlink_url"])
            try:
                assert await link.connect(10.0)
                await link.start_telemetry(50)
                await asyncio.sleep(1.5)
                return link.latest()
            finally:
                await link.close()

        s = asyncio.run(flight())
        assert np.all(np.abs(s.position) < 0.2) and s.landed_state == "on_ground" and not s.armed
        cfg = load_config(example_path("sitl"))
        d = cfg.to_dict()
        d["arm"]["port"] = ep["arm_port"]
        arm = DynamixelArmLink(parse_config(d, "test").arm)
        arm.open()
        try:
            arm.configure(on_ground=True)
            q0 = arm.read().q
            for _ in range(30):  # 0.3 s of +0.5 rad/s on joint 1, talking every 10 ms (bus watchdog)
                arm.write_velocity(np.array([0.5, 0.0, 0.0]))
                arm.read()
                time.sleep(0.01)
            q1 = arm.read().q
        finally:
            arm.close()
        # the plant's joint 1 turned the way it was told (ticks, 0.229 rpm and mounting on the world's side)
        assert 0.08 < q1[0] - q0[0] < 0.25


def test_world_process_announces_its_endpoints(tmp_path):
    ep_file = tmp_path / "world.json"
    p = subprocess.Popen(
        # the fast plant: this is about the announcement (the rigid default compiles its physics first)
        [sys.executable, "-m", "hil.world", "--endpoints", str(ep_file), "--wind", "0", "--plant", "model"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        t_end = time.monotonic() + 30
        while not ep_file.exists() and time.monotonic() < t_end:
            time.sleep(0.05)
        data = json.loads(ep_file.read_text())
        assert data["pid"] == p.pid and data["arm_port"].startswith("/dev/")
    finally:
        p.terminate()
        assert p.wait(timeout=20) == 0
    assert not ep_file.exists()  # removed on a clean stop


_NO_COMPILE_AFTER_START = r"""
import sys, time
from numba.core.dispatcher import Dispatcher
from companion.config import example_path, load_config
from hil.world import World, WorldConfig


def loaded():
    # every compiled (or cache-loaded) signature of every numba function imported so far
    out = set()
    for mod in list(sys.modules.values()):
        for name, obj in list(vars(mod).items()) if mod is not None else ():
            if isinstance(obj, Dispatcher):
                out.update((obj.py_func.__qualname__, str(sig)) for sig in obj.signatures)
    return out


world = World(WorldConfig.from_companion_config(load_config(example_path("sitl")), seed=0, boot_ready_s=0.5))
before = loaded()
world.start()
t_end = time.monotonic() + 20.0
while world.steps < 200 and time.monotonic() < t_end:  # past the first gust block
    time.sleep(0.05)
world.stop()
after = loaded() - before
print(world.steps, sorted(after))
sys.exit(0 if world.steps >= 200 and not after else 1)
"""


def test_world_compiles_nothing_once_started():
    """A numba compile (or a load from its cache) in a world thread holds the GIL, for seconds when cold, and
    the bus thread then leaves the onboard process's pings unanswered: every kernel the running world calls is
    compiled or loaded by ``World.__init__``, before ``start``. A fresh process, so nothing is loaded already."""
    proc = subprocess.run([sys.executable, "-c", _NO_COMPILE_AFTER_START], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
