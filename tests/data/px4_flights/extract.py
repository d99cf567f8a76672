"""Trim the shared real-PX4 flights into this folder (run from the repository root; see README.md)."""

from __future__ import annotations

import csv
import gzip

import numpy as np

from companion.record import read_log

SRC = "/work/shared/data/px4-closed-loop"
OUT = "tests/data/px4_flights"
COUNTERS = ("xy_reset_counter", "z_reset_counter", "vxy_reset_counter", "vz_reset_counter", "heading_reset_counter")


def load(path: str) -> dict[str, np.ndarray]:
    with gzip.open(path, "rt") as f:
        r = csv.reader(f)
        head = next(r)
        rows = list(r)
    return {k: np.array([float(x[i]) if x[i] != "" else np.nan for x in rows]) for i, k in enumerate(head)}


def estimate(name: str) -> None:
    """vehicle_local_position_0 at >= 20 ms spacing, the yaw rate, the summed reset counter."""
    d = load(f"{SRC}/{name}/vehicle_local_position_0.csv.gz")
    w = load(f"{SRC}/{name}/vehicle_angular_velocity_0.csv.gz")
    t = d["timestamp"] * 1e-6
    keep, nxt = [], t[0]
    for i, ti in enumerate(t):
        if ti >= nxt - 1e-9:
            keep.append(i)
            nxt = ti + 0.02
    r = np.interp(t[keep], w["timestamp"] * 1e-6, w["xyz[2]"])
    cnt = sum(d[c] for c in COUNTERS)
    cols = ["t_s", "x", "y", "z", "vx", "vy", "vz", "heading", "yaw_rate_frd", "reset_counter"]
    cols += ["heading_reset_counter", "delta_heading"]
    with gzip.open(f"{OUT}/{name}.csv.gz", "wt") as f:
        wr = csv.writer(f)
        wr.writerow(cols)
        for k, i in enumerate(keep):
            row = [f"{t[i]:.6f}"] + [f"{d[c][i]:.6g}" for c in ("x", "y", "z", "vx", "vy", "vz", "heading")]
            row += [
                f"{r[k]:.6g}",
                int(cnt[i]) % 256,
                int(d["heading_reset_counter"][i]),
                f"{d['delta_heading'][i]:.6g}",
            ]
            wr.writerow(row)


def tracking_error() -> None:
    """|xi_tilde| of every tracking cycle of the four companion logs."""
    with gzip.open(f"{OUT}/tracking_error.csv.gz", "wt") as f:
        w = csv.writer(f)
        w.writerow(["flight", "t_s", "err_m"])
        for name in ("lsmc", "kinematic", "lsmc-repeat", "kinematic-repeat"):
            c = read_log(f"{SRC}/{name}/companion_flight.mcap").arrays()
            tr = c["state"] == "tracking"
            e = np.linalg.norm(c["xi_tilde"], axis=1)
            for t, err in zip(c["t"][tr], e[tr], strict=True):
                w.writerow([name, f"{t:.4f}", f"{err:.4f}"])


if __name__ == "__main__":
    for n in ("lsmc", "kinematic"):
        estimate(n)
    tracking_error()
