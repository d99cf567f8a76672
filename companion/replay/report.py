"""``companion replay --html FILE``: one self-contained report page, viewable offline.

Everything is inline: the figures as base64 PNG ``data:`` URIs, the style in
a ``<style>`` element; no scripts, no links, no fonts to fetch.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion import __version__
from companion.replay.summary import CHANNELS, comparison_rows

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; }
pre { background: #f8f8f8; padding: 0.8em; font-size: 0.8em; overflow-x: auto; }
img { max-width: 100%; display: block; margin: 0.6em 0; }
figure { margin: 1em 0; } figcaption { font-size: 0.85em; color: #555; }
.note { font-size: 0.8em; color: #555; } .unit { white-space: nowrap; }
table.kv td { text-align: left; } h3 { font-size: 1em; margin: 1.2em 0 0.3em; }
.warn { color: #a40; }
"""


def _head_cell(h: Any) -> str:
    """A header cell; its ``[unit]`` kept on one line."""
    return "<th>" + re.sub(r"(\[[^\]]*\])", r'<span class="unit">\1</span>', html.escape(str(h))) + "</th>"


def _table(head: list[str], rows: list[list[Any]], cls: str = "") -> str:
    th = "".join(_head_cell(h) for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    attr = f' class="{cls}"' if cls else ""
    return f"<table{attr}><tr>{th}</tr>{body}</table>"


def img(png: bytes, alt: str) -> str:
    """An ``<img>`` with the PNG inline as a base64 data URI."""
    return f'<img src="data:image/png;base64,{base64.b64encode(png).decode()}" alt="{html.escape(alt)}">'


def _fmt(x: Any, fmt: str = "{:.4f}") -> str:
    return "-" if x is None or x != x else fmt.format(x)  # None or NaN


TV_NOTE = (
    "TV: total variation of mu_ref, sum over the cycles of |mu_ref[k+1] - mu_ref[k]| summed over the seven "
    "channels (m/s for u_l, u_m, u_n; rad/s for omega, dq1-dq3): a chattering index."
)

COMPARISON_NOTE = "'after' columns: after the transient; ISE in m² s; failsafes: how many the log records. " + TV_NOTE

METRICS_HEAD = [
    "run",
    "ISE x [m² s]",
    "ISE y [m² s]",
    "ISE z [m² s]",
    "ISE total [m² s]",
    "ISE after the transient [m² s]",
    "RMS after [m]",
    "max after [m]",
    "max overall [m]",
    "TV mu_ref [m/s, rad/s]",
    "TV after [m/s, rad/s]",
]
"""Header of `metrics_table`: 'after' = after the transient."""

TIMING_HEAD = ["loop timing", "p50 [ms]", "p99 [ms]", "max [ms]"]
"""Header of `timing_table`; its rows are the logged ``*_s`` columns, shown in ms."""

TIMING_ROWS = {"lateness_s": "lateness (start of the cycle after its due time)", "compute_s": "compute", "io_s": "io"}


def metrics_table(rows: list[tuple[str, dict | None]]) -> str:
    """Tracking figures, one row per (label, RunMetrics dict)."""
    out = []
    for label, m in rows:
        if m is None:
            out.append([label] + ["-"] * (len(METRICS_HEAD) - 1))
            continue
        out.append(
            [
                label,
                *(f"{v:.4f}" for v in m["ise_xyz"]),
                f"{m['ise_total']:.4f}",
                f"{m['ise_post_total']:.4f}",
                _fmt(m["rms_post"]),
                _fmt(m["max_post"]),
                f"{m['max_all']:.4f}",
                f"{m['chattering_tv']:.2f}",
                f"{m['chattering_tv_post']:.2f}",
            ]
        )
    return _table(METRICS_HEAD, out)


def chattering_table(ch: dict) -> str:
    """The verdict (`companion.replay.summary.chatter_line`) and, per channel, the chattering figures."""
    from companion.replay.summary import chatter_line

    chans = list(ch["sign_changes_per_s"])
    at = {**ch["at_limit"], "u_l": ch["at_limit"].get("horizontal"), "u_m": None}  # the pair counts by its norm
    rows = [
        [
            k,
            _fmt(at.get(k), "{:.1%}"),
            f"{ch['sign_changes_per_s'][k]:.2f}",
            f"{ch['tv_per_s'][k]:.2f}",
            _fmt(ch["hf_power_ratio"][k], "{:.3g}"),
        ]
        for k in chans
    ]
    head = ["channel", "at limit (u_l: the pair's norm)", "sign changes [1/s]", "TV [per s]", "power > 2 Hz / mu_c"]
    return f"<p>{html.escape(chatter_line(ch))}</p>" + _table(head, rows)


def timing_table(timing: dict[str, dict]) -> str:
    """Loop timing percentiles: the summary's seconds as milliseconds, rows named without the ``_s``."""
    rows = [
        [
            TIMING_ROWS.get(k, k.removesuffix("_s")),
            *(_fmt(None if d[q] is None else d[q] * 1e3, "{:.3f}") for q in ("p50", "p99", "max")),
        ]
        for k, d in timing.items()
    ]
    return _table(TIMING_HEAD, rows)


def run_table(s: dict) -> str:
    """What was flown and how the loop ran: each fact once, with its unit (what `format_summary` prints as text)."""
    r, tr = s["rate"], s["tracking"]
    rows: list[list[Any]] = [
        ["file", s["file"]],
        ["source", s["source"]],
        ["controller", s["label"]],
    ]
    if s["start_time_utc"]:
        rows.append(["start (UTC)", s["start_time_utc"]])
    rows += [
        ["cycles", s["cycles"]],
        ["duration [s]", f"{s['duration_s']:.2f}"],
        ["control rate achieved [Hz]", _fmt(r["achieved_hz"], "{:.2f}")],
        ["control rate nominal [Hz]", _fmt(r["nominal_hz"], "{:g}")],
        ["cycle period median [ms]", _fmt(None if r["dt_median_s"] is None else r["dt_median_s"] * 1e3, "{:.2f}")],
        ["cycle period max [ms]", _fmt(None if r["dt_max_s"] is None else r["dt_max_s"] * 1e3, "{:.2f}")],
        ["gaps (periods > 1.5 x nominal)", r["gaps"]],
        ["cycles dropped by the log writer", "- (log never closed)" if s["dropped"] is None else s["dropped"]],
    ]
    rows += [[f"time {k} [s] (cycles)", f"{v['time_s']:.2f} ({v['cycles']})"] for k, v in s["states"].items()]
    if tr is None:
        rows.append(["tracking", "no tracking cycles: no error figures"])
    else:
        rows += [
            ["tracking from t [s]", f"{tr['start_s']:.2f}"],
            ["tracking time [s] (segments)", f"{tr['time_s']:.2f} ({tr['segments']})"],
            ["transient [s of tracking]", f"{s['transient_s']:g}"],
        ]
    return _table(["quantity", "value"], rows, cls="kv")


def _effort_table(m: dict) -> str:
    head = ["effort", *(f"{k} [{'m/s' if i < 3 else 'rad/s'}]" for i, k in enumerate(CHANNELS))]
    return _table(
        head, [["peak", *(f"{v:.3f}" for v in m["effort_peak"])], ["RMS", *(f"{v:.3f}" for v in m["effort_rms"])]]
    )


def _figure(png: bytes, name: str, caption: str) -> str:
    return f"<figure>{img(png, name)}<figcaption>{html.escape(caption)}</figcaption></figure>"


CAPTIONS = {
    "rerun_errors": "Error norm of the flown run and of its simulated reruns: the whole run beside the steady state.",
    "rerun_ise": "ISE of the flown run and of its simulated reruns.",
    "compare_ise": "ISE of each log: the whole run and after the transient.",
    "trajectory": "Desired (dashed) and actual end-effector path.",
    "errors": "End-effector error xi_d - xi: the whole run, with the end of the transient marked, beside the "
    "steady state after the transient on its own scale.",
    "control": "Vehicle channels: mu_c, the kinematic command (dashed black), and mu_ref, what was applied "
    "(sent to the vehicle).",
    "joints": "Joint velocities: mu_c (commanded), mu_ref (applied) and mu (measured).",
    "ise": "ISE per axis, the whole run beside after the transient (log scale when they differ by orders of "
    "magnitude).",
}


def _caption(name: str) -> str:
    """The caption of figure ``name`` (``<log>_<kind>``), by its kind (the longest that matches)."""
    return next((CAPTIONS[k] for k in sorted(CAPTIONS, key=len, reverse=True) if name.endswith(k)), name)


def _log_section(s: dict, figures: list[tuple[str, bytes]]) -> str:
    parts = [f"<h2>{html.escape(Path(s['file']).name)}: {html.escape(s['label'])}</h2>"]
    if s["warning"]:
        parts.append(f'<p class="warn">{html.escape(s["warning"])}</p>')
    parts += ["<h3>Run</h3>", run_table(s), "<h3>Failsafes and errors</h3>"]
    if s["failsafes"] or s["errors"]:
        parts.append(
            _table(
                ["t [s]", "state", "reason", "trigger"],
                [
                    [_fmt(e["t"], "{:.3f}"), e["state"], e["reason"], e["trigger"] or ""]
                    for e in s["failsafes"] + s["errors"]
                ],
            )
        )
    else:
        parts.append("<p>No failsafe, no error.</p>")
    if s["metrics"] is not None:
        rows = [("measured", s["metrics"])] + ([("true (sim)", s["metrics_true"])] if s["metrics_true"] else [])
        parts += ["<h3>Tracking error</h3>", metrics_table(rows), f'<p class="note">{html.escape(TV_NOTE)}</p>']
        parts.append(_effort_table(s["metrics"]))
        if s.get("chattering"):
            parts += ["<h3>Limit cycle</h3>", chattering_table(s["chattering"])]
    parts += [timing_table(s["timing"]), "<h3>Figures</h3>"]
    parts += [_figure(png, name, _caption(name)) for name, png in figures]
    return "\n".join(parts)


def write_report(
    path: Path,
    summaries: list[dict],
    figures: list[list[tuple[str, bytes]]],
    comparison: Sequence[tuple[str, bytes]] = (),
    rerun: dict | None = None,
) -> Path:
    """Write the report page.

    Parameters
    ----------
    path : Path
        The ``.html`` file to write.
    summaries : list of dict
        `summarise` output per log.
    figures : list of list of (name, PNG bytes)
        The figures of each log, in the order of ``summaries``.
    comparison : list of (name, PNG bytes)
        Figures across logs (the ISE bars).
    rerun : dict, optional
        ``{"traces": [(label, metrics dict)], "figures": [(name, PNG bytes)]}`` of a what-if rerun.
    """
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    transient = "/".join(sorted({f"{s['transient_s']:g}" for s in summaries})) or "-"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>companion replay</title>",
        f"<style>{_STYLE}</style></head><body>",
        "<h1>companion replay</h1>",
        (
            f"<p>{len(summaries)} log(s); aerial-companion {html.escape(__version__)}; generated {now}. Errors "
            "in m, ISE in m² s, efforts in m/s (u_l, u_m, u_n) and rad/s (omega, dq1-dq3). 'After' = after the "
            f"transient: after {transient} s of tracking, counted from each log's first tracking cycle.</p>"
        ),
    ]
    if len(summaries) > 1:
        head, rows = comparison_rows(summaries)
        parts += ["<h2>Comparison</h2>", _table(head, rows), f'<p class="note">{html.escape(COMPARISON_NOTE)}</p>']
        parts += [_figure(png, n, _caption(n)) for n, png in comparison]
    if rerun is not None:
        parts += ["<h2>What-if rerun</h2>", metrics_table(rerun["traces"])]
        parts += [_figure(png, n, _caption(n)) for n, png in rerun["figures"]]
    parts += [_log_section(s, f) for s, f in zip(summaries, figures, strict=True)]
    parts.append("</body></html>")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
