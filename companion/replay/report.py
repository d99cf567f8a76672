"""``companion replay --html FILE``: one self-contained report page, viewable offline.

Everything is inline: the figures as base64 PNG ``data:`` URIs, the style in
a ``<style>`` element; no scripts, no links, no fonts to fetch.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion import __version__
from companion.replay.summary import CHANNELS, comparison_rows, format_summary

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; }
pre { background: #f8f8f8; padding: 0.8em; font-size: 0.8em; overflow-x: auto; }
img { max-width: 100%; display: block; margin: 0.6em 0; }
.warn { color: #a40; }
"""


def _table(head: list[str], rows: list[list[Any]]) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def img(png: bytes, alt: str) -> str:
    """An ``<img>`` with the PNG inline as a base64 data URI."""
    return f'<img src="data:image/png;base64,{base64.b64encode(png).decode()}" alt="{html.escape(alt)}">'


def _fmt(x: Any, fmt: str = "{:.4f}") -> str:
    return "-" if x is None or x != x else fmt.format(x)  # None or NaN


def metrics_table(rows: list[tuple[str, dict | None]]) -> str:
    """Tracking figures, one row per (label, RunMetrics dict)."""
    head = [
        "run",
        "ISE x",
        "ISE y",
        "ISE z",
        "ISE total [m²s]",
        "ISE after",
        "RMS after [m]",
        "max after [m]",
        "max overall [m]",
        "TV mu_ref",
    ]
    out = []
    for label, m in rows:
        if m is None:
            out.append([label] + ["-"] * (len(head) - 1))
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
            ]
        )
    return _table(head, out)


def _log_section(s: dict, figures: list[tuple[str, bytes]]) -> str:
    parts = [f"<h2>{html.escape(Path(s['file']).name)}: {html.escape(s['label'])}</h2>"]
    if s["warning"]:
        parts.append(f'<p class="warn">{html.escape(s["warning"])}</p>')
    parts.append(f"<pre>{html.escape(format_summary(s))}</pre>")
    rows = [("measured", s["metrics"])] + ([("true (sim)", s["metrics_true"])] if s["metrics_true"] else [])
    parts.append(metrics_table(rows))
    if s["metrics"] is not None:
        m = s["metrics"]
        parts.append(
            _table(
                ["effort", *CHANNELS],
                [["peak", *(f"{v:.3f}" for v in m["effort_peak"])], ["RMS", *(f"{v:.3f}" for v in m["effort_rms"])]],
            )
        )
    timing = [
        [k, *(_fmt(None if d[q] is None else d[q] * 1e3, "{:.3f}") for q in ("p50", "p99", "max"))]
        for k, d in s["timing"].items()
    ]
    parts.append(_table(["loop timing [ms]", "p50", "p99", "max"], timing))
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
    parts += [img(png, name) for name, png in figures]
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
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>companion replay</title>",
        f"<style>{_STYLE}</style></head><body>",
        "<h1>companion replay</h1>",
        (
            f"<p>{len(summaries)} log(s); aerial-companion {html.escape(__version__)}; generated {now}. Errors "
            "in m, ISE in m² s, efforts in the units of mu; 'after' = after the transient, counted from the first "
            "tracking cycle.</p>"
        ),
    ]
    if len(summaries) > 1:
        head, rows = comparison_rows(summaries)
        parts += ["<h2>Comparison</h2>", _table(head, rows)] + [img(png, n) for n, png in comparison]
    if rerun is not None:
        parts += ["<h2>What-if rerun</h2>", metrics_table(rerun["traces"])]
        parts += [img(png, n) for n, png in rerun["figures"]]
    parts += [_log_section(s, f) for s, f in zip(summaries, figures, strict=True)]
    parts.append("</body></html>")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
