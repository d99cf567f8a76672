"""What-if reruns, the log side: the gains file, the flown segment, the rows of the comparison.

``companion replay LOG --rerun CONTROLLER [--gains FILE.toml]``. The
simulated side (the lockstep world flying the other controller) is
``hil.rerun``: ``companion.cli`` hands it to `companion.replay.cli.cmd_replay`,
so ``companion`` itself never imports ``hil``. Here: `plan` checks the request
against the log and returns what the simulator needs (`RerunPlan`, with the
flown run as the first row of the comparison).

- A lockstep log (meta ``source = "lockstep"``) carries the experiment in its
  config channel: ``hil.rerun`` runs the same experiment (world, seed,
  trajectory, initial state) again with the other controller.
- A flight log: the simulated world (default wind and mismatch) flies the
  logged reference (``companion.trajectory.logged.LoggedReference``, rebuilt
  from the first tracking segment) from the logged ``q`` and ``mu`` at the
  start of tracking. The flown controller is run in the same simulated world
  too, so the table separates "simulator vs real" from "this controller vs
  that one".

Gains file (TOML): an optional ``preset`` and the gains to override, either
at the top level, under ``[gains]``, or as in a runtime config
(``[control]`` ``preset`` + ``[control.gains]``), e.g.::

    preset = "default"
    [gains]
    k_d = [10.0, 10.0, 10.0, 10.0, 1.5, 1.5, 1.5]
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import COMPENSATORS
from companion.control.presets import gains_for
from companion.metrics import compute_metrics, tracking_segments
from companion.replay.loader import ReplayLog
from companion.replay.summary import run_label
from companion.states import OpState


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


@dataclass
class RerunPlan:
    """A checked what-if request against one log: what ``hil.rerun`` flies.

    Attributes
    ----------
    flown : RunTrace
        The log's first tracking segment (the first row of the comparison).
    controller, preset : str
        The compensator to rerun and its gain preset.
    gains : dict
        Gain overrides (checked by ``companion.control.presets.gains_for``).
    logged : dict
        The flown controller: ``compensator``, ``preset``, ``overrides``.
    lockstep_config : dict or None
        The experiment of a lockstep log's config channel; None for a flight log.
    transient_s : float
        Length of the transient [s].
    """

    flown: RunTrace
    controller: str
    preset: str
    gains: dict[str, Any]
    logged: dict[str, Any]
    lockstep_config: dict[str, Any] | None
    transient_s: float


def plan(rl: ReplayLog, controller: str, gains_file: str | Path | None = None, transient_s: float = 30.0) -> RerunPlan:
    """Check a rerun of ``controller`` against the log ``rl`` (loaded with ``loader.PLOT_FIELDS``).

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
    lockstep = (rl.log.meta or {}).get("source") == "lockstep" and isinstance(rl.log.config, dict)
    return RerunPlan(flown, controller, preset, gains, logged, rl.log.config if lockstep else None, transient_s)


def first_segment(rl: ReplayLog) -> np.ndarray:
    """Indices of the first run of tracking cycles with a finite error."""
    c = rl.columns
    segs = (
        []
        if rl.n == 0 or "xi_tilde" not in c
        else tracking_segments((c["state"] == OpState.TRACKING) & np.all(np.isfinite(c["xi_tilde"]), axis=1))
    )
    if not segs:
        raise RerunError(f"{rl.path}: no tracking cycles to compare a rerun with")
    return segs[0]


def _flown(rl: ReplayLog, transient_s: float) -> RunTrace:
    """The log's first tracking segment, with the figures the summary computes for it."""
    c, seg = rl.columns, first_segment(rl)
    t = c["t"][seg] - c["t"][seg[0]]
    m = compute_metrics(t, c["xi_tilde"][seg], c["mu_ref"][seg], transient_s).to_dict()
    m_true = None
    if "xi_true" in c and np.all(np.isfinite(c["xi_true"][seg])):
        m_true = compute_metrics(t, c["xi_d"][seg] - c["xi_true"][seg], c["mu_ref"][seg], transient_s).to_dict()
    return RunTrace(f"flown {run_label(rl)} (log)", t, c["xi_tilde"][seg], m, m_true)


def _logged_controller(rl: ReplayLog) -> dict[str, Any]:
    cfg = rl.log.config or {}
    section = cfg.get("control")
    control: dict[str, Any] = section if isinstance(section, dict) else cfg
    return {
        "compensator": control.get("compensator"),
        "preset": control.get("preset", "default"),
        "overrides": control.get("overrides", control.get("gains")) or {},
    }
