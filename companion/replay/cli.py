"""``companion replay LOG.mcap [LOG2 ...]``: summary, figures, report, what-if rerun, Foxglove copy.

Exit codes: 0 done (a truncated log is replayed up to its cut, with a
warning on stderr), 2 a file that is not a readable flight log, or bad
arguments (one line on stderr naming the problem). Inputs are never written.

Wired into ``companion.cli`` with `add_replay_parser` and `cmd_replay`,
which is handed the simulator's ``rerun`` (``hil.rerun``) for ``--rerun``:
``companion`` does not import ``hil``. ``python -m companion.replay`` is
``companion replay``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

import orjson

from companion.logging_setup import HelpFormatter
from companion.record import LogError
from companion.states import ExitCode

EXIT_OK, EXIT_BAD = ExitCode.OK, ExitCode.CONFIG


def _nonneg(x: str) -> float:
    v = float(x)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {x}")
    return v


def add_replay_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``replay`` subcommand to ``subparsers`` (from ``add_subparsers``) and return it."""
    p = subparsers.add_parser(
        "replay",
        help="summarise, plot and compare flight logs (MCAP); what-if reruns in the simulator",
        description="Read one or more flight logs and print a summary: duration, control rate achieved, time per "
        "state, failsafes, ISE per axis, RMS/max error after the transient, control effort, chattering, loop timing, "
        "dropped cycles. Several logs are compared side by side. Truncated logs are replayed up to their cut. "
        "Exit code 2 for a file that is not a readable flight log.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG.mcap", help="flight log(s)")
    p.add_argument(
        "--transient",
        type=_nonneg,
        default=30.0,
        help="length of the transient [s], counted from the first cycle in state 'tracking'",
    )
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead of text")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write paper-style PNG figures here")
    p.add_argument("--html", type=Path, default=None, metavar="FILE", help="write a self-contained HTML report")
    p.add_argument(
        "--rerun",
        default=None,
        metavar="CONTROLLER",
        help="what-if: fly this compensator (kinematic, inverse_dynamics, smc, lsmc) in the lockstep "
        "simulator against the log and compare (one log only)",
    )
    p.add_argument(
        "--gains",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="gains for --rerun: optional preset and gain overrides",
    )
    p.add_argument(
        "--foxglove",
        type=Path,
        default=None,
        metavar="DIR",
        help="write a copy of each log with Foxglove /tf and /scene topics into DIR",
    )
    return p


def _fail(message: str) -> int:
    print(f"companion replay: {message}", file=sys.stderr)
    return EXIT_BAD


def _check_args(args: argparse.Namespace) -> str | None:
    """The problem with the arguments, or None."""
    inputs = {p.resolve() for p in args.logs}
    if args.gains is not None and args.rerun is None:
        return "--gains needs --rerun"
    if args.rerun is not None and len(args.logs) != 1:
        return "--rerun takes exactly one log"
    if args.html is not None and args.html.resolve() in inputs:
        return f"--html {args.html}: that is an input log; choose another file"
    for flag, folder in (("--plots", args.plots), ("--foxglove", args.foxglove), ("--html", _parent(args.html))):
        problem = writable_folder(folder)
        if problem:
            return f"{flag} {folder}: {problem}"
    return None


def _parent(path: Path | None) -> Path | None:
    return None if path is None else path.parent


def writable_folder(folder: Path | None) -> str:
    """'' if ``folder`` (None: nothing to check) exists or can be created, and is writable; else the problem."""
    if folder is None:
        return ""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"cannot create it ({e.strerror or e})"
    if not os.access(folder, os.W_OK | os.X_OK):
        return "not writable by this user"
    return ""


def cmd_replay(args: argparse.Namespace, rerun: Callable[..., list] | None = None) -> int:
    """Run ``companion replay``; returns the exit code. Never a traceback: whatever goes wrong with
    an input or an output is one line on stderr and exit 2.

    Parameters
    ----------
    args : argparse.Namespace
        From the parser of `add_replay_parser`.
    rerun : callable, optional
        ``hil.rerun.rerun`` (``(log, controller, gains_file, transient_s) -> list of RunTrace``),
        needed when ``args.rerun`` is set.
    """
    try:
        return _replay(args, rerun)
    except OSError as e:  # an output that cannot be written, an input that cannot be read
        where = f"{e.filename}: " if e.filename else ""
        return _fail(f"{where}{e.strerror or e}")
    except Exception as e:  # noqa: BLE001 - a log of a shape nothing here expects: one line, not a traceback
        return _fail(f"cannot replay {', '.join(map(str, args.logs))}: {type(e).__name__}: {e}")


def _replay(args: argparse.Namespace, rerun: Callable[..., list] | None) -> int:
    from companion.replay.loader import PLOT_FIELDS, SUMMARY_FIELDS, load_log
    from companion.replay.summary import format_comparison, format_summary, summarise

    problem = _check_args(args)
    if problem:
        return _fail(problem)
    if args.rerun is not None and rerun is None:
        return _fail("--rerun needs the simulator's rerun (hil.rerun): run it as `companion replay --rerun`")
    fields = PLOT_FIELDS if (args.plots or args.html or args.rerun) else SUMMARY_FIELDS
    logs, summaries = [], []
    for path in args.logs:
        try:
            rl = load_log(path, fields)
        except LogError as e:
            return _fail(str(e))
        if rl.log.warning:
            print(f"companion replay: warning: {rl.log.warning}", file=sys.stderr)
        logs.append(rl)
        summaries.append(summarise(rl, args.transient))

    traces = None
    if args.rerun is not None:
        from companion.replay.rerun import RerunError

        assert rerun is not None  # refused above without it
        try:
            traces = rerun(logs[0], args.rerun, args.gains, args.transient)
        except (RerunError, ImportError) as e:
            return _fail(str(e))

    if args.json:
        out = {"transient_s": args.transient, "logs": summaries}
        if traces is not None:
            out["rerun"] = [
                {"label": tr.label, "metrics": tr.metrics, "metrics_true": tr.metrics_true} for tr in traces
            ]
        sys.stdout.write(orjson.dumps(out, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY).decode() + "\n")
    else:
        print("\n\n".join(format_summary(s) for s in summaries))
        if len(summaries) > 1:
            print("\n" + format_comparison(summaries))
        if traces is not None:
            print("\nwhat-if rerun:\n" + _rerun_table(traces))

    if args.plots or args.html:
        try:
            _figures(args, logs, summaries, traces)
        except ImportError as e:
            return _fail(f"figures need matplotlib (pip install 'aerial-companion[sim]'): {e}")
    if args.foxglove:
        from companion.replay.export import export_foxglove

        for path in args.logs:
            dst = args.foxglove / f"{path.stem}.foxglove.mcap"
            try:
                args.foxglove.mkdir(parents=True, exist_ok=True)
                n = export_foxglove(path, dst)
            except (OSError, ValueError) as e:
                return _fail(f"--foxglove: {e}")
            print(f"companion replay: wrote {dst} ({n} Foxglove frames)", file=sys.stderr)
    return EXIT_OK


def _rerun_table(traces: list) -> str:
    head = f"{'run':58s} {'ISE':>9s} {'ISE after':>10s} {'RMS after':>10s} {'max after':>10s} {'TV':>9s}"
    rows = [
        f"{tr.label:58s} {m['ise_total']:9.4f} {m['ise_post_total']:10.4f} {m['rms_post']:10.4f} "
        f"{m['max_post']:10.4f} {m['chattering_tv']:9.1f}"
        for tr in traces
        for m in [tr.metrics]
    ]
    return "\n".join([head] + rows)


def _figures(args: argparse.Namespace, logs: list, summaries: list, traces: list | None) -> None:
    """Build every figure once; write PNGs (--plots) and/or the report (--html)."""
    from companion.replay import plots
    from companion.replay.report import write_report

    per_log, across, rerun_figs = [], [], []
    for rl, s in zip(logs, summaries, strict=True):
        prefix = plots.slug(rl.path.stem)
        per_log.append([(f"{prefix}_{name}", plots.png_bytes(build())) for name, build in plots.log_figures(rl, s)])
    tracked = [(s, s["metrics"]) for s in summaries if s["metrics"] is not None]
    if len(summaries) > 1 and tracked:
        labels = [f"{Path(s['file']).stem} {s['label']}" for s, _ in tracked]
        across.append(
            (
                "compare_ise",
                plots.png_bytes(
                    plots.figure_ise_logs(
                        labels,
                        [m for _, m in tracked],
                        "ISE of the end-effector error across logs (cf. the paper's Figure 18)",
                    )
                ),
            )
        )
    if traces is not None:
        prefix = plots.slug(logs[0].path.stem)
        rerun_figs.append(
            (f"{prefix}_rerun_errors", plots.png_bytes(plots.figure_rerun(traces, "What-if: error norm")))
        )
        rerun_figs.append(
            (
                f"{prefix}_rerun_ise",
                plots.png_bytes(
                    plots.figure_ise_logs([tr.label for tr in traces], [tr.metrics for tr in traces], "What-if: ISE")
                ),
            )
        )
    if args.plots:
        args.plots.mkdir(parents=True, exist_ok=True)
        pngs = [item for group in per_log for item in group] + across + rerun_figs
        for name, png in pngs:
            (args.plots / f"{name}.png").write_bytes(png)
        print(f"companion replay: wrote {len(pngs)} figures into {args.plots}/", file=sys.stderr)
    if args.html:
        rerun = None if traces is None else {"traces": [(tr.label, tr.metrics) for tr in traces], "figures": rerun_figs}
        write_report(args.html, summaries, per_log, across, rerun)
        print(f"companion replay: wrote {args.html}", file=sys.stderr)
