"""Identification of the base-parameter table from logged cycles (pure: arrays in, arrays out).

The model in velocity references (eq. 8, ``companion.model.dynamics``) is
linear in its base parameters: for channel ``i``

    mu_ref_i - mu_i = Y_i(q, mu, mu_dot) . pi_i,     pi_i = theta / Kv_i,

so each row of the 7 x 12 table ``pi`` is one linear least-squares problem
over the columns that channel sees (``structural_mask``). Only the ratios
``theta / Kv_i`` are identifiable, never the masses and loop gains apart.

Signals are low-passed with a zero-phase second-order Butterworth filter
(forward and backward) before the regressor is built, and the left-hand
side goes through the same filter; ``mu_dot`` is the central difference of
the filtered ``mu``. The last ``validation_fraction`` of the samples is held
out and predicted by simulating the velocity channels of the identified and
of a reference model with the logged inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.model import N_BASE, VelocityRefModel, regressor

CHANNELS = ("u_l", "u_m", "u_n", "omega", "dq1", "dq2", "dq3")
"""Names of the 7 channels of mu (rows of the base-parameter table)."""


def structural_mask(g: float = 9.81, samples: int = 64, seed: int = 0) -> np.ndarray:
    """Which base parameters each channel's regressor row can see, shape (7, 12) bool.

    Parameters
    ----------
    g : float
        Gravity [m/s^2].
    samples : int
        Random configurations and velocities tried [-].
    seed : int
        Seed of their generator [-].
    """
    rng = np.random.default_rng(seed)
    seen = np.zeros((7, N_BASE), dtype=bool)
    for _ in range(samples):
        q = rng.uniform(-math.pi, math.pi, 7)
        Y = regressor(q, rng.normal(size=7), rng.normal(size=7), g)
        seen |= np.abs(Y) > 1e-9
    return seen


def gravity_mask(g: float = 9.81, samples: int = 64, seed: int = 1) -> np.ndarray:
    """Which base parameters enter each channel's gravity term G, shape (7, 12) bool.

    Parameters
    ----------
    g : float
        Gravity [m/s^2].
    samples : int
        Random configurations tried [-].
    seed : int
        Seed of their generator [-].
    """
    rng = np.random.default_rng(seed)
    seen = np.zeros((7, N_BASE), dtype=bool)
    for _ in range(samples):
        seen |= np.abs(regressor(rng.uniform(-math.pi, math.pi, 7), np.zeros(7), np.zeros(7), g)) > 1e-9
    return seen


def butter2_filtfilt(x: np.ndarray, fs: float, fc: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass along axis 0 (forward + backward).

    Parameters
    ----------
    x : ndarray, shape (N, ...)
    fs, fc : float
        Sample rate and cut-off [Hz], fc < fs / 2.
    """
    if not 0 < fc < fs / 2:
        raise ValueError(f"cut-off {fc} Hz must be between 0 and fs/2 = {fs / 2} Hz")
    k = math.tan(math.pi * fc / fs)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    b = (b0, 2 * b0, b0)
    a1 = 2.0 * (k * k - 1.0) * norm
    a2 = (1.0 - math.sqrt(2.0) * k + k * k) * norm

    def run(u: np.ndarray) -> np.ndarray:
        y = np.empty_like(u)
        x1 = x2 = u[0]
        y1 = y2 = u[0]  # start in steady state at the first sample
        for n in range(len(u)):
            xn = u[n]
            yn = b[0] * xn + b[1] * x1 + b[2] * x2 - a1 * y1 - a2 * y2
            x2, x1, y2, y1 = x1, xn, y1, yn
            y[n] = yn
        return y

    x = np.asarray(x, dtype=float)
    return run(run(x)[::-1])[::-1]


@dataclass
class IdentResult:
    """Outcome of ``identify``.

    Attributes
    ----------
    table : ndarray, shape (7, 12)
        Identified base-parameter table (entries a channel does not see keep
        the prior's value).
    identified : ndarray, shape (7, 12) bool
        Entries that were fitted (the channel sees them and this flight
        determines them to ``max_rel_std``); the others keep the prior's value.
    rel_std : ndarray, shape (7, 12)
        Relative standard error of each fitted entry (NaN elsewhere).
    cond : list of float
        Condition number of each channel's column-scaled regressor.
    r2_fit, r2_validation : list of float
        Coefficient of determination per channel on the fitted and the
        held-out samples (one-step regression).
    rms_validation : dict
        RMS velocity error of the simulated held-out segment per channel, for
        ``"identified"`` and ``"prior"``.
    rel_std_all : ndarray, shape (7, 12)
        Relative standard errors of the first fit, with every observable
        column of the channel free.
    n_fit, n_validation : int
    """

    table: np.ndarray
    identified: np.ndarray
    rel_std: np.ndarray
    cond: list[float]
    r2_fit: list[float]
    r2_validation: list[float]
    rms_validation: dict[str, list[float]] = field(default_factory=dict)
    n_fit: int = 0
    n_validation: int = 0
    rel_std_all: np.ndarray | None = None

    def well_conditioned(self, max_rel_std: float = 0.02) -> np.ndarray:
        """Entries determined to ``max_rel_std`` when *every* column of their channel
        is free (so an entry that only looks certain because a collinear partner was
        fixed at the prior does not count), shape (7, 12) bool.

        Parameters
        ----------
        max_rel_std : float
            Largest relative standard error of an entry that counts as determined [-].
        """
        rs = self.rel_std_all if self.rel_std_all is not None else self.rel_std
        well: np.ndarray = self.identified & (np.nan_to_num(rs, nan=np.inf) < max_rel_std)
        return well


def identify(
    t: np.ndarray,
    q: np.ndarray,
    mu: np.ndarray,
    mu_ref: np.ndarray,
    prior: VelocityRefModel,
    cutoff_hz: float = 2.0,
    validation_fraction: float = 0.25,
    skip_s: float = 2.0,
    latency_s: float | np.ndarray = 0.0,
    max_rel_std: float = 0.1,
) -> IdentResult:
    """Fit the base-parameter table to logged cycles.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Cycle times [s] (uniform).
    q, mu, mu_ref : ndarray, shape (N, 7)
        Measured configuration and velocities, and the velocity references
        sent (what the low-level loops were asked to track).
    prior : VelocityRefModel
        Supplies the entries a channel cannot see, ``g``, and the reference
        model for the validation comparison.
    cutoff_hz : float
        Low-pass cut-off [Hz].
    validation_fraction : float
        Share of the samples (at the end) held out [-].
    skip_s : float
        Samples dropped at both ends of the filtered record (filter edges) [s].
    latency_s : float or ndarray, shape (7,)
        Age of the measurements when they were logged, per channel or one
        for all (the logs' median ``telemetry_age_s``): each channel's
        reference is delayed by it before the fit, so cause and effect line
        up. 20 ms of uncorrected latency biases the vehicle's inertia-to-gain
        ratios by ~4 %.
    max_rel_std : float
        Entries whose relative standard error exceeds this are not
        identifiable from this flight: they are fixed at the prior's value
        and the rest refitted (repeated until no entry is dropped) [-].
    """
    t = np.asarray(t, dtype=float)
    if len(t) < 200:
        raise ValueError(f"need at least 200 cycles to identify, got {len(t)}")
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    lags = np.rint(np.broadcast_to(np.asarray(latency_s, dtype=float), (7,)) * fs).astype(int)
    mu_ref = np.array(mu_ref, dtype=float)
    for i, lag in enumerate(lags):  # mu_ref[k - lag] caused what was measured at k
        if lag > 0:
            mu_ref[:, i] = np.concatenate([np.repeat(mu_ref[:1, i], lag), mu_ref[:-lag, i]])
    qf = butter2_filtfilt(q, fs, cutoff_hz)
    muf = butter2_filtfilt(mu, fs, cutoff_hz)
    uf = butter2_filtfilt(mu_ref, fs, cutoff_hz)
    mudf = np.gradient(muf, dt, axis=0)
    skip = int(round(skip_s * fs))
    idx = np.arange(skip, len(t) - skip)
    n_val = int(len(idx) * validation_fraction)
    fit_idx, val_idx = idx[: len(idx) - n_val], idx[len(idx) - n_val :]
    Y = np.stack([regressor(qf[k], muf[k], mudf[k], prior.g) for k in idx])  # (n, 7, 12)
    lhs = (uf - muf)[idx]
    mask = structural_mask(prior.g)
    fitted = mask.copy()
    # A loop that settles within a few samples shows no inertia in the log: on
    # such channels (the servos: 100-300 1/s against a 100 Hz log) only the
    # gravity columns (A, B: the droop under load) can be fitted.
    bandwidth = 1.0 / np.maximum(np.abs(np.diag(prior.terms(np.median(q, axis=0), np.zeros(7)).M)), 1e-12)
    fast = bandwidth > 2.0 * math.pi * fs / 10.0
    fitted[fast] &= gravity_mask(prior.g)[fast]
    table = prior.pi.copy()
    rel_std = np.full((7, N_BASE), np.nan)
    rel_std_all = np.full((7, N_BASE), np.nan)
    cond, r2f, r2v = [], [], []
    nf = len(fit_idx)
    # filtered residuals are correlated over ~fs / (2 fc) samples: count independent ones
    corr = max(1.0, fs / (2.0 * cutoff_hz))
    for i in range(7):
        while True:
            cols = np.flatnonzero(fitted[i])
            if not cols.size:
                p, sd, c = np.zeros(0), np.zeros(0), math.nan
                break
            fixed = np.flatnonzero(mask[i] & ~fitted[i])
            b = lhs[:nf, i] - Y[:nf, i][:, fixed] @ table[i, fixed]
            p, sd, c = _lstsq(Y[:nf, i][:, cols], b, corr)
            if fitted[i].sum() == (mask[i] & fitted[i]).sum() and np.all(np.isnan(rel_std_all[i, cols])):
                rel_std_all[i, cols] = sd / np.maximum(np.abs(p), 1e-300)  # first pass: every column free
            bad = sd / np.maximum(np.abs(p), 1e-300) > max_rel_std
            if not bad.any() or len(cols) == 1:
                break
            if not cols.size:
                break
            worst = cols[np.argmax(np.where(bad, sd / np.maximum(np.abs(p), 1e-300), -1.0))]
            fitted[i, worst] = False  # not identifiable from this flight: keep the prior's value
        table[i, cols] = p
        rel_std[i, cols] = sd / np.maximum(np.abs(p), 1e-300)
        cond.append(c)
        A_all = Y[:, i][:, np.flatnonzero(mask[i])]
        pred = A_all @ table[i, np.flatnonzero(mask[i])]
        r2f.append(_r2(lhs[:nf, i], pred[:nf]))
        r2v.append(_r2(lhs[nf:, i], pred[nf:]) if len(pred) > nf else math.nan)
    result = IdentResult(
        table, fitted, rel_std, cond, r2f, r2v, n_fit=nf, n_validation=len(val_idx), rel_std_all=rel_std_all
    )
    if len(val_idx) > 10:
        ident = VelocityRefModel(table, prior.g)
        seg = slice(val_idx[0], val_idx[-1] + 1)
        result.rms_validation = {
            "identified": simulate_rms(ident, q[seg], mu[seg], mu_ref[seg], dt),
            "prior": simulate_rms(prior, q[seg], mu[seg], mu_ref[seg], dt),
        }
    return result


def _lstsq(A: np.ndarray, b: np.ndarray, corr: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Column-scaled least squares: solution, standard errors, condition number.

    ``corr`` is the number of samples per independent one (the residuals of
    low-passed signals are correlated); it inflates the standard errors.
    """
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    As = A / scale
    sol, *_ = np.linalg.lstsq(As, b, rcond=None)
    p = sol / scale
    res = b - A @ p
    s2 = float(res @ res) / max(len(b) - A.shape[1], 1) * corr
    sd = np.sqrt(np.abs(np.diag(np.linalg.pinv(As.T @ As)) * s2)) / scale
    sv = np.linalg.svd(As, compute_uv=False)
    return p, sd, float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf


def _r2(y: np.ndarray, yhat: np.ndarray) -> float:
    ss = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum((y - yhat) ** 2)) / ss if ss > 0 else math.nan


def simulate_rms(model: VelocityRefModel, q: np.ndarray, mu: np.ndarray, mu_ref: np.ndarray, dt: float) -> list[float]:
    """RMS error per channel of the velocities simulated from the logged inputs.

    The logged ``q`` is used as it is (teacher forcing of the configuration);
    ``mu`` is integrated from its first sample by semi-implicit Euler,
    ``(M/dt + I) mu+ = M/dt mu + mu_ref - (c(mu) - mu) - G``, stable for the
    fast servo channels at the log rate.

    Parameters
    ----------
    model : VelocityRefModel
        The model to simulate (eq. 8).
    q : ndarray, shape (N, 7)
        Logged configuration [m, m, m, rad, rad, rad, rad].
    mu : ndarray, shape (N, 7)
        Logged velocities [m/s, m/s, m/s, rad/s, rad/s, rad/s, rad/s].
    mu_ref : ndarray, shape (N, 7)
        Logged velocity references, same units as ``mu``.
    dt : float
        Sample period of the log [s].

    Returns
    -------
    list of float
        RMS error per channel of ``mu``, in its units.
    """
    m = mu[0].copy()
    err = np.zeros(7)
    for k in range(len(q) - 1):
        tm = model.terms(q[k], m)
        A = tm.M / dt + np.eye(7)
        rhs = tm.M @ m / dt + mu_ref[k] - (tm.c - m) - tm.G
        m = np.linalg.solve(A, rhs)
        err += (m - mu[k + 1]) ** 2
    rms: list[float] = np.sqrt(err / max(len(q) - 1, 1)).tolist()
    return rms
