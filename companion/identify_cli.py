"""``companion identify LOG... -o FILE``: fit the base-parameter table to flight logs and write it."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from companion.model import BASE_PARAMETERS, ModelParams, VelocityRefModel
from companion.model.identify import CHANNELS, identify
from companion.parameter_table import table_to_toml
from companion.record import LogError, read_log
from companion.states import OpState


def add_identify_parser(sub) -> None:
    """The ``companion identify`` subcommand."""
    p = sub.add_parser(
        "identify",
        help="fit the base-parameter table of the velocity-reference model to flight logs",
        description="Least squares on low-passed signals, per channel, over the base parameters each channel "
        "sees (docs/model.md). Prints the regressor's condition number, the fit quality per channel and the "
        "held-out validation, and writes the table that [model] base_parameter_table in the config reads.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("logs", nargs="+", type=Path, help="MCAP flight logs (cycles in state 'tracking' are used)")
    p.add_argument("-o", "--output", type=Path, required=True, help="base-parameter table to write (TOML)")
    p.add_argument("--cutoff", type=float, default=2.0, help="low-pass cut-off [Hz]")
    p.add_argument("--validation", type=float, default=0.25, help="share of samples held out for validation")


def cmd_identify(args) -> int:
    """Run ``companion identify``; exit 2 on unreadable logs or too little data."""
    ts, qs, mus, refs, ages = [], [], [], [], []
    for path in args.logs:
        try:
            log = read_log(path)
        except LogError as e:
            print(f"companion identify: {e}", file=sys.stderr)
            return 2
        if log.warning:
            print(f"companion identify: {path}: {log.warning}", file=sys.stderr)
        a = log.arrays()
        keep = np.array([s == OpState.TRACKING for s in a["state"]]) if "state" in a else np.ones(len(a["t"]), bool)
        ts.append(a["t"][keep])
        qs.append(a["q"][keep])
        mus.append(a["mu"][keep])
        refs.append(a["mu_ref"][keep])
        if "telemetry_age_s" in a:
            ages.append(a["telemetry_age_s"][keep])
    t = np.concatenate(ts)
    if len(t) < 200:
        print(f"companion identify: only {len(t)} tracking cycles in the logs, need at least 200", file=sys.stderr)
        return 2
    latency = float(np.nanmedian(np.concatenate(ages))) if ages else 0.0
    prior = VelocityRefModel.from_params(ModelParams())
    res = identify(
        t,
        np.concatenate(qs),
        np.concatenate(mus),
        np.concatenate(refs),
        prior,
        cutoff_hz=args.cutoff,
        validation_fraction=args.validation,
        latency_s=np.array([latency] * 4 + [0.0] * 3),
    )
    print(
        f"{len(t)} cycles ({res.n_fit} fitted, {res.n_validation} held out), measurement latency {latency * 1e3:.1f} ms"
    )
    head = ("channel", "cond", "R2 fit", "R2 val", "RMS val ident", "RMS val prior")
    print(f"{head[0]:8s} {head[1]:>8s} {head[2]:>8s} {head[3]:>8s} {head[4]:>14s} {head[5]:>14s}  identified")
    nan7 = [math.nan] * 7
    for i, ch in enumerate(CHANNELS):
        names = [BASE_PARAMETERS[j] for j in np.flatnonzero(res.identified[i])]
        rv = res.rms_validation
        print(
            f"{ch:8s} {res.cond[i]:8.3g} {res.r2_fit[i]:8.4f} {res.r2_validation[i]:8.4f} "
            f"{rv.get('identified', nan7)[i]:14.4f} {rv.get('prior', nan7)[i]:14.4f}  {', '.join(names) or '-'}"
        )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(table_to_toml(res.table, res, source=", ".join(str(p) for p in args.logs)))
    print(f"wrote {args.output}")
    return 0
