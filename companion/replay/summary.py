"""The figures of one logged run, and their text form (``companion replay``).

Tracking figures (ISE, RMS/max error, effort, chattering) come from
`companion.metrics`, the same functions ``companion compare`` uses, over
the cycles in state ``tracking`` with a finite error. The transient window
counts from the first tracking cycle (a lockstep log tracks from its first
cycle, so its figures are exactly the run's ``metrics["measured"]``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import VelocityLimits
from companion.logging_setup import wrap
from companion.metrics import chattering_metrics, compute_metrics_segments, tracking_segments
from companion.record import STATES
from companion.replay.loader import SUMMARY_FIELDS, ReplayLog, load_log
from companion.states import OpState

CHANNELS = ("u_l", "u_m", "u_n", "omega", "dq1", "dq2", "dq3")
"""Names of the seven entries of mu (m/s for the first three, rad/s for the rest)."""


def summarise_file(path: str | Path, transient_s: float = 30.0) -> dict[str, Any]:
    """Load ``path`` (summary fields only) and summarise it; see `summarise`."""
    return summarise(load_log(path, SUMMARY_FIELDS), transient_s)


def summarise(rl: ReplayLog, transient_s: float = 30.0) -> dict[str, Any]:
    """Figures of one log as a JSON-able dict.

    Parameters
    ----------
    rl : ReplayLog
        Needs the columns of ``loader.SUMMARY_FIELDS``.
    transient_s : float
        Length of the transient [s], counted from the first tracking cycle.

    Returns
    -------
    dict
        ``file``, ``source``, ``label``, ``truncated``, ``warning``,
        ``cycles``, ``duration_s``, ``rate`` (achieved from the cycle times),
        ``states`` (cycles and time per state), ``tracking``, ``failsafes``
        and ``errors`` (events), ``metrics`` (measured error) and
        ``metrics_true`` (the simulator's true error, when logged) as
        `RunMetrics` dicts or None, ``timing`` (p50/p99/max of lateness,
        compute and io [s]), ``dropped`` (cycles the writer dropped; None
        if it never closed), ``losses`` (the damaged stretches skipped, as
        `companion.record.reader.LostSpan` dicts: bytes, why, cycles lost,
        the times around them) and ``cycles_written`` (the file's own count
        of cycles, if it has a summary).
    """
    c, log = rl.columns, rl.log
    n = rl.n
    t = c.get("t", np.empty(0))
    states = c.get("state", np.full(n, ""))
    out: dict[str, Any] = {
        "file": str(rl.path),
        "source": (log.meta or {}).get("source", "?"),
        "label": run_label(rl),
        "start_time_utc": (log.meta or {}).get("start_time_utc"),
        "truncated": log.truncated,
        "warning": log.warning,
        "cycles": n,
        "duration_s": float(t[-1] - t[0]) if n > 1 else 0.0,
        "transient_s": float(transient_s),
    }
    dt = np.diff(t)
    nominal = nominal_rate(rl)
    median = float(np.median(dt)) if len(dt) else None
    period = 1.0 / nominal if nominal else median
    out["rate"] = {
        "nominal_hz": nominal,
        "achieved_hz": (n - 1) / out["duration_s"] if out["duration_s"] > 0 else None,
        "dt_median_s": median,
        "dt_max_s": float(dt.max()) if len(dt) else None,
        "gaps": int(np.sum(dt > 1.5 * period)) if len(dt) and period is not None else 0,
    }
    held = np.append(dt, median or 0.0)  # a cycle lasts until the next one; the last one a median period
    out["states"] = {
        s: {"cycles": int(np.sum(states == s)), "time_s": float(held[states == s].sum())}
        for s in (*STATES, *sorted(set(states.tolist()) - set(STATES)))
        if np.any(states == s)
    }
    out["failsafes"] = [_event(e) for e in log.events if e.get("kind") == "failsafe"]
    out["errors"] = [_event(e) for e in log.events if e.get("kind") == "error"]
    out.update(tracking_figures(rl, transient_s))
    out["timing"] = {k: _percentiles(c[k]) for k in ("lateness_s", "compute_s", "io_s") if k in c}
    out["dropped"] = log.dropped
    out["losses"] = [dataclasses.asdict(span) for span in log.losses]
    out["cycles_written"] = log.cycles_written
    return out


def tracking_figures(rl: ReplayLog, transient_s: float) -> dict[str, Any]:
    """``tracking`` (start, segments, time), ``metrics``, ``metrics_true`` and ``chattering`` of a log.

    ``chattering``: `companion.metrics.ChatterMetrics` as a dict, over the tracking cycles, against the
    log's own ``[limits]`` (`log_bounds`).
    """
    c = rl.columns
    tracking = c["state"] == OpState.TRACKING if "state" in c else np.zeros(rl.n, bool)
    out: dict[str, Any] = {"tracking": None, "metrics": None, "metrics_true": None, "chattering": None}
    if "xi_tilde" not in c or "mu_ref" not in c:
        return out
    mask = tracking & np.all(np.isfinite(c["xi_tilde"]), axis=1)
    segs = tracking_segments(mask)
    if not segs:
        return out
    t0 = float(c["t"][segs[0][0]])
    t = c["t"] - t0  # exact for a lockstep log: t0 = 0.0
    m = compute_metrics_segments(t, c["xi_tilde"], c["mu_ref"], mask, transient_s)
    out["tracking"] = {"start_s": t0, "segments": len(segs), "cycles": m.cycles, "time_s": m.duration_s}
    out["metrics"] = m.to_dict()
    out["chattering"] = chattering_metrics(c["t"], c["mu_ref"], log_bounds(rl), c.get("mu_c"), mask).to_dict()
    if "xi_true" in c and "xi_d" in c:
        true_err = c["xi_d"] - c["xi_true"]
        mask_true = mask & np.all(np.isfinite(true_err), axis=1)
        if mask_true.any():
            out["metrics_true"] = compute_metrics_segments(t, true_err, c["mu_ref"], mask_true, transient_s).to_dict()
    return out


def log_bounds(rl: ReplayLog) -> np.ndarray:
    """The saturation bounds mu_ref flew with, shape (7,) [m/s, rad/s]: the config's ``[limits]``,
    else (a lockstep log, which logs its experiment) ``VelocityLimits()``'s, the lockstep's own."""
    lim = (rl.log.config or {}).get("limits")
    if not isinstance(lim, dict):
        return VelocityLimits().as_array()
    d = VelocityLimits()
    return VelocityLimits(
        float(lim.get("horizontal_mps", d.horizontal)),
        float(lim.get("vertical_mps", d.vertical)),
        float(lim.get("yaw_rate_rad_s", d.yaw_rate)),
        tuple(float(x) for x in lim.get("joints_rad_s", d.joints)),  # type: ignore[arg-type]
    ).as_array()


def chatter_line(ch: dict | None) -> str:
    """``"yes: u_n at its limit 54.0 % ..."`` / ``"no (horizontal 3% at limit, ...)"`` / ``"-"``."""
    if not ch:
        return "-"
    if ch["chattering"]:
        return "yes: " + "; ".join(ch["reasons"])
    ka = max(ch["at_limit"], key=lambda k: ch["at_limit"][k])
    ks = max(ch["sign_changes_per_s"], key=lambda k: ch["sign_changes_per_s"][k])
    return f"no (worst: {ka} {ch['at_limit'][ka]:.1%} at limit, {ks} {ch['sign_changes_per_s'][ks]:.2f} sign changes/s)"


def run_label(rl: ReplayLog) -> str:
    """What flew: ``"lsmc[default]"`` from the lockstep metadata or the runtime config."""
    meta, cfg = rl.log.meta or {}, rl.log.config or {}
    if meta.get("experiment"):
        return str(meta["experiment"])
    control: dict[str, Any] = c if isinstance(c := cfg.get("control"), dict) else cfg
    name = control.get("compensator")
    return f"{name}[{control.get('preset', 'default')}]" if name else "?"


def nominal_rate(rl: ReplayLog) -> float | None:
    """Configured control rate [Hz] (lockstep ``rate_hz`` or runtime ``control.rate_hz``), if logged."""
    cfg = rl.log.config or {}
    control: dict[str, Any] = c if isinstance(c := cfg.get("control"), dict) else cfg
    rate = control.get("rate_hz")
    return float(rate) if isinstance(rate, (int, float)) and rate > 0 else None


def _event(e: dict) -> dict[str, Any]:
    return {
        "t": e.get("t"),
        "state": e.get("state", ""),
        "reason": e.get("reason", ""),
        "trigger": (e.get("detail") or {}).get("trigger"),
    }


def _percentiles(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if not len(x):
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(x, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(x.max())}


# --------------------------------------------------------------------------- text


def _f(x: Any, fmt: str = "{:.4f}") -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else fmt.format(x)


def _scaled(x: float | None, k: float) -> float | None:
    return None if x is None else x * k


def _ms(d: dict | None) -> str:
    if not d:
        return "-"
    return "/".join(_f(_scaled(d[k], 1e3), "{:.3f}") for k in ("p50", "p99", "max")) + " ms"


def format_summary(s: dict[str, Any]) -> str:
    """The summary of one log as a few aligned lines of text."""
    r = s["rate"]
    lines = [f"{s['file']}  ({s['source']}, {s['label']}{', ' + s['start_time_utc'] if s['start_time_utc'] else ''})"]
    if s["warning"]:
        lines.append(f"  warning     {s['warning']}")
    lines.append(
        f"  cycles      {s['cycles']} over {s['duration_s']:.2f} s; rate {_f(r['achieved_hz'], '{:.2f}')} Hz achieved"
        f" (nominal {_f(r['nominal_hz'], '{:g}')} Hz), period median {_f(_scaled(r['dt_median_s'], 1e3), '{:.2f}')}"
        f" ms, max {_f(_scaled(r['dt_max_s'], 1e3), '{:.2f}')} ms, {r['gaps']} gaps > 1.5 periods"
    )
    lines.append(
        "  states      "
        + (", ".join(f"{k} {v['time_s']:.2f} s ({v['cycles']})" for k, v in s["states"].items()) or "none")
    )
    fs = s["failsafes"] + s["errors"]
    lines.append("  failsafes   " + ("none" if not fs else f"{len(s['failsafes'])} failsafe, {len(s['errors'])} error"))
    lines += [
        f"    t = {_f(e['t'], '{:.3f}')} s: {e['reason']}" + (f" [{e['trigger']}]" if e["trigger"] else "") for e in fs
    ]
    tr, m = s["tracking"], s["metrics"]
    if m is None:
        lines.append("  tracking    no tracking cycles: no error figures")
    else:
        lines.append(
            f"  tracking    from t = {tr['start_s']:.2f} s, {tr['time_s']:.2f} s in {tr['segments']} segment(s), "
            f"transient {s['transient_s']:g} s"
        )
        lines += _metric_lines(m, "measured")
        if s["metrics_true"] is not None:
            lines += _metric_lines(s["metrics_true"], "true (sim)")[:2]
        lines.append(
            "  effort      peak "
            + " ".join(f"{k} {v:.3f}" for k, v in zip(CHANNELS, m["effort_peak"], strict=True))
            + " [m/s, rad/s]"
        )
        lines.append(
            "              RMS  " + " ".join(f"{k} {v:.3f}" for k, v in zip(CHANNELS, m["effort_rms"], strict=True))
        )
        lines.append(
            f"  chattering  total variation of mu_ref {m['chattering_tv']:.2f} "
            f"(after the transient {m['chattering_tv_post']:.2f}; sum of |change| per cycle, m/s and rad/s)"
        )
        ch = s.get("chattering")
        if ch:
            lines.append(f"  limit cycle {chatter_line(ch)}")
            lines.append(
                "              at limit (|u| >= 95 % of bound) "
                + " ".join(f"{k} {v:.1%}" for k, v in ch["at_limit"].items())
            )
            lines.append(
                "              sign changes beyond half the bound [1/s] "
                + " ".join(f"{k} {v:.2f}" for k, v in ch["sign_changes_per_s"].items())
            )
            lines.append(
                "              power above 2 Hz, mu_ref / mu_c "
                + " ".join(f"{k} {_f(v, '{:.3g}')}" for k, v in ch["hf_power_ratio"].items())
            )
    tm = s["timing"]
    lines.append(
        f"  timing      p50/p99/max: lateness {_ms(tm.get('lateness_s'))}, compute {_ms(tm.get('compute_s'))}, "
        f"io {_ms(tm.get('io_s'))}"
    )
    lines.append(
        f"  dropped     {_f(s['dropped'], '{}')} cycles" + (" (log never closed)" if s["dropped"] is None else "")
    )
    return wrap("\n".join(lines), indent=14)  # continuation lines under the values


def _metric_lines(m: dict, what: str) -> list[str]:
    ise = " ".join(f"{a} {v:.4f}" for a, v in zip("xyz", m["ise_xyz"], strict=True))
    post = " ".join(f"{a} {v:.4f}" for a, v in zip("xyz", m["ise_post_xyz"], strict=True))
    return [
        (
            f"  ISE         {what}: {ise}, total {m['ise_total']:.4f} m^2 s; after transient {post}, "
            f"total {m['ise_post_total']:.4f} m^2 s"
        ),
        (
            f"  error       {what}: after transient RMS {_f(m['rms_post'])} m, max {_f(m['max_post'])} m; "
            f"max overall {m['max_all']:.4f} m"
            + (
                ""
                if m["rms_post"] is not None and np.isfinite(m["rms_post"])
                else " ('-': no tracking cycle after the transient)"
            )
        ),
    ]


COMPARISON_COLUMNS = (
    ("log", lambda s: Path(s["file"]).name, "{}"),
    ("controller", lambda s: s["label"], "{}"),
    ("duration [s]", lambda s: s["duration_s"], "{:.1f}"),
    ("rate [Hz]", lambda s: s["rate"]["achieved_hz"], "{:.1f}"),
    ("tracking [s]", lambda s: s["tracking"] and s["tracking"]["time_s"], "{:.1f}"),
    ("failsafes", lambda s: len(s["failsafes"]), "{}"),
    ("ISE [m²s]", lambda s: s["metrics"] and s["metrics"]["ise_total"], "{:.4f}"),
    ("ISE after [m²s]", lambda s: s["metrics"] and s["metrics"]["ise_post_total"], "{:.4f}"),
    ("RMS after [m]", lambda s: s["metrics"] and s["metrics"]["rms_post"], "{:.4f}"),
    ("max after [m]", lambda s: s["metrics"] and s["metrics"]["max_post"], "{:.4f}"),
    ("TV mu_ref", lambda s: s["metrics"] and s["metrics"]["chattering_tv"], "{:.1f}"),
    ("chatters", lambda s: s.get("chattering") and ("yes" if s["chattering"]["chattering"] else "no"), "{}"),
    ("lateness p99 [ms]", lambda s: _scaled((s["timing"].get("lateness_s") or {}).get("p99"), 1e3), "{:.3f}"),
)
"""(header, value of a summary, format) of the side-by-side table."""

COMPARISON_LEGEND = {
    "log": "the flight log's file name",
    "controller": "compensator [gain preset] the log's config names",
    "duration [s]": "time from the first to the last logged cycle",
    "rate [Hz]": "control cycles per second achieved",
    "tracking [s]": "time in state tracking",
    "failsafes": "failsafe events in the log",
    "ISE [m²s]": "integral of the squared end-effector error over tracking (measured position)",
    "ISE after [m²s]": "the same from the end of the transient on (replay --transient)",
    "RMS after [m]": "root mean square end-effector error after the transient",
    "max after [m]": "largest end-effector error after the transient",
    "TV mu_ref": "total variation of the commanded mu_ref (chattering): sum of |change| per cycle [m/s, rad/s]",
    "chatters": "limit cycle: a channel at its limit > 5 % of tracking time, or > 0.5 sign changes/s beyond "
    "half its bound",
    "lateness p99 [ms]": "99th percentile of how late a control cycle started",
    "-": "no value: the log has no tracking cycles (or no timing record)",
}
"""What each column of the side-by-side table means (printed under it)."""


def comparison_rows(summaries: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Header and formatted cells of the side-by-side table, one row per log."""
    head = [h for h, _, _ in COMPARISON_COLUMNS]
    rows = [[_f(get(s), fmt) for _, get, fmt in COMPARISON_COLUMNS] for s in summaries]
    return head, rows


def format_comparison(summaries: list[dict]) -> str:
    """Several logs side by side: a plain-text table."""
    head, rows = comparison_rows(summaries)
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]

    def line(cells: list[str]) -> str:
        pairs = enumerate(zip(cells, widths, strict=True))
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in pairs)

    legend = [f"  {h:<18s} {COMPARISON_LEGEND[h]}" for h in [*head, "-"]]
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in rows] + ["", *legend])
