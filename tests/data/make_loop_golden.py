"""Write ``tests/data/loop_golden.npz``: the control loop's inputs and outputs as they were before
issue 10 split ``ControlLoop._cycle`` into named steps (the oracle of ``tests/test_runtime_steps.py``).

What it records
---------------
1. **A closed-loop run** of the *old* ``companion.runtime.loop.ControlLoop`` at 100 Hz against the
   in-process simulated links (``hil.links.SimWorld``, as ``companion run --sim``), pilot policy,
   vehicle in the air: ``standby`` (the yaw rate is withheld for 0.3 s: NaN in the inputs), ``ready``,
   ``tracking`` (the pilot enters offboard; LSMC on a lemniscate with its approach), ``holding`` (the
   pilot switches to hold), ``landed`` (the pilot lands; the arm is stowed; PX4 disarms and the torque
   goes off). Per cycle (prefix ``c_``):

   - inputs: the ``VehicleSample`` the loop read (``v_*``), the ``ArmSample`` (``a_*``), the run time
     ``t``, the telemetry ages and the stall the loop computed (``age_position``, ``age_attitude``,
     ``stall_s``) and the servo-health alarm it held (``health_alarm``);
   - outputs: the safety ``Observation`` (``obs_*``), the triggers, the state and phase, the setpoint
     sent to the vehicle (``sent``, NaN when nothing was sent) and the joint command (``goal``), and
     the ``CycleRecord`` fields (``rec_*``);

   plus the events, the loop's clock constants (``t0_ns``, ``mono_offset_s``) and the config as JSON.
   Inputs are captured at the links (wrappers around ``latest``/``read``/``send_velocity``/
   ``write_velocity``, control thread only), the observation by wrapping ``safety.check`` (so the
   ages are the exact floats the loop computed), the records and events by a capturing log writer.
2. **Random inputs of the pure helpers** (prefix ``u_``, seeded): the old ``_assemble``,
   ``predict_q``, ``_tilted_tip``, ``_fence_clamp`` (positions near the walls), ``_stow_command``,
   ``transform``, ``transform_dot`` and ``jacobian``, so every branch is covered whether or not the
   flight reached it.

Run it ONCE against the code before the refactor (commit 80cfad3), never against the refactored
code (the point is to compare the new steps with the old outputs)::

    git worktree add /tmp/old 80cfad3 && cd /tmp/old
    PYTHONPATH=/tmp/old python /path/to/tests/data/make_loop_golden.py /path/to/tests/data/loop_golden.npz

It needs the private names of the old loop (``_assemble``, ``_tilted_tip``, ``ControlLoop._fence_clamp``,
``_stow_command``); it takes ~15 s of real time and writes ~0.9 MB.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np

from companion.config import parse_config
from companion.control.estimate import predict_q
from companion.links.base import ArmSample, VehicleSample
from companion.model import ModelParams, jacobian, transform, transform_dot
from companion.runtime import loop as loop_mod
from companion.runtime import safety
from companion.runtime.loop import ControlLoop, _assemble, _tilted_tip
from hil.links import SimWorld

CONFIG = {
    "flight_controller": {"url": "udpin://127.0.0.1:9"},
    "arm": {"port": "/dev/sim-arm"},
    "control": {"rate_hz": 100.0, "compensator": "lsmc"},
    "trajectory": {
        "approach": True,
        "approach_speed": 0.5,
        "station_time": 1.0,
        "trajectory": {"kind": "lemniscate", "time_scale": 5.0, "duration": 30.0, "origin": [0.0, 0.0, 2.0]},
    },
    "timeouts": {"telemetry_max_age_s": 0.2, "servo_read_failures": 2, "loop_stall_s": 0.05},
    "arming": {"policy": "pilot", "takeoff_alt_m": 2.0},
}

V_FLOATS = ("t_position", "yaw", "yaw_rate", "roll", "pitch", "t_attitude", "t_status", "t_mode")
REC_VECS = ("xi_d", "xi_d_dot", "xi", "xi_tilde", "q", "mu", "mu_c", "mu_ref", "xi_tilt")


def _control() -> bool:
    return threading.current_thread().name == "control"


class Capture:
    """Everything the control thread read, saw and sent, in cycle order."""

    def __init__(self) -> None:
        self.v: list[VehicleSample] = []
        self.a: list[ArmSample] = []
        self.obs: list[tuple] = []
        self.sent: dict[int, tuple] = {}
        self.goal: dict[int, np.ndarray] = {}
        self.arm_calls: list[tuple[int, str]] = []
        self.records: list = []
        self.events: list[tuple[int, object]] = []

    @property
    def k(self) -> int:
        return len(self.v) - 1


class Flight:
    def __init__(self, inner, cap: Capture) -> None:
        self.inner, self.cap = inner, cap

    def latest(self) -> VehicleSample:
        s = self.inner.latest()
        if _control():
            self.cap.v.append(
                VehicleSample(**{**s.__dict__, "position": s.position.copy(), "velocity": s.velocity.copy()})
            )
        return s

    def send_velocity(self, *sp: float) -> None:
        if _control():
            self.cap.sent[self.cap.k] = tuple(float(x) for x in sp)
        self.inner.send_velocity(*sp)

    def __getattr__(self, name):
        return getattr(self.inner, name)


class Arm:
    def __init__(self, inner, cap: Capture) -> None:
        self.inner, self.cap = inner, cap

    def read(self) -> ArmSample:
        a = self.inner.read()
        self.cap.a.append(ArmSample(a.q.copy(), a.dq.copy(), a.t, a.ok, a.error, tuple(a.hardware_error)))
        return a

    def write_velocity(self, dq) -> bool:
        if _control():
            self.cap.goal[self.cap.k] = np.array(dq, dtype=float)
        return self.inner.write_velocity(dq)

    def torque_off(self) -> None:
        self.cap.arm_calls.append((self.cap.k, "torque_off"))
        self.inner.torque_off()

    def configure(self, on_ground: bool):
        self.cap.arm_calls.append((self.cap.k, "configure"))
        return self.inner.configure(on_ground)

    def __getattr__(self, name):
        return getattr(self.inner, name)


class Log:
    def __init__(self, cap: Capture) -> None:
        self.cap = cap

    def write_cycle(self, rec) -> None:
        self.cap.records.append(rec)

    def write_event(self, ev) -> None:
        self.cap.events.append((self.cap.k, ev))

    def write_servo_health(self, sample) -> None:
        pass


def run_loop(cap: Capture) -> tuple[ControlLoop, dict]:
    cfg = parse_config(CONFIG, "golden")
    world = SimWorld(cfg, start_in_air=True, joints0=(0.0, 0.3, -0.3))
    world.flight.inject_nan("yaw_rate")
    check = safety.check

    def checking(limits, obs):
        tr = check(limits, obs)
        if _control():
            cap.obs.append((obs, tr))
        return tr

    safety.check = checking
    loop = ControlLoop(cfg, Flight(world.flight, cap), Arm(world.arm, cap), Log(cap))
    try:
        loop.start()
        time.sleep(0.3)
        world.flight.clear_faults()
        _wait(loop, "ready", 3.0)
        time.sleep(0.2)  # hold is streaming: PX4 accepts offboard
        assert world.flight.pilot_set_mode("offboard")
        _wait(loop, "tracking", 3.0)
        time.sleep(1.2)  # the pilot's switch shows at the next 1 Hz heartbeat
        assert world.flight.pilot_set_mode("hold")
        _wait(loop, "holding", 2.0)
        time.sleep(0.4)
        assert world.flight.pilot_set_mode("land")
        _wait(loop, "landed", 6.0)
        deadline = time.monotonic() + 6.0
        while loop.status.torque_on and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        loop._stop.set()
        loop._thread.join(2.0)
        loop._wd_thread.join(2.0)
        safety.check = check
        world.stop()
    if loop.error is not None:
        raise loop.error
    return loop, cfg


def _wait(loop: ControlLoop, state: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while loop.status.state != state:
        if time.monotonic() > deadline:
            raise RuntimeError(f"timeout waiting for {state}: {loop.status}")
        time.sleep(0.01)


def cycle_arrays(cap: Capture, loop: ControlLoop) -> dict[str, np.ndarray]:
    n = len(cap.records)
    assert len(cap.v) >= n and len(cap.a) >= n and len(cap.obs) >= n, (len(cap.v), len(cap.a), len(cap.obs), n)
    v, a, obs, recs = cap.v[:n], cap.a[:n], cap.obs[:n], cap.records
    out: dict[str, np.ndarray] = {}
    out["c_v_position"] = np.array([s.position for s in v])
    out["c_v_velocity"] = np.array([s.velocity for s in v])
    for f in V_FLOATS:
        out[f"c_v_{f}"] = np.array([getattr(s, f) for s in v], dtype=float)
    out["c_v_armed"] = np.array([s.armed for s in v])
    out["c_v_flight_mode"] = np.array([s.flight_mode for s in v])
    out["c_v_landed_state"] = np.array([s.landed_state for s in v])
    out["c_a_q"] = np.array([s.q for s in a])
    out["c_a_dq"] = np.array([s.dq for s in a])
    out["c_a_t"] = np.array([s.t for s in a])
    out["c_a_ok"] = np.array([s.ok for s in a])
    out["c_a_error"] = np.array([s.error for s in a])
    out["c_a_hardware_error"] = np.array([s.hardware_error for s in a], dtype=int)
    out["c_t"] = np.array([r.t for r in recs])
    out["c_cycle"] = np.array([r.cycle for r in recs])
    out["c_age_position"] = np.array([o.position_age_s for o, _ in obs])
    out["c_age_attitude"] = np.array([o.attitude_age_s for o, _ in obs])
    out["c_stall_s"] = np.array([o.stall_s for o, _ in obs])
    out["c_health_alarm"] = np.array([o.health_alarm for o, _ in obs])
    out["c_obs_nonfinite"] = np.array([",".join(o.nonfinite) for o, _ in obs])
    out["c_obs_servo_failures"] = np.array([o.servo_failures for o, _ in obs])
    out["c_obs_servo_error"] = np.array([o.servo_error for o, _ in obs])
    out["c_obs_in_air"] = np.array([o.in_air for o, _ in obs])
    out["c_obs_ee_position"] = np.array([o.ee_position for o, _ in obs])
    # the observation's vehicle position and joints are the record's q (kept once, for the size)
    assert all(
        np.array_equal(o.vehicle_position, r.q[0:3]) and np.array_equal(o.joints, r.q[4:7])
        for (o, _), r in zip(obs, recs, strict=True)
    )
    out["c_triggers"] = np.array([",".join(t.name for t in tr) for _, tr in obs])
    out["c_state"] = np.array([r.state for r in recs])
    out["c_phase"] = np.array([r.phase for r in recs])
    for name in REC_VECS:
        out[f"c_rec_{name}"] = np.array([getattr(r, name) for r in recs], dtype=float)
    out["c_rec_telemetry_age_s"] = np.array([r.telemetry_age_s for r in recs])
    keys = sorted({k for r in recs for k in r.diag})
    out["diag_keys"] = np.array(keys)
    for key in keys:
        shape = next(np.shape(r.diag[key]) for r in recs if key in r.diag)
        out[f"c_diag_{key}"] = np.array(
            [r.diag[key] if key in r.diag else np.full(shape, np.nan) for r in recs], dtype=float
        )
    out["c_sent"] = np.array([cap.sent.get(k, (math.nan,) * 4) for k in range(n)])
    out["c_goal"] = np.array([cap.goal.get(k, np.full(3, math.nan)) for k in range(n)])
    out["arm_calls"] = np.array([f"{k}:{name}" for k, name in cap.arm_calls if k < n])
    evs = [(k, e) for k, e in cap.events if k < n]
    out["ev_cycle"] = np.array([k for k, _ in evs], dtype=int)
    out["ev_t"] = np.array([e.t for _, e in evs])
    out["ev_kind"] = np.array([e.kind for _, e in evs])
    out["ev_state"] = np.array([e.state for _, e in evs])
    out["ev_reason"] = np.array([e.reason for _, e in evs])
    out["t0_ns"] = np.array(loop.t0_ns, dtype=np.int64)
    out["mono_offset_s"] = np.array(loop._mono_offset_s)
    return out


def unit_arrays(cfg, loop: ControlLoop, n: int = 200) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20261217)
    p = ModelParams()
    out: dict[str, np.ndarray] = {}
    pos = rng.uniform(-5, 5, (n, 3))
    vel = rng.uniform(-2, 2, (n, 3))
    yaw = rng.uniform(-math.pi, math.pi, n)
    yaw_rate = rng.uniform(-1, 1, n)
    jq = rng.uniform(-1.5, 1.5, (n, 3))
    jdq = rng.uniform(-1, 1, (n, 3))
    home = rng.uniform(-1, 1, (n, 3))
    yaw[:3] = (math.nan, math.inf, -math.inf)  # not received yet / broken: NaN body velocities
    q_a, mu_a = [], []
    for i in range(n):
        v = VehicleSample(position=pos[i], velocity=vel[i], yaw=float(yaw[i]), yaw_rate=float(yaw_rate[i]))
        q, mu = _assemble(v, ArmSample(jq[i], jdq[i], 0.0), home[i])
        q_a.append(q)
        mu_a.append(mu)
    out.update(u_pos=pos, u_vel=vel, u_yaw=yaw, u_yaw_rate=yaw_rate, u_jq=jq, u_jdq=jdq, u_home=home)
    out.update(u_assemble_q=np.array(q_a), u_assemble_mu=np.array(mu_a))
    # predict_q, kinematics: finite states
    q = np.column_stack([pos, rng.uniform(-math.pi, math.pi, n), jq])
    mu = rng.uniform(-1.5, 1.5, (n, 7))
    ages = rng.uniform(-0.01, 0.1, (n, 2))
    out.update(u_q=q, u_mu=mu, u_ages=ages)
    out["u_predict_q"] = np.array([predict_q(q[i], mu[i], ages[i, 0], ages[i, 1]) for i in range(n)])
    out["u_transform"] = np.array([transform(q[i]) for i in range(n)])
    out["u_transform_dot"] = np.array([transform_dot(q[i], mu[i]) for i in range(n)])
    out["u_jacobian"] = np.array([jacobian(p, q[i]) for i in range(n)])
    rp = rng.uniform(-0.3, 0.3, (n, 2))
    rp[:2] = math.nan
    out["u_roll_pitch"] = rp
    out["u_tilted_tip"] = np.array([_tilted_tip(p, q[i], rp[i, 0], rp[i, 1]) for i in range(n)])
    # the fence clamp: positions anywhere in and near the box, commands in every direction
    lo, hi = np.asarray(cfg.geofence.min_m), np.asarray(cfg.geofence.max_m)
    side = rng.integers(0, 3, (n, 3))  # 0: near the low wall, 1: inside, 2: near the high wall
    fq = np.column_stack(
        [
            np.where(side == 0, lo + rng.uniform(-0.1, 0.5, (n, 3)), 0.0)
            + np.where(side == 1, (lo + hi) / 2, 0.0)
            + np.where(side == 2, hi - rng.uniform(-0.1, 0.5, (n, 3)), 0.0),
            rng.uniform(-math.pi, math.pi, n),
            jq,
        ]
    )
    cmd = rng.uniform(-1, 1, (n, 4))
    out.update(u_fence_q=fq, u_fence_cmd=cmd)
    out["u_fence_clamp"] = np.array([loop._fence_clamp(cmd[i], fq[i]) for i in range(n)])
    out["u_stow_qj"] = jq
    out["u_stow"] = np.array([loop._stow_command(jq[i]) for i in range(n)])
    assert loop_mod.STOW_GAIN == 1.5
    return out


def main(path: str) -> None:
    cap = Capture()
    loop, cfg = run_loop(cap)
    data = cycle_arrays(cap, loop)
    data |= unit_arrays(cfg, loop)
    data["config_json"] = np.array(json.dumps(CONFIG))
    states, counts = np.unique(data["c_state"], return_counts=True)
    print(dict(zip(states.tolist(), counts.tolist(), strict=True)), "cycles;", len(data["ev_reason"]), "events")
    np.savez_compressed(path, **data)
    print(path, f"{Path(path).stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).with_name("loop_golden.npz")))
