"""The crossing from Python into the compiled LSMC step, and the ways around it, side by side in one process.

``Controller.run`` (the loop's call of the step) is two Python frames (``Controller.run``,
``CompiledStep.run``) and a call of the numba dispatcher with 9 arguments (par, st, q, mu, xi_d, xi_d_dot,
t, dt, out), which types every argument, picks the compiled overload and unboxes the arrays. Timed here,
in blocks of 200 calls on the same inputs, the blocks rotated round after round so that machine noise hits
all alike (medians of the blocks' medians):

- ``Controller.run`` and ``CompiledStep.run`` (one frame less), then the kernel through its dispatcher (no
  frame): what the two frames cost;
- the kernel on one block holding par, state and out (``kernel, packed (7)``: a compiled wrapper passing
  the block's views to ``step_lsmc``, 7 arguments): what packing saves. Tried as ``CompiledStep.run``'s
  path and dropped: 0.1-0.4 us faster back to back, but after the loop's sleep and warm-up 0-1.5 us slower
  (p50 16.4-19.9 us against 15.4-18.6, four interleaved replays at load 3.4-3.8), so the loop gains nothing;
- the kernel through ``Dispatcher.overloads[sig].entry_point`` (the compiled wrapper, no type
  resolution): what the dispatcher's typing costs. Measured only, not used: that wrapper's unboxing
  checks an array's item size and nothing else, so an int64 array is read as float64, a strided view
  as contiguous, and an array of more dimensions writes its extra shape and strides past the 1-d array
  structure (numba's ``NRT_adapt_ndarray_from_python``); a Python check of dtype, shape and layout of the
  four input arrays costs about what it saves (``numba._dispatcher.compute_fingerprint``: ~0.36 us an array);
- empty compiled functions of 9 and 7 arguments, and of none;
- with ``--cold``: each of the above after a 10 ms sleep instead of back to back (the control loop's
  situation; its own figures are ``bench_control_step.py --in-loop``).

Usage: python bench/bench_crossing.py [--rounds N] [--cold]
"""

from __future__ import annotations

import argparse
import gc
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_control_step import _loadavg, inputs

from companion.control import make_controller
from companion.model.jit import HAVE_NUMBA, NUMBA_VERSION

BLOCK = 200
"""Calls per block (each variant's figure of a round is its block's median)."""


def variants() -> tuple[dict[str, Callable[[Any, Any], object]], list[tuple[Any, Any]]]:
    """The calls compared, each ``f(state, ref)``, and the inputs (states and references of the lemniscate)."""
    import numba

    from companion.control import kernels as ck

    ctl = make_controller("lsmc")
    cs = ctl._compiled
    if cs is None:
        raise RuntimeError("the LSMC controller did not take the compiled path")
    states, refs = inputs(2000)
    for s, r in zip(states[:50], refs[:50], strict=True):  # compiles or loads the kernel for these types
        ctl.run(s.q, s.mu, s.t, r, 0.01)
        ctl.step(s, r, 0.01)  # and the 9-argument step itself
    ctl.reset()
    par, buf, fn = cs.par, cs.buf, cs.fn
    st = cs.state.copy()  # the kernel's own calls advance a state of their own
    n_par = par.size
    block = np.concatenate([[n_par, st.size], par, st, buf])  # par, state and out in one array

    @numba.njit(fastmath={"contract"})
    def packed(block, q, mu, xi_d, xi_d_dot, t, dt):
        """``step_lsmc`` on views of one block: the 7-argument call packing would give ``CompiledStep.run``."""
        a = 2 + int(block[0])
        b = a + int(block[1])
        ck.step_lsmc(block[2:a], block[a:b], q, mu, xi_d, xi_d_dot, t, dt, block[b:])

    packed(block, states[0].q, states[0].mu, refs[0].xi_d, refs[0].xi_d_dot, 0.0, 0.01)
    block[2 + n_par :] = np.concatenate([st, buf])
    sig = next(k for k in cs.fn.overloads if not k[4].mutable)  # type: ignore[attr-defined]  # read-only refs
    entry = cs.fn.overloads[sig].entry_point  # type: ignore[attr-defined]

    @numba.njit
    def empty9(par, st, q, mu, xi_d, xi_d_dot, t, dt, out):
        pass

    @numba.njit
    def empty7(block, q, mu, xi_d, xi_d_dot, t, dt):
        pass

    @numba.njit
    def empty0():
        pass

    s0, r0 = states[0], refs[0]
    empty9(par, st, s0.q, s0.mu, r0.xi_d, r0.xi_d_dot, 0.0, 0.01, buf)
    empty7(par, s0.q, s0.mu, r0.xi_d, r0.xi_d_dot, 0.0, 0.01)
    empty0()
    calls: dict[str, Callable[[Any, Any], object]] = {
        "Controller.run": lambda s, r: ctl.run(s.q, s.mu, s.t, r, 0.01),
        "CompiledStep.run": lambda s, r: cs.run(s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01),
        "kernel, packed (7)": lambda s, r: packed(block, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01),
        "kernel, dispatcher": lambda s, r: fn(par, st, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01, buf),
        "kernel, entry_point": lambda s, r: entry(par, st, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01, buf),
        "empty, 9 arguments": lambda s, r: empty9(par, st, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01, buf),
        "empty, 7 (packed)": lambda s, r: empty7(par, s.q, s.mu, r.xi_d, r.xi_d_dot, s.t, 0.01),
        "empty, none": lambda s, r: empty0(),
        "Python lambda only": lambda s, r: None,
    }
    return calls, list(zip(states, refs, strict=True))


def measure(rounds: int, cold: bool) -> dict[str, list[float]]:
    """Per variant, the median of each round's block [ns] (``cold``: a 10 ms sleep before each call)."""
    calls, pairs = variants()
    clock = time.perf_counter_ns
    keys = list(calls)
    out: dict[str, list[float]] = {k: [] for k in keys}
    n = 20 if cold else BLOCK
    gc.disable()
    try:
        for k in range(rounds):
            chunk = pairs[(k * n) % len(pairs) : (k * n) % len(pairs) + n]
            j = k % len(keys)
            for key in keys[j:] + keys[:j]:
                f = calls[key]
                ns = []
                for s, r in chunk:
                    if cold:
                        time.sleep(0.01)
                    t0 = clock()
                    f(s, r)
                    ns.append(clock() - t0)
                out[key].append(float(np.median(ns)))
    finally:
        gc.enable()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=30, help="rounds of blocks (default 30)")
    ap.add_argument("--cold", action="store_true", help="also each call after a 10 ms sleep (20 calls a block)")
    args = ap.parse_args()
    if not HAVE_NUMBA:
        print("numba not installed: the readable path runs, there is no crossing to time")
        return
    print(
        f"crossing into the compiled LSMC step, {platform.python_implementation()} {platform.python_version()}, "
        f"numpy {np.__version__}, numba {NUMBA_VERSION}, {platform.machine()}, {platform.node()}, "
        f"{args.rounds} rounds of {BLOCK} calls"
    )
    for cold in (False, True) if args.cold else (False,):
        res = measure(args.rounds if not cold else max(3, args.rounds // 3), cold)
        med = {k: float(np.median(v)) * 1e-3 for k, v in res.items()}
        print("after a 10 ms sleep each (20 calls a block):" if cold else "back to back:")
        for k, v in med.items():
            print(f"  {k:22s} {v:7.2f} us   (min of the rounds {min(res[k]) * 1e-3:6.2f})")
        print(
            f"  the two frames {med['Controller.run'] - med['kernel, packed (7)']:.2f} us "
            f"(Controller.run's own {med['Controller.run'] - med['CompiledStep.run']:.2f}); "
            f"the dispatcher's typing {med['kernel, dispatcher'] - med['kernel, entry_point']:.2f} us "
            f"(entry_point: not safe, see the docstring); packing par, st, out into one block saves "
            f"{med['kernel, dispatcher'] - med['kernel, packed (7)']:.2f} us on the step's call, "
            f"{med['empty, 9 arguments'] - med['empty, 7 (packed)']:.2f} us on an empty one"
        )
    print(f"  load {_loadavg()}")


if __name__ == "__main__":
    main()
