"""The runtime's status to the ground station against the in-process simulated links (hil.links).

``SimFlightLink.send_status`` / ``send_named_value`` record what the control loop handed over, with
the time; the flight log says when the loop decided. Over the real wire: ``tests/test_sitl_gcs.py``.
"""

from __future__ import annotations

import time

import numpy as np
from test_runtime_loop import PERIOD, start_tracking, to_mono

from companion.record import EventRecord
from companion.runtime import gcs_status as gs


def test_failsafe_and_hold_texts_leave_in_the_cycle_that_decided_and_values_at_2_hz(tmp_path):
    # a stall is not what this test is about: a loaded machine's pauses must not turn holding into failsafe
    # (the servos' bus watchdog must outlast the stall limit: a config rule)
    run = start_tracking(tmp_path, track_s=1.5, timeouts={"loop_stall_s": 0.3}, arm={"bus_watchdog_ms": 400})
    flight = run.world.flight
    assert flight.pilot_set_mode("position")
    run.wait(lambda s: s.state == "holding", 3, "holding")
    assert flight.pilot_set_mode("offboard")
    run.wait(lambda s: s.state == "tracking", 3, "tracking again")
    time.sleep(0.5)
    flight.stop_telemetry()
    time.sleep(0.6)
    assert run.stop() == 0
    log = run.log()
    texts = list(flight.status_texts)
    got = {text: (t, sev) for t, sev, text in reversed(texts)}  # the first of each text
    evs = [e for e in log.events if e["kind"] in ("state", "failsafe")]
    firsts = [
        next(e for e in evs if e["state"] == "tracking"),
        next(e for e in evs if e["state"] == "holding"),
        [e for e in evs if e["state"] == "tracking"][1],
        next(e for e in evs if e["kind"] == "failsafe"),
    ]
    # on a loaded machine a stalled loop may come with the stale telemetry ("failsafe: loop stalled +1")
    assert "stale_telemetry" in firsts[3]["detail"]["triggers"], firsts[3]
    for ev, (sev, text) in zip(
        firsts,
        (
            (gs.INFO, "tracking: offboard entered"),
            (gs.NOTICE, "holding: pilot left offboard"),
            (gs.INFO, "tracking: offboard re-entered"),
            (gs.CRITICAL, None),
        ),
        strict=True,
    ):
        want = gs.event_text(EventRecord.from_dict(ev))
        assert want[0] == sev and (text is None or want[1] == text), want
        assert want[1] in got, (want, texts)
        # handed to the link within the cycle that made the event (the event's t is the cycle's start)
        assert 0.0 <= got[want[1]][0] - to_mono(log, ev["t"]) < PERIOD, want
        assert got[want[1]][1] == sev
    assert all(len(text) <= gs.TEXT_MAX for _, _, text in texts)
    values = list(flight.named_values)
    late = np.array([t for t, n, _ in values if n == "lateness"])
    assert len(late) > 5
    assert 0.45 < np.median(np.diff(late)) < 0.55  # 2 Hz
    ee = [v for _, n, v in values if n == "ee_err"]
    assert ee and all(0.0 <= v < 5.0 for v in ee)
    assert all(0.0 <= v < 0.05 for _, n, v in values if n == "lateness")
