"""The import graph, built from the code's own imports (``ast``, every import statement, function-local included).

- no circle between files, nor between packages (``companion.model``, ``hil.plant``, ...; a top-level
  module such as ``companion.cli`` is a node of its own);
- the pure core (``companion.model``, ``companion.control``, ``companion.trajectory``) and everything it
  imports do no I/O: no asyncio, mavsdk, dynamixel_sdk, serial, mcap, sockets or subprocesses, no file
  access (``open``, ``Path.read_*`` / ``write_*``, ``tomllib.load``, ``np.load`` / ``np.save``, ...);
- nothing in ``companion`` imports ``hil`` except the command line (``companion.cli``), which hands
  ``sitl``, ``compare``, ``run --sim`` and ``replay --rerun`` to it;
- importing the Dynamixel link does not load the controllers.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "hil")
PURE_CORE = ("companion.model", "companion.control", "companion.trajectory")
ENTRY = "companion.cli"
IO_MODULES = {
    "asyncio",
    "mavsdk",
    "dynamixel_sdk",
    "serial",
    "mcap",
    "socket",
    "selectors",
    "subprocess",
    "pathlib",
    "shutil",
    "tempfile",
    "io",
    "sqlite3",
    "urllib",
    "http",
}
"""Top-level modules whose import means I/O (or, for pathlib / io / tempfile / shutil, file access)."""
FILE_METHODS = {"read_text", "read_bytes", "write_text", "write_bytes", "open", "tofile"}
"""Attribute calls that access files whatever they are called on (``Path.read_text``, ``io.open``, ...)."""
FILE_FUNCTIONS = {
    "tomllib": {"load"},
    "json": {"load", "dump"},
    "pickle": {"load", "dump"},
    "np": {"load", "save", "savez", "savez_compressed", "loadtxt", "savetxt", "genfromtxt", "fromfile"},
    "numpy": {"load", "save", "savez", "savez_compressed", "loadtxt", "savetxt", "genfromtxt", "fromfile"},
}
"""``module.function`` calls that read or write files."""


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def source_files(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the packages: dotted name -> file."""
    return {module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def imported_names(tree: ast.AST, module: str, is_package: bool, modules: set[str]) -> list[str]:
    """Every module name an import statement anywhere in ``tree`` imports, function-local ones included.

    ``import a.b`` names ``a.b``; ``from a.b import c`` names ``a.b.c`` when that is one of ``modules``
    (a submodule), else ``a.b`` (a name defined there). Relative imports are made absolute. Like the
    usual import-graph tools, the parent packages that Python runs on the way are not edges.
    """
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")
                anchor = anchor if is_package else anchor[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append(sub if sub in modules else base)
    return out


def resolve(name: str, modules: set[str]) -> str | None:
    """The module of ours that importing ``name`` runs last (longest known prefix), or None."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        candidate = ".".join(parts[:k])
        if candidate in modules:
            return candidate
    return None


def build_graph(root: Path = ROOT) -> tuple[dict[str, set[str]], dict[str, set[str]], dict[str, ast.AST]]:
    """(internal edges, external top-level modules, parsed trees) per module."""
    files = source_files(root)
    names = set(files)
    internal: dict[str, set[str]] = {m: set() for m in files}
    external: dict[str, set[str]] = {m: set() for m in files}
    trees = {}
    for m, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        trees[m] = tree
        for name in imported_names(tree, m, path.name == "__init__.py", names):
            target = resolve(name, names)
            if target is None:
                external[m].add(name.split(".")[0])
            elif target != m:
                internal[m].add(target)
    return internal, external, trees


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def package_of(module: str) -> str:
    """The node of ``module`` in the package graph.

    A module inside a subpackage belongs to it (``companion.replay.cli`` -> ``companion.replay``); a
    top-level module is its own node (``companion.cli``, ``hil.lockstep``). A ``__main__`` module is
    run, never imported, so it cannot close a circle: it is its own node too.
    """
    parts = module.split(".")
    if parts[-1] == "__main__":
        return module
    return ".".join(parts[:2])


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for m, targets in graph.items():
        src = package_of(m)
        out.setdefault(src, set())
        out[src] |= {package_of(t) for t in targets if package_of(t) != src}
    return out


def file_access(tree: ast.AST) -> list[tuple[int, str]]:
    """Calls in ``tree`` that open, read or write files: (line, what), in the order of the source."""
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f, at = node.func, (node.lineno, node.col_offset)
        if isinstance(f, ast.Name) and f.id == "open":
            found.append((at, "open("))
        elif isinstance(f, ast.Attribute):
            if f.attr in FILE_METHODS:
                found.append((at, f".{f.attr}("))
            elif isinstance(f.value, ast.Name) and f.attr in FILE_FUNCTIONS.get(f.value.id, ()):
                found.append((at, f"{f.value.id}.{f.attr}("))
    return [(line, what) for (line, _), what in sorted(found)]


def in_pure_core(module: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in PURE_CORE)


def closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


@pytest.fixture(scope="module")
def graph():
    return build_graph()


# ------------------------------------------------------------------ the checker itself


def test_the_checker_sees_function_local_imports_circles_and_file_access(tmp_path):
    files = {
        "companion/__init__.py": "",
        "companion/cli.py": "import hil.x\n",
        "companion/model/__init__.py": "from .a import f\n",
        "companion/model/a.py": "def f():\n    from companion.model.b import g\n    return g\n",
        "companion/model/b.py": (
            "import numpy as np\nfrom companion.model import a\n"
            "def g(p):\n    return p.read_text() + open(p).read() + str(np.load(p))\n"
        ),
        "companion/model/kin.py": "def k():\n    import companion.control.d\n",
        "companion/control/__init__.py": "",
        "companion/control/c.py": "import companion.model.kin\n",
        "companion/control/d.py": "",
        "hil/__init__.py": "",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    internal, external, trees = build_graph(tmp_path)
    assert internal["companion.model"] == {"companion.model.a"}  # relative
    assert internal["companion.model.a"] == {"companion.model.b"}  # function-local
    assert internal["companion.model.b"] == {"companion.model.a"}  # a submodule, not the package
    assert external["companion.model.b"] == {"numpy"}
    assert internal["companion.cli"] == {"hil"}  # hil.x is no module: the package's __init__ runs
    assert circles(internal) == [["companion.model.a", "companion.model.b"]]
    # control.c -> model.kin -> control.d: no circle of files, one of packages
    assert circles(package_graph(internal)) == [["companion.control", "companion.model"]]
    assert [w for _, w in file_access(trees["companion.model.b"])] == [".read_text(", "open(", "np.load("]


# ------------------------------------------------------------------ the rules


def test_no_circle_between_files(graph):
    internal, _, _ = graph
    assert circles(internal) == []


def test_no_circle_between_packages(graph):
    internal, _, _ = graph
    pg = package_graph(internal)
    assert "companion.replay" in pg and "hil.plant" in pg and "companion.cli" in pg
    assert circles(pg) == []


def test_the_pure_core_does_no_io(graph):
    internal, external, trees = graph
    core = [m for m in internal if in_pure_core(m)]
    assert {"companion.model.dynamics", "companion.control.lamda", "companion.trajectory.logged"} <= set(core)
    problems = []
    for m in core:
        for dep in sorted(closure(internal, m)):  # what importing m runs, all of it
            for bad in sorted(external[dep] & IO_MODULES):
                problems.append(f"{m}: {dep} imports {bad}")
            for line, what in file_access(trees[dep]):
                problems.append(f"{m}: {dep}:{line} calls {what}")
    assert problems == []


def test_only_the_command_line_imports_hil(graph):
    internal, _, _ = graph
    offenders = {
        m: sorted(t for t in targets if t.split(".")[0] == "hil")
        for m, targets in internal.items()
        if m.split(".")[0] == "companion" and m != ENTRY
    }
    assert {m: t for m, t in offenders.items() if t} == {}
    assert any(t.startswith("hil.") for t in internal[ENTRY])  # the command line does hand over to hil


def _loaded_by(module: str) -> list[str]:
    code = f"import json, sys\nimport {module}\nprint(json.dumps(sorted(sys.modules)))\n"
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_importing_the_pure_core_loads_no_io_module():
    # what the interpreter itself and numpy load (io, pathlib, ...) aside
    loaded = _loaded_by("companion.model, companion.control, companion.trajectory")
    heavy = ("asyncio", "mavsdk", "dynamixel_sdk", "serial", "mcap", "hil")
    assert [m for m in loaded if m.split(".")[0] in heavy] == []


def test_importing_the_dynamixel_link_does_not_load_the_controllers():
    loaded = _loaded_by("companion.links.arm_dynamixel")
    assert "companion.links.arm_dynamixel" in loaded
    assert [m for m in loaded if m == "companion.control" or m.startswith("companion.control.")] == []
