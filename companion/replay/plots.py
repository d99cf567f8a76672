"""Paper-style figures of logged runs (the style of ``hil/plots.py``), as PNG files or bytes.

Per log: the 3-D trajectory (desired vs measured end-effector), the errors
over time, the control signals (mu_c vs mu_ref, vehicle channels), the joint
velocities (mu_c, mu_ref and measured mu) and the ISE bars per axis. Across
logs: ISE bars side by side (the paper's Figure 18 from real flights). For a
rerun: the errors of the flown and the simulated runs overlaid.

matplotlib is imported here only (the ``sim`` extra); the Agg backend, no display.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from companion.replay.loader import ReplayLog

_MU = ["u_l [m/s]", "u_m [m/s]", "u_n [m/s]", "omega [rad/s]", "dq1 [rad/s]", "dq2 [rad/s]", "dq3 [rad/s]"]
DPI = 110


def _finish(fig: Figure, title: str) -> Figure:
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _transient_line(ax, s: dict) -> None:
    if s.get("tracking"):
        ax.axvline(s["tracking"]["start_s"] + s["transient_s"], color="0.6", ls=":", lw=1)


def figure_trajectory(c: dict, title: str) -> Figure:
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*c["xi_d"].T, "k--", lw=1.2, label="desired xi_d")
    ax.plot(*c["xi"].T, "tab:blue", lw=1.0, label="end-effector xi (measured)")
    if "xi_true" in c:
        ax.plot(*c["xi_true"].T, color="tab:orange", lw=0.6, alpha=0.7, label="xi (simulator's true)")
    first = np.flatnonzero(np.all(np.isfinite(c["xi"]), axis=1))
    if len(first):
        ax.scatter(*c["xi"][first[0]], color="tab:red", s=20, label="start")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.legend(loc="upper left", fontsize=8)
    return _finish(fig, title)


def figure_errors(c: dict, s: dict, title: str) -> Figure:
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for i, lab in enumerate("xyz"):
        ax.plot(c["t"], c["xi_tilde"][:, i], lw=0.9, label=f"error {lab}")
    _transient_line(ax, s)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("xi_d - xi [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    return _finish(fig, title)


def figure_signals(c: dict, channels: range, title: str, measured: bool = False) -> Figure:
    fig, axes = plt.subplots(len(channels), 1, figsize=(7.0, 1.4 * len(channels) + 0.6), sharex=True)
    for ax, i in zip(np.atleast_1d(axes), channels, strict=True):
        ax.plot(c["t"], c["mu_c"][:, i], color="0.5", lw=0.8, label="mu_c")
        ax.plot(c["t"], c["mu_ref"][:, i], lw=0.8, label="mu_ref")
        if measured:
            ax.plot(c["t"], c["mu"][:, i], lw=0.7, alpha=0.8, label="mu (measured)")
        ax.set_ylabel(_MU[i], fontsize=8)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7, ncol=3, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    return _finish(fig, title)


def figure_ise_axes(s: dict, title: str) -> Figure:
    m = s["metrics"]
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    x = np.arange(4)
    w = 0.38
    ax.bar(x - w / 2, [*m["ise_xyz"], m["ise_total"]], w, color="tab:gray", label="whole run")
    ax.bar(
        x + w / 2, [*m["ise_post_xyz"], m["ise_post_total"]], w, color="tab:blue", label=f"after {s['transient_s']:g} s"
    )
    ax.set_xticks(x, ["x", "y", "z", "total"])
    ax.set_ylabel("ISE [m² s]")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, title)


def figure_ise_logs(labels: list[str], metrics: list[dict], title: str) -> Figure:
    """ISE of several runs side by side (whole run and after the transient)."""
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.3 * len(labels) + 4), 3.8))
    x = np.arange(len(labels))
    axes[0].bar(x, [m["ise_total"] for m in metrics], color="tab:gray")
    axes[0].set_title("ISE, whole run", fontsize=9)
    axes[1].bar(x, [m["ise_post_total"] for m in metrics], color="tab:blue")
    axes[1].set_title(f"ISE after the transient ({metrics[0]['transient_s']:g} s)", fontsize=9)
    for ax in axes:
        ax.set_xticks(x, [_wrap(lab) for lab in labels], fontsize=7)
        ax.set_ylabel("m² s")
        ax.grid(axis="y", alpha=0.3)
    return _finish(fig, title)


def figure_rerun(traces: list, title: str) -> Figure:
    """Norm of the end-effector error of the flown run and the reruns over time."""
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for k, tr in enumerate(traces):
        ax.plot(
            tr.t, np.linalg.norm(tr.xi_tilde, axis=1), lw=1.0 if k else 1.3, color=None if k else "k", label=tr.label
        )
    ax.axvline(traces[0].metrics["transient_s"], color="0.6", ls=":", lw=1)
    ax.set_xlabel("t since the start of tracking [s]")
    ax.set_ylabel("|xi_d - xi| [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _finish(fig, title)


def _wrap(label: str, width: int = 18) -> str:
    return "\n".join(label[i : i + width] for i in range(0, len(label), width))


def slug(text: str) -> str:
    """A file-name-safe version of ``text``."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "log"


def log_figures(rl: ReplayLog, s: dict) -> Iterator[tuple[str, Callable[[], Figure]]]:
    """``(name, build)`` of the figures of one log (built lazily, one at a time)."""
    c, name = rl.columns, Path(s["file"]).name
    title = f"{name}: {s['label']}"

    def has(*keys: str) -> bool:
        return all(k in c for k in keys)

    if rl.n < 2 or not has("t", "xi_tilde"):
        return
    if has("xi_d", "xi"):
        yield "trajectory", lambda: figure_trajectory(c, f"Trajectory, {title}")
    yield "errors", lambda: figure_errors(c, s, f"End-effector error, {title}")
    if has("mu_c"):
        yield "control", lambda: figure_signals(c, range(4), f"Control signals mu_c vs mu_ref, {title}")
        if has("mu"):
            yield "joints", lambda: figure_signals(c, range(4, 7), f"Joint velocities, {title}", measured=True)
    if s["metrics"] is not None:
        yield "ise", lambda: figure_ise_axes(s, f"ISE per axis, {title}")


def png_bytes(fig: Figure) -> bytes:
    """Render and close ``fig``; the PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    plt.close(fig)
    return buf.getvalue()
