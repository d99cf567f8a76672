"""The control step on fixed inputs, for the cross-platform equality check of ``.ci/aarch64-check.sh``.

``inputs OUT.npz``
    Draw the inputs once (on the host): ``N`` states ``(q, mu)`` scattered
    around the 5x lemniscate and the references ``(xi_d, xi_d_dot,
    xi_d_ddot)`` at the same times, seeded.
``run IN.npz OUT.npz``
    Feed every compensator (``companion.control.COMPENSATORS``, ``preset``
    default) the same sequence of ``N`` steps at dt = 10 ms, from a fresh
    controller, and save each output array (``mu_ref``, ``mu_c``, ``xi``,
    ``xi_tilde``), shape (N, k), plus the platform's name.
``compare A.npz B.npz [--tol 1e-12]``
    Max abs difference per compensator and array; exit 1 if any exceeds
    ``--tol`` or any array is missing or not finite where the other is.

Only the public API of the README (``make_controller``, ``State``,
``companion.trajectory.Reference``) is used, so refactors of the internals do
not touch this script. Nothing here reads a clock: the numbers depend on the
inputs only.
"""

from __future__ import annotations

import argparse
import platform
import sys

import numpy as np

OUTPUTS = ("mu_ref", "mu_c", "xi", "xi_tilde")
DT = 0.01


def make_inputs(path: str, n: int, seed: int) -> None:
    from companion.trajectory import Lemniscate

    rng = np.random.default_rng(seed)
    traj = Lemniscate(time_scale=5.0)
    t = np.sort(rng.uniform(0.0, 60.0, n))
    refs = [traj.sample(float(ti)) for ti in t]
    xi_d = np.array([r.xi_d for r in refs])
    q = np.concatenate([xi_d + rng.normal(0, 0.1, (n, 3)) - [0.38, 0.0, -0.52], rng.normal(0, 0.3, (n, 4))], axis=1)
    mu = rng.normal(0, 0.2, (n, 7))
    np.savez(
        path,
        t=t,
        q=q,
        mu=mu,
        xi_d=xi_d,
        xi_d_dot=np.array([r.xi_d_dot for r in refs]),
        xi_d_ddot=np.array([r.xi_d_ddot for r in refs]),
        phase=np.array([str(r.phase) for r in refs]),
    )


def run(inp: str, out: str) -> None:
    from companion.control import COMPENSATORS, State, make_controller
    from companion.trajectory import Reference

    d = np.load(inp)
    n = d["q"].shape[0]
    result: dict[str, np.ndarray] = {"machine": np.array(platform.machine())}
    for name in COMPENSATORS:
        ctl = make_controller(name)
        rows: dict[str, list[np.ndarray]] = {k: [] for k in OUTPUTS}
        for i in range(n):
            ref = Reference(
                xi_d=d["xi_d"][i], xi_d_dot=d["xi_d_dot"][i], xi_d_ddot=d["xi_d_ddot"][i], phase=str(d["phase"][i])
            )
            o = ctl.step(State(q=d["q"][i], mu=d["mu"][i], t=float(d["t"][i])), ref, DT)
            for k in OUTPUTS:
                rows[k].append(np.asarray(getattr(o, k), dtype=float))
        for k in OUTPUTS:
            result[f"{name}.{k}"] = np.array(rows[k])
    np.savez(out, **result)


def compare(a_path: str, b_path: str, tol: float) -> int:
    a, b = np.load(a_path), np.load(b_path)
    keys = sorted(k for k in set(a.files) | set(b.files) if k != "machine")
    print(f"control step: {a_path} ({a['machine']}) vs {b_path} ({b['machine']}), tolerance {tol:g}")
    worst, bad = 0.0, []
    for k in keys:
        if k not in a.files or k not in b.files:
            bad.append(f"{k}: missing on one side")
            continue
        x, y = a[k], b[k]
        if x.shape != y.shape or not np.array_equal(np.isfinite(x), np.isfinite(y)):
            bad.append(f"{k}: shapes {x.shape} vs {y.shape} or non-finite entries differ")
            continue
        m = np.isfinite(x)
        diff = float(np.max(np.abs(x[m] - y[m]), initial=0.0))
        exact = int(np.sum(x[m] == y[m]))
        worst = max(worst, diff)
        print(f"  {k:28s} shape {str(x.shape):10s} max |diff| {diff:.3e}  bit-identical {exact}/{x[m].size}")
        if not diff <= tol:
            bad.append(f"{k}: max |diff| {diff:.3e} > {tol:g}")
    print(f"control step: worst max |diff| {worst:.3e} over {len(keys)} arrays -> {'OK' if not bad else 'FAIL'}")
    for b_ in bad:
        print(f"  FAIL {b_}")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    i = sub.add_parser("inputs")
    i.add_argument("out")
    i.add_argument("--n", type=int, default=400)
    i.add_argument("--seed", type=int, default=16)
    r = sub.add_parser("run")
    r.add_argument("inp")
    r.add_argument("out")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--tol", type=float, default=1e-12)
    args = ap.parse_args(argv)
    if args.cmd == "inputs":
        make_inputs(args.out, args.n, args.seed)
        return 0
    if args.cmd == "run":
        run(args.inp, args.out)
        return 0
    return compare(args.a, args.b, args.tol)


if __name__ == "__main__":
    sys.exit(main())
