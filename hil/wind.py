"""Wind for the simulated plant: a mean wind plus Dryden gusts, and the drag numbers.

Mean wind
---------
Default 8.3 km/h = 2.306 m/s (the paper's section 4), blowing *from* a
compass heading (meteorological convention: degrees clockwise from north,
the direction the wind comes from), default 270 (from the west, so the air
moves towards +x, east, in ENU).

Gusts: Dryden model of MIL-F-8785C, low altitude
------------------------------------------------
MIL-F-8785C (1980), section 3.7, low-altitude model (h < 1000 ft), with the
turbulence axes aligned with the mean wind (u along it, v horizontal to its
left, w up). Intensity from the wind speed at 20 ft, ``W20``. By default
(``turbulence = "from_wind"``) W20 follows the configured mean wind: the mean
wind is taken as measured at the vehicle's height ``h`` and carried to 20 ft by
the standard's low-altitude mean-wind profile (log law, Category C roughness
z0 = 0.15 ft)::

    W20 = U(h) ln(20 / z0) / ln(h / z0)          (h clamped to >= 10 ft)

so at 2 m (10 ft) W20 = 1.165 U: the paper's 8.3 km/h gives W20 = 2.69 m/s,
sigma_u = 0.53 m/s. The standard's named intensities stay explicit choices
whatever the mean wind: light 15 kt, moderate 30 kt, severe 45 kt (and
"none"). With ``h`` in ft, clamped to >= 10 ft as the standard does::

    sigma_w = 0.1 W20
    sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    L_u = L_v = h / (0.177 + 0.000823 h)^1.2,   L_w = h          [ft]

At the default 2 m (clamped to 10 ft = 3.05 m) and light turbulence:
sigma_w = 0.772 m/s, sigma_u = sigma_v = 1.515 m/s, L_u = L_v = 23.0 m,
L_w = 3.05 m. The shaping filters of the standard's Dryden forms::

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2
    H_w(s) = sigma_w sqrt(L_w / (pi V)) (1 + sqrt(3) (L_w/V) s) / (1 + (L_w/V) s)^2

are used as they stand: first order for u, the **second-order** forms for v
and w (not the first-order approximation). Each is realised as a linear
system driven by white noise and discretised *exactly* for the step ``dt``
(matrix exponential and the integrated noise covariance, Van Loan's method),
so the discrete gusts have the standard's variances and correlations at any
step. The noise intensity is set so that each output's stationary variance
is ``sigma^2`` (the normalisation of the standard's spectra). The gust state
starts from its stationary distribution.

``V`` is the speed at which the frozen turbulence field passes the vehicle.
The standard uses the aircraft's airspeed; a hovering multicopter sees the
field carried past by the mean wind, so ``V = max(mean wind speed,
min_advection_speed)`` (default floor 1 m/s), constant for the run.

Drag
----
``F = 1/2 rho Cd A |v_rel| v_rel`` with ``v_rel`` the air velocity relative
to the body (:class:`DragConfig`, kernels in ``hil.plant.dynamics.wind_force``;
:func:`drag_generalised_force` is the plain numpy reference):

- vehicle, a 550 mm hexacopter, body-frame ``Cd A``: forward and lateral
  1.0 x 0.06 m^2 (frame, battery, landing gear and motors seen from the
  side), vertical 1.0 x 0.2 m^2 (the six rotor discs' blockage seen from
  above, ~0.25 m^2 swept, with the frame; a rough figure: rotor-induced drag
  is not modelled otherwise);
- each arm link a cylinder of diameter 0.03 m (XM430 servo bodies and
  brackets, 28.5 x 46.5 mm, average with the tubes), Cd = 1.2 (a circular
  cylinder in cross flow at Re ~ 5e3), only the velocity component normal
  to the link axis counts (cross-flow principle), lumped at the midpoint and
  mapped to ``mu`` coordinates with the point's Jacobian (``J^T F``);
- air density 1.225 kg/m^3 (ISA sea level).

At the mean wind alone the vehicle body feels ~0.2 N, the arm ~0.1 N. The
plant's vehicle loops have no integral action (the model's ``Kv (mu_ref -
mu)``), so a steady drag shows up as a steady velocity error ``F / Kv``
(~0.04 m/s forward): a disturbance for the compensators to reject.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.jit import njit  # numba if installed (sim extra), else plain Python

FT = 0.3048
"""One foot [m]."""
KNOT = 1852.0 / 3600.0
"""One knot [m/s]."""

TURBULENCE_W20_KNOTS = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}
"""MIL-F-8785C wind speed at 20 ft by turbulence intensity [kt]."""

FROM_WIND = "from_wind"
"""The default intensity: W20 from the configured mean wind (`w20_from_mean`), not a named one."""

TURBULENCE_CHOICES = (FROM_WIND, *TURBULENCE_W20_KNOTS)
"""Every accepted ``turbulence`` value."""

Z0_FT = 0.15
"""Surface roughness of MIL-F-8785C's mean-wind profile for Category C flight phases [ft]
(terminal phases near the ground; the standard's other phases use 2.0 ft)."""


def w20_from_mean(mean_speed: float, height_m: float) -> float:
    """Wind speed at 20 ft from the mean wind ``mean_speed`` measured at ``height_m``.

    MIL-F-8785C's low-altitude mean-wind profile (log law) ``u(h) = W20 ln(h / z0) / ln(20 / z0)``
    with ``z0 = 0.15 ft`` (`Z0_FT`), inverted. ``h`` in ft is clamped to >= 10 ft as the standard's
    turbulence model clamps it (the scales of `WindConfig.dryden_scales` use the same height).

    Parameters
    ----------
    mean_speed : float
        Mean wind speed at ``height_m`` [m/s].
    height_m : float
        Height above ground [m].

    Returns
    -------
    float
        W20 [m/s]; at the default 2 m (-> 10 ft) ``W20 = 1.165 x mean_speed``.
    """
    h_ft = max(height_m / FT, 10.0)
    return float(mean_speed) * math.log(20.0 / Z0_FT) / math.log(h_ft / Z0_FT)


@dataclass(frozen=True)
class WindConfig:
    """Mean wind and turbulence.

    Attributes
    ----------
    mean_speed : float
        Mean wind speed [m/s] (default 8.3 km/h, the paper's).
    from_heading_deg : float
        Compass heading the wind blows from [deg, clockwise from north];
        270 = from the west, air moving east (+x in ENU).
    turbulence : str
        MIL-F-8785C intensity: ``"from_wind"`` (default: W20 from ``mean_speed`` at ``altitude``
        by the standard's log-law profile, `w20_from_mean`), or a named one: ``"none"``,
        ``"light"`` (W20 = 15 kt), ``"moderate"`` (30 kt) or ``"severe"`` (45 kt), whatever the mean wind.
    w20 : float or None
        Override of the wind speed at 20 ft that sets the intensity [m/s].
    altitude : float
        Height above ground for the scales [m] (clamped to >= 10 ft).
    min_advection_speed : float
        Floor on the speed that carries the turbulence past the vehicle [m/s].
    """

    mean_speed: float = 8.3 / 3.6
    from_heading_deg: float = 270.0
    turbulence: str = FROM_WIND
    w20: float | None = None
    altitude: float = 2.0
    min_advection_speed: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mean_speed) and self.mean_speed >= 0):
            raise ValueError("WindConfig.mean_speed must be >= 0 [m/s]")
        if self.turbulence not in TURBULENCE_CHOICES:
            raise ValueError(f"WindConfig.turbulence must be one of {', '.join(TURBULENCE_CHOICES)}")
        if self.w20 is not None and not self.w20 >= 0:
            raise ValueError("WindConfig.w20 must be >= 0 [m/s]")
        if not self.altitude >= 0:
            raise ValueError("WindConfig.altitude must be >= 0 [m]")
        if not self.min_advection_speed > 0:
            raise ValueError("WindConfig.min_advection_speed must be > 0 [m/s]")

    @classmethod
    def calm(cls) -> WindConfig:
        """No wind at all."""
        return cls(mean_speed=0.0, turbulence="none")

    @property
    def w20_mps(self) -> float:
        """Wind speed at 20 ft that sets the turbulence intensity [m/s]."""
        if self.w20 is not None:
            return float(self.w20)
        if self.turbulence == FROM_WIND:
            return w20_from_mean(self.mean_speed, self.altitude)
        return TURBULENCE_W20_KNOTS[self.turbulence] * KNOT

    def describe(self) -> str:
        """The intensity used, for reports: e.g. ``"from_wind (W20 2.69 m/s)"`` or ``"light (W20 7.72 m/s)"``."""
        name = "w20 override" if self.w20 is not None else self.turbulence
        return f"{name} (W20 {self.w20_mps:.2f} m/s)"

    def mean_enu(self) -> np.ndarray:
        """Mean wind velocity in ENU [m/s], shape (3,)."""
        h = math.radians(self.from_heading_deg)
        # unit vector of compass heading h in ENU is (sin h, cos h); the air moves the other way
        return np.array([-self.mean_speed * math.sin(h), -self.mean_speed * math.cos(h), 0.0])

    def dryden_scales(self) -> dict[str, float]:
        """MIL-F-8785C low-altitude intensities and scales, SI units.

        Returns
        -------
        dict
            ``sigma_u, sigma_v, sigma_w`` [m/s], ``L_u, L_v, L_w`` [m],
            ``V`` [m/s] (advection speed), ``h`` [m] (clamped altitude).
        """
        h_ft = max(self.altitude / FT, 10.0)
        k = 0.177 + 0.000823 * h_ft
        sigma_w = 0.1 * self.w20_mps
        sigma_uv = sigma_w / k**0.4
        L_uv = h_ft / k**1.2 * FT
        L_w = h_ft * FT
        V = max(self.mean_speed, self.min_advection_speed)
        return {
            "sigma_u": sigma_uv,
            "sigma_v": sigma_uv,
            "sigma_w": sigma_w,
            "L_u": L_uv,
            "L_v": L_uv,
            "L_w": L_w,
            "V": V,
            "h": h_ft * FT,
        }


@dataclass(frozen=True)
class DragConfig:
    """Aerodynamic drag numbers (module docstring gives the sources).

    Attributes
    ----------
    rho : float
        Air density [kg/m^3].
    vehicle_cda : tuple of float, shape (3,)
        ``Cd x A`` of the vehicle body along body forward, left, up [m^2].
    link_cd : float
        Drag coefficient of the arm links (cylinders in cross flow).
    link_diameter : float
        Diameter of the arm links [m].
    """

    rho: float = 1.225
    vehicle_cda: tuple[float, float, float] = (1.0 * 0.06, 1.0 * 0.06, 1.0 * 0.2)
    link_cd: float = 1.2
    link_diameter: float = 0.03

    @classmethod
    def none(cls) -> DragConfig:
        """No aerodynamic force at all (not even the drag of the vehicle's own motion)."""
        return cls(rho=0.0)

    def as_array(self) -> np.ndarray:
        """``[rho, CdA_x, CdA_y, CdA_z, Cd_link, d_link]``, shape (6,), for the kernels."""
        return np.array([self.rho, *self.vehicle_cda, self.link_cd, self.link_diameter], dtype=float)


def _expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix (scaling and squaring, Taylor to order 20)."""
    norm = float(np.max(np.sum(np.abs(A), axis=1)))
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    X = A / (2.0**s)
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for k in range(1, 21):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def _lyapunov(A: np.ndarray, BBt: np.ndarray) -> np.ndarray:
    """Stationary covariance P with A P + P A^T + B B^T = 0 (small systems, Kronecker form)."""
    n = A.shape[0]
    K = np.kron(np.eye(n), A) + np.kron(A, np.eye(n))
    P = np.linalg.solve(K, -BBt.reshape(-1, order="F")).reshape((n, n), order="F")
    return 0.5 * (P + P.T)


def _dryden_first_order(sigma: float, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the first-order form, unit-intensity noise, output variance sigma^2."""
    A = np.array([[-1.0 / T]])
    B = np.array([[sigma * math.sqrt(2.0 / T)]])
    C = np.array([[1.0]])
    return A, B, C


def _dryden_second_order(sigma: float, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of (1 + sqrt3 T s) / (1 + T s)^2, scaled to output variance sigma^2."""
    # controllable canonical form of (sqrt3 T s + 1) / (T^2 s^2 + 2 T s + 1)
    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0 / T**2, math.sqrt(3.0) / T]])
    P = _lyapunov(A, B @ B.T)
    var = float((C @ P @ C.T)[0, 0])
    return A, B * (sigma / math.sqrt(var)), C


def _discretise(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of dx = A x dt + B dW: (Ad, chol(Qd)) by Van Loan's method."""
    n = A.shape[0]
    Z = np.zeros((2 * n, 2 * n))
    Z[:n, :n] = -A
    Z[:n, n:] = B @ B.T
    Z[n:, n:] = A.T
    E = _expm(Z * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    w, V = np.linalg.eigh(Qd)
    Ld = V * np.sqrt(np.clip(w, 0.0, None))  # Ld Ld^T = Qd (robust when Qd is near singular)
    return Ad, Ld


@njit(cache=True)
def _gust_recursion(x, Ad, Ld, z, states):
    """``x <- Ad x + Ld z[k]`` for k = 0..n-1, storing each new state in ``states[k]``."""
    n, m = z.shape
    for k in range(n):
        for i in range(m):
            s = 0.0
            for j in range(m):
                s += Ad[i, j] * x[j] + Ld[i, j] * z[k, j]
            states[k, i] = s
        for i in range(m):
            x[i] = states[k, i]


def warm_up() -> None:
    """Compile (or load from the cache) the gust kernel now, not on the first gust block.

    The world calls it before it starts its threads: a compile in the plant thread holds the GIL
    for seconds cold, and the bus thread, starved of it, leaves the onboard process's pings
    unanswered ("servo 1 does not answer").
    """
    DrydenGusts(WindConfig(mean_speed=5.0), np.random.default_rng(0)).simulate(1, 1e-3)  # the world's own types


class DrydenGusts:
    """Dryden gust velocities (u, v, w) in the mean-wind axes, MIL-F-8785C low altitude.

    Parameters
    ----------
    cfg : WindConfig
    rng : numpy.random.Generator
        Source of the white noise (seeded by the caller).

    Attributes
    ----------
    scales : dict
        ``WindConfig.dryden_scales()``.
    """

    def __init__(self, cfg: WindConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.scales = cfg.dryden_scales()
        s = self.scales
        V = s["V"]
        parts = [
            _dryden_first_order(s["sigma_u"], s["L_u"] / V),
            _dryden_second_order(s["sigma_v"], s["L_v"] / V),
            _dryden_second_order(s["sigma_w"], s["L_w"] / V),
        ]
        n = sum(p[0].shape[0] for p in parts)
        self._A = np.zeros((n, n))
        self._B = np.zeros((n, 3))
        self._C = np.zeros((3, n))
        i = 0
        for k, (A, B, C) in enumerate(parts):
            m = A.shape[0]
            self._A[i : i + m, i : i + m] = A
            self._B[i : i + m, k : k + 1] = B
            self._C[k : k + 1, i : i + m] = C
            i += m
        self._dt: float | None = None
        self._Ad: np.ndarray | None = None
        self._Ld: np.ndarray | None = None
        self.on = self.cfg.w20_mps > 0.0
        """False when the intensity is zero (the gusts are then identically 0)."""
        P = _lyapunov(self._A, self._B @ self._B.T) if self.on else np.zeros((n, n))
        w, Vv = np.linalg.eigh(P)
        self._x = (Vv * np.sqrt(np.clip(w, 0.0, None))) @ rng.standard_normal(n)  # stationary start

    @property
    def state(self) -> np.ndarray:
        """Filter state, shape (5,) (u: 1, v: 2, w: 2)."""
        return self._x.copy()

    @state.setter
    def state(self, x: np.ndarray) -> None:
        self._x = np.array(x, dtype=float).reshape(self._x.shape)

    @property
    def value(self) -> np.ndarray:
        """Current gust (u, v, w) [m/s], shape (3,)."""
        return self._C @ self._x

    def stationary_std(self) -> np.ndarray:
        """Standard deviation of (u, v, w) in steady state [m/s], shape (3,)."""
        s = self.scales
        return np.array([s["sigma_u"], s["sigma_v"], s["sigma_w"]]) if self.on else np.zeros(3)

    def _matrices(self, dt: float) -> None:
        if self._dt != dt:
            self._Ad, self._Ld = _discretise(self._A, self._B, dt)
            self._dt = dt

    def simulate(self, n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance ``n`` steps of ``dt`` [s] (exact discretisation).

        Returns
        -------
        gusts : ndarray, shape (n, 3)
            (u, v, w) after each step [m/s].
        states : ndarray, shape (n, 5)
            Filter state after each step.
        """
        m = self._x.shape[0]
        if not self.on:
            return np.zeros((n, 3)), np.zeros((n, m))
        self._matrices(dt)
        z = self.rng.standard_normal((n, m))
        states = np.empty((n, m))
        x = self._x.copy()
        _gust_recursion(x, self._Ad, self._Ld, z, states)
        self._x = x
        return states @ self._C.T, states

    def step(self, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s]; return (u, v, w) [m/s], shape (3,)."""
        return self.simulate(1, dt)[0][0]


class Wind:
    """Mean wind plus Dryden gusts, in ENU.

    The gusts are generated in blocks of ``block`` steps (one compiled
    recursion, one draw of normals); a change of ``dt`` restarts the block
    from the current gust state.

    Parameters
    ----------
    cfg : WindConfig
    rng : numpy.random.Generator
    block : int
        Steps generated at a time.

    Attributes
    ----------
    velocity : ndarray, shape (3,)
        Current air velocity in ENU [m/s].
    mean : ndarray, shape (3,)
        Mean wind in ENU [m/s].

    Examples
    --------
    >>> import numpy as np
    >>> w = Wind(WindConfig(), np.random.default_rng(0))
    >>> w.step(0.01).shape
    (3,)
    """

    def __init__(self, cfg: WindConfig, rng: np.random.Generator, block: int = 256) -> None:
        self.cfg = cfg
        self.gusts = DrydenGusts(cfg, rng)
        self.mean = cfg.mean_enu()
        h = math.radians(cfg.from_heading_deg)
        # turbulence axes: u along the air's motion, v horizontal to its left, w up (ENU columns)
        along = np.array([-math.sin(h), -math.cos(h), 0.0])
        left = np.array([-along[1], along[0], 0.0])
        self._R = np.column_stack([along, left, [0.0, 0.0, 1.0]])
        self.velocity = self.mean + self._R @ self.gusts.value
        self._block = int(block)
        self._dt: float | None = None
        self._vel = np.zeros((0, 3))
        self._states = np.zeros((0, 5))
        self._x_start: np.ndarray = self.gusts.state  # gust state at the start of the current block
        self._k = 0

    def step(self, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s]; return the new air velocity in ENU [m/s], shape (3,)."""
        n = self._vel.shape[0]
        if dt != self._dt and self._k < n:
            # abandon the rest of the block: back to the gust state after the last step used
            self.gusts.state = self._states[self._k - 1] if self._k > 0 else self._x_start
            n = 0
        if self._k >= n:
            self._x_start = self.gusts.state
            g, self._states = self.gusts.simulate(self._block, dt)
            self._vel = self.mean + g @ self._R.T
            self._dt = dt
            self._k = 0
        self.velocity = self._vel[self._k]
        self._k += 1
        return self.velocity


# ---------------------------------------------------------------- numpy reference of the drag
def arm_point_jacobian(p, q: np.ndarray, s2: float, s3: float) -> np.ndarray:
    """Jacobian (3, 7) in ENU of the arm point ``s2`` along link 2 and ``s3`` along link 3.

    ``(s2, s3) = (l2, l3)`` is the end-effector (``companion.model.jacobian``).
    """
    psi = q[3]
    phi = psi + q[4]
    a, b = q[5], q[5] + q[6]
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    cphi, sphi, cpsi, spsi = math.cos(phi), math.sin(phi), math.cos(psi), math.sin(psi)
    rho = s2 * ca + s3 * cb
    ra, rb = -s2 * sa - s3 * sb, -s3 * sb
    J = np.zeros((3, 7))
    J[0, 0], J[0, 1], J[1, 0], J[1, 1], J[2, 2] = cpsi, -spsi, spsi, cpsi, 1.0
    J[0, 3] = J[0, 4] = -rho * sphi
    J[1, 3] = J[1, 4] = rho * cphi
    J[:, 5] = [ra * cphi, ra * sphi, s2 * ca + s3 * cb]
    J[:, 6] = [rb * cphi, rb * sphi, s3 * cb]
    return J


def drag_generalised_force(p, drag: DragConfig, q: np.ndarray, mu: np.ndarray, wind_enu: np.ndarray) -> np.ndarray:
    """Generalised drag force in ``mu`` coordinates, plain numpy (reference of the kernel).

    Parameters
    ----------
    p : ModelParams
    drag : DragConfig
    q, mu : ndarray, shape (7,)
    wind_enu : ndarray, shape (3,)
        Air velocity [m/s].

    Returns
    -------
    ndarray, shape (7,)
        [N, N m].
    """
    psi = q[3]
    c, s = math.cos(psi), math.sin(psi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    Q = np.zeros(7)
    v_body = R @ mu[:3]
    rel = wind_enu - v_body
    F = 0.5 * drag.rho * np.linalg.norm(rel) * (R @ (np.asarray(drag.vehicle_cda) * (R.T @ rel)))
    Q[:3] += R.T @ F

    def cylinder(J: np.ndarray, axis: np.ndarray, length: float) -> None:
        relp = wind_enu - J @ mu
        vn = relp - (relp @ axis) * axis
        Fp = 0.5 * drag.rho * drag.link_cd * drag.link_diameter * length * np.linalg.norm(vn) * vn
        Q[:] += J.T @ Fp

    J1 = np.zeros((3, 7))
    J1[:2, :2] = R[:2, :2]
    J1[2, 2] = 1.0
    cylinder(J1, np.array([0.0, 0.0, 1.0]), p.l1)
    phi = psi + q[4]
    a, b = q[5], q[5] + q[6]
    e2 = np.array([math.cos(a) * math.cos(phi), math.cos(a) * math.sin(phi), math.sin(a)])
    e3 = np.array([math.cos(b) * math.cos(phi), math.cos(b) * math.sin(phi), math.sin(b)])
    cylinder(arm_point_jacobian(p, q, 0.5 * p.l2, 0.0), e2, p.l2)
    cylinder(arm_point_jacobian(p, q, p.l2, 0.5 * p.l3), e3, p.l3)
    return Q
