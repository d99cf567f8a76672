"""PNG figures of a comparison, one per paper figure (Figures 8-18).

The figures are built by `companion.replay.plots`, as those of a replayed
log are; here they get the paper's numbers and file names. A lockstep run
tracks from t = 0, so its end of transient is at t = ``transient_s``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.replay import plots as rp

PAPER_FIGURES = {
    "kinematic": (8, 9),
    "inverse_dynamics": (10, 11),
    "smc": (12, 13),
    "lsmc": (14, 15),
}
"""The paper's figure numbers (trajectory, error) of each experiment; then come the control signals
and joint velocities (16, 17) and the ISE bars (18)."""

_TITLES = {"kinematic": "Kinematic", "inverse_dynamics": "Inverse dynamics", "smc": "SMC", "lsmc": "LAMDA (LSMC)"}


def _name(key: str) -> str:
    return key.replace("[", "_").replace("]", "").replace("=", "_")


def figure_errors(a: dict, title: str, transient_s: float):
    """The simulator's true end-effector error: whole run beside the steady state (a Figure)."""
    return rp.figure_error_panels(
        rp.xyz_series(a["t"], a["xi_tilde_true"]), title, "xi_d - xi [m]", transient_s, transient_s
    )


def figure_ise(summary_runs: dict):
    """Figure 18: ISE of each variant (mean over its seeds; error bars = std, when more than one seed)."""
    keys = list(summary_runs)
    n_seeds = min(len(summary_runs[k]) for k in keys)

    def stat(f, attr: str) -> list[float]:
        return [float(f([getattr(r.metrics["true"], attr) for r in summary_runs[k]])) for k in keys]

    several = n_seeds > 1
    return rp.figure_ise_bars(
        keys,
        stat(np.mean, "ise_total"),
        stat(np.mean, "ise_post_total"),
        "Figure 18: ISE of the end-effector error",
        summary_runs[keys[0]][0].experiment.transient_s,
        whole_sd=stat(np.std, "ise_total") if several else None,
        post_sd=stat(np.std, "ise_post_total") if several else None,
        spread=f"mean ± std over {n_seeds} seeds" if several else "1 seed",
    )


def write_figures(runs: dict, out_dir: Path) -> list[Path]:
    """Figures 8-17 per compensator (first seed's run) and Figure 18 (all runs)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, results in runs.items():
        r = results[0]
        a, exp = r.arrays, r.experiment
        f_traj, f_err = PAPER_FIGURES[exp.compensator]
        title = f"{_TITLES[exp.compensator]} ({key}, seed {exp.seed})"
        figures = (
            (
                f"fig{f_traj:02d}_trajectory",
                rp.figure_trajectory(
                    a["xi_d"],
                    a["xi_true"],
                    f"Figure {f_traj}: trajectory, {title}",
                    i_end=rp.transient_index(a["t"], exp.transient_s),
                    end_label=rp.transient_label(exp.transient_s, exp.transient_s),
                ),
            ),
            (f"fig{f_err:02d}_errors", figure_errors(a, f"Figure {f_err}: errors, {title}", exp.transient_s)),
            ("fig16_control", rp.figure_signals(a["t"], a["mu_c"], a["mu_ref"], range(4), f"Control signals, {title}")),
            (
                "fig17_joints",
                rp.figure_signals(
                    a["t"], a["mu_c"], a["mu_ref"], range(4, 7), f"Joint velocities, {title}", mu=a["mu"]
                ),
            ),
        )
        paths += [rp.save_png(fig, out_dir / f"{stem}_{_name(key)}.png") for stem, fig in figures]
    paths.append(rp.save_png(figure_ise(runs), out_dir / "fig18_ise.png"))
    return paths
