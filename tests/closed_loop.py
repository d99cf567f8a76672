"""A minimal closed loop for the control-core tests: the nominal model is the plant.

Fixed-step RK4 of eq. 8 at ``plant_rate`` inside each control period, the
velocity reference held over the period, exact state measurements. The full
simulated world (delays, sensors, wind) lives in ``hil``.
"""

from __future__ import annotations

import numpy as np

from companion.control import Controller, State
from companion.model import VelocityRefModel, forward_kinematics, transform

# Paper section 4: end-effector starts at [-1.30, -0.05, 1.70] m in the reference frame.
PAPER_XI0 = np.array([-1.30, -0.05, 1.70])


def paper_initial_q(params, h0: float = 2.0) -> np.ndarray:
    """Vehicle pose that puts the end-effector at the paper's start with the joints at zero."""
    q = np.zeros(7)
    offset = forward_kinematics(params, q)  # tip relative to the vehicle at q = 0
    q[:3] = PAPER_XI0 + np.array([0.0, 0.0, h0]) - offset
    return q


def run(
    controller: Controller,
    plant: VelocityRefModel,
    traj,
    q0,
    duration: float,
    rate: float = 100.0,
    plant_rate: float = 500.0,
):
    """Fly ``controller`` on ``plant`` along ``traj`` (a ``Trajectory``) for ``duration`` s.

    500 Hz RK4 is well inside the stability bound of the stiffest loop
    (joint loops up to ~300 1/s: |lambda h| <= 0.6 < 2.78).

    Returns a dict of arrays: t (N,), xi_tilde (N,3), mu_tilde (N,7) (mu_c - mu),
    mu_ref (N,7), mu (N,7).
    """
    dt = 1.0 / rate
    n_sub = int(round(plant_rate / rate))
    h = dt / n_sub
    q = np.array(q0, dtype=float)
    mu = np.zeros(7)
    controller.reset()
    n = int(round(duration * rate))
    out = {k: [] for k in ("t", "xi_tilde", "mu_tilde", "mu_ref", "mu")}

    def f(q, mu, u):
        return transform(q) @ mu, plant.mu_dot(q, mu, u)

    for i in range(n):
        t = i * dt
        o = controller.step(State(q.copy(), mu.copy(), t), traj.sample(t), dt)
        u = o.mu_ref
        out["t"].append(t)
        out["xi_tilde"].append(o.xi_tilde)
        out["mu_tilde"].append(o.mu_c - mu)
        out["mu_ref"].append(u)
        out["mu"].append(mu.copy())
        for _ in range(n_sub):
            k1q, k1m = f(q, mu, u)
            k2q, k2m = f(q + 0.5 * h * k1q, mu + 0.5 * h * k1m, u)
            k3q, k3m = f(q + 0.5 * h * k2q, mu + 0.5 * h * k2m, u)
            k4q, k4m = f(q + h * k3q, mu + h * k3m, u)
            q = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
            mu = mu + h / 6.0 * (k1m + 2 * k2m + 2 * k3m + k4m)
    return {k: np.array(v) for k, v in out.items()}
