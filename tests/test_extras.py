"""The ``sim`` extra (matplotlib): a command that needs it says so first, in one line.

numba is a base dependency (the airframe's compiled control step), but everything still runs
without it: the plant and the controller as plain Python / numpy.

Each case runs ``companion.cli.main`` in a fresh interpreter where the extra's
modules are made unimportable (``sys.modules[name] = None``: ``import name``
raises ImportError and ``importlib.util.find_spec`` finds nothing), as on a
base install, and reports the exit code, what the command printed and which
modules it loaded.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import SIM_EXTRA

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
import contextlib, io, json, sys
for name in {block!r}:
    sys.modules[name] = None
from companion.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main({argv!r})
loaded = sorted(k for k, v in sys.modules.items() if v is not None)
print(json.dumps({{"code": code, "stdout": out.getvalue(), "modules": loaded}}))
"""


def probe(argv: list[str], block: tuple[str, ...], cwd: Path) -> tuple[dict, str]:
    p = subprocess.run(
        [sys.executable, "-c", _PROBE.format(block=block, argv=argv)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.stdout, p.stderr[-2000:]
    return json.loads(p.stdout.splitlines()[-1]), p.stderr


def _loaded(modules: list[str], package: str) -> list[str]:
    return [m for m in modules if m == package or m.startswith(package + ".")]


@pytest.mark.parametrize(
    "argv, block, line",
    [
        (["compare", "--duration", "1", "--out", "OUT"], ("matplotlib",), "compare needs the sim extra (matplotlib"),
        (["compare", "--report", "OUT/r.md", "--out", "OUT"], ("matplotlib",), "compare needs the sim extra"),
        (["sitl", "--timeout", "5"], ("pymavlink",), "sitl needs the sim extra (pymavlink"),
        (["replay", "OUT/no.mcap", "--plots", "OUT"], ("matplotlib",), "replay --plots needs the sim extra"),
        (["replay", "OUT/no.mcap", "--html", "OUT/r.html"], ("matplotlib",), "replay --html needs the sim extra"),
    ],
)
def test_a_command_missing_the_extra_says_so_in_one_line_and_does_nothing(tmp_path, argv, block, line):
    out = tmp_path / "out"
    argv = [a.replace("OUT", str(out)) for a in argv]
    res, err = probe(argv, block, tmp_path)
    assert res["code"] == 2
    assert err.count("\n") == 1 and err.startswith(f"companion {line}") and err.endswith(f": {SIM_EXTRA}\n"), err
    assert res["stdout"] == ""
    # nothing ran: no simulator, no log read, no output folder
    assert _loaded(res["modules"], "hil") == []
    assert _loaded(res["modules"], "companion.replay.loader") == []
    assert not out.exists()


def test_compare_without_figures_needs_no_matplotlib(tmp_path):
    argv = ["compare", "--controllers", "kinematic", "--duration", "0.5", "--no-plots", "--no-logs"]
    res, err = probe([*argv, "--out", str(tmp_path / "out")], ("matplotlib",), tmp_path)
    assert res["code"] == 0, err[-2000:]
    assert (tmp_path / "out" / "results.json").exists()
    assert _loaded(res["modules"], "matplotlib") == []


def test_the_simulated_links_of_run_sim_need_no_extra(tmp_path):
    # `companion run --sim` on a base install: the in-process world (hil.links) and the onboard
    # process load neither pymavlink nor matplotlib, and without numba the plant runs as plain Python
    code = (
        "import sys, json\n"
        "for name in ('pymavlink', 'matplotlib', 'numba'):\n"
        "    sys.modules[name] = None\n"
        "import hil.links, companion.runtime.app, hil.jit\n"
        "loaded = sorted(k for k, v in sys.modules.items() if v is not None)\n"
        "print(json.dumps({'numba': hil.jit.HAVE_NUMBA, 'modules': loaded}))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout)
    assert res["numba"] is False
    for extra in ("pymavlink", "matplotlib", "numba"):
        assert _loaded(res["modules"], extra) == [], extra


def test_the_base_install_declares_none_of_the_sim_extra_and_numba_itself():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = {d.split(">")[0].split("=")[0].split("<")[0].strip().lower() for d in project["dependencies"]}
    sim = {d.split(">")[0].split("=")[0].split("<")[0].strip().lower() for d in project["optional-dependencies"]["sim"]}
    assert "matplotlib" in sim
    assert "pymavlink" in base  # MAVLink signing on the airframe (companion/links/signing.py)
    assert base.isdisjoint(sim)
    # the compiled control step runs on the airframe: numba (and its llvmlite) are base dependencies
    assert {"numba", "llvmlite"} <= base
