"""Docstrings of the pure core (in the spirit of python-control's ``tests/test_docstrings.py``).

The rule, checked for every public function and method of ``companion.model``,
``companion.control`` and ``companion.trajectory``:

- *public*: a module-level function or class whose name does not start with ``_``
  and that is defined in that module (not re-exported), and every method defined
  in such a class's body whose name does not start with ``_``; properties and
  dunder methods (the dataclass ``__init__`` included: a class documents its
  fields) are not checked;
- it has a docstring (``inspect.getdoc``: a method that overrides a documented
  base-class method may inherit its docstring);
- if its signature has parameters other than ``self``/``cls``, the docstring has a
  numpy-style ``Parameters`` section (the header, then a line of dashes) with one
  entry per parameter (``name : type`` at the section's indent; ``*args`` and
  ``**kwargs`` may be written with or without their stars), and no entry for a
  parameter the signature does not have;
- every *numeric* parameter, that is, one whose annotation or documented type
  names ``float``, ``int``, ``ndarray``, ``NDArray``, ``FloatArray``, ``ArrayLike``
  or ``array_like``, states a unit or a shape in its entry (type line or
  description): a unit is a bracketed token without commas after a blank or ``(``,
  e.g. ``[m]``, ``[rad/s]``, ``[m/s^2]``, ``[s]``, with ``[-]`` for a dimensionless
  number or a count; a shape is ``shape (...)``, e.g. ``shape (7,)`` (whose
  description then gives the units of the components). ``bool`` and non-numeric
  parameters (records such as ``ModelParams``, strings, callables) need no unit.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from collections.abc import Callable, Iterator

import pytest

PACKAGES = ("companion.model", "companion.control", "companion.trajectory")

_NUMERIC = re.compile(r"\b(float|int|ndarray|NDArray|FloatArray|ArrayLike|array_like)\b")
_UNIT = re.compile(r"(?:^|[\s(])\[[^\],\[]{1,24}\]")
_SHAPE = re.compile(r"\bshape \(")
_HEADER = re.compile(r"^(\s*)([A-Za-z][A-Za-z ]*)\n\1-{3,}\s*$", re.MULTILINE)


def parameters_section(doc: str) -> dict[str, str]:
    """Entries of the numpy-style ``Parameters`` section of ``doc``.

    Parameters
    ----------
    doc : str
        A cleaned docstring (``inspect.getdoc``).

    Returns
    -------
    dict
        ``{name: entry text}`` (type line and description), names without stars;
        empty if there is no such section.
    """
    headers = list(_HEADER.finditer(doc))
    for k, h in enumerate(headers):
        if h.group(2).strip() != "Parameters":
            continue
        end = headers[k + 1].start() if k + 1 < len(headers) else len(doc)
        body = doc[h.end() : end].split("\n")
        indent = len(h.group(1))
        entries: dict[str, str] = {}
        current: list[str] = []  # "x, y : float" documents both
        for line in body:
            stripped = line.strip()
            if not stripped:
                continue
            if len(line) - len(line.lstrip()) == indent:
                current = [n.strip().lstrip("*") for n in stripped.partition(":")[0].split(",")]
                for n in current:
                    entries[n] = stripped
            else:
                for n in current:
                    entries[n] += "\n" + stripped
        return entries
    return {}


def docstring_problems(func: Callable[..., object], doc: str | None) -> list[str]:
    """What ``func``'s docstring ``doc`` lacks under the module docstring's rule.

    Parameters
    ----------
    func : callable
        The function or method (its signature is read).
    doc : str or None
        Its docstring as ``inspect.getdoc`` returns it.

    Returns
    -------
    list of str
        One message per problem; empty if the docstring follows the rule.
    """
    if not doc:
        return ["no docstring"]
    sig = inspect.signature(func)
    params = {n: p for n, p in sig.parameters.items() if n not in ("self", "cls")}
    if not params:
        return []
    entries = parameters_section(doc)
    if not entries:
        return ["no Parameters section (parameters: " + ", ".join(params) + ")"]
    problems = [f"parameter {n!r} not documented" for n in params if n not in entries]
    problems += [f"documented {n!r} is not a parameter" for n in entries if n not in params]
    for n, p in params.items():
        entry = entries.get(n)
        if entry is None:
            continue
        annotation = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", "")
        type_line = entry.split("\n", 1)[0].partition(":")[2]
        if "bool" in type_line and not _NUMERIC.search(type_line):
            continue
        if not (_NUMERIC.search(str(annotation)) or _NUMERIC.search(type_line)):
            continue
        if not (_UNIT.search(entry) or _SHAPE.search(entry)):
            problems.append(f"parameter {n!r}: no unit ([m], [rad/s], [-], ...) or shape (shape (7,)) in {entry!r}")
    return problems


def public_callables() -> Iterator[tuple[str, Callable[..., object]]]:
    """Every public function and method of the pure core, with its qualified name.

    Returns
    -------
    iterator of (str, callable)
        ``("package.module.qualname", object)``.
    """
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        for info in pkgutil.iter_modules(pkg.__path__, pkg_name + "."):
            module = importlib.import_module(info.name)
            for name, obj in vars(module).items():
                if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                    continue
                if inspect.isfunction(obj):
                    yield f"{module.__name__}.{name}", obj
                elif inspect.isclass(obj):
                    for mname, member in vars(obj).items():
                        if mname.startswith("_"):
                            continue
                        if isinstance(member, (staticmethod, classmethod)):
                            member = member.__func__
                        if inspect.isfunction(member):
                            yield f"{module.__name__}.{name}.{mname}", getattr(obj, mname)


PUBLIC = sorted(public_callables(), key=lambda item: item[0])


def test_the_core_has_public_callables_to_check():
    names = [n for n, _ in PUBLIC]
    assert len(names) > 50
    assert "companion.model.kinematics.forward_kinematics" in names
    assert "companion.trajectory.lemniscate.Lemniscate.sample" in names


@pytest.mark.parametrize("name,func", PUBLIC, ids=[n for n, _ in PUBLIC])
def test_public_callable_documents_its_parameters_with_units(name, func):
    problems = docstring_problems(func, inspect.getdoc(func))
    assert not problems, f"{name}: " + "; ".join(problems)


# -- the checker itself: it must be able to fail -------------------------------------------


def _good(q, rate_hz: float, n: int, p, enabled: bool, *args, **options):
    """A well-documented function.

    Parameters
    ----------
    q : ndarray, shape (7,)
        Generalised coordinates, [m] and [rad].
    rate_hz : float
        Loop rate [Hz].
    n : int
        Number of samples [-].
    p : ModelParams
        Physical parameters.
    enabled : bool
        On or off.
    *args : float
        More rates [Hz].
    **options
        Passed on.

    Returns
    -------
    float
    """


def _undocumented_parameter(q, dt: float):
    """Forgets one.

    Parameters
    ----------
    q : ndarray, shape (7,)
    """


def _no_unit(q: float, xi):
    """A number and an array without a unit or shape.

    Parameters
    ----------
    q : float
        A coordinate, ``q[3]`` is the yaw.
    xi : ndarray
        Position ``[x, y, z]``.
    """


def _no_section(q: float):
    """Says what q is in prose only [m]."""


def _stale_entry(q: float):
    """Documents a parameter that is gone.

    Parameters
    ----------
    q : float
        [m].
    dt : float
        [s].
    """


def test_checker_accepts_a_docstring_that_follows_the_rule():
    assert docstring_problems(_good, inspect.getdoc(_good)) == []


@pytest.mark.parametrize(
    "func,expected",
    [
        (_undocumented_parameter, ["parameter 'dt' not documented"]),
        (_no_unit, ["parameter 'q': no unit", "parameter 'xi': no unit"]),
        (_no_section, ["no Parameters section"]),
        (_stale_entry, ["documented 'dt' is not a parameter"]),
    ],
)
def test_checker_rejects_a_docstring_that_breaks_the_rule(func, expected):
    problems = docstring_problems(func, inspect.getdoc(func))
    assert len(problems) == len(expected), problems
    for got, want in zip(problems, expected, strict=True):
        assert got.startswith(want), problems


def test_checker_rejects_a_missing_docstring():
    def bare(x: float) -> float:
        return x

    assert docstring_problems(bare, inspect.getdoc(bare)) == ["no docstring"]
