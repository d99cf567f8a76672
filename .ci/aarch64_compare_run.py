"""Compare what the emulated aarch64 run reported with what the host reads back (``.ci/aarch64-check.sh``).

``RUN.txt HOST_REPLAY.json EMU_REPLAY.json [HOST_RUN.txt]``
    The emulated ``companion run --sim`` printed, on exit, ``timing: N cycles,
    M overruns; p50/p99/max [ms]: lateness a/b/c, compute d/e/f, io g/h/i``.
    Checks (exit 1 on any miss): M == 0; the host's ``companion replay
    --json`` of that run's log has N cycles, is not truncated, has no
    warning and no dropped cycle; its lateness/compute/io maxima equal the
    run's to the printed 0.001 ms; the emulated replay's JSON equals the
    host's (file name aside; numbers to 1e-12 relative, bit-identity
    counted).
``--compare EMU_results.json HOST_results.json``
    ``companion compare`` on both sides: prints each metric, its relative
    difference and the speed (x real time) of each; exit 1 only if the cycle
    counts differ or a metric is not finite on one side alone.
``--ratios OUT``
    The emulated / native figures of the run in OUT: control step median per
    compensator (bench/bench_control_step.py), loop lateness and compute of
    ``companion run --sim`` (base installs, same config), lockstep speed.
Standard library only.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

TIMING = re.compile(
    r"timing: (\d+) cycles, (\d+) overruns; p50/p99/max \[ms\]: lateness ([\d.]+)/([\d.]+)/([\d.]+), "
    r"compute ([\d.]+)/([\d.]+)/([\d.]+), io ([\d.]+)/([\d.]+)/([\d.]+)"
)


def run_timing(path: str) -> dict:
    """The exit line's figures of a ``companion run`` output, in ms."""
    # the console folds lines over 100 characters onto indented continuation lines: unfold them
    text = re.sub(r"\n {4}(?=\S)", " ", Path(path).read_text())
    found = list(TIMING.finditer(text))
    if not found:
        raise SystemExit(f"{path}: no 'timing: N cycles, M overruns; ...' line (did the run exit cleanly?)")
    v = [float(x) for x in found[-1].groups()]
    names = ["cycles", "overruns"] + [f"{k}_{q}" for k in ("lateness", "compute", "io") for q in ("p50", "p99", "max")]
    return dict(zip(names, v, strict=True))


def _walk(a, b, path, diffs):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k == "file":
                continue
            if k not in a or k not in b:
                diffs["missing"].append(f"{path}.{k}")
                continue
            _walk(a[k], b[k], f"{path}.{k}", diffs)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _walk(x, y, f"{path}[{i}]", diffs)
    elif isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        diffs["numbers"] += 1
        if a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)):
            diffs["identical"] += 1
            return
        rel = abs(a - b) / max(abs(a), abs(b))
        diffs["worst"] = max(diffs["worst"], rel)
        diffs["worst_at"] = path if diffs["worst"] == rel else diffs["worst_at"]
    elif a != b:
        diffs["other"].append(f"{path}: {a!r} != {b!r}")


def json_diff(a, b) -> dict:
    diffs = {"missing": [], "other": [], "numbers": 0, "identical": 0, "worst": 0.0, "worst_at": ""}
    _walk(a, b, "", diffs)
    return diffs


def check_run(run_txt: str, host_json: str, emu_json: str, host_run: str | None) -> int:
    bad = []
    r = run_timing(run_txt)
    host = json.loads(Path(host_json).read_text())["logs"][0]
    emu = json.loads(Path(emu_json).read_text())["logs"][0]
    print(
        f"emulated run reported: {r['cycles']:.0f} cycles, {r['overruns']:.0f} overruns; max lateness "
        f"{r['lateness_max']:.3f} ms, compute {r['compute_max']:.3f} ms, io {r['io_max']:.3f} ms"
    )
    print(
        f"host replay read:      {host['cycles']} cycles over {host['duration_s']:.2f} s, "
        f"truncated {host['truncated']}, warning {host['warning']}, dropped {host['dropped']}, states "
        + ", ".join(f"{k} {v['cycles']}" for k, v in host["states"].items())
    )
    overruns = int(r["overruns"])
    if host["cycles"] != r["cycles"]:
        bad.append(f"host replay has {host['cycles']} cycles, the run reported {r['cycles']:.0f}")
    if host["truncated"] or host["warning"] is not None or host["dropped"] != 0:
        bad.append("host replay: truncated, warning or dropped cycles")
    for k in ("lateness", "compute", "io"):
        hv = host["timing"][f"{k}_s"]["max"] * 1e3
        ok = abs(hv - r[f"{k}_max"]) <= 0.0005 + 1e-9
        print(f"  {k:8s} max: run {r[f'{k}_max']:.3f} ms, host replay {hv:.6f} ms -> {'same' if ok else 'DIFFERENT'}")
        if not ok:
            bad.append(f"{k} max differs: run {r[f'{k}_max']:.3f} ms vs host replay {hv:.6f} ms")
    d = json_diff(emu, host)
    print(
        f"emulated replay JSON vs host replay JSON: {d['identical']}/{d['numbers']} numbers bit-identical, "
        f"worst relative difference {d['worst']:.2e} {d['worst_at']}"
    )
    if d["missing"] or d["other"] or d["worst"] > 1e-12:
        bad.append(f"replay JSON differs: {d['missing'][:3]} {d['other'][:3]} worst {d['worst']:.2e}")
    if host_run:
        h = run_timing(host_run)
        print(
            f"host run (same config, native): {h['cycles']:.0f} cycles, {h['overruns']:.0f} overruns; lateness "
            f"p50/p99/max {h['lateness_p50']:.3f}/{h['lateness_p99']:.3f}/{h['lateness_max']:.3f} ms"
        )
    for b in bad:
        print(f"FAIL {b}")
    print(f"run read back on the host cycle for cycle: {'OK' if not bad else 'FAIL'}")
    print(f"overruns in the emulated run: {overruns} -> {'OK' if overruns == 0 else 'FAIL (zero required)'}")
    return 1 if bad or overruns else 0


def _variant(path: str) -> tuple[str, dict]:
    d = json.loads(Path(path).read_text())
    name, v = next(iter(d["variants"].items()))
    return name, v


def check_compare(emu_path: str, host_path: str) -> int:
    name, e = _variant(emu_path)
    _, h = _variant(host_path)
    er, hr = e["runs"][0], h["runs"][0]
    print(
        f"companion compare {name}: speed emulated {e['speed_x']['mean']:.2f}x, "
        f"host {h['speed_x']['mean']:.2f}x real time"
    )
    bad = []
    if er["measured"]["cycles"] != hr["measured"]["cycles"]:
        bad.append(f"cycles {er['measured']['cycles']} vs {hr['measured']['cycles']}")
    for side in ("true", "measured"):
        for k in ("ise_total", "max_all", "chattering_tv"):
            a, b = er[side][k], hr[side][k]
            if math.isfinite(a) != math.isfinite(b):
                bad.append(f"{side}.{k}: {a} vs {b}")
                continue
            rel = abs(a - b) / max(abs(a), abs(b), 1e-300)
            print(f"  {side:8s} {k:14s} emulated {a:.12g}  host {b:.12g}  relative difference {rel:.1e}")
    d = json_diff(er["true"], hr["true"])
    print(f"  'true' metrics: {d['identical']}/{d['numbers']} numbers bit-identical, worst relative {d['worst']:.1e}")
    for b in bad:
        print(f"FAIL {b}")
    return 1 if bad else 0


def _bench_medians(path: Path) -> dict[str, float]:
    out = {}
    for line in path.read_text().splitlines():
        m = re.match(r"^(\w+)\s+([\d.]+)us\s+([\d.]+)us", line)
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def ratios(out_dir: str) -> int:
    o = Path(out_dir)
    print("emulated / native (same run, same machine):")
    try:
        e, h = _bench_medians(o / "bench-step-emu.txt"), _bench_medians(o / "bench-step-host.txt")
        for k in e:
            if k in h:
                print(
                    f"  control step {k:17s} median {e[k]:9.1f} us emulated / {h[k]:7.1f} us native "
                    f"= {e[k] / h[k]:5.1f}x"
                )
    except (OSError, ZeroDivisionError) as err:
        print(f"  control step: n/a ({err})")
    try:
        re_, rh = run_timing(str(o / "run-emu.txt")), run_timing(str(o / "run-host.txt"))
        for k in ("lateness_p50", "lateness_p99", "lateness_max", "compute_p50", "compute_p99"):
            ratio = f"{re_[k] / rh[k]:7.1f}x" if rh[k] > 0 else "n/a (native 0.000 ms)"
            print(f"  run --sim {k:13s} {re_[k]:8.3f} ms emulated / {rh[k]:7.3f} ms native = {ratio}")
    except (OSError, SystemExit) as err:
        print(f"  run --sim: n/a ({err})")
    try:
        _, e = _variant(str(o / "work/compare-emu/results.json"))
        _, h = _variant(str(o / "compare-host/results.json"))
        se, sh = e["speed_x"]["mean"], h["speed_x"]["mean"]
        print(
            f"  lockstep second (compare, LSMC, numba): {1 / se:.3f} s emulated / {1 / sh:.3f} s native "
            f"= {sh / se:.1f}x"
        )
    except (OSError, KeyError, StopIteration) as err:
        print(f"  lockstep: n/a ({err})")
    return 0


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--compare":
        return check_compare(argv[1], argv[2])
    if argv and argv[0] == "--ratios":
        return ratios(argv[1])
    if len(argv) not in (3, 4):
        print(__doc__, file=sys.stderr)
        return 2
    return check_run(*argv[:3], argv[3] if len(argv) == 4 else None)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
