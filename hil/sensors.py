"""Sensors of the simulated plant: what the controllers get to see, and when.

Three streams, each sampled at its own rate from the plant's true state at the
sample instant ``t_k = phase + k / rate`` and delivered ``latency`` later
(PX4/MAVSDK-like numbers, DESIGN.md "Real PX4 towards MAVSDK"):

============  =======  ========  ==================================================
stream        rate     latency   content
============  =======  ========  ==================================================
position      50 Hz    20 ms     ``q[0:3]`` + noise 5 mm, ``mu[0:3]`` + noise 0.02 m/s
                                 (PX4 local position / velocity after ``set_rate 50``)
attitude      100 Hz   10 ms     ``q[3]`` (wrapped to [-pi, pi)) + noise 0.2 deg,
                                 ``mu[3]`` + noise 0.3 deg/s (attitude, angular rate)
joints        100 Hz   0         one GroupSyncRead per control cycle: positions
                                 quantised to 4096 ticks/rev, velocities to the
                                 0.229 rpm unit of Present Velocity (no other noise)
============  =======  ========  ==================================================

The true state at ``t_k`` is the plant's state at the newest plant step not
after ``t_k`` (the plant records every step, 1 ms apart by default), so the
sample times are exact on the plant grid. Every value carries the time it was
sampled (``Measurement.t_q``, ``t_mu``), so controllers take derivatives over
sample times, as in flight. The in-process plant delivers in the controllers'
frames (ENU, ``mu``): the NED/degrees/ticks conversions belong to the
links, and their simulated counterparts in ``hil`` do them from the
protocols' definitions.

Determinism: each stream has its own random generator (spawned from the
plant's seed) and draws one noise vector per sample index in order, whether
or not a sample is ever read, so the noise does not depend on how often
``measure`` is called.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.jit import njit  # numba if installed (sim extra), else plain Python

TICK = 2.0 * math.pi / 4096.0
"""Dynamixel X-series position unit [rad]."""
VELOCITY_UNIT = 0.229 * 2.0 * math.pi / 60.0
"""Dynamixel Present/Goal Velocity unit, 0.229 rpm [rad/s]."""


@dataclass(frozen=True)
class StreamConfig:
    """Timing of one sensor stream.

    Attributes
    ----------
    rate_hz : float
        Sample rate [Hz].
    latency : float
        Delay from the sample instant to delivery [s].
    phase : float
        Time of sample 0 [s] (samples at ``phase + k / rate_hz``).
    """

    rate_hz: float
    latency: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("StreamConfig.rate_hz must be > 0")
        if self.latency < 0:
            raise ValueError("StreamConfig.latency must be >= 0 [s]")


@dataclass(frozen=True)
class SensorConfig:
    """Rates, latencies, noise and quantisation of the plant's sensors.

    Attributes
    ----------
    position, attitude, joints : StreamConfig
        Stream timing (see the module docstring).
    sigma_position : float
        Position noise, each axis [m].
    sigma_velocity : float
        Velocity noise, each body axis [m/s].
    sigma_yaw : float
        Yaw noise [rad].
    sigma_yaw_rate : float
        Yaw-rate noise [rad/s].
    ticks_per_rev : int
        Servo position resolution.
    velocity_unit : float
        Servo velocity resolution [rad/s].
    noise : bool
        False gives noise-free (still quantised) outputs.
    """

    position: StreamConfig = field(default_factory=lambda: StreamConfig(50.0, 0.020))
    attitude: StreamConfig = field(default_factory=lambda: StreamConfig(100.0, 0.010))
    joints: StreamConfig = field(default_factory=lambda: StreamConfig(100.0, 0.0))
    sigma_position: float = 0.005
    sigma_velocity: float = 0.02
    sigma_yaw: float = math.radians(0.2)
    sigma_yaw_rate: float = math.radians(0.3)
    ticks_per_rev: int = 4096
    velocity_unit: float = VELOCITY_UNIT
    noise: bool = True

    @classmethod
    def perfect(cls) -> SensorConfig:
        """Every stream at 1 kHz, no latency, no noise, no quantisation step to speak of."""
        s = StreamConfig(1000.0, 0.0)
        return cls(position=s, attitude=s, joints=s, noise=False, ticks_per_rev=2**40, velocity_unit=1e-12)


@dataclass
class Measurement:
    """The newest sensor outputs at time ``t``, in the controllers' frames.

    Attributes
    ----------
    t : float
        Time the measurement was read [s].
    q : ndarray, shape (7,)
        Measured ``[x, y, z, psi, q1, q2, q3]`` [m, rad]; yaw wrapped to [-pi, pi).
    mu : ndarray, shape (7,)
        Measured ``[u_l, u_m, u_n, omega, dq1, dq2, dq3]`` [m/s, rad/s].
    t_position : float
        Sample time of ``q[0:3]`` and ``mu[0:3]`` [s].
    t_attitude : float
        Sample time of ``q[3]`` and ``mu[3]`` [s].
    t_joints : float
        Sample time of ``q[4:7]`` and ``mu[4:7]`` [s].
    """

    t: float
    q: np.ndarray
    mu: np.ndarray
    t_position: float
    t_attitude: float
    t_joints: float

    @property
    def t_q(self) -> np.ndarray:
        """Sample time of every entry of ``q`` (and of ``mu``) [s], shape (7,)."""
        return np.array([self.t_position] * 3 + [self.t_attitude] + [self.t_joints] * 3)

    @property
    def t_mu(self) -> np.ndarray:
        """Sample time of every entry of ``mu`` [s], shape (7,) (same as ``t_q``)."""
        return self.t_q

    def as_state(self):
        """``companion.control.State`` with ``t`` the read time."""
        from companion.control.types import State

        return State(q=self.q.copy(), mu=self.mu.copy(), t=self.t)


_NOISE_BLOCK = 1024
"""Rows of standard normals drawn at a time per noisy stream."""

_NEVER = -(2**62)


@njit(cache=True)
def _history_at(hist_t, hist_x, hist_ptr, t, out):
    """Newest recorded plant state with time <= t (+1e-9) into ``out`` (14,)."""
    H = hist_t.shape[0]
    head, count = hist_ptr[0], hist_ptr[1]
    idx = head
    for k in range(count):
        idx = (head - k + H) % H
        if hist_t[idx] <= t + 1e-9:
            break
    for i in range(14):
        out[i] = hist_x[idx, i]


@njit(cache=True)
def _sense(t, timing, k_first, k_last, sig, quant, z_pos, z_att, z_base, need, hist_t, hist_x, hist_ptr, q, mu, ts):
    """Update the outputs with every stream's newest delivered sample.

    Parameters
    ----------
    timing : ndarray, shape (3, 3)
        Per stream (position, attitude, joints): period, latency, phase [s].
    k_first, k_last : ndarray of int64, shape (3,)
        First valid sample index; index of the sample on display (updated).
    sig : ndarray, shape (4,)
        Noise sigmas: position, velocity, yaw, yaw rate (zero for no noise).
    quant : ndarray, shape (2,)
        Joint position and velocity steps [rad, rad/s].
    z_pos, z_att : ndarray, shapes (B, 6), (B, 2)
        Current blocks of standard normals; row ``k - k_first - z_base[s]``
        belongs to sample ``k``.
    z_base : ndarray of int64, shape (2,)
        Sample offset of row 0 of each block.
    need : ndarray of int64, shape (2,)
        Output: the row (from k_first) a stream needs when its block does not hold it.
    q, mu : ndarray, shape (7,)
        Outputs, updated where a stream has a new sample.
    ts : ndarray, shape (3,)
        Sample time per stream, updated.

    Returns
    -------
    int
        0 when done; 1 (position) or 2 (attitude) when that stream's noise
        block must be advanced to ``need[s]`` first (nothing of that stream
        was changed).
    """
    x = np.empty(14)
    for s in range(3):
        period, lat, phase = timing[s, 0], timing[s, 1], timing[s, 2]
        k = np.int64(math.floor((t - lat - phase) / period + 1e-9))
        if k < k_first[s] or k <= k_last[s]:
            continue
        if s < 2:
            row = k - k_first[s] - z_base[s]
            B = z_pos.shape[0] if s == 0 else z_att.shape[0]
            if row >= B:
                need[s] = k - k_first[s]
                return s + 1
        t_k = phase + k * period
        _history_at(hist_t, hist_x, hist_ptr, t_k, x)
        if s == 0:
            for i in range(3):
                q[i] = x[i] + sig[0] * z_pos[row, i]
                mu[i] = x[7 + i] + sig[1] * z_pos[row, 3 + i]
        elif s == 1:
            psi = x[3] + sig[2] * z_att[row, 0]
            q[3] = (psi + math.pi) % (2.0 * math.pi) - math.pi
            mu[3] = x[10] + sig[3] * z_att[row, 1]
        else:
            for i in range(3):
                q[4 + i] = np.round(x[4 + i] / quant[0]) * quant[0]
                mu[4 + i] = np.round(x[11 + i] / quant[1]) * quant[1]
        k_last[s] = k
        ts[s] = t_k
    return 0


class Sensors:
    """Samples the plant's true state into :class:`Measurement`.

    Parameters
    ----------
    cfg : SensorConfig
    seed : numpy.random.SeedSequence or int
        Seed of the noise streams.
    """

    def __init__(self, cfg: SensorConfig, seed) -> None:
        self.cfg = cfg
        self._seed = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        streams = (cfg.position, cfg.attitude, cfg.joints)
        self._timing = np.array([[1.0 / c.rate_hz, c.latency, c.phase] for c in streams])
        on = 1.0 if cfg.noise else 0.0
        self._sig = on * np.array([cfg.sigma_position, cfg.sigma_velocity, cfg.sigma_yaw, cfg.sigma_yaw_rate])
        self._quant = np.array([2.0 * math.pi / cfg.ticks_per_rev, cfg.velocity_unit])
        self._need = np.zeros(2, dtype=np.int64)
        self.reset(0.0, np.zeros(14))

    def reset(self, t0: float, x0: np.ndarray) -> None:
        """Restart the streams at ``t0``; until a first sample arrives the outputs show ``x0``.

        Parameters
        ----------
        t0 : float
            Start time [s]; the first sample of each stream is the first
            sample instant at or after ``t0``.
        x0 : ndarray, shape (14,)
            True ``[q, mu]`` at ``t0``, reported without noise (joints
            quantised, yaw wrapped) and time-stamped ``t0`` until each stream
            delivers its first sample.
        """
        self._rngs = [np.random.default_rng(s) for s in self._seed.spawn(2)]
        self._t0 = float(t0)
        self._k_first = np.array(
            [math.ceil((self._t0 - ph) / per - 1e-9) for per, _, ph in self._timing], dtype=np.int64
        )
        self._k_last = np.full(3, _NEVER, dtype=np.int64)
        self._z_pos = self._rngs[0].standard_normal((_NOISE_BLOCK, 6))
        self._z_att = self._rngs[1].standard_normal((_NOISE_BLOCK, 2))
        self._z_base = np.zeros(2, dtype=np.int64)
        x0 = np.asarray(x0, dtype=float)
        self._q = x0[:7].copy()
        self._mu = x0[7:].copy()
        self._q[3] = (self._q[3] + math.pi) % (2.0 * math.pi) - math.pi
        tick, vu = self._quant
        self._q[4:] = np.round(self._q[4:] / tick) * tick
        self._mu[4:] = np.round(self._mu[4:] / vu) * vu
        self._ts = np.full(3, self._t0)

    def _advance_block(self, s: int, row: int) -> None:
        """Draw noise blocks of stream ``s`` until the current one holds ``row``."""
        rng = self._rngs[s]
        z = self._z_pos if s == 0 else self._z_att
        base = int(self._z_base[s])
        while row >= base + z.shape[0]:
            base += z.shape[0]
            z = rng.standard_normal(z.shape)
        self._z_base[s] = base
        if s == 0:
            self._z_pos = z
        else:
            self._z_att = z

    def measure(self, t: float, hist_t: np.ndarray, hist_x: np.ndarray, hist_ptr: np.ndarray) -> Measurement:
        """Newest outputs of every stream at time ``t``.

        Parameters
        ----------
        t : float
            Time of the read [s]; the plant must have reached ``t`` minus
            the smallest latency.
        hist_t, hist_x, hist_ptr
            The plant's history of true states (ring buffer: times (H,),
            states (H, 14), ``[head, count]``).

        Returns
        -------
        Measurement
            Copies; safe to keep.
        """
        while True:
            code = _sense(
                t,
                self._timing,
                self._k_first,
                self._k_last,
                self._sig,
                self._quant,
                self._z_pos,
                self._z_att,
                self._z_base,
                self._need,
                hist_t,
                hist_x,
                hist_ptr,
                self._q,
                self._mu,
                self._ts,
            )
            if code == 0:
                break
            self._advance_block(code - 1, int(self._need[code - 1]))
        ts = self._ts
        return Measurement(float(t), self._q.copy(), self._mu.copy(), float(ts[0]), float(ts[1]), float(ts[2]))
