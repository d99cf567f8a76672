"""What-if: fly another compensator (or other gains) in the lockstep simulator against a log.

``companion replay LOG --rerun CONTROLLER [--gains FILE.toml]``.

- A lockstep log (meta ``source = "lockstep"``) carries the `Experiment` in its
  config channel: the same experiment (world, seed, trajectory, initial
  state) is run again with the other controller by ``hil.lockstep.run_experiment``.
- A flight log: the simulated world (default wind and mismatch) flies the
  logged reference, rebuilt from the logged ``xi_d``/``xi_d_dot`` samples of
  the first tracking segment by cubic Hermite interpolation, from the logged
  ``q`` and ``mu`` at the start of tracking. The flown controller is run in
  the same simulated world too, so the table separates "simulator vs real"
  from "this controller vs that one".

``hil`` is imported only when a rerun is asked for (``companion`` does not
depend on it otherwise).

Gains file (TOML): an optional ``preset`` and the gains to override, either
at the top level, under ``[gains]``, or as in a runtime config
(``[control]`` ``preset`` + ``[control.gains]``), e.g.::

    preset = "default"
    [gains]
    k_d = [10.0, 10.0, 10.0, 10.0, 1.5, 1.5, 1.5]
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import COMPENSATORS
from companion.control.presets import gains_for
from companion.replay.loader import ReplayLog
from companion.replay.metrics import compute_metrics, tracking_segments
from companion.replay.summary import run_label
from companion.trajectory import Reference, Trajectory


class RerunError(ValueError):
    """A rerun that cannot be set up (unknown controller, bad gains file, no tracking in the log)."""


@dataclass
class RunTrace:
    """One row of the what-if comparison.

    Attributes
    ----------
    label : str
        e.g. ``"flown (log)"``, ``"rerun smc[default] (sim)"``.
    t : ndarray, shape (N,)
        Time since the start of tracking [s].
    xi_tilde : ndarray, shape (N, 3)
        Measured end-effector error [m].
    metrics : dict
        `RunMetrics` dict (measured error).
    metrics_true : dict or None
        Of the simulator's true error, if any.
    """

    label: str
    t: np.ndarray
    xi_tilde: np.ndarray
    metrics: dict
    metrics_true: dict | None = None


def load_gains(path: str | Path | None) -> tuple[str | None, dict[str, Any]]:
    """``(preset or None, gain overrides)`` from a gains TOML file (None: no file)."""
    if path is None:
        return None, {}
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise RerunError(f"--gains {path}: {e}") from None
    if isinstance(data.get("control"), dict):
        data = {"preset": data["control"].get("preset"), "gains": data["control"].get("gains", {})}
    preset = data.pop("preset", None)
    gains = data.get("gains", data)
    if not isinstance(gains, dict) or (preset is not None and not isinstance(preset, str)):
        raise RerunError(f"--gains {path}: expected an optional preset string and a table of gains")
    return preset, dict(gains)


def rerun(
    rl: ReplayLog, controller: str, gains_file: str | Path | None = None, transient_s: float = 30.0
) -> list[RunTrace]:
    """Fly ``controller`` against the log ``rl`` (loaded with ``loader.PLOT_FIELDS``).

    Returns
    -------
    list of RunTrace
        The flown run first (from the log), then the simulated runs.

    Raises
    ------
    RerunError
        Unknown controller or gain, unreadable gains file, nothing tracked in the log.
    """
    if controller not in COMPENSATORS:
        raise RerunError(f"--rerun: unknown controller {controller!r}, allowed: {', '.join(COMPENSATORS)}")
    preset, gains = load_gains(gains_file)
    flown = _flown(rl, transient_s)
    logged = _logged_controller(rl)
    preset = preset or logged["preset"]
    if not gains and controller == logged["compensator"]:
        gains = dict(logged["overrides"])
    try:
        gains_for(controller, preset, gains or None)
    except ValueError as e:
        raise RerunError(f"--gains: {e}") from None
    if (rl.log.meta or {}).get("source") == "lockstep" and isinstance(rl.log.config, dict):
        return [flown, _rerun_lockstep(rl.log.config, controller, preset, gains, transient_s)]
    return [flown] + _rerun_flight(rl, logged, controller, preset, gains, transient_s)


def _first_segment(rl: ReplayLog) -> np.ndarray:
    """Indices of the first run of tracking cycles with a finite error."""
    c = rl.columns
    segs = (
        []
        if rl.n == 0 or "xi_tilde" not in c
        else tracking_segments((c["state"] == "tracking") & np.all(np.isfinite(c["xi_tilde"]), axis=1))
    )
    if not segs:
        raise RerunError(f"{rl.path}: no tracking cycles to compare a rerun with")
    return segs[0]


def _flown(rl: ReplayLog, transient_s: float) -> RunTrace:
    """The log's first tracking segment, with the figures the summary computes for it."""
    c, seg = rl.columns, _first_segment(rl)
    t = c["t"][seg] - c["t"][seg[0]]
    m = compute_metrics(t, c["xi_tilde"][seg], c["mu_ref"][seg], transient_s).to_dict()
    m_true = None
    if "xi_true" in c and np.all(np.isfinite(c["xi_true"][seg])):
        m_true = compute_metrics(t, c["xi_d"][seg] - c["xi_true"][seg], c["mu_ref"][seg], transient_s).to_dict()
    return RunTrace(f"flown {run_label(rl)} (log)", t, c["xi_tilde"][seg], m, m_true)


def _logged_controller(rl: ReplayLog) -> dict[str, Any]:
    cfg = rl.log.config or {}
    control: dict[str, Any] = c if isinstance(c := cfg.get("control"), dict) else cfg
    return {
        "compensator": control.get("compensator"),
        "preset": control.get("preset", "default"),
        "overrides": control.get("overrides", control.get("gains")) or {},
    }


def experiment_from_config(config: dict[str, Any]):
    """The `hil.lockstep.Experiment` a lockstep log's config channel describes (unknown keys ignored)."""
    from hil.lockstep import Experiment
    from hil.plant import Mismatch

    known = {f.name for f in fields(Experiment)}
    kw = {k: v for k, v in config.items() if k in known}
    if isinstance(kw.get("mismatch"), dict):
        kw["mismatch"] = Mismatch(
            **{k: v for k, v in kw["mismatch"].items() if k in {f.name for f in fields(Mismatch)}}
        )
    return Experiment(**kw)


def _rerun_lockstep(config: dict, controller: str, preset: str, gains: dict, transient_s: float) -> RunTrace:
    from hil.lockstep import run_experiment

    try:
        exp = replace(
            experiment_from_config(config),
            compensator=controller,
            preset=preset,
            overrides=gains,
            transient_s=transient_s,
        )
    except (TypeError, ValueError) as e:
        raise RerunError(f"the log's config does not describe a lockstep experiment: {e}") from None
    res = run_experiment(exp)
    a = res.arrays
    return RunTrace(
        f"rerun {exp.label} (sim, same experiment)",
        a["t"],
        a["xi_tilde"],
        res.metrics["measured"].to_dict(),
        res.metrics["true"].to_dict(),
    )


class LoggedReference(Trajectory):
    """A reference rebuilt from logged samples: cubic Hermite through (t, xi_d, xi_d_dot).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times [s] from the start of tracking, increasing.
    xi_d, xi_d_dot : ndarray, shape (N, 3)
        Logged desired position [m] and velocity [m/s].

    Notes
    -----
    At the sample times it returns the logged values exactly; in between,
    position, velocity and acceleration are those of the Hermite cubic.
    Before the first / after the last sample it holds the end point.
    """

    def __init__(self, t: np.ndarray, xi_d: np.ndarray, xi_d_dot: np.ndarray) -> None:
        self.t = np.asarray(t, dtype=float)
        self.p = np.asarray(xi_d, dtype=float)
        self.v = np.asarray(xi_d_dot, dtype=float)
        if len(self.t) < 2 or np.any(np.diff(self.t) <= 0) or not np.all(np.isfinite(self.p)):
            raise RerunError("the logged reference needs >= 2 increasing samples with a finite xi_d")
        self.v = np.where(np.isfinite(self.v), self.v, 0.0)
        self.duration = float(self.t[-1] - self.t[0])

    def sample(self, t: float) -> Reference:
        tt = self.t[0] + t
        if tt < self.t[0] or tt >= self.t[-1]:
            k = 0 if tt < self.t[0] else -1
            return Reference(self.p[k], self.v[k] if tt == self.t[k] else np.zeros(3), np.zeros(3))
        k = int(np.searchsorted(self.t, tt, side="right")) - 1
        h = self.t[k + 1] - self.t[k]
        s = (tt - self.t[k]) / h
        p0, p1, m0, m1 = self.p[k], self.p[k + 1], h * self.v[k], h * self.v[k + 1]
        pos = (
            (2 * s**3 - 3 * s**2 + 1) * p0
            + (s**3 - 2 * s**2 + s) * m0
            + (-2 * s**3 + 3 * s**2) * p1
            + (s**3 - s**2) * m1
        )
        vel = (
            (6 * s**2 - 6 * s) * p0 + (3 * s**2 - 4 * s + 1) * m0 + (6 * s - 6 * s**2) * p1 + (3 * s**2 - 2 * s) * m1
        ) / h
        acc = ((12 * s - 6) * p0 + (6 * s - 4) * m0 + (6 - 12 * s) * p1 + (6 * s - 2) * m1) / h**2
        return Reference(pos, vel, acc)


def fly(exp, trajectory: Trajectory, q0: np.ndarray, mu0: np.ndarray) -> dict[str, np.ndarray]:
    """Lockstep run of ``exp``'s controller and world along ``trajectory`` from ``(q0, mu0)``.

    The loop of ``hil.lockstep.run_experiment`` (same order of measure,
    predict, control, plant step; ``tests/test_replay_rerun.py`` checks that
    both give identical arrays), with the trajectory and the initial state
    given instead of the experiment's.

    Returns
    -------
    dict of str -> ndarray
        ``t``, ``xi_d``, ``xi``, ``xi_tilde``, ``xi_true``, ``q``, ``mu``, ``mu_c``, ``mu_ref``.
    """
    from companion.control import State, make_controller
    from companion.control.estimate import predict_q
    from companion.model import forward_kinematics
    from companion.trajectory import Mission
    from hil.plant import Plant, nominal_params

    cfg = exp.plant_config()
    plant = Plant(cfg)
    ctl = make_controller(
        exp.compensator,
        nominal_params(cfg.true_params, exp.mismatch),
        preset=exp.preset,
        overrides=exp.overrides or None,
    )
    mission = Mission(trajectory, approach=False, station_time=0.0)
    mission.start(0.0)
    dt, n = 1.0 / exp.rate_hz, int(round(exp.duration() * exp.rate_hz))
    plant.reset(np.asarray(q0, float), np.asarray(mu0, float), t0=0.0, seed=exp.seed)
    ctl.reset()
    rows: dict[str, list] = {k: [] for k in ("t", "xi_d", "xi", "xi_tilde", "xi_true", "q", "mu", "mu_c", "mu_ref")}
    for k in range(n):
        t = k * dt
        m = plant.measure(t)
        q_now = predict_q(m.q, m.mu, t - m.t_position, t - m.t_attitude) if exp.predict else m.q
        ref = mission.sample(t)
        out = ctl.step(State(q_now, m.mu, m.t_position), ref, dt)
        q_true, _ = plant.true_state()
        for key, value in (
            ("t", t),
            ("xi_d", ref.xi_d),
            ("xi", out.xi),
            ("xi_tilde", out.xi_tilde),
            ("xi_true", forward_kinematics(cfg.true_params, q_true)),
            ("q", m.q),
            ("mu", m.mu),
            ("mu_c", out.mu_c),
            ("mu_ref", out.mu_ref),
        ):
            rows[key].append(np.array(value, dtype=float))
        plant.step(out.mu_ref, t, dt)
    return {k: np.array(v) for k, v in rows.items()}


def _rerun_flight(
    rl: ReplayLog, logged: dict, controller: str, preset: str, gains: dict, transient_s: float
) -> list[RunTrace]:
    from hil.lockstep import Experiment

    c, seg = rl.columns, _first_segment(rl)
    t = c["t"][seg] - c["t"][seg[0]]
    ref = LoggedReference(t, c["xi_d"][seg], c["xi_d_dot"][seg])
    rate = float(round(1.0 / np.median(np.diff(t)))) if len(t) > 1 else 100.0
    base = Experiment(rate_hz=rate, duration_s=max(ref.duration, 1.0 / rate), transient_s=transient_s)
    runs = [("rerun", replace(base, compensator=controller, preset=preset, overrides=gains))]
    flown = (logged["compensator"], logged["preset"], dict(logged["overrides"]))
    if logged["compensator"] in COMPENSATORS and flown != (controller, preset, gains):
        runs.insert(0, ("flown controller", replace(base, compensator=flown[0], preset=flown[1], overrides=flown[2])))
    q0, mu0 = c["q"][seg[0]], np.nan_to_num(c["mu"][seg[0]])
    out = []
    for what, exp in runs:
        a = fly(exp, ref, q0, mu0)
        m = compute_metrics(a["t"], a["xi_tilde"], a["mu_ref"], transient_s).to_dict()
        m_true = compute_metrics(a["t"], a["xi_d"] - a["xi_true"], a["mu_ref"], transient_s).to_dict()
        out.append(RunTrace(f"{what} {exp.label} (sim, logged reference)", a["t"], a["xi_tilde"], m, m_true))
    return out
