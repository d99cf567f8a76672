import csv
import gzip

import numpy as np

src = "/work/shared/data/px4-closed-loop"


def load(p):
    with gzip.open(p, "rt") as f:
        r = csv.reader(f)
        h = next(r)
        rows = list(r)
    return {k: np.array([float(x[i]) if x[i] != "" else np.nan for x in rows]) for i, k in enumerate(h)}


for name in ("lsmc", "kinematic"):
    d = load(f"{src}/{name}/vehicle_local_position_0.csv.gz")
    w = load(f"{src}/{name}/vehicle_angular_velocity_0.csv.gz")
    t = d["timestamp"] * 1e-6
    keep, nxt = [], t[0]
    for i, ti in enumerate(t):
        if ti >= nxt - 1e-9:
            keep.append(i)
            nxt = ti + 0.02
    keep = np.array(keep)
    tw = w["timestamp"] * 1e-6
    r = np.interp(t[keep], tw, w["xyz[2]"])
    cnt = sum(
        d[c]
        for c in (
            "xy_reset_counter",
            "z_reset_counter",
            "vxy_reset_counter",
            "vz_reset_counter",
            "heading_reset_counter",
        )
    )
    cols = [
        "t_s",
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
        "heading",
        "yaw_rate_frd",
        "reset_counter",
        "heading_reset_counter",
        "delta_heading",
    ]
    with gzip.open(f"tests/data/px4_flights/{name}.csv.gz", "wt") as f:
        wr = csv.writer(f)
        wr.writerow(cols)
        for k, i in enumerate(keep):
            wr.writerow(
                [f"{t[i]:.6f}"]
                + [f"{d[c][i]:.6g}" for c in ("x", "y", "z", "vx", "vy", "vz", "heading")]
                + [f"{r[k]:.6g}", int(cnt[i]) % 256, int(d["heading_reset_counter"][i]), f"{d['delta_heading'][i]:.6g}"]
            )
    print(name, len(keep))
