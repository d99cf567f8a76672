"""PNG figures of a comparison, one per paper figure (Figures 8-18)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

PAPER_FIGURES = {
    "kinematic": (8, 9),
    "inverse_dynamics": (10, 11),
    "smc": (12, 13),
    "lsmc": (14, 15),
}
"""The paper's figure numbers (trajectory, error) of each experiment; then come the control signals
and joint velocities (16, 17) and the ISE bars (18)."""

_TITLES = {"kinematic": "Kinematic", "inverse_dynamics": "Inverse dynamics", "smc": "SMC", "lsmc": "LAMDA (LSMC)"}
_MU = ["u_l [m/s]", "u_m [m/s]", "u_n [m/s]", "omega [rad/s]", "dq1 [rad/s]", "dq2 [rad/s]", "dq3 [rad/s]"]


def _name(key: str) -> str:
    return key.replace("[", "_").replace("]", "").replace("=", "_")


def figure_trajectory(a: dict, title: str, path: Path) -> Path:
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*a["xi_d"].T, "k--", lw=1.2, label="desired xi_d")
    ax.plot(*a["xi_true"].T, "tab:blue", lw=1.0, label="end-effector xi")
    ax.scatter(*a["xi_true"][0], color="tab:red", s=20, label="start")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_errors(a: dict, title: str, path: Path, transient_s: float) -> Path:
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for i, lab in enumerate("xyz"):
        ax.plot(a["t"], a["xi_tilde_true"][:, i], lw=0.9, label=f"error {lab}")
    ax.axvline(transient_s, color="0.6", ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("xi_d - xi [m]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_signals(a: dict, channels: range, title: str, path: Path, key: str = "mu_ref") -> Path:
    fig, axes = plt.subplots(len(channels), 1, figsize=(7.0, 1.4 * len(channels) + 0.6), sharex=True)
    for ax, i in zip(np.atleast_1d(axes), channels, strict=True):
        ax.plot(a["t"], a["mu_c"][:, i], color="0.5", lw=0.8, label="mu_c")
        ax.plot(a["t"], a[key][:, i], lw=0.8, label=key)
        ax.set_ylabel(_MU[i], fontsize=8)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7, ncol=2, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_ise(summary_runs: dict, path: Path) -> Path:
    keys = list(summary_runs)
    tot = [np.mean([r.metrics["true"].ise_total for r in summary_runs[k]]) for k in keys]
    post = [np.mean([r.metrics["true"].ise_post_total for r in summary_runs[k]]) for k in keys]
    post_sd = [np.std([r.metrics["true"].ise_post_total for r in summary_runs[k]]) for k in keys]
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8))
    x = np.arange(len(keys))
    axes[0].bar(x, tot, color="tab:gray")
    axes[0].set_title("ISE, whole run")
    axes[1].bar(x, post, yerr=post_sd, color="tab:blue", capsize=3)
    axes[1].set_title("ISE after the transient")
    for ax in axes:
        ax.set_xticks(x, [k.replace("[", "\n[") for k in keys], fontsize=7)
        ax.set_ylabel("m² s")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Figure 18: ISE of the end-effector error")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(runs: dict, out_dir: Path) -> list[Path]:
    """Figures 8-17 per compensator (first seed's run) and Figure 18 (all runs)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, results in runs.items():
        r = results[0]
        name = r.experiment.compensator
        f_traj, f_err = PAPER_FIGURES[name]
        title = f"{_TITLES[name]} ({key}, seed {r.experiment.seed})"
        paths.append(
            figure_trajectory(
                r.arrays,
                f"Figure {f_traj}: trajectory, {title}",
                out_dir / f"fig{f_traj:02d}_trajectory_{_name(key)}.png",
            )
        )
        paths.append(
            figure_errors(
                r.arrays,
                f"Figure {f_err}: errors, {title}",
                out_dir / f"fig{f_err:02d}_errors_{_name(key)}.png",
                r.experiment.transient_s,
            )
        )
        paths.append(
            figure_signals(r.arrays, range(4), f"Control signals, {title}", out_dir / f"fig16_control_{_name(key)}.png")
        )
        paths.append(
            figure_signals(
                r.arrays,
                range(4, 7),
                f"Joint velocities, {title}",
                out_dir / f"fig17_joints_{_name(key)}.png",
                key="mu",
            )
        )
    paths.append(figure_ise(runs, out_dir / "fig18_ise.png"))
    return paths
