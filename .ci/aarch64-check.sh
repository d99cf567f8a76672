#!/usr/bin/env bash
# aarch64 check (issue 16): install and run the project in an arm64 Debian bookworm root under
# user-mode emulation on this x86_64 machine, and compare what it computes with the host.
#
#   bash .ci/aarch64-check.sh            the full check (make aarch64-check)
#   bash .ci/aarch64-check.sh --reduced  base install + `companion --help` + the test extra + numba compiling a kernel + the
#                                        pure-core tests with numba's kernels run as Python (CI)
#
# How the root's programs run: binfmt_misc is not mounted on this machine and the check does not
# register anything with the host's kernel; every arm64 program runs as
#   proot -q qemu-aarch64-static -r ROOT ...
# (proot follows every exec in the root through qemu, so pip's and venv's subprocesses and
# MAVSDK's work too), started through .ci/aarch64_no_faccessat2.py (see there: proot 5.1 does not
# translate faccessat2). The root: `mmdebstrap --variant=extract --architectures=arm64 bookworm`
# with Debian's python3.11, python3-venv, apt (libstdc++6, as on any board) and ca-certificates;
# built once and cached under $AARCH64_CACHE (default ~/.cache/aerial-companion/aarch64), keyed on
# suite, package list, mmdebstrap version and this recipe's version. The project goes in as a
# wheel built from the tree on the host (pip wheel --no-deps .): first with its base dependencies
# only (the airframe install) into /opt/venv, then the sim and test extras into the same venv.
# Each venv stage is cached too, keyed on the wheel's Requires-Dist and the pip index settings;
# the project itself is reinstalled from the fresh wheel on every run.
# pip inside the root uses the host's index settings (pip config list, PIP_* variables): the same
# index URLs, find-links, constraints and CA bundle, bind-mounted at the same paths.
#
# Checks that fail the run (exit 1): every install step; --help; `companion check` on the airframe
# example fails with exit 1 on the same items as on the host (no hardware here); the control step
# under emulation equals the host's to 1e-12 on the same inputs (.ci/aarch64_control_step.py);
# `companion run --sim` on the base install exits 0 with zero overruns, and the host's
# `companion replay --json` reads its log back with the cycle count the emulated run reported,
# the same timing maxima, and the same JSON as the emulated replay; `companion compare` exits 0
# and its results.json matches the host's run (reported; ISE to 1e-6 relative); the pure-core tests.
# Timings (emulated and native, same run) are printed at the end and written to $OUT/summary.txt.
set -euo pipefail

MODE=full
for arg in "$@"; do
    case "$arg" in
        --reduced) MODE=reduced ;;
        --full) MODE=full ;;
        -h | --help)
            sed -n '2,30p' "$0"
            exit 0
            ;;
        *)
            echo "aarch64-check: unknown argument $arg" >&2
            exit 2
            ;;
    esac
done

HERE="$(cd "$(dirname "$0")" && pwd)"
TREE="$(cd "$HERE/.." && pwd)"
CACHE="${AARCH64_CACHE:-${HOME:-/root}/.cache/aerial-companion/aarch64}"
OUT="${AARCH64_OUT:-$TREE/out/aarch64}"
HOST_PY="${HOST_PYTHON:-python3}"
SUITE=bookworm
RECIPE=3 # bump when the root's recipe below changes
# libgomp1: the pin wheel (test extra, pinocchio) links it without shipping it
PACKAGES="base-files,bash,coreutils,dash,libc-bin,apt,libstdc++6,ca-certificates,python3,python3.11,python3-venv,python3.11-venv,libgomp1"
SIM_RATE_HZ=10        # control rate of the emulated `companion run --sim` (the config's minimum)
SIM_TRACK_S=5         # seconds of the run after it reached tracking (or after ready, see below)
SIM_MAX_WAIT_S=900    # give up waiting for tracking after this long (a cold start compiles every kernel under qemu: 4-5 min at load ~4)
STEP_N=400            # control steps per compensator in the equality check
BENCH_STEPS=300       # steps per compensator timed by bench/bench_control_step.py
export DEBIAN_FRONTEND=noninteractive
export LC_ALL=C.UTF-8

T_START=$(date +%s%N)
secs() { awk -v a="$1" -v b="$(date +%s%N)" 'BEGIN { printf "%.1f", (b - a) / 1e9 }'; }
FAILED=()
declare -A TIMES

log() { printf '\n== aarch64-check [%6.1f s] %s\n' "$(secs "$T_START")" "$*"; }
fail() {
    echo "FAIL: $*"
    FAILED+=("$*")
}
# timed NAME CMD...: run CMD, record its wall time under NAME, return its exit code
timed() {
    local name=$1
    shift
    local t0 rc=0
    t0=$(date +%s%N)
    "$@" || rc=$?
    TIMES[$name]=$(secs "$t0")
    printf '   (%s: %.1f s, exit %d)\n' "$name" "${TIMES[$name]}" "$rc"
    return $rc
}

# --------------------------------------------------------------------------- host tools
log "host tools: mmdebstrap, qemu-user-static, proot, python3-seccomp (Debian packages)"
need=()
command -v mmdebstrap >/dev/null 2>&1 || need+=(mmdebstrap)
command -v qemu-aarch64-static >/dev/null 2>&1 || need+=(qemu-user-static)
command -v proot >/dev/null 2>&1 || need+=(proot)
/usr/bin/python3 -c 'import seccomp' >/dev/null 2>&1 || need+=(python3-seccomp)
if [ ${#need[@]} -gt 0 ]; then
    SUDO=""
    [ "$(id -u)" = 0 ] || SUDO=sudo
    echo "installing: ${need[*]}"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" </dev/null >/dev/null
fi
if [ -n "$(ls -A /proc/sys/fs/binfmt_misc 2>/dev/null)" ]; then
    echo "binfmt_misc is mounted here (not used: every arm64 program runs through proot -q qemu)"
else
    echo "binfmt_misc: not mounted (nothing registered); arm64 programs run through proot -q qemu-aarch64-static"
fi
qemu-aarch64-static --version | head -1
echo "proot $(proot --version 2>&1 | grep -m1 -oE '[0-9]+\.[0-9]+\.[0-9]+' || true)"
mmdebstrap --version

# --------------------------------------------------------------------------- the root
KEY=$(printf '%s\n' "$SUITE" arm64 "$PACKAGES" "$RECIPE" "$(mmdebstrap --version)" | sha256sum | cut -c1-16)
ROOT="$CACHE/root-$KEY"
mkdir -p "$CACHE" "$CACHE/pip" "$CACHE/venvs"
if [ -f "$ROOT/.complete" ]; then
    log "root: cached $ROOT"
    TIMES[root]=0
else
    log "root: building $ROOT (mmdebstrap --variant=extract --architectures=arm64 $SUITE)"
    for old in "$CACHE"/root-*; do [ -e "$old" ] && [ "$old" != "$ROOT" ] && rm -rf "$old"; done
    rm -rf "$ROOT" "$ROOT.tmp"
    timed root mmdebstrap --quiet --variant=extract --architectures=arm64 --include="$PACKAGES" \
        "$SUITE" "$ROOT.tmp" </dev/null
    # mount points for proot's binds; an empty pip.conf (written per run below)
    mkdir -p "$ROOT.tmp"/{proc,dev,sys,work,opt,root/.cache/pip,etc/xdg/pip}
    touch "$ROOT.tmp/etc/hosts" "$ROOT.tmp/etc/resolv.conf"
    touch "$ROOT.tmp/.complete"
    mv "$ROOT.tmp" "$ROOT"
    rm -rf "$CACHE"/venvs/* # venvs of an older root
fi
du -sh "$ROOT" | sed 's/^/root size: /'

# --------------------------------------------------------------------------- pip settings
# The host's pip settings, as pip itself reports them (files and PIP_* variables), become the
# root's /etc/pip.conf; every local path they name is bound into the root at the same path.
BINDS=(-b /proc -b /dev -b /sys -b /etc/resolv.conf -b /etc/hosts)
PIPCONF="$ROOT/etc/pip.conf"
{
    echo "# written by .ci/aarch64-check.sh from the host's \`pip config list\`"
    echo "[global]"
    "$HOST_PY" -m pip config list 2>/dev/null | sed -n "s/^[a-z:]*[a-z-]*\.\([a-z-]*\)='\(.*\)'$/\1 = \2/p" | sort -u
} >"$PIPCONF.new"
# an option set both in a file and in the environment: keep the one pip uses (the environment)
"$HOST_PY" - "$PIPCONF.new" "$PIPCONF" <<'EOF'
import sys
lines = open(sys.argv[1]).read().splitlines()
head, body = lines[:2], lines[2:]
seen = {}
for ln in body:
    k, _, v = ln.partition(" = ")
    seen[k] = v  # sorted: ':env:' entries sort before 'global.'; the env wins below
import os
for k in list(seen):
    env = os.environ.get("PIP_" + k.upper().replace("-", "_"))
    if env is not None:
        seen[k] = env
open(sys.argv[2], "w").write("\n".join(head + [f"{k} = {v}" for k, v in seen.items()]) + "\n")
EOF
rm -f "$PIPCONF.new"
sed 's/^/  pip.conf: /' "$PIPCONF"
for p in $(sed -n 's/^[a-z-]* = //p' "$PIPCONF" | tr ' ' '\n' | sed -n 's|^file://||p; /^\//p'); do
    case "$p" in */simple | */simple/) p=$(dirname "$p") ;; esac # an index's files live beside simple/
    if [ -e "$p" ]; then
        if [ -d "$p" ]; then mkdir -p "$ROOT$p"; else mkdir -p "$(dirname "$ROOT$p")" && touch "$ROOT$p"; fi
        BINDS+=(-b "$p")
    fi
done

# --------------------------------------------------------------------------- helpers
rm -rf "$OUT"
mkdir -p "$OUT"
WORK="$OUT/work" # bound to /work in the root
mkdir -p "$WORK"
BINDS+=(-b "$WORK:/work" -b "$CACHE/pip:/root/.cache/pip")
# emu CMD...: run CMD in the root (cwd /work), clean environment plus the host's PIP_* settings
emu() {
    local envs=(PATH=/opt/venv/bin:/usr/local/bin:/usr/bin:/bin HOME=/root LC_ALL=C.UTF-8 PYTHONUNBUFFERED=1
        PYTHONDONTWRITEBYTECODE=)
    local v
    for v in $(compgen -e | grep '^PIP_' || true); do envs+=("$v=${!v}"); done
    env -i "${envs[@]}" /usr/bin/python3 "$HERE/aarch64_no_faccessat2.py" \
        proot -q qemu-aarch64-static -r "$ROOT" -w /work "${BINDS[@]}" "$@"
}
EPY=/opt/venv/bin/python

log "emulated interpreter"
emu /usr/bin/python3.11 -c 'import platform, sys; print(platform.machine(), platform.libc_ver(), sys.version)'

# --------------------------------------------------------------------------- the wheel (host)
log "wheel: pip wheel --no-deps . (a copy of the tree, so the tree gets no build/ or egg-info)"
SRC="$OUT/src"
mkdir -p "$SRC"
tar -C "$TREE" --exclude=./.git --exclude=./.venv --exclude=./out --exclude=./build --exclude='*.egg-info' \
    --exclude=__pycache__ -cf - . | tar -C "$SRC" -xf -
timed wheel "$HOST_PY" -m pip wheel --quiet --no-deps -w "$WORK/wheels" "$SRC"
WHEEL_FILE=$(ls "$WORK"/wheels/*.whl)
WHEEL=/work/wheels/$(basename "$WHEEL_FILE")
echo "wheel: $(basename "$WHEEL_FILE")"
REQS=$("$HOST_PY" -c 'import sys, zipfile; z = zipfile.ZipFile(sys.argv[1]); m = [n for n in z.namelist() if n.endswith(".dist-info/METADATA")][0]; print(z.read(m).decode())' "$WHEEL_FILE" | grep -E '^(Requires-Dist|Requires-Python):' || true)
echo "$REQS" | sed 's/^/  /'
VKEY=$(printf '%s\n' "$KEY" "$REQS" "$(cat "$PIPCONF")" | sha256sum | cut -c1-16)

# venv_stage NAME PIP-ARGS...: restore /opt/venv from the cache, or build it and cache it
venv_stage() {
    local name=$1
    shift
    local snap="$CACHE/venvs/$name-$VKEY"
    rm -rf "$ROOT/opt/venv"
    if [ -d "$snap" ]; then
        echo "venv ($name): cached $snap"
        cp -a "$snap" "$ROOT/opt/venv"
        timed "install-$name" emu $EPY -m pip install --quiet --no-deps --force-reinstall "$WHEEL" || return 1
    else
        if [ "$name" = base ]; then
            timed "venv" emu /usr/bin/python3.11 -m venv /opt/venv || return 1
        else
            cp -a "$CACHE/venvs/base-$VKEY" "$ROOT/opt/venv"
        fi
        # the extras without byte-compiling (pin alone brings thousands of files; Python compiles what
        # it imports): the base install is byte-compiled as on a board
        local compile=()
        [ "$name" = base ] || compile=(--no-compile)
        timed "install-$name" emu $EPY -m pip install --progress-bar off "${compile[@]}" "$@" || return 1
        rm -rf "$snap.tmp" && cp -a "$ROOT/opt/venv" "$snap.tmp" && mv "$snap.tmp" "$snap"
    fi
    emu $EPY -m pip check
}

# host venvs (native, same wheel) for the figures the emulated run is compared with
host_venv() {
    local name=$1
    shift
    local dir="$CACHE/host-$name-$VKEY"
    if [ ! -f "$dir/.complete" ]; then
        rm -rf "$CACHE"/host-"$name"-*
        "$HOST_PY" -m venv "$dir" >/dev/null
        "$dir/bin/python" -m pip install --quiet "$@" >/dev/null
        touch "$dir/.complete"
    fi
    "$dir/bin/python" -m pip install --quiet --no-deps --force-reinstall "$@" >/dev/null
    echo "$dir/bin/python"
}

# =========================================================================== base install
log "base install (the airframe install): python3.11 -m venv /opt/venv; pip install $(basename "$WHEEL")"
venv_stage base "$WHEEL" || {
    fail "base install"
    exit 1
}
emu $EPY -m pip list --format=freeze | sed 's/^/  /'
# numba (the compiled control step) and pymavlink (MAVLink signing) are base dependencies: their aarch64 wheels
emu $EPY -c 'import numba, pymavlink' || fail "base install lacks numba or pymavlink (base dependencies)"

log "companion --help (emulated)"
timed help emu $EPY /opt/venv/bin/companion --help >"$OUT/help.txt" || fail "companion --help"
head -3 "$OUT/help.txt"
emu $EPY /opt/venv/bin/companion --version || fail "companion --version"

TESTS="tests/test_kinematics.py tests/test_dynamics.py tests/test_control.py tests/test_lamda.py tests/test_trajectory.py"
pure_core_tests() {
    log "pure-core tests under emulation (companion/model, control, trajectory): $TESTS"
    # tests/ and docs/ (test_dynamics runs the example of docs/model.md)
    rm -rf "$WORK/tests" "$WORK/docs" && cp -r "$TREE/tests" "$WORK/tests" && cp -r "$TREE/docs" "$WORK/docs"
    # run from /work with the installed package: the tree is not on sys.path in the root
    # PURE_ENV (e.g. NUMBA_DISABLE_JIT=1) is set inside the root, where env -i would drop it
    # shellcheck disable=SC2086
    timed tests emu /usr/bin/env ${PURE_ENV:-} $EPY -m pytest -q -p no:cacheprovider "$@" $TESTS >"$OUT/tests.txt" 2>&1 ||
        fail "pure-core tests under emulation"
    tail -8 "$OUT/tests.txt"
}

if [ "$MODE" = reduced ]; then
    log "test extra (emulated): pip install '$(basename "$WHEEL")[test]' (pytest, pin)"
    venv_stage test "$WHEEL[test]" || fail "test extra install"
    # numba works on the airframe's platform: it compiles and runs a kernel under emulation (seconds)
    log "numba compiles a kernel (emulated)"
    timed numba emu $EPY -c 'import platform, numba, numpy as np
f = numba.njit(cache=False)(lambda x: (x * x).sum())
assert f(np.arange(4.0)) == 14.0
print("numba", numba.__version__, "compiled and ran a kernel on", platform.machine())' || fail "numba on aarch64"
    # The pure-core tests' numerics on aarch64, with numba's kernels run as Python (NUMBA_DISABLE_JIT=1):
    # compiling them all under qemu took 23 of this check's 25 min (2026-12-17: 1398 s, natively 110 s
    # with numba and 28 s without). Without the three closed-loop tests of test_control.py (one 45 s
    # simulation per compensator in numpy). The full check (make aarch64-check) runs them all compiled
    # and holds the compiled control step to the host's at 1e-12.
    PURE_ENV="NUMBA_DISABLE_JIT=1" pure_core_tests -k "not closed_loop"
else
    HPY=$(host_venv base "$WHEEL_FILE")
    echo "host base venv: $HPY ($("$HPY" -c 'import platform; print(platform.machine())'))"

    # ----------------------------------------------------------------------- companion check
    log "companion check --config airframe.toml (no hardware: expected to fail, exit 1, on the host's items)"
    # the airframe example with its log directory in the work folder (the preflight creates it: on the
    # host it would otherwise create /var/log/aerial-companion)
    mkdir -p "$WORK/check-logs"
    "$HOST_PY" "$HERE/aarch64_derive_config.py" "$SRC/companion/configs/airframe.toml" "$WORK/airframe.toml" \
        "log.dir=\"/work/check-logs\""
    "$HOST_PY" "$HERE/aarch64_derive_config.py" "$SRC/companion/configs/airframe.toml" "$OUT/airframe-host.toml" \
        "log.dir=\"$WORK/check-logs\""
    rc=0
    timed check emu $EPY /opt/venv/bin/companion check --config /work/airframe.toml --timeout 5 \
        >"$OUT/check-emu.txt" 2>&1 || rc=$?
    grep -E '^(PASS|FAIL|WARN|SKIP|preflight)' "$OUT/check-emu.txt" || true
    hrc=0
    (cd "$OUT" && "$HPY" -m companion check --config "$OUT/airframe-host.toml" --timeout 5 >"$OUT/check-host.txt" 2>&1) ||
        hrc=$?
    # status and item name (the details name paths, free space and the time)
    items() { grep -E '^(PASS|FAIL|WARN|SKIP)' "$1" | awk -F '  +' '{print $1 ": " $2}'; }
    if [ "$rc" != 1 ] || [ "$hrc" != 1 ]; then
        fail "companion check: exit $rc emulated, $hrc on the host (1 expected without hardware)"
    elif ! diff <(items "$OUT/check-emu.txt") <(items "$OUT/check-host.txt"); then
        fail "companion check: emulated and host items differ"
    elif ! items "$OUT/check-emu.txt" | grep -q '^FAIL: arm port$'; then
        fail "companion check: the missing arm port was not reported"
    else
        echo "companion check: exit 1 emulated and on the host, the same $(items "$OUT/check-emu.txt" | wc -l) items:" \
            "$(items "$OUT/check-emu.txt" | grep '^FAIL' | paste -sd, -)"
    fi

    # ----------------------------------------------------------------------- control step equality
    log "control step: the same $STEP_N inputs through every compensator, emulated vs host, to 1e-12"
    cp "$HERE/aarch64_control_step.py" "$WORK/"
    "$HPY" "$HERE/aarch64_control_step.py" inputs "$WORK/step-inputs.npz" --n "$STEP_N"
    timed step-emu emu $EPY /work/aarch64_control_step.py run /work/step-inputs.npz /work/step-emu.npz ||
        fail "control step under emulation"
    "$HPY" "$HERE/aarch64_control_step.py" run "$WORK/step-inputs.npz" "$WORK/step-host.npz"
    "$HPY" "$HERE/aarch64_control_step.py" compare "$WORK/step-emu.npz" "$WORK/step-host.npz" --tol 1e-12 |
        tee "$OUT/step-compare.txt" | tail -6 || true
    grep -q -- '-> OK$' "$OUT/step-compare.txt" || fail "control step: emulated != host to 1e-12"

    # ----------------------------------------------------------------------- companion run --sim
    # The shipped SITL example at $SIM_RATE_HZ Hz. Under emulation the world's plant (the model plant,
    # numba-compiled since numba became a base dependency) runs well below real time, so its
    # telemetry is older than the airframe's 0.2 s limit: the derived config allows 2 s (and a 5 s
    # link-lost), and the plant thread holding the GIL for tens of ms delays cycles past the 50 ms
    # stall limit on a loaded machine: 0.5 s here. The config's rules between keys follow: the servos'
    # bus watchdog (2 s) outlasts the stall limit and the servo-read failsafe (15 cycles at 10 Hz), and
    # 2 s of telemetry age is at most 20 telemetry periods at 10 Hz (the simulated links stream at 50 Hz
    # whatever is asked, so the run is the same). What this run is about: the base
    # install runs the loop, with no overrun, and logs it (overruns measured on a loaded machine:
    # docs/airframe.md).
    sim_cfg() { # sim_cfg OUT LOGDIR
        "$HOST_PY" "$HERE/aarch64_derive_config.py" "$SRC/companion/configs/sitl.toml" "$1" \
            "control.rate_hz=$SIM_RATE_HZ" "log.dir=\"$2\"" "timeouts.telemetry_max_age_s=2.0" \
            "timeouts.link_lost_s=5.0" "timeouts.loop_stall_s=0.5" "trajectory.trajectory.duration=20.0" \
            "arm.bus_watchdog_ms=2000" "flight_controller.telemetry_rate_hz=10"
    }
    # leaves PID: the processes below PID (PID itself if it has none) that have no children: the
    # companion itself, whether it runs natively or as qemu under proot (whose guest exits on SIGTERM)
    leaves() {
        local kids k
        kids=$(ps -o pid= --ppid "$1" 2>/dev/null || true)
        if [ -z "$kids" ]; then
            echo "$1"
        else
            for k in $kids; do leaves "$k"; done
        fi
    }
    # sim_run LABEL CMD...: start `companion run --sim`, let it reach tracking (or give up waiting after
    # SIM_MAX_WAIT_S and run on in the state it is in), SIM_TRACK_S more seconds, SIGTERM, wait
    sim_run() {
        local label=$1
        shift
        local outf="$OUT/run-$label.txt" t0 reached=none
        t0=$(date +%s)
        "$@" >"$outf" 2>&1 &
        local pid=$!
        while kill -0 $pid 2>/dev/null; do
            if grep -q 'state -> tracking' "$outf"; then reached=tracking && break; fi
            if [ $(($(date +%s) - t0)) -ge $SIM_MAX_WAIT_S ]; then
                grep -q 'state -> ready' "$outf" && reached=ready
                break
            fi
            sleep 1
        done
        sleep "$SIM_TRACK_S"
        TIMES[run-$label-start]=$(($(date +%s) - t0))
        local p
        for p in $(leaves $pid); do kill -TERM "$p" 2>/dev/null || true; done
        local rc=0
        wait $pid || rc=$?
        echo "run ($label): reached $reached after $((${TIMES[run-$label-start]} - SIM_TRACK_S)) s, SIGTERM ${SIM_TRACK_S} s later, exit $rc"
        tail -1 "$outf"
        [ "$reached" != none ] || return 1
        return $rc
    }
    log "companion run --sim on the base install, emulated, ${SIM_RATE_HZ} Hz (derived config), then SIGTERM"
    mkdir -p "$WORK/logs-emu" "$OUT/logs-host"
    sim_cfg "$WORK/sim-emu.toml" /work/logs-emu
    sim_cfg "$OUT/sim-host.toml" "$OUT/logs-host"
    sim_run emu emu $EPY /opt/venv/bin/companion run --sim --config /work/sim-emu.toml || fail "companion run --sim (emulated) exit code"
    log "companion run --sim on the base install, host, same config"
    (cd "$OUT" && sim_run host "$HPY" -m companion run --sim --config "$OUT/sim-host.toml") || fail "companion run --sim (host) exit code"
    EMU_LOG=$(ls "$WORK"/logs-emu/*.mcap 2>/dev/null | head -1 || true)
    if [ -z "$EMU_LOG" ]; then
        fail "companion run --sim (emulated) wrote no log"
    else
        log "companion replay: the emulated run's log read on the host and in the root"
        emu $EPY /opt/venv/bin/companion replay --json "/work/logs-emu/$(basename "$EMU_LOG")" >"$OUT/replay-emu.json" ||
            fail "companion replay (emulated)"
        "$HPY" -m companion replay --json "$EMU_LOG" >"$OUT/replay-host.json" || fail "companion replay (host)"
        "$HPY" -m companion replay "$EMU_LOG" | sed 's/^/  /'
        "$HOST_PY" "$HERE/aarch64_compare_run.py" "$OUT/run-emu.txt" "$OUT/replay-host.json" "$OUT/replay-emu.json" \
            "$OUT/run-host.txt" | tee "$OUT/run-compare.txt" || fail "companion run --sim: overruns or the log read back on the host (run-compare.txt)"
    fi

    # ======================================================================= sim extra
    log "sim and test extras (emulated): pip install '$(basename "$WHEEL")[sim,test]'"
    venv_stage sim "$WHEEL[sim,test]" || {
        fail "sim+test install"
        exit 1
    }
    HSPY=$(host_venv sim "$WHEEL_FILE[sim]")

    log "companion compare --duration 20 --controllers lsmc (lockstep), emulated and host"
    timed compare-emu emu $EPY /opt/venv/bin/companion compare --duration 20 --controllers lsmc --out /work/compare-emu \
        >"$OUT/compare-emu.txt" 2>&1 || fail "companion compare (emulated)"
    grep -A3 '^controller' "$OUT/compare-emu.txt" || tail -5 "$OUT/compare-emu.txt"
    timed compare-host "$HSPY" -m companion compare --duration 20 --controllers lsmc --out "$OUT/compare-host" \
        >"$OUT/compare-host.txt" 2>&1 || fail "companion compare (host)"
    "$HOST_PY" "$HERE/aarch64_compare_run.py" --compare "$WORK/compare-emu/results.json" "$OUT/compare-host/results.json" |
        tee "$OUT/compare-compare.txt" || fail "companion compare: emulated results differ from the host's"

    # the three closed-loop tests of test_control.py (one 45 s numpy simulation per compensator, ~100 s
    # natively) would take tens of minutes emulated; companion compare above flies the same closed loop
    # (LSMC, 2000 cycles) under emulation and is compared with the host. AARCH64_ALL_TESTS=1 runs them.
    if [ "${AARCH64_ALL_TESTS:-0}" = 1 ]; then pure_core_tests; else pure_core_tests -k "not closed_loop"; fi

    log "bench/bench_control_step.py --steps $BENCH_STEPS, emulated and host (sim venvs)"
    mkdir -p "$WORK/bench" && cp "$TREE"/bench/bench_control_step.py "$WORK/bench/"
    emu $EPY /work/bench/bench_control_step.py --steps "$BENCH_STEPS" >"$OUT/bench-step-emu.txt" 2>&1 ||
        fail "bench_control_step (emulated)"
    "$HSPY" "$TREE/bench/bench_control_step.py" --steps "$BENCH_STEPS" >"$OUT/bench-step-host.txt" 2>&1 ||
        fail "bench_control_step (host)"
fi

# --------------------------------------------------------------------------- summary
T_TOTAL=$(secs "$T_START")
{
    echo "aarch64 check ($MODE), $(date -u +%FT%TZ), host $(uname -m) $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg)"
    printf 'wall time: %.0f s total; ' "$T_TOTAL"
    for k in root wheel venv install-base install-test install-sim help check step-emu tests compare-emu compare-host; do
        [ -n "${TIMES[$k]:-}" ] && printf '%s %.0f s; ' "$k" "${TIMES[$k]}"
    done
    echo
    if [ "$MODE" = full ]; then
        "$HOST_PY" "$HERE/aarch64_compare_run.py" --ratios "$OUT"
    fi
    echo "emulated figures are qemu-user on this x86_64 machine, not a board's"
    if [ ${#FAILED[@]} -eq 0 ]; then
        echo "aarch64 check: all checks passed"
    else
        echo "aarch64 check: ${#FAILED[@]} FAILED:"
        printf '  - %s\n' "${FAILED[@]}"
    fi
} | tee "$OUT/summary.txt"
[ ${#FAILED[@]} -eq 0 ]
