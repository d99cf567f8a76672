"""The runtime under a fake NOTIFY_SOCKET: READY=1, WATCHDOG=1 from the loop's own tick, STATUS, stall."""

import asyncio
import re
import threading

from test_notify import NotifyCapture, check_watchdog_contract
from test_runtime_loop import StallingArmLink, make_cfg

from companion.notify import Notifier
from companion.runtime.app import App
from hil.links import SimWorld


def test_runtime_feeds_systemd_from_its_control_loop(tmp_path):
    cap = NotifyCapture.in_dir(tmp_path)
    cfg = make_cfg(tmp_path)
    world = SimWorld(cfg, start_in_air=True)
    arm = StallingArmLink(world.arm)
    app = App(cfg, world.flight, arm, links="sim", print_status=False)
    app.notifier = Notifier.from_env(cap.env(WATCHDOG_USEC="400000"))  # ping every 0.2 s
    runner = {}

    def start():
        runner["t"] = threading.Thread(target=lambda: runner.setdefault("code", asyncio.run(app.run())), daemon=True)
        runner["t"].start()

    def stall(seconds):
        for _ in range(200):  # the loop exists once the links are up
            if app.loop is not None:
                break
            threading.Event().wait(0.02)
        arm.stall_next_read(seconds)  # the control thread's next arm read blocks

    def stop():
        app.request_stop("test done")
        runner["t"].join(timeout=20)
        world.stop()

    try:
        # STATUS= follows every status line (1 Hz plus one per state change), so no fixed period here
        figures = check_watchdog_contract(
            cap, start, stall, stop, interval_s=0.2, rate_hz=cfg.control.rate_hz, status_period_s=None
        )
        print("\nwatchdog intervals:", figures)
    finally:
        cap.close()
    assert runner.get("code") == 0
    assert any(text.startswith("STOPPING=1") for _, _, text in cap.messages)
    status = [text for _, _, text in cap.messages if text.startswith("STATUS=")]
    assert (
        len(status) >= 3
        and any("standby" in x for x in status)
        and any(re.search(r" \| \w+, (armed|disarmed), \w+ \| tel ", x) for x in status)
    )
