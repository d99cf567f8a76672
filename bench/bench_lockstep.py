"""Lockstep speed: simulated seconds per wall second, 100 Hz control, 1 kHz plant.

One run per compensator of the paper's lemniscate (default conditions:
wind, mismatch, sensors), without and with the MCAP log, side by side in
one run, plus the split between plant and controller for one of them.

Usage: python bench/bench_lockstep.py [--duration S]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.control import COMPENSATORS, State, make_controller
from companion.trajectory import Lemniscate
from hil.lockstep import Experiment, run_experiment
from hil.plant import Plant
from hil.plant.dynamics import warm_up


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--duration", type=float, default=62.8, help="simulated seconds per run (default 62.8: the 5x figure)"
    )
    args = ap.parse_args()
    warm_up()
    run_experiment(Experiment(compensator="kinematic", duration_s=1.0))  # JIT and caches
    print(f"lockstep, {args.duration:g} s simulated per run, 100 Hz control, 1 kHz plant (RK4, numba)")
    print(f"{'compensator':18s} {'no log':>10s} {'with log':>10s}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in COMPENSATORS:
            exp = Experiment(compensator=name, time_scale=5.0, duration_s=args.duration)
            a = run_experiment(exp)
            b = run_experiment(exp, log_path=Path(tmp) / f"{name}.mcap")
            print(f"{name:18s} {a.speed:9.0f}x {b.speed:9.0f}x")
    # where the time goes, for one LSMC cycle
    n = 3000
    plant = Plant()
    plant.reset(np.zeros(7), np.zeros(7))
    ctl = make_controller("lsmc")
    traj = Lemniscate(time_scale=5.0)
    t_plant = t_ctl = 0.0
    for k in range(n):
        t = k * 0.01
        t0 = time.perf_counter()
        m = plant.measure(t)
        t1 = time.perf_counter()
        out = ctl.step(State(m.q, m.mu, m.t_position), traj.sample(t), 0.01)
        t2 = time.perf_counter()
        plant.step(out.mu_ref, t, 0.01)
        t3 = time.perf_counter()
        t_plant += (t1 - t0) + (t3 - t2)
        t_ctl += t2 - t1
    print(
        f"per cycle (lsmc): plant + sensors {t_plant / n * 1e6:.0f} us, "
        f"reference + controller {t_ctl / n * 1e6:.0f} us "
        f"-> ceiling {0.01 / ((t_plant + t_ctl) / n):.0f}x real time without the per-cycle bookkeeping"
    )
    print("targets: >= 50x (first), 200x (goal)")


if __name__ == "__main__":
    main()
