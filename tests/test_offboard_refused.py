"""The SITL policy when the autopilot refuses offboard (issue 12 item 6): retry within a bound, then land.

The App with policy "sitl" against the in-process simulated links (hil.links), in real time, and the
simulated PX4's own refusal switch (hil.autopilot, fake clock).
"""

from __future__ import annotations

import time

from test_autopilot import FakeRig, cmd_long, set_mode_msg, velocity_setpoint
from test_runtime_loop import Run, make_cfg
from test_sitl_faults import Onboard, world  # noqa: F401 - fixture

from hil.autopilot import px4
from hil.links import SimWorld

RETRY_S = 0.5


def _sitl_run(tmp_path, retries: int) -> Run:
    cfg = make_cfg(tmp_path, policy="sitl", arming={"offboard_retries": retries, "offboard_retry_s": RETRY_S})
    assert (cfg.arming.offboard_retries, cfg.arming.offboard_retry_s) == (retries, RETRY_S)
    return Run(cfg, SimWorld(cfg))


def test_offboard_refused_for_ever_retries_then_lands_saying_why(tmp_path):
    retries = 2
    run = _sitl_run(tmp_path, retries)
    run.world.flight.refuse_offboard(-1)
    run.wait(lambda s: s.landed_state == "in_air", 20, "in the air")
    run.wait(lambda s: s.landed_state == "on_ground", 30, "landed again")
    assert run.stop() == 0
    refusals = run.world.flight.offboard_refusals
    assert len(refusals) == 1 + retries  # the first request and the retries, no more
    gaps = [b - a for a, b in zip(refusals, refusals[1:], strict=False)]
    assert all(RETRY_S <= g <= RETRY_S + 1.0 for g in gaps), gaps  # the configured wait apart
    cmds = [(name, ok) for _, name, ok in run.world.flight.commands]
    assert cmds[-1] == ("land", True) and ("start_offboard", True) not in cmds
    log = run.log()
    why = [e for e in log.events if e["detail"].get("cause") == "offboard_refused"]
    assert len(why) == 1 and why[0]["kind"] == "error"
    assert why[0]["reason"] == (
        f"sitl policy: offboard not entered after {1 + retries} request(s), {RETRY_S:g} s apart "
        "(last: PX4 refused offboard): landing"
    )
    assert any(e["reason"] == "command land (offboard refused): accepted" for e in log.events)
    assert not any(c["state"] == "tracking" for c in log.cycles)
    # the pilot reads why in the ground station (an error event is an ERROR STATUSTEXT)
    assert any(
        text.startswith("error: sitl policy: offboard not entered") for _, _, text in run.world.flight.status_texts
    )


def test_offboard_refused_twice_then_accepted_tracks(tmp_path):
    run = _sitl_run(tmp_path, retries=3)
    run.world.flight.refuse_offboard(2)
    run.wait(lambda s: s.state == "tracking", 30, "tracking")
    assert run.stop() == 0
    assert len(run.world.flight.offboard_refusals) == 2
    log = run.log()
    assert not any(e["detail"].get("cause") == "offboard_refused" for e in log.events)
    assert not any(name == "land" for _, name, _ in run.world.flight.commands)


def test_simulated_px4_refusal_switch():
    """hil.autopilot's switch: offboard by command refused (TEMPORARILY_REJECTED) while it is set, though
    setpoints stream; the pilot's switch is not affected; a count runs out."""
    r = FakeRig()
    try:
        r.send(set_mode_msg(4, 3))
        r.send(cmd_long(px4.CMD_COMPONENT_ARM_DISARM, 1.0))
        r.run(0.5, setpoint=velocity_setpoint(0, 0, 0))
        r.ap.commander.refuse_offboard = 2
        r.send(set_mode_msg(6))
        r.run(0.2, setpoint=velocity_setpoint(0, 0, 0))
        r.send(set_mode_msg(6))
        r.run(0.2, setpoint=velocity_setpoint(0, 0, 0))
        r.send(set_mode_msg(6))  # the third: accepted
        assert r.acks()[-3:] == [(176, px4.RESULT_TEMPORARILY_REJECTED)] * 2 + [(176, px4.RESULT_ACCEPTED)]
        assert r.ap.commander.user_mode.name == "OFFBOARD" and r.ap.commander.refuse_offboard == 0
    finally:
        r.close()


def test_over_the_wire_px4_refusing_offboard_makes_companion_run_land(world, tmp_path):  # noqa: F811
    """`companion run` (sitl.toml: 3 retries, 2 s apart) against the PX4-like autopilot over MAVLink, which
    refuses every offboard request: 4 requests, then a land command; the vehicle lands and disarms."""
    world.autopilot.commander.refuse_offboard = -1
    ob = Onboard(world, tmp_path)
    try:
        ob.wait_for("offboard not entered after 4 request(s), 2 s apart", 60.0)
        ob.wait_for("command land (offboard refused): accepted", 10.0)
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline and world.autopilot.state.armed:
            time.sleep(0.1)
        st = world.autopilot.state
        assert st.landed and not st.armed, st
    finally:
        ob.stop()
    log = ob.log()
    refused = [e for e in log.events if e["reason"].startswith("command enter offboard (hold streaming): ")]
    assert len(refused) == 4 and all(e["kind"] == "error" for e in refused), [e["reason"] for e in refused]
    assert not any(c["state"] == "tracking" for c in log.cycles)
