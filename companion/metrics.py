"""Tracking metrics over logged cycles (pure numpy).

The same functions serve ``companion compare`` (lockstep runs, ``hil``) and log
replay (``companion.replay``), so a replayed log reproduces a run's figures
exactly. Below both: it imports neither.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def ise(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Integral of the squared error by the trapezoid rule (the paper's Figure 18).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times [s], increasing.
    e : ndarray, shape (N, k)
        Error per axis [m].

    Returns
    -------
    ndarray, shape (k,)
        ISE per axis [m^2 s].
    """
    t = np.asarray(t, dtype=float)
    e2 = np.asarray(e, dtype=float) ** 2
    if len(t) < 2:
        return np.zeros(e2.shape[1])
    dt = np.diff(t)[:, None]
    return np.sum(0.5 * (e2[1:] + e2[:-1]) * dt, axis=0)


@dataclass(frozen=True)
class RunMetrics:
    """Figures of one run. Errors in m, ISE in m^2 s, efforts in the units of mu.

    ``post`` figures are taken over ``t >= transient_s`` (from the start of
    the run or of tracking, whichever the caller's ``t`` counts from).
    """

    duration_s: float
    cycles: int
    transient_s: float
    ise_xyz: list[float]
    ise_total: float
    ise_post_xyz: list[float]
    ise_post_total: float
    rms_post: float
    max_post: float
    max_all: float
    effort_peak: list[float]
    effort_rms: list[float]
    chattering_tv: float
    chattering_tv_post: float

    def to_dict(self) -> dict:
        return asdict(self)


def compute_metrics(t: np.ndarray, xi_tilde: np.ndarray, mu_ref: np.ndarray, transient_s: float = 30.0) -> RunMetrics:
    """ISE, RMS/max error, control effort and chattering of one run.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Cycle times [s].
    xi_tilde : ndarray, shape (N, 3)
        End-effector error xi_d - xi [m] (measured or true).
    mu_ref : ndarray, shape (N, 7)
        Velocity references sent [m/s, rad/s].
    transient_s : float
        Start of the "after the transient" window [s].

    Returns
    -------
    RunMetrics
        ``chattering_tv`` is the total variation of mu_ref summed over the
        channels, sum_k |mu_ref[k+1] - mu_ref[k]|_1.
    """
    t = np.asarray(t, dtype=float)
    xi_tilde = np.asarray(xi_tilde, dtype=float)
    mu_ref = np.asarray(mu_ref, dtype=float)
    if len(t) == 0:
        raise ValueError("no cycles to compute metrics over")
    post = t >= transient_s
    norm = np.linalg.norm(xi_tilde, axis=1)
    i_all = ise(t, xi_tilde)
    i_post = ise(t[post], xi_tilde[post]) if post.sum() >= 2 else np.zeros(3)
    tv = np.abs(np.diff(mu_ref, axis=0)).sum(axis=1)
    tv_post = tv[post[1:]].sum() if len(tv) else 0.0
    return RunMetrics(
        duration_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        cycles=int(len(t)),
        transient_s=float(transient_s),
        ise_xyz=i_all.tolist(),
        ise_total=float(i_all.sum()),
        ise_post_xyz=i_post.tolist(),
        ise_post_total=float(i_post.sum()),
        rms_post=float(np.sqrt(np.mean(norm[post] ** 2))) if post.any() else float("nan"),
        max_post=float(norm[post].max()) if post.any() else float("nan"),
        max_all=float(norm.max()),
        effort_peak=np.abs(mu_ref).max(axis=0).tolist(),
        effort_rms=np.sqrt(np.mean(mu_ref**2, axis=0)).tolist(),
        chattering_tv=float(tv.sum()),
        chattering_tv_post=float(tv_post),
    )


def tracking_segments(mask: np.ndarray) -> list[np.ndarray]:
    """Index arrays of the runs of consecutive True entries of ``mask``."""
    idx = np.flatnonzero(np.asarray(mask, dtype=bool))
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if len(idx) else []


def compute_metrics_segments(
    t: np.ndarray, xi_tilde: np.ndarray, mu_ref: np.ndarray, mask: np.ndarray, transient_s: float = 30.0
) -> RunMetrics:
    """`compute_metrics` over the cycles where ``mask`` is True, segment by segment.

    A log that leaves tracking and comes back has several segments; the ISE
    and the total variation are summed per segment (nothing is integrated
    across a gap), RMS and maxima are taken over all selected cycles. With
    one segment this is exactly ``compute_metrics`` of that segment.

    Parameters
    ----------
    t, xi_tilde, mu_ref, transient_s
        As in `compute_metrics`; ``t`` already counted from the desired origin.
    mask : ndarray of bool, shape (N,)
        Cycles to include (e.g. state == "tracking").
    """
    segs = tracking_segments(mask)
    if not segs:
        raise ValueError("no cycles to compute metrics over")
    parts = [compute_metrics(t[s], xi_tilde[s], mu_ref[s], transient_s) for s in segs]
    if len(parts) == 1:
        return parts[0]
    sel = np.concatenate(segs)
    tt, norm, u = t[sel], np.linalg.norm(xi_tilde[sel], axis=1), mu_ref[sel]
    post = tt >= transient_s
    return RunMetrics(
        duration_s=float(sum(p.duration_s for p in parts)),
        cycles=len(sel),
        transient_s=float(transient_s),
        ise_xyz=np.sum([p.ise_xyz for p in parts], axis=0).tolist(),
        ise_total=float(sum(p.ise_total for p in parts)),
        ise_post_xyz=np.sum([p.ise_post_xyz for p in parts], axis=0).tolist(),
        ise_post_total=float(sum(p.ise_post_total for p in parts)),
        rms_post=float(np.sqrt(np.mean(norm[post] ** 2))) if post.any() else float("nan"),
        max_post=float(norm[post].max()) if post.any() else float("nan"),
        max_all=float(norm.max()),
        effort_peak=np.abs(u).max(axis=0).tolist(),
        effort_rms=np.sqrt(np.mean(u**2, axis=0)).tolist(),
        chattering_tv=float(sum(p.chattering_tv for p in parts)),
        chattering_tv_post=float(sum(p.chattering_tv_post for p in parts)),
    )


# --------------------------------------------------------------------------- chattering (limit cycles)

MU_CHANNELS = ("u_l", "u_m", "u_n", "omega", "dq1", "dq2", "dq3")
"""The seven entries of mu_ref / mu_c."""
LIMIT_CHANNELS = ("horizontal", "u_n", "omega", "dq1", "dq2", "dq3")
"""Channels of the at-limit fraction: u_l and u_m as one, the norm of the pair (their bound is on the norm)."""
AT_LIMIT_LEVEL = 0.95
"""A command is at its limit when ``|u| >= AT_LIMIT_LEVEL x bound``."""
SIGN_LEVEL = 0.5
"""Sign changes are counted on the part of a command beyond ``SIGN_LEVEL x bound`` (either side)."""
HF_CUTOFF_HZ = 2.0
"""High-frequency power: above this frequency [Hz]."""
CHATTER_AT_LIMIT = 0.05
"""A run chatters when a channel is at its limit for more than this fraction of the tracking time."""
CHATTER_SIGN_RATE = 0.5
"""... or changes sign beyond half its bound more often than this [1/s]."""


@dataclass(frozen=True)
class ChatterMetrics:
    """Chattering figures of the tracking cycles of one run (`chattering_metrics`).

    Attributes
    ----------
    tracking_s : float
        Tracking time the rates are taken over: cycles x their median period [s].
    at_limit : dict of str -> float
        Per `LIMIT_CHANNELS`: fraction of the tracking cycles with ``|u| >= 0.95 bound`` [-]
        (``horizontal``: the norm of (u_l, u_m) against the horizontal bound).
    sign_changes_per_s : dict of str -> float
        Per `MU_CHANNELS`: changes of sign of the part of the command beyond half its bound
        (a swing from above +bound/2 to below -bound/2 or back), per second of tracking [1/s].
        u_l and u_m each against the horizontal bound.
    tv_per_s : dict of str -> float
        Per `MU_CHANNELS`: total variation sum |u[k+1] - u[k]| within tracking segments, per second
        [m/s^2 for u_l..u_n, rad/s^2 for the others].
    hf_power_ratio : dict of str -> float
        Per `MU_CHANNELS`: power of mu_ref above `HF_CUTOFF_HZ` over that of mu_c, the kinematic
        controller's command the compensator follows (1: the compensator adds no high-frequency
        content; NaN without mu_c or when neither has any) [-].
    chattering : bool
        Some channel at its limit more than `CHATTER_AT_LIMIT` of the time, or with more than
        `CHATTER_SIGN_RATE` sign changes per second.
    reasons : list of str
        Why it chatters, one line per channel and figure (empty when it does not).
    """

    tracking_s: float
    at_limit: dict[str, float]
    sign_changes_per_s: dict[str, float]
    tv_per_s: dict[str, float]
    hf_power_ratio: dict[str, float]
    chattering: bool
    reasons: list[str]

    def to_dict(self) -> dict:
        return asdict(self)


def sign_changes(u: np.ndarray, level: float) -> int:
    """Changes of sign of the part of ``u`` beyond ``level`` (samples within +-level are skipped).

    Parameters
    ----------
    u : ndarray, shape (N,)
        One channel of a command.
    level : float
        Half-width of the dead zone, > 0 [units of u].

    Returns
    -------
    int
        How often ``u`` went from above ``+level`` to below ``-level`` or back.
    """
    u = np.asarray(u, dtype=float)
    s = np.where(u > level, 1, np.where(u < -level, -1, 0))
    s = s[s != 0]
    return int(np.count_nonzero(s[1:] != s[:-1])) if len(s) > 1 else 0


def hf_power(u: np.ndarray, dt: float, cutoff_hz: float = HF_CUTOFF_HZ) -> np.ndarray:
    """Power of each column of ``u`` above ``cutoff_hz`` (periodogram, mean removed).

    Parameters
    ----------
    u : ndarray, shape (N, k)
        Uniformly sampled signals.
    dt : float
        Sample period [s].
    cutoff_hz : float
        [Hz].

    Returns
    -------
    ndarray, shape (k,)
        Mean square of the content above the cutoff (Parseval: the sum of the one-sided
        spectrum's bins above it) [units of u squared].
    """
    u = np.asarray(u, dtype=float)
    n = len(u)
    if n < 2:
        return np.zeros(u.shape[1])
    x = np.fft.rfft(u - u.mean(axis=0), axis=0)
    f = np.fft.rfftfreq(n, dt)
    p = np.abs(x) ** 2 / n**2
    p[1 : (n + 1) // 2] *= 2.0  # one-sided: every bin but DC and (even n) Nyquist counts twice
    return p[f > cutoff_hz].sum(axis=0)


def chattering_metrics(
    t: np.ndarray,
    mu_ref: np.ndarray,
    bounds: np.ndarray,
    mu_c: np.ndarray | None = None,
    mask: np.ndarray | None = None,
) -> ChatterMetrics:
    """Chattering of a run's commands over its tracking cycles (issue 13: no limit cycles, measured).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Cycle times [s].
    mu_ref : ndarray, shape (N, 7)
        Velocity references sent [m/s, rad/s].
    bounds : ndarray, shape (7,)
        Saturation bound of each channel (``VelocityLimits.as_array()``: the horizontal bound,
        on the norm of (u_l, u_m), given for both) [m/s, rad/s].
    mu_c : ndarray, shape (N, 7), optional
        The kinematic controller's command (for `ChatterMetrics.hf_power_ratio`).
    mask : ndarray of bool, shape (N,), optional
        The tracking cycles (default all); each run of consecutive cycles is one segment, nothing
        is counted across a gap.

    Returns
    -------
    ChatterMetrics
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(mu_ref, dtype=float)
    b = np.asarray(bounds, dtype=float)
    segs = tracking_segments(np.ones(len(t), bool) if mask is None else mask)
    segs = [s for s in segs if np.all(np.isfinite(u[s]))] if segs else []
    n = sum(len(s) for s in segs)
    diffs = np.concatenate([np.diff(t[s]) for s in segs]) if segs else np.empty(0)
    period = float(np.median(diffs)) if len(diffs) else 0.0
    dur = n * period
    at = np.zeros(6)
    flips = np.zeros(7)
    tv = np.zeros(7)
    p_ref, p_c = np.zeros(7), np.zeros(7)
    c = None if mu_c is None else np.asarray(mu_c, dtype=float)
    for s in segs:
        us = u[s]
        at[0] += np.count_nonzero(np.hypot(us[:, 0], us[:, 1]) >= AT_LIMIT_LEVEL * b[0])
        at[1:] += np.count_nonzero(np.abs(us[:, 2:]) >= AT_LIMIT_LEVEL * b[2:], axis=0)
        flips += [sign_changes(us[:, j], SIGN_LEVEL * b[j]) for j in range(7)]
        tv += np.abs(np.diff(us, axis=0)).sum(axis=0)
        if c is not None and len(s) > 1 and np.all(np.isfinite(c[s])):
            grid = t[s][0] + period * np.arange(len(s))  # the cycles on a uniform grid (jitter removed)
            p_ref += hf_power(np.column_stack([np.interp(grid, t[s], us[:, j]) for j in range(7)]), period)
            p_c += hf_power(np.column_stack([np.interp(grid, t[s], c[s][:, j]) for j in range(7)]), period)
    frac = at / n if n else np.zeros(6)
    rate = flips / dur if dur > 0 else np.zeros(7)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(p_c > 0, p_ref / p_c, np.where(p_ref > 0, np.inf, np.nan)) if c is not None else None
    reasons = [
        f"{k} at its limit {f:.1%} of tracking time (> {CHATTER_AT_LIMIT:.0%})"
        for k, f in zip(LIMIT_CHANNELS, frac, strict=True)
        if f > CHATTER_AT_LIMIT
    ] + [
        f"{k} changes sign beyond half its bound {r:.2f} times/s (> {CHATTER_SIGN_RATE:g})"
        for k, r in zip(MU_CHANNELS, rate, strict=True)
        if r > CHATTER_SIGN_RATE
    ]
    return ChatterMetrics(
        tracking_s=float(dur),
        at_limit={k: float(v) for k, v in zip(LIMIT_CHANNELS, frac, strict=True)},
        sign_changes_per_s={k: float(v) for k, v in zip(MU_CHANNELS, rate, strict=True)},
        tv_per_s={k: float(v / dur) if dur > 0 else 0.0 for k, v in zip(MU_CHANNELS, tv, strict=True)},
        hf_power_ratio={
            k: float(v) for k, v in zip(MU_CHANNELS, ratio if ratio is not None else np.full(7, np.nan), strict=True)
        },
        chattering=bool(reasons),
        reasons=reasons,
    )
