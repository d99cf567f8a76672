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
