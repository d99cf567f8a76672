"""The paper's experiment (section 4) in the simulated world: ``companion compare``.

Runs the four compensators (or a subset) under the same conditions and seed,
and writes a table (stdout, JSON, Markdown), PNG figures in the paper's
order (Figures 8-18) and one MCAP flight log per run.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import COMPENSATORS
from hil.lockstep import Experiment, RunResult, run_experiment
from hil.plant import Mismatch

DEFAULT_MISMATCH = Mismatch()

PAPER_MAX_ERROR = {"kinematic": 1.0, "inverse_dynamics": 0.4, "smc": 0.4, "lsmc": 0.4}
"""Largest end-effector errors the paper reports (section 4.1-4.4) [m]."""


def scaled_mismatch(level: float) -> Mismatch:
    """The default mismatch scaled so that its mass entry equals ``level`` (0 = none)."""
    if level == 0:
        return Mismatch.zero()
    k = level / DEFAULT_MISMATCH.mass
    return Mismatch(**{f: getattr(DEFAULT_MISMATCH, f) * k for f in DEFAULT_MISMATCH.__dataclass_fields__})


@dataclass
class Variant:
    """A compensator with its gain preset and overrides, as one column of the comparison."""

    compensator: str
    preset: str = "default"
    overrides: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        tag = "" if not self.overrides else "-" + "-".join(f"{k}_{v}" for k, v in sorted(self.overrides.items()))
        return f"{self.compensator}{tag}[{self.preset}]"


class Progress:
    """A one-line progress bar on stderr (redrawn at most 5 times a second)."""

    def __init__(self, total_sim_s: float, stream=None) -> None:
        self.total = max(total_sim_s, 1e-9)
        self.done = 0.0
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.label = ""

    def update(self, run_fraction: float, run_sim_s: float) -> None:
        now = time.perf_counter()
        if now - self._last < 0.2 and run_fraction < 1.0:
            return
        self._last = now
        frac = min(1.0, (self.done + run_fraction * run_sim_s) / self.total)
        el = now - self.t0
        eta = el / frac * (1 - frac) if frac > 0 else math.inf
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        self.stream.write(f"\r[{bar}] {frac * 100:5.1f}% {self.label:32.32s} {el:6.1f} s, ~{eta:5.0f} s left ")
        self.stream.flush()

    def finish_run(self, sim_s: float) -> None:
        self.done += sim_s

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def run_comparison(
    variants: list[Variant],
    base: Experiment,
    seeds: list[int],
    out_dir: Path | None,
    logs: bool = True,
    progress: bool = True,
) -> tuple[dict, dict[str, list[RunResult]]]:
    """Run every variant for every seed; return the summary dict (also the JSON output).

    Parameters
    ----------
    variants : list of Variant
    base : Experiment
        Conditions shared by every run (compensator/preset/overrides/seed replaced).
    seeds : list of int
    out_dir : Path or None
        Where logs go (``out_dir/logs``); None writes no logs.
    """
    runs: dict[str, list[RunResult]] = {}
    total = len(variants) * len(seeds) * base.duration()
    bar = Progress(total) if progress else None
    try:
        for v in variants:
            runs[v.key] = []
            for seed in seeds:
                exp = replace(base, compensator=v.compensator, preset=v.preset, overrides=dict(v.overrides), seed=seed)
                log = out_dir / "logs" / f"{v.key}-seed{seed}.mcap" if (logs and out_dir is not None) else None
                if bar is not None:
                    bar.label = f"{v.key} seed {seed}"
                cb = functools.partial(bar.update, run_sim_s=exp.duration()) if bar is not None else None
                res = run_experiment(exp, log_path=log, progress=cb)
                runs[v.key].append(res)
                if bar is not None:
                    bar.finish_run(exp.duration())
    finally:
        if bar is not None:
            bar.close()
    return summarise(runs, base, seeds), runs


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=float)
    return {
        "mean": float(a.mean()),
        "std": float(a.std(ddof=1)) if len(a) > 1 else 0.0,
        "min": float(a.min()),
        "max": float(a.max()),
        "values": a.tolist(),
    }


def summarise(runs: dict[str, list[RunResult]], base: Experiment, seeds: list[int]) -> dict:
    """Aggregate metrics per variant: per-seed values and mean/std/min/max."""
    out: dict[str, Any] = {"conditions": _conditions(base), "seeds": seeds, "variants": {}}
    for key, results in runs.items():
        entry: dict[str, Any] = {"runs": [], "speed_x": _stats([r.speed for r in results])}
        for src in ("measured", "true"):
            ms = [r.metrics[src] for r in results]
            entry[src] = {
                "ise_total": _stats([m.ise_total for m in ms]),
                "ise_post_total": _stats([m.ise_post_total for m in ms]),
                "ise_post_xyz": np.mean([m.ise_post_xyz for m in ms], axis=0).tolist(),
                "ise_xyz": np.mean([m.ise_xyz for m in ms], axis=0).tolist(),
                "rms_post": _stats([m.rms_post for m in ms]),
                "max_post": _stats([m.max_post for m in ms]),
                "max_all": _stats([m.max_all for m in ms]),
                "chattering_tv": _stats([m.chattering_tv for m in ms]),
                "effort_peak": np.max([m.effort_peak for m in ms], axis=0).tolist(),
                "effort_rms": np.mean([m.effort_rms for m in ms], axis=0).tolist(),
            }
        for r in results:
            entry["runs"].append(
                {
                    "seed": r.experiment.seed,
                    "log": str(r.log_path) if r.log_path else None,
                    "wall_s": r.wall_s,
                    "measured": r.metrics["measured"].to_dict(),
                    "true": r.metrics["true"].to_dict(),
                }
            )
        out["variants"][key] = entry
    return out


def _conditions(e: Experiment) -> dict:
    return {
        "time_scale": e.time_scale,
        "duration_s": e.duration(),
        "rate_hz": e.rate_hz,
        "plant_rate_hz": e.plant_rate_hz,
        "wind_kmh": e.wind_kmh,
        "wind_from_deg": e.wind_from_deg,
        "turbulence": e.turbulence,
        "mismatch": {f: getattr(e.mismatch, f) for f in e.mismatch.__dataclass_fields__},
        "noise": e.noise,
        "transient_s": e.transient_s,
        "origin_alt_m": e.origin_alt,
    }


def table_markdown(summary: dict, src: str = "true") -> str:
    """The comparison table as Markdown (mean, and +- std over seeds when there are several)."""
    n = len(summary["seeds"])

    def f(s: dict, scale: float = 1.0, fmt: str = "{:.3f}") -> str:
        txt = fmt.format(s["mean"] * scale)
        return txt + (" ± " + fmt.format(s["std"] * scale) if n > 1 else "")

    head = (
        "| controller | ISE total [m²s] | ISE after transient [m²s] | ISE after, x / y / z | RMS after [m] "
        "| max after [m] "
        "| max overall [m] | peak effort u_l,u_m,u_n [m/s] | TV of mu_ref | speed [x real time] |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for key, v in summary["variants"].items():
        m = v[src]
        rows.append(
            f"| {key} | {f(m['ise_total'])} | {f(m['ise_post_total'])} | "
            + " / ".join(f"{x:.3f}" for x in m["ise_post_xyz"])
            + f" | {f(m['rms_post'])} | {f(m['max_post'])} | {f(m['max_all'])} | "
            + ", ".join(f"{x:.2f}" for x in m["effort_peak"][:3])
            + f" | {f(m['chattering_tv'], fmt='{:.0f}')} | {v['speed_x']['mean']:.0f} |"
        )
    return head + "\n".join(rows) + "\n"


def print_table(summary: dict, stream=None) -> None:
    """Plain-text table on stdout: the figures a user reads first."""
    stream = stream if stream is not None else sys.stdout
    c = summary["conditions"]
    n = len(summary["seeds"])
    stream.write(
        f"lemniscate {c['time_scale']:g}x, {c['duration_s']:.1f} s at {c['rate_hz']:g} Hz, wind {c['wind_kmh']:g} km/h "
        f"from {c['wind_from_deg']:g} deg ({c['turbulence']}), mismatch mass {c['mismatch']['mass']:+.0%}, "
        f"{n} seed{'s' if n > 1 else ''}; errors from the simulator's true end-effector, after {c['transient_s']:g} s\n"
    )
    stream.write(
        f"{'controller':34s} {'ISE':>9s} {'ISE after':>10s} {'RMS after':>10s} {'max after':>10s} "
        f"{'TV':>8s} {'speed':>7s}\n"
    )
    for key, v in summary["variants"].items():
        m = v["true"]
        stream.write(
            f"{key:34s} {m['ise_total']['mean']:9.3f} {m['ise_post_total']['mean']:10.4f} "
            f"{m['rms_post']['mean']:10.4f} {m['max_post']['mean']:10.4f} {m['chattering_tv']['mean']:8.0f} "
            f"{v['speed_x']['mean']:6.0f}x\n"
        )


def write_outputs(summary: dict, runs: dict[str, list[RunResult]], out_dir: Path, plots: bool = True) -> list[Path]:
    """results.json, results.md and (optionally) the figures; returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "results.json", out_dir / "results.md"]
    paths[0].write_text(json.dumps(summary, indent=1))
    md = "# companion compare\n\n" + _conditions_md(summary) + "\n" + table_markdown(summary) + "\n"
    paths[1].write_text(md)
    if plots:
        from hil.plots import write_figures

        paths += write_figures(runs, out_dir)
    return paths


def _conditions_md(summary: dict) -> str:
    c = summary["conditions"]
    return (
        f"Lemniscate at {c['time_scale']:g}x ({c['duration_s']:.1f} s), control {c['rate_hz']:g} Hz, plant "
        f"{c['plant_rate_hz']:g} Hz RK4, wind {c['wind_kmh']:g} km/h from {c['wind_from_deg']:g} deg with "
        f"{c['turbulence']} Dryden gusts, mismatch {c['mismatch']}, sensor noise {'on' if c['noise'] else 'off'}, "
        f"seeds {summary['seeds']}. Errors from the simulator's true end-effector position; 'after' means "
        f"t >= {c['transient_s']:g} s.\n"
    )


def parse_variants(names: list[str], preset: str, lsmc_bare: bool) -> list[Variant]:
    """Variants for the given compensator names and preset (``both`` runs each preset)."""
    presets = ["default", "paper"] if preset == "both" else [preset]
    out = []
    for p in presets:
        for n in names:
            if n not in COMPENSATORS:
                raise ValueError(f"--controllers: unknown {n!r}, allowed: {', '.join(COMPENSATORS)}")
            out.append(Variant(n, p))
        if lsmc_bare and "lsmc" in names:
            out.append(Variant("lsmc", p, {"mode": "bare"}))
    return out
