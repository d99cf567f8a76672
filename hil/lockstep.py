"""Lockstep simulation: the controller and the plant advance together in one process.

The same controller objects and the same per-cycle record as the onboard
runtime, as fast as the machine allows. The one simulation loop
(`run_experiment`): ``companion compare`` (``hil.compare``), ``companion
replay --rerun`` (``hil.rerun``), the identification flights, the tests and
the benchmarks all fly it.

Examples
--------
>>> from hil.lockstep import Experiment, run_experiment
>>> res = run_experiment(Experiment(compensator="kinematic", time_scale=5.0, duration_s=2.0))
>>> res.metrics["measured"].cycles
200
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import State, make_controller
from companion.control.kernels import DIAGNOSTICS
from companion.metrics import RunMetrics, compute_metrics
from companion.model import forward_kinematics
from companion.record import CycleBlock, CycleRecord, EventRecord, FlightLogWriter
from companion.trajectory import Lemniscate, Mission, Trajectory, make_trajectory
from hil.plant import PX4_FIT_BANDWIDTH, Mismatch, PlantConfig, nominal_params, px4_fit_params
from hil.plant.base import check_plant, describe_plant, make_plant
from hil.plant.cycle import CycleRef as _Ref
from hil.plant.cycle import FusedCycle, diagnostics_size
from hil.plant.stepcycle import StepCycle
from hil.sensors import SensorConfig
from hil.wind import FROM_WIND, WindConfig

LOG_BLOCK = 1000
"""Most cycles `run_experiment` logs in one block (one compiled call, one ``FlightLogWriter.write_cycles``): bounds
the block's buffers (~2 kB a cycle with the LSMC's diagnostics)."""

PAPER_XI0 = (-1.30, -0.05, 1.70)
"""The paper's initial end-effector position, in the trajectory's reference frame [m]."""


@dataclass(frozen=True)
class Experiment:
    """One run of the paper's experiment (section 4) in the simulated world.

    Attributes
    ----------
    compensator : str
        ``kinematic``, ``inverse_dynamics``, ``smc`` or ``lsmc``.
    preset : str
        Gain preset, ``default`` or ``paper``.
    overrides : dict
        Gains replacing the preset's (e.g. ``{"mode": "bare"}`` for LSMC).
    time_scale : float
        Lemniscate time scale: 1 is the paper's 314 s figure.
    duration_s : float or None
        Run length [s]; None flies one full figure (314 s / time_scale).
    rate_hz : float
        Control rate [Hz].
    plant_rate_hz : float
        Plant integration rate [Hz] (>= 1000).
    wind_kmh : float
        Mean wind speed [km/h] (paper: 8.3).
    wind_from_deg : float
        Compass heading the wind blows from [deg].
    turbulence : str
        Gust intensity, see ``hil.wind.WindConfig``: default ``"from_wind"`` (W20 from the mean
        wind), or ``"none"``, ``"light"``, ``"moderate"``, ``"severe"``.
    mismatch : Mismatch
        Nominal-vs-true parameter error. ``Mismatch.zero()`` also switches the
        plant's dead time and steady-gain loss off (exact model structure).
    noise : bool
        Sensor noise on (quantisation, sampling and latency stay).
    seed : int
        Seed of gusts and sensor noise.
    origin_alt : float
        Altitude of the trajectory's reference frame above take-off [m].
    transient_s : float
        Start of the "after the transient" window [s].
    predict : bool
        Carry the measured position and yaw forward by their age
        (``companion.control.estimate.predict_q``), as the runtime does (there with
        the receive age only).
    trajectory_cfg : dict or None
        Another trajectory (``companion.trajectory.make_trajectory`` dict,
        e.g. ``{"kind": "multisine"}`` for identification flights) instead of
        the paper's lemniscate; ``time_scale`` and ``origin_alt`` then do not apply.
    imperfections : bool or None
        Plant dead time and steady-gain loss; None (default) follows the
        mismatch (off exactly when the mismatch is zero).
    extra_delay_s : float
        Transport delay added to the vehicle's setpoints AND to the position and attitude
        telemetry [s], whatever ``imperfections`` says (the margin check of ``companion tune``).
    loop_gain_scale : float
        Factor on the true vehicle velocity-loop gains (bandwidths) [-] (margin check: 0.7, 1.3).
    plant : str
        The simulated plant (``hil.plant.make_plant``): ``"model"`` (companion's
        velocity-reference model with PX4-fitted loops, the compiled ``FusedCycle``) or
        ``"rigid"`` (MuJoCo multibody + PX4 cascade + estimator-like telemetry, the
        generic ``StepCycle``).
    vehicle : str
        Rigid plant only: ``"sih"`` (PX4's SIH quadrotor, the arm kinematic) or
        ``"airframe"`` (the hexacopter with the arm as a multibody).
    payload_kg : float
        Mass at the end effector [kg], a point mass at the tip, on either plant. It loads the TRUE
        plant only (the model plant's true ``ModelParams.payload_kg``, ``hil.plant.make_plant``):
        ``plant_config().true_params`` and the controllers' nominal parameters built from them
        carry no payload, whatever the mismatch, so a payload is a model error the controllers do
        not know of.
    cycle : str
        ``"auto"`` (the fused cycle for the model plant, else the generic one) or
        ``"generic"`` (the generic one for any plant; tests).
    """

    compensator: str = "lsmc"
    preset: str = "default"
    overrides: dict[str, Any] = field(default_factory=dict)
    time_scale: float = 1.0
    duration_s: float | None = None
    rate_hz: float = 100.0
    plant_rate_hz: float = 1000.0
    wind_kmh: float = 8.3
    wind_from_deg: float = 270.0
    turbulence: str = FROM_WIND
    mismatch: Mismatch = field(default_factory=Mismatch)
    noise: bool = True
    seed: int = 0
    origin_alt: float = 2.0
    transient_s: float = 30.0
    predict: bool = True
    trajectory_cfg: dict | None = None
    imperfections: bool | None = None
    extra_delay_s: float = 0.0
    loop_gain_scale: float = 1.0
    plant: str = "model"
    vehicle: str = "sih"
    payload_kg: float = 0.0
    cycle: str = "auto"

    def __post_init__(self) -> None:
        check_plant(self.plant, self.vehicle, self.payload_kg)
        if self.cycle not in ("auto", "generic"):
            raise ValueError(f"cycle: must be 'auto' or 'generic', got {self.cycle!r}")
        if not self.time_scale > 0:
            raise ValueError(f"time_scale: must be > 0, got {self.time_scale}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration_s: must be > 0, got {self.duration_s}")
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"rate_hz: must be between 1 and 2000, got {self.rate_hz}")
        if self.wind_kmh < 0:
            raise ValueError(f"wind_kmh: must be >= 0, got {self.wind_kmh}")
        if not 0 <= self.extra_delay_s <= 1.0:
            raise ValueError(f"extra_delay_s: must be between 0 and 1 s, got {self.extra_delay_s}")
        if not self.loop_gain_scale > 0:
            raise ValueError(f"loop_gain_scale: must be > 0, got {self.loop_gain_scale}")

    @property
    def label(self) -> str:
        extra = "".join(f",{k}={v}" for k, v in sorted(self.overrides.items()))
        return f"{self.compensator}[{self.preset}{extra}]"

    @property
    def plant_label(self) -> str:
        """The plant in words, for reports (``hil.plant.describe_plant``)."""
        return describe_plant(self.plant, self.vehicle, self.payload_kg)

    def trajectory(self) -> Trajectory:
        if self.trajectory_cfg is not None:
            return make_trajectory(self.trajectory_cfg)
        return Lemniscate(time_scale=self.time_scale, origin=(0.0, 0.0, self.origin_alt))

    def duration(self) -> float:
        return self.duration_s if self.duration_s is not None else self.trajectory().duration

    def plant_config(self) -> PlantConfig:
        ideal = self.mismatch.is_zero() if self.imperfections is None else not self.imperfections
        wind = (
            WindConfig.calm()
            if self.wind_kmh == 0
            else WindConfig(
                mean_speed=self.wind_kmh / 3.6, from_heading_deg=self.wind_from_deg, turbulence=self.turbulence
            )
        )
        sensors = SensorConfig() if self.noise else replace(SensorConfig(), noise=False)
        if self.extra_delay_s:
            d = self.extra_delay_s
            sensors = replace(
                sensors,
                position=replace(sensors.position, latency=sensors.position.latency + d),
                attitude=replace(sensors.attitude, latency=sensors.attitude.latency + d),
            )
        true_params = px4_fit_params(vehicle_bandwidth=tuple(b * self.loop_gain_scale for b in PX4_FIT_BANDWIDTH))
        return PlantConfig(
            true_params=true_params,
            extra_delay=self.extra_delay_s,
            loop_imperfections=not ideal,
            rate_hz=self.plant_rate_hz,
            wind=wind,
            sensors=sensors,
            seed=self.seed,
        )


@dataclass
class RunResult:
    """Outcome of one lockstep run.

    Attributes
    ----------
    experiment : Experiment
    arrays : dict of str -> ndarray
        Per-cycle ``t`` (N,), ``xi_d``, ``xi``, ``xi_true``, ``xi_tilde``,
        ``xi_tilde_true`` (N, 3), ``q``, ``mu``, ``mu_c``, ``mu_ref`` (N, 7),
        ``position_age_s``, ``attitude_age_s`` (N,): age of the measurement the cycle used [s].
    metrics : dict
        ``"measured"`` and ``"true"`` :class:`RunMetrics` (from the measured
        and the simulator's true end-effector error).
    wall_s : float
        Wall time of the loop [s].
    log_path : Path or None
    cpu_s : float
        CPU time of the process during the loop [s] (every thread: the log writer's too); on a
        shared machine a steadier measure of the work than ``wall_s``.
    """

    experiment: Experiment
    arrays: dict[str, np.ndarray]
    metrics: dict[str, RunMetrics]
    wall_s: float
    log_path: Path | None = None
    cpu_s: float = math.nan

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.metrics["measured"].duration_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def cpu_speed(self) -> float:
        """Simulated seconds per CPU second of the process (``cpu_s``)."""
        return self.metrics["measured"].duration_s / self.cpu_s if self.cpu_s > 0 else math.inf


def initial_state(exp: Experiment, params) -> np.ndarray:
    """Vehicle pose putting the end-effector at the paper's start (or at the start of
    ``trajectory_cfg``'s reference), joints at zero."""
    q = np.zeros(7)
    tip = forward_kinematics(params, q)
    if exp.trajectory_cfg is not None:
        start = exp.trajectory().sample(0.0).xi_d
    else:
        start = np.array(PAPER_XI0) + np.array([0.0, 0.0, exp.origin_alt])
    q[:3] = start - tip
    return q


def run_experiment(
    exp: Experiment,
    log_path: str | Path | None = None,
    progress: Callable[[float], None] | None = None,
    config_for_log: dict | None = None,
    model=None,
    trajectory: Trajectory | None = None,
    q0: np.ndarray | None = None,
    mu0: np.ndarray | None = None,
    log_per_cycle: bool = False,
) -> RunResult:
    """Fly ``exp`` in lockstep.

    Parameters
    ----------
    exp : Experiment
    log_path : path, optional
        Write every cycle to this MCAP file (blocking writer: never drops).
    progress : callable, optional
        Called with the fraction done (0..1) every ~2 % of the run.
    config_for_log : dict, optional
        Stored in the log's config channel (default: the experiment's fields).
    model : VelocityRefModel, optional
        The compensators' model instead of the nominal parameters' (e.g. one
        identified from a log).
    trajectory : Trajectory, optional
        Fly this reference instead of ``exp.trajectory()`` (e.g. a
        ``companion.trajectory.logged.LoggedReference``); the run still lasts
        ``exp.duration()``, and a log's config channel still describes ``exp``.
    q0, mu0 : ndarray, shape (7,), optional
        Initial configuration [m, rad] and velocities [m/s, rad/s] of the plant
        instead of `initial_state` and rest.
    log_per_cycle : bool
        With the log, run and log a cycle at a time from Python (``Controller.step``, ``FusedCycle.finish``, a
        `CycleRecord` and ``FlightLogWriter.write_cycle`` each: the reference of the block path, same log). By
        default the model plant's run with a compiled control step logs blocks of cycles, each run in one
        compiled call with its diagnostics kept (``FusedCycle.run``) and written in one call
        (``FlightLogWriter.write_cycles``); the other plants and controllers log a cycle at a time.

    Returns
    -------
    RunResult
    """
    cfg = exp.plant_config()
    plant = make_plant(
        exp.plant, cfg, vehicle=exp.vehicle, payload_kg=exp.payload_kg, loop_gain_scale=exp.loop_gain_scale
    )
    nominal = nominal_params(cfg.true_params, exp.mismatch)
    kin = exp.compensator == "kinematic"  # its gains are the kinematic controller's (W, K)
    ctl = make_controller(
        exp.compensator,
        nominal,
        preset=exp.preset,
        overrides=None if kin else exp.overrides or None,
        kinematic_overrides=exp.overrides or None if kin else None,
        model=model,
    )
    traj = exp.trajectory() if trajectory is None else trajectory
    mission = Mission(traj, approach=False, station_time=0.0)
    mission.start(0.0)
    dt = 1.0 / exp.rate_hz
    n = int(round(exp.duration() * exp.rate_hz))
    q0 = initial_state(exp, cfg.true_params) if q0 is None else np.asarray(q0, dtype=float)
    mu0 = np.zeros(7) if mu0 is None else np.asarray(mu0, dtype=float)
    plant.reset(q0, mu0, t0=0.0, seed=exp.seed)
    ctl.reset()

    writer = None
    if log_path is not None:
        log_path = Path(log_path)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        writer = FlightLogWriter(
            log_path,
            blocking=True,
            overwrite=True,
            fsync=False,
            metadata={
                "source": "lockstep",
                "experiment": exp.label,
                "seed": str(exp.seed),
                "plant": exp.plant_label,
            },
            config=config_for_log if config_for_log is not None else _experiment_dict(exp),
        )
        writer.write_event(EventRecord(0.0, "state", "tracking", "lockstep run starts tracking", {}))
    every = max(1, n // 50)
    t_wall0, t_cpu0 = time.perf_counter(), time.process_time()
    # Blocks of cycles in one compiled call, the compiled control step included (FusedCycle.run,
    # RigidPlant.run_periods); with the log, the block's diagnostics kept and its cycles written in one
    # call (model plant, compiled step), else a cycle at a time, the plant period, the sensors, the latency
    # prediction, the true tip and the row stores compiled (FusedCycle.finish). The reference of the whole
    # run evaluated ahead, vectorised.
    t_cycles = np.arange(n) * dt  # cycle k at k * dt, as k * dt
    ref_table = mission.sample_many(t_cycles)
    xi_d, xi_d_dot = ref_table.xi_d, ref_table.xi_d_dot
    p = cfg.true_params
    fused: FusedCycle | StepCycle = (
        FusedCycle(plant, n, dt, exp.predict)
        if exp.plant == "model" and exp.cycle == "auto"
        else StepCycle(plant, n, dt, exp.predict, (p.l2, p.l3, p.r + p.l1))
    )
    q_now, mu, t_sample = fused.q_now, fused.mu, fused.t_sample
    finish, step = fused.finish, ctl.step
    compiled = None if log_per_cycle or not isinstance(fused, FusedCycle) else fused.compiled_step(ctl)
    try:
        if n > 0:
            fused.first()
        if writer is None:  # the cycle runs the controller too (compiled where it can): blocks between progress calls
            for k in range(0, n, every):
                fused.run(ctl, xi_d, xi_d_dot, k, min(n, k + every))
                if progress is not None:
                    progress(k / n)
        elif compiled is not None:  # blocks, each cycle's diagnostics kept by the compiled call, then logged
            assert isinstance(fused, FusedCycle)
            _run_logged_blocks(fused, ctl, compiled.name, writer, ref_table, every, progress)
        else:  # a cycle at a time: each cycle's record needs the controller's output and diagnostics
            for k in range(n):
                out = step(State(q_now[k], mu[k], float(t_sample[k, 0])), _Ref(xi_d[k], xi_d_dot[k]), dt)
                finish(k, out.mu_ref, out.mu_c, out.xi, out.xi_tilde)
                t = k * dt
                writer.write_cycle(
                    CycleRecord(
                        cycle=k,
                        t=t,
                        state="tracking",
                        phase=ref_table.phase[k],
                        xi_d=xi_d[k],
                        xi_d_dot=xi_d_dot[k],
                        xi=out.xi,
                        xi_tilde=out.xi_tilde,
                        q=fused.q[k],
                        mu=mu[k],
                        mu_c=out.mu_c,
                        mu_ref=out.mu_ref,
                        diag=out.diagnostics,
                        xi_true=fused.xi_true[k],
                        telemetry_age_s=t - float(t_sample[k, 0]),
                    )
                )
                if progress is not None and k % every == 0:
                    progress(k / n)
    finally:
        wall, cpu = time.perf_counter() - t_wall0, time.process_time() - t_cpu0
        if writer is not None:
            writer.write_event(EventRecord(n * dt, "state", "holding", "lockstep run ends", {}))
            writer.close()
    if progress is not None:
        progress(1.0)
    rows = {
        "xi": fused.xi,
        "xi_true": fused.xi_true,
        "xi_tilde": fused.xi_tilde,
        "q": fused.q,
        "mu": mu,
        "mu_c": fused.mu_c,
        "mu_ref": fused.mu_ref,
    }
    arr: dict[str, np.ndarray] = {"xi_d": np.array(xi_d)}
    arr.update({key: np.ascontiguousarray(v) for key, v in rows.items()})
    arr["xi_tilde_true"] = xi_d - arr["xi_true"]
    arr["t"] = t_cycles
    arr["position_age_s"] = t_cycles - t_sample[:, 0]
    arr["attitude_age_s"] = t_cycles - t_sample[:, 1]
    metrics = {
        "measured": compute_metrics(arr["t"], arr["xi_tilde"], arr["mu_ref"], exp.transient_s),
        "true": compute_metrics(arr["t"], arr["xi_tilde_true"], arr["mu_ref"], exp.transient_s),
    }
    return RunResult(exp, arr, metrics, wall, log_path, cpu)


def _run_logged_blocks(
    fused: FusedCycle,
    ctl,
    name: str,
    writer: FlightLogWriter,
    ref_table,
    every: int,
    progress: Callable[[float], None] | None,
) -> None:
    """The run's cycles in blocks of ``every`` (at most `LOG_BLOCK`): ``fused.run`` keeps each cycle's diagnostics
    (the compiled step ``name``'s, ``DIAGNOSTICS[name]``), then ``writer.write_cycles`` logs the block (what the
    per-cycle loop of `run_experiment` writes, cycle by cycle); ``progress`` every ``every`` cycles."""
    n, dt = fused.n, fused.dt
    layout, size = DIAGNOSTICS[name], diagnostics_size(name)
    block = min(every, LOG_BLOCK)
    buf = np.empty((min(block, n), size))
    t_cycles = np.arange(n) * dt  # as k * dt
    cycle_ids = np.arange(n)
    for k0 in range(0, n, block):
        k1 = min(n, k0 + block)
        m = k1 - k0
        fused.run(ctl, ref_table.xi_d, ref_table.xi_d_dot, k0, k1, buf)
        diag, at = {}, 0
        for key, shape in layout:
            width = math.prod(shape)
            diag[key] = buf[:m, at : at + width].reshape(m, *shape)
            at += width
        t = t_cycles[k0:k1]
        writer.write_cycles(
            CycleBlock(
                cycle=cycle_ids[k0:k1],
                t=t,
                state="tracking",
                phase=ref_table.phase[k0:k1],
                xi_d=ref_table.xi_d[k0:k1],
                xi_d_dot=ref_table.xi_d_dot[k0:k1],
                xi=fused.xi[k0:k1],
                xi_tilde=fused.xi_tilde[k0:k1],
                q=fused.q[k0:k1],
                mu=fused.mu[k0:k1],
                mu_c=fused.mu_c[k0:k1],
                mu_ref=fused.mu_ref[k0:k1],
                diag=diag,
                xi_true=fused.xi_true[k0:k1],
                telemetry_age_s=t - fused.t_sample[k0:k1, 0],
            )
        )
        if progress is not None and (k0 // every != k1 // every or k1 == n):
            progress(k1 / n)


def _experiment_dict(exp: Experiment) -> dict:
    d = {f: getattr(exp, f) for f in exp.__dataclass_fields__}
    d["mismatch"] = {f: getattr(exp.mismatch, f) for f in exp.mismatch.__dataclass_fields__}
    d["duration_s"] = exp.duration()
    return d
