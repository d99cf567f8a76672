"""Time one full control step for each compensator on this machine.

A step is what the onboard loop runs per cycle: forward kinematics, Jacobian,
kinematic controller (eq. 11-12), the compensator and saturation. States and
references are drawn around the paper's lemniscate so every branch runs.

Prints median and p99 per compensator, and their ratio to the 10 ms cycle
budget of 100 Hz, measured side by side in one run.

Usage: python bench/bench_control_step.py [--steps N]
"""

from __future__ import annotations

import argparse
import gc
import platform
import time

import numpy as np

from companion.control import COMPENSATORS, State, make_controller
from companion.model import ModelParams
from companion.trajectory import Lemniscate

BUDGET_S = 0.010  # one cycle at 100 Hz


def inputs(n: int, seed: int = 0):
    """States scattered around the 5x lemniscate and its references."""
    rng = np.random.default_rng(seed)
    traj = Lemniscate(time_scale=5.0)
    refs = [traj.sample(0.01 * i) for i in range(n)]
    states = [
        State(
            np.concatenate([r.xi_d + rng.normal(0, 0.1, 3) - [0.38, 0, -0.52], rng.normal(0, 0.3, 4)]),
            rng.normal(0, 0.2, 7),
        )
        for r in refs
    ]
    return states, refs


def bench(n: int, rounds: int = 10) -> dict[str, np.ndarray]:
    """Time every compensator, interleaved in rounds so machine noise hits all alike."""
    p = ModelParams()
    states, refs = inputs(n)
    ctls = {name: make_controller(name, p) for name in COMPENSATORS}
    for ctl in ctls.values():  # warm-up
        for s, r in zip(states[:200], refs[:200], strict=True):
            ctl.step(s, r, 0.01)
        ctl.reset()
    out = {name: [] for name in ctls}
    clock = time.perf_counter_ns
    per_round = max(1, n // rounds)
    gc.disable()
    try:
        for k in range(rounds):
            chunk = range(k * per_round, (k + 1) * per_round)
            for name, ctl in ctls.items():
                times = out[name]
                for i in chunk:
                    t0 = clock()
                    ctl.step(states[i], refs[i], 0.01)
                    times.append(clock() - t0)
    finally:
        gc.enable()
    return {name: np.array(v) * 1e-9 for name, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000, help="steps timed per compensator (default 5000)")
    args = ap.parse_args()
    print(
        f"control step, {args.steps} steps each, {platform.python_implementation()} {platform.python_version()}, "
        f"numpy {np.__version__}, {platform.machine()}"
    )
    print(f"{'compensator':18s} {'median':>10s} {'p99':>10s} {'median/10ms':>12s} {'p99/10ms':>10s}")
    results = bench(args.steps)
    for name in COMPENSATORS:
        t = results[name]
        med, p99 = np.median(t), np.percentile(t, 99)
        print(f"{name:18s} {med * 1e6:8.1f}us {p99 * 1e6:8.1f}us {med / BUDGET_S:12.4f} {p99 / BUDGET_S:10.4f}")
    lsmc = np.median(results["lsmc"]) * 1e6
    print(f"target: lsmc median <= 60 us -> {lsmc:.1f} us ({'met' if lsmc <= 60 else 'NOT met'})")


if __name__ == "__main__":
    main()
