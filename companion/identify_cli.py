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
from companion.replay.cli import writable_folder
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


NEEDED = ("t", "q", "mu", "mu_ref")
"""Cycle fields the fit needs (checked against the record's schema, `companion.replay.loader.check_columns`)."""


def _fail(message: str) -> int:
    print(f"companion identify: {message}", file=sys.stderr)
    return 2


def cmd_identify(args) -> int:
    """Run ``companion identify``; exit 2 with one line on unreadable logs, logs of the wrong shape, too
    little data, a fit that fails or an output that cannot be written (never a traceback)."""
    problem = writable_folder(args.output.parent)
    if problem:
        return _fail(f"-o {args.output}: {args.output.parent}: {problem}")
    try:
        return _identify(args)
    except OSError as e:
        return _fail(f"{e.filename + ': ' if e.filename else ''}{e.strerror or e}")
    except Exception as e:  # noqa: BLE001 - logs of a shape nothing here expects: one line, not a traceback
        return _fail(f"cannot fit {', '.join(map(str, args.logs))}: {type(e).__name__}: {e}")


def _identify(args) -> int:
    from companion.replay.loader import check_columns

    ts, qs, mus, refs, ages = [], [], [], [], []
    for path in args.logs:
        try:
            log = read_log(path)
        except LogError as e:
            return _fail(str(e))
        if log.warning:
            print(f"companion identify: {path}: {log.warning}", file=sys.stderr)
        if not log.cycles:
            continue  # nothing recovered: counted below as no tracking cycles
        a, wrong = check_columns(log.arrays(), len(log.cycles))
        missing = [name for name in NEEDED if name not in a]
        if missing:
            why = "; ".join(p for p in wrong if p.split(":")[0] in missing) or "absent"
            return _fail(f"{path}: the cycles have no usable {', '.join(missing)} ({why})")
        keep = np.array([s == OpState.TRACKING for s in a["state"]]) if "state" in a else np.ones(len(a["t"]), bool)
        ts.append(a["t"][keep])
        qs.append(a["q"][keep])
        mus.append(a["mu"][keep])
        refs.append(a["mu_ref"][keep])
        if "telemetry_age_s" in a:
            ages.append(a["telemetry_age_s"][keep])
    t = np.concatenate(ts) if ts else np.empty(0)
    if len(t) < 200:
        return _fail(f"only {len(t)} tracking cycles in the logs, need at least 200")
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
    try:
        args.output.write_text(table_to_toml(res.table, res, source=", ".join(str(p) for p in args.logs)))
    except OSError as e:
        return _fail(f"-o {args.output}: cannot write it ({e.strerror or e})")
    print(f"wrote {args.output}")
    return 0
