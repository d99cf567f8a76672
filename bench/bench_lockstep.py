"""Lockstep speed: simulated seconds per wall second, 100 Hz control, 1 kHz plant.

One run per compensator of the paper's lemniscate (default conditions: wind,
mismatch, sensors), without the log (blocks of cycles in one compiled call,
controller included: ``hil.plant.cycle.cycles``), with the MCAP log in blocks
(the same compiled blocks keeping each cycle's diagnostics, then
``FlightLogWriter.write_cycles``), with the log a cycle at a time (the path
before: ``Controller.step``, ``FusedCycle.finish``, a ``CycleRecord`` and
``write_cycle`` per cycle; ``run_experiment(log_per_cycle=True)``, the same
file), and the Python loop without the log (``CycleRows.run``, the same
numbers), side by side in one run; the share of the compiled blocks that is the kernel; the
per-cycle split of the Python loop (controller ``step``, the compiled plant
cycle ``FusedCycle.finish``, the loop's own overhead), the same loop with a
trivial controller (a constant output), and the plant alone (``Plant.step`` +
``Plant.measure`` per control period as the runtime's simulated links call
it, and the fused kernel).

Every figure is the best of ``--repeats`` runs (the machine is shared); the
targets of issue 14 are ratios to real time measured in this same run. Wall
and process CPU time are both printed, with the load (``/proc/loadavg``): on a
loaded machine the CPU figure is the honest one (the wall clock counts the
other processes' turns on the cores).

Usage: python bench/bench_lockstep.py [--duration S] [--repeats R]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import hil.lockstep as lockstep
import hil.plant.cycle as cycle_mod
from companion.control import COMPENSATORS, ControlOutput
from hil.lockstep import Experiment, initial_state, run_experiment
from hil.plant import Plant
from hil.plant.cycle import CycleRows, FusedCycle
from hil.plant.dynamics import warm_up

DT = 0.01


class _Timed:
    """Accumulates the wall time of ``fn`` calls [s]."""

    def __init__(self, fn) -> None:
        self.fn, self.total, self.calls = fn, 0.0, 0

    def __call__(self, *args):
        t0 = time.perf_counter()
        r = self.fn(*args)
        self.total += time.perf_counter() - t0
        self.calls += 1
        return r


class _Constant:
    """A controller that returns the same output every cycle: the loop and the plant, nothing else."""

    def __init__(self) -> None:
        z7, z3 = np.zeros(7), np.zeros(3)
        self._out = ControlOutput(np.array([0.1, 0.0, 0.0, 0.05, 0.1, -0.1, 0.1]), z7, z3, z3)

    def reset(self) -> None:
        pass

    def step(self, state, ref, dt) -> ControlOutput:
        return self._out


def _best_speed(
    exp: Experiment, repeats: int, log_dir: Path | None = None, per_cycle: bool = False
) -> tuple[float, float]:
    """Best (wall, CPU) speed of ``repeats`` runs [simulated s per s]; with a log in ``log_dir``, written in blocks
    or (``per_cycle``) a cycle at a time."""
    wall = cpu = 0.0
    for i in range(repeats):
        log = None if log_dir is None else log_dir / f"{exp.compensator}-{i}.mcap"
        res = run_experiment(exp, log_path=log, log_per_cycle=per_cycle)
        wall, cpu = max(wall, res.speed), max(cpu, res.cpu_speed)
    return wall, cpu


def loadavg() -> str:
    """The first three fields of ``/proc/loadavg`` (1, 5, 15 min), or ``"n/a"``."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def _python_loop_speed(exp: Experiment, repeats: int) -> tuple[float, float]:
    """Best (wall, CPU) speed of the Python loop (``CycleRows.run``: a cycle at a time), no log."""
    run = FusedCycle.run
    FusedCycle.run = CycleRows.run  # type: ignore[method-assign,assignment]
    try:
        return _best_speed(exp, repeats)
    finally:
        FusedCycle.run = run  # type: ignore[method-assign]


def _kernel_share(exp: Experiment) -> tuple[float, float]:
    """Per-cycle wall time of a run without the log [us]: (inside the compiled blocks ``cycles``, total)."""
    fn = cycle_mod.cycles
    timed = _Timed(fn)
    cycle_mod.cycles = timed  # type: ignore[assignment]
    try:
        res = run_experiment(exp)
    finally:
        cycle_mod.cycles = fn
    n = res.arrays["t"].shape[0]
    return timed.total / n * 1e6, res.wall_s / n * 1e6


def _split(exp: Experiment, controller=None) -> tuple[float, float, float, float]:
    """Per-cycle wall time of a run of the Python loop without the log [us]: (controller, plant cycle, loop
    overhead, total)."""
    make, fused_cls = lockstep.make_controller, lockstep.FusedCycle
    timers: dict[str, _Timed] = {}

    def make_timed(*args, **kwargs):
        ctl = controller if controller is not None else make(*args, **kwargs)
        timers["ctl"] = _Timed(ctl.step)
        ctl.step = timers["ctl"]  # instance attribute: shadows the method for this run only
        return ctl

    class TimedCycle(FusedCycle):
        run = CycleRows.run  # type: ignore[assignment]  # the Python loop: controller and plant cycle called one by one

        def __init__(self, *args) -> None:
            super().__init__(*args)
            timers["plant"] = _Timed(self.finish)
            self.finish = timers["plant"]  # type: ignore[method-assign]

    lockstep.make_controller, lockstep.FusedCycle = make_timed, TimedCycle  # type: ignore[assignment,misc]
    try:
        res = run_experiment(exp)
    finally:
        lockstep.make_controller, lockstep.FusedCycle = make, fused_cls  # type: ignore[misc]
        if controller is not None:
            del controller.step
    n = timers["ctl"].calls
    ctl, plant = timers["ctl"].total / n * 1e6, timers["plant"].total / n * 1e6
    total = res.wall_s / n * 1e6
    return ctl, plant, total - ctl - plant, total


def _trivial_speed(exp: Experiment, repeats: int) -> tuple[float, float]:
    make = lockstep.make_controller
    ctl = _Constant()
    lockstep.make_controller = lambda *a, **k: ctl  # type: ignore[assignment]
    try:
        return _best_speed(exp, repeats)
    finally:
        lockstep.make_controller = make


def _plant_alone(exp: Experiment, repeats: int) -> tuple[float, float]:
    """(Plant.step + Plant.measure, FusedCycle.finish) speeds (CPU time), constant command, best of ``repeats``."""
    cfg = exp.plant_config()
    plant = Plant(cfg)
    q0 = initial_state(exp, cfg.true_params)
    n = int(round(exp.duration() / DT))
    cmd = np.array([0.1, 0.0, 0.0, 0.05, 0.1, -0.1, 0.1])
    z3 = np.zeros(3)
    best_step = best_fused = math.inf
    for _ in range(repeats):
        plant.reset(q0, np.zeros(7), seed=exp.seed)
        t0 = time.process_time()
        for k in range(n):
            plant.measure(k * DT)
            plant.step(cmd, k * DT, DT)
        best_step = min(best_step, time.process_time() - t0)
        plant.reset(q0, np.zeros(7), seed=exp.seed)
        t0 = time.process_time()
        fused = FusedCycle(plant, n, DT, predict=True)
        fused.first()
        for k in range(n):
            fused.finish(k, cmd, cmd, z3, z3)
        best_fused = min(best_fused, time.process_time() - t0)
    return n * DT / best_step, n * DT / best_fused


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--duration", type=float, default=62.8, help="simulated seconds per run (default 62.8: the 5x figure)"
    )
    ap.add_argument("--repeats", type=int, default=2, help="runs per figure, the best counts (default 2)")
    args = ap.parse_args()
    warm_up()
    run_experiment(Experiment(compensator="kinematic", duration_s=1.0))  # JIT and caches
    exps = {name: Experiment(compensator=name, time_scale=5.0, duration_s=args.duration) for name in COMPENSATORS}
    print(
        f"lockstep, {args.duration:g} s simulated per run, 100 Hz control, 1 kHz plant (RK4, numba), "
        f"best of {args.repeats}; load (/proc/loadavg) {loadavg()}"
    )
    print(
        "speed = simulated s per wall s (per CPU s of the process, in brackets: on a loaded machine the honest "
        "figure); compiled blocks: per cycle, wall [us], in the kernel / total; the Python loop's split of a run "
        "without the log, per cycle, wall [us]"
    )
    print(
        f"{'compensator':18s} {'no log':>15s} {'log, blocks':>15s} {'log, per cycle':>15s} {'Python loop':>15s}  "
        f"{'kernel':>6s} {'total':>6s}  {'controller':>10s} {'plant':>6s} {'loop':>5s} {'total':>6s}"
    )
    gain: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, exp in exps.items():
            a = _best_speed(exp, args.repeats)
            b = _best_speed(exp, args.repeats, Path(tmp))
            old = _best_speed(exp, args.repeats, Path(tmp), per_cycle=True)
            c = _python_loop_speed(exp, args.repeats)
            kern, ktot = _kernel_share(exp)
            ctl, plant, loop, total = _split(exp)
            gain[name] = (b[0] / old[0], b[1] / old[1])
            print(
                f"{name:18s} {a[0]:5.0f}x ({a[1]:4.0f}x) {b[0]:5.0f}x ({b[1]:4.0f}x) {old[0]:5.0f}x ({old[1]:4.0f}x) "
                f"{c[0]:5.0f}x ({c[1]:4.0f}x)  {kern:6.1f} {ktot:6.1f}  {ctl:10.1f} {plant:6.1f} {loop:5.1f} "
                f"{total:6.1f}"
            )
    exp = exps["lsmc"]
    triv = _trivial_speed(exp, args.repeats)
    ctl, plant, loop, total = _split(exp, controller=_Constant())
    print(
        f"{'trivial controller':18s} {triv[0]:5.0f}x ({triv[1]:4.0f}x) {'':15s} {'':15s} {'':15s}  {'':13s}  "
        f"{ctl:10.1f} {plant:6.1f} {loop:5.1f} {total:6.1f}  (a constant output: loop + plant alone)"
    )
    print(
        "log in blocks / log per cycle, same run (wall, CPU): "
        + ", ".join(f"{name} {w:.2f}x ({c:.2f}x)" for name, (w, c) in gain.items())
    )
    step_speed, fused_speed = _plant_alone(exp, args.repeats)
    print(f"plant alone (CPU): Plant.step + Plant.measure {step_speed:.0f}x, the fused cycle kernel {fused_speed:.0f}x")
    budget = 1e6 * DT / 200.0
    print(
        f"targets (issue 14): LSMC >= 200x without the log ({budget:.0f} us a cycle), >= 80x with it; inverse "
        f"dynamics and SMC >= 150x. Load at the end: {loadavg()}"
    )


if __name__ == "__main__":
    main()
