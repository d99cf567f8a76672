"""Disk full during a SITL flight (issue 12, item 7): `companion run --sim` with its log folder on a
tmpfs of a few MB, which another writer fills while the vehicle tracks. The flight must go on and
complete; an event and the status line say within a second that the log cannot be written; the
status socket says so too; at shutdown one line says what the file holds and what was lost.

Needs ``mount -t tmpfs`` (CI runs as root); skipped with the reason where it is not permitted.
"""

from __future__ import annotations

import json
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from companion.config import example_path
from companion.record import read_log
from hil.sitl import dump_toml

ROOT = Path(__file__).resolve().parents[1]
TMPFS_MB = 8


@pytest.fixture
def tmpfs(tmp_path):
    mnt = tmp_path / "logs"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={TMPFS_MB}m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({(r.stderr or r.stdout).strip() or r.returncode}); needs root")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def config(tmp_path: Path, log_dir: Path) -> Path:
    data = tomllib.loads(example_path("sitl").read_text())
    # kinematic with zstd chunks: ~380 B a cycle (writer.BYTES_PER_CYCLE), so the free-space check passes in 8 MB
    data["log"].update(dir=str(log_dir), flush_interval_s=0.5, min_free_factor=1.0, margin_s=0.0, compression="zstd")
    data["control"]["compensator"] = "kinematic"
    data["trajectory"]["trajectory"]["duration"] = 20.0
    path = tmp_path / "sitl.toml"
    path.write_text(dump_toml(data))
    return path


def fill(folder: Path) -> float:
    """Write a ballast file into ``folder`` until the file system is full; the time it was."""
    with open(folder / "ballast", "wb", buffering=0) as f:
        block = b"\0" * 65536
        while True:
            try:
                f.write(block)
            except OSError as e:
                assert e.errno == 28, e
                break
        for size in (4096, 512, 1):  # down to the last byte
            try:
                while True:
                    f.write(block[:size])
            except OSError:
                pass
    return time.monotonic()


def snapshot(sock: Path) -> dict:
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(2.0)
        s.connect(str(sock))
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    return json.loads(data)


def test_disk_full_during_a_sitl_flight(tmp_path, tmpfs):
    cfg = config(tmp_path, tmpfs)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--sim"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[tuple[float, str]] = []
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)

    def read_until(pred, timeout: float) -> tuple[float, str] | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None:
            if sel.select(timeout=0.2):
                line = proc.stdout.readline()
                lines.append((time.monotonic(), line))
                if pred(line):
                    return lines[-1]
        return None

    try:
        assert read_until(lambda ln: "state -> tracking" in ln, 90), "never tracked:\n" + "".join(x for _, x in lines)
        time.sleep(1.0)
        full_at = fill(tmpfs)
        hit = read_until(lambda ln: "log write failed (ENOSPC)" in ln, 5.0)
        assert hit is not None, "no event:\n" + "".join(x for _, x in lines[-30:])
        seen_at = hit[0]
        status = read_until(lambda ln: "LOG FAILED (ENOSPC)" in ln, 3.0)
        snap = snapshot(tmp_path / "out" / "status.sock")
        done = read_until(lambda ln: "land (mission done): accepted" in ln, 90)
        landed = read_until(lambda ln: "-> landed" in ln or "state -> landed" in ln, 60)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = ("".join(x for _, x in lines) + out).replace("\n    ", " ")  # the console folds long lines
    # the event: within a second of the failed write (both on the run clock), and soon after the disk filled
    m = re.search(r"\[\s*([\d.]+)\] error -> \w+: log write failed \(ENOSPC\).*? at t = ([\d.]+) s", text)
    assert m, text[-3000:]
    t_event, t_failed = float(m[1]), float(m[2])
    print(
        f"\nevent {t_event - t_failed:.3f} s after the failed write (run clock); line read {seen_at - full_at:.3f} s "
        f"after the disk filled (flush every 0.5 s)"
    )
    assert 0 <= t_event - t_failed < 1.0
    assert seen_at - full_at < 0.5 + 1.0
    # the status line, at once, and the status socket
    assert status is not None and status[0] - seen_at < 1.0, text[-3000:]
    assert snap["log"]["failed"] and "ENOSPC" in snap["log"]["failed"]
    # the flight went on to its end
    assert done is not None and landed is not None, text[-3000:]
    assert "shutdown complete" in text or "shutdown (SIGTERM)" in text
    # and the process said what was lost (exit 1: the log failed)
    assert proc.returncode == 1, err
    report = [ln for ln in err.splitlines() if "flight log cannot write" in ln]
    assert len(report) == 1 and "ENOSPC" in report[0] and "cycles and" in report[0] and "lost after that" in report[0]
    assert "Traceback" not in err
    print(f"status line: {status[1].strip()}\nat shutdown: {report[0]}")
    # the file holds what was flushed before the disk filled, readable
    (log_file,) = [p for p in tmpfs.glob("*.mcap")]
    log = read_log(log_file)
    assert log.truncated and log.cycles and log.cycles[-1]["t"] <= t_failed
    assert "tracking" in {c["state"] for c in log.cycles}
