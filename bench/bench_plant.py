"""Lockstep speed of the simulated plant alone: simulated seconds per wall second.

100 Hz control, 1 kHz plant, default wind and sensors; every control period
is one ``Plant.step`` (10 plant steps) and one ``Plant.measure``. Compared:
the compiled plant (numba kernels, RK4 and ROS2), the same through the
lockstep loop's fused cycle (``hil.plant.cycle.FusedCycle``: one compiled
call a period) and the plain numpy plant (``companion.model.VelocityRefModel``
for every derivative). Timings are the best of several repeats after a
warm-up (JIT compilation or cache load), because the machine is shared.

Run: ``.venv/bin/python bench/bench_plant.py``
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion.model import VelocityRefModel
from hil.plant import Plant, PlantConfig
from hil.plant import dynamics as dyn
from hil.plant.cycle import FusedCycle
from hil.wind import drag_generalised_force

DT = 0.01


def _cmd(k: int) -> np.ndarray:
    t = k * DT
    return np.array([0.5, 0.2, 0.1, 0.2, 0.5 * math.sin(t), 0.3 * math.cos(0.7 * t), -0.4 * math.sin(1.3 * t)])


def rate(cfg: PlantConfig, sim_seconds: float, repeats: int) -> tuple[float, float]:
    """(simulated s per wall s, wall us per control period), best of ``repeats``."""
    plant = Plant(cfg)
    plant.reset(np.zeros(7), np.zeros(7))
    for k in range(20):  # warm-up: compile or load the kernels
        plant.step(_cmd(k), plant.t, DT)
        plant.measure()
    n = int(round(sim_seconds / DT))
    cmds = [_cmd(k) for k in range(n)]
    best = math.inf
    for _ in range(repeats):
        plant.reset(np.zeros(7), np.zeros(7))
        t0 = time.perf_counter()
        for k in range(n):
            plant.step(cmds[k], plant.t, DT)
            plant.measure()
        best = min(best, time.perf_counter() - t0)
    return sim_seconds / best, best / n * 1e6


def rate_fused(cfg: PlantConfig, sim_seconds: float, repeats: int) -> tuple[float, float]:
    """As :func:`rate`, through the lockstep loop's compiled cycle (``hil.plant.cycle.FusedCycle``)."""
    plant = Plant(cfg)
    n = int(round(sim_seconds / DT))
    cmds = [_cmd(k) for k in range(n)]
    z3 = np.zeros(3)
    best = math.inf
    for _ in range(repeats + 1):  # the first one compiles or loads the kernel
        plant.reset(np.zeros(7), np.zeros(7))
        t0 = time.perf_counter()
        fused = FusedCycle(plant, n, DT, predict=True)
        fused.first()
        for k in range(n):
            fused.finish(k, cmds[k], cmds[k], z3, z3)
        best = min(best, time.perf_counter() - t0)
    return sim_seconds / best, best / n * 1e6


def us_per_plant_step(cfg: PlantConfig, n: int = 2000) -> float:
    """Wall time of one plant step inside the compiled integrator (``dynamics.advance`` over ``n`` steps) [us]."""
    plant = Plant(cfg)
    best = math.inf
    for _ in range(3):
        plant.reset(np.zeros(7), np.zeros(7))
        x = plant._x.copy()
        x[5] = 0.3
        t0 = time.perf_counter()
        dyn.advance(
            x,
            0.0,
            1.0 / cfg.rate_hz,
            n,
            plant._cmd_t,
            plant._cmd_v,
            0,
            1,
            plant._delays,
            plant._gains,
            plant._vlim,
            plant._qmin,
            plant._qmax,
            np.array([2.3, 0.0, 0.0]),
            plant._par,
            plant._aero,
            plant._scheme_id,
            plant._hist_t,
            plant._hist_x,
            plant._hist_ptr,
            plant._ref,
        )
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def _per_call(f, n: int) -> float:
    f()
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> None:
    t0 = time.perf_counter()
    dyn.warm_up()
    print(f"numba kernels ready in {time.perf_counter() - t0:.2f} s (compile on the first run, cache after)")
    base = PlantConfig()
    rows = [
        ("numba  rk4 ", PlantConfig(integrator="rk4"), 20.0, 5),
        ("numba  ros2", PlantConfig(integrator="ros2"), 20.0, 5),
        ("numpy  rk4 ", PlantConfig(integrator="rk4", backend="numpy"), 1.0, 2),
    ]
    results = {}
    print(f"\nplant alone, {1 / DT:.0f} Hz control, {base.rate_hz:.0f} Hz plant, step + measure per period")
    print(f"{'plant':12s} {'sim s / wall s':>15s} {'us / period':>12s}")
    for name, cfg, T, rep in rows:
        r, us = rate(cfg, T, rep)
        results[name.strip()] = r
        print(f"{name:12s} {r:15.1f} {us:12.1f}")
    r, us = rate_fused(PlantConfig(integrator="rk4"), 20.0, 5)
    print(f"{'numba  rk4 ':12s} {r:15.1f} {us:12.1f}   through the lockstep loop's fused cycle (FusedCycle)")
    print(
        f"\ncompiled / numpy: {results['numba  rk4'] / results['numpy  rk4']:.0f}x "
        f"(numba rk4 {results['numba  rk4']:.0f}x real time vs numpy rk4 {results['numpy  rk4']:.2f}x)"
    )
    # what limits the numpy plant: one model evaluation per RK4 stage, 40 per control period
    p = base.true_params
    model = VelocityRefModel.from_params(p)
    rng = np.random.default_rng(0)
    q, mu, ref = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7)
    us_terms = _per_call(lambda: model.terms(q, mu), 2000)
    us_mu_dot = _per_call(lambda: model.mu_dot(q, mu, ref), 2000)
    us_drag = _per_call(lambda: drag_generalised_force(p, base.drag, q, mu, np.ones(3)), 2000)
    par = dyn.pack_params(p)
    us_k = _per_call(lambda: dyn.mu_dot(q, mu, ref, np.zeros(7), par), 20000)
    us_rk4 = us_per_plant_step(PlantConfig(integrator="rk4"))
    print(
        f"\nwhat limits the numpy plant, per derivative: VelocityRefModel.mu_dot {us_mu_dot:.1f} us "
        f"(of which terms {us_terms:.1f} us: einsums over the 13 base-parameter matrices; then a 7x7 solve) + drag "
        f"{us_drag:.1f} us; RK4 needs 40 per 10 ms period = {40 * (us_mu_dot + us_drag) / 1000:.2f} ms: "
        f"dozens of small numpy calls of ~1-5 us each, so no better than ~{10e3 / (40 * us_mu_dot):.0f}x "
        f"real time even with a free drag model. numba: mu_dot {us_k:.2f} us called from Python, most of "
        f"it the call itself; inside the compiled integrator one RK4 step (4 x model + drag + solve) takes "
        f"{us_rk4:.2f} us, {10 * us_rk4:.1f} us of the period."
    )


if __name__ == "__main__":
    main()
