"""Config sections as dataclasses: one source of truth per key, and the one reader of a TOML table.

A section is a frozen dataclass whose fields are the keys of its TOML table. Each field carries its
default (the dataclass default), its bounds and its documentation in the field's metadata, written
with ``setting``::

    @section
    @dataclass(frozen=True)
    class LimitsConfig:
        vertical_mps: float = setting(1.0, gt=0, le=10, unit="m/s", doc="|u_n|.")

``read_section(cls, table)`` reads any such dataclass from its table: unknown keys are refused, the
kind of value comes from the field's annotation (``float``: a number, integers accepted, booleans
never; ``int``; ``bool``; ``str``, or one of ``choices``; ``tuple[float, ...]``: a list of that many
numbers, the bounds apply to each), and a key left out takes the dataclass default. A field whose
value needs more than that (a URL, distinct servo IDs, a default that depends on another key) is
read by the section's own function, passed in ``custom``; rules that tie two keys together are
small functions of the section's module, run after ``read_section``.

A problem is raised as ``Invalid(key_path, problem)``; ``companion.config`` adds the file name.

Standard library only: the links' config records (``companion.links.config``) import this module
without loading the controller.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")


class Invalid(Exception):
    """One problem of a config file: the dotted key path and what is wrong and what is allowed.

    Attributes
    ----------
    key : str
        Dotted key path, e.g. ``"arm.ids"``, ``"control.gains.k_d[2]"``.
    problem : str
        e.g. ``"must be between 10 and 500, got 1000"``.
    """

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(key, problem)
        self.key, self.problem = key, problem


@dataclass(frozen=True)
class Setting:
    """What a section field's metadata says about its key (see ``setting``).

    Attributes
    ----------
    doc : str
        What the key means.
    unit : str
        Unit of the value ("" for none).
    gt, ge, le : float or None
        Bounds of a number (of every item of a vector).
    choices : tuple
        Allowed values ("" for any).
    custom : bool
        Read by the section's own function, not by ``read_section`` from the annotation.
    """

    doc: str
    unit: str = ""
    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    choices: tuple = ()
    custom: bool = False

    @property
    def bounds(self) -> dict[str, float]:
        """The bounds that are set, as keyword arguments of ``Table.number``."""
        return {k: v for k, v in (("gt", self.gt), ("ge", self.ge), ("le", self.le)) if v is not None}

    def describe(self) -> str:
        """One line for the docs: the doc, the unit, the allowed values."""
        parts = [self.doc.rstrip(".")]
        if self.unit:
            parts[0] += f" [{self.unit}]"
        if self.bounds:
            parts.append(range_text(**self.bounds))
        if self.choices:
            parts.append("one of " + ", ".join(show(c) for c in self.choices))
        return "; ".join(parts) + "."


_KEY = "companion.schema"


def setting(
    default: Any = dataclasses.MISSING,
    *,
    doc: str,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    choices: Iterable = (),
    custom: bool = False,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A section field: its default, bounds and doc in one place (``dataclasses.field`` + ``Setting``).

    Parameters
    ----------
    default, default_factory
        As for ``dataclasses.field``; neither: the key is required.
    doc, unit, gt, ge, le, choices, custom
        See ``Setting``.
    """
    meta = {_KEY: Setting(doc, unit, gt, ge, le, tuple(choices), custom)}
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def setting_of(f: dataclasses.Field) -> Setting | None:
    """The ``Setting`` of a dataclass field, None for a field that is not a TOML key."""
    return f.metadata.get(_KEY)


def keys_of(cls: type) -> tuple[str, ...]:
    """The TOML keys of a section dataclass (its fields that carry a ``Setting``), in field order."""
    return tuple(f.name for f in _fields(cls) if setting_of(f) is not None)


def section(cls: type[T]) -> type[T]:
    """Class decorator: append the keys of the section (from the fields' ``Setting``) to its docstring."""
    lines = ["", "", "Keys (defaults, bounds and docs: the fields' ``setting``)", "-" * 56]
    for f in _fields(cls):
        s = setting_of(f)
        if s is not None:
            lines.append(f"{f.name} : {_type_name(f.type)}")
            lines.append(f"    {s.describe()}")
    cls.__doc__ = (cls.__doc__ or "").rstrip() + "\n".join(lines) + "\n"
    return cls


def _fields(cls: Any) -> tuple[dataclasses.Field, ...]:
    return dataclasses.fields(cls)


def _type_name(t: Any) -> str:
    return t if isinstance(t, str) else getattr(t, "__name__", str(t))


# --------------------------------------------------------------------------- the generic reader


def read_section(
    cls: type[T],
    table: Table,
    custom: Mapping[str, Callable[[Table, dict[str, Any]], Any]] | None = None,
    **extra: Any,
) -> T:
    """Read the section dataclass ``cls`` from ``table`` (see the module docstring).

    Parameters
    ----------
    cls : type
        A dataclass whose TOML keys carry a ``Setting``.
    table : Table
        Its table; unknown keys were refused when it was opened (``Table.table(k, keys_of(cls))``).
    custom : mapping of str -> callable, optional
        ``reader(table, values)`` for each field with ``custom=True``; ``values`` holds the fields
        read so far (field order).
    **extra
        Fields of ``cls`` that are not TOML keys.

    Raises
    ------
    Invalid
        The first field (in field order) whose value is wrong.
    """
    custom = custom or {}
    hints = _hints(cls)
    values: dict[str, Any] = {}
    for f in _fields(cls):
        s = setting_of(f)
        if s is None:
            continue
        if s.custom:
            values[f.name] = custom[f.name](table, values)
        else:
            values[f.name] = read_value(table, f.name, hints[f.name], s, default_of(f))
    return cls(**values, **extra)


def default_of(f: dataclasses.Field) -> Any:
    """The default of a dataclass field (``MISSING`` if it has none)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def read_value(table: Table, k: str, hint: Any, s: Setting, default: Any) -> Any:
    """Read key ``k`` of ``table`` as the annotation ``hint`` says, with the bounds of ``s``."""
    if default is dataclasses.MISSING and k not in table.data:
        raise Invalid(table.key(k), "missing (required)")
    if hint is bool:
        return table.boolean(k, default)
    if hint is str:
        return table.choice(k, default, s.choices) if s.choices else table.string(k, default)
    if hint is int:
        v = table.integer(k, default, **s.bounds)
        if s.choices and v not in s.choices:
            raise Invalid(table.key(k), f"must be one of {', '.join(show(c) for c in s.choices)}, got {show(v)}")
        return v
    if hint is float:
        return table.number(k, default, **s.bounds)
    if typing.get_origin(hint) is tuple and all(a is float for a in typing.get_args(hint)):
        return table.vector(k, default, len(typing.get_args(hint)), **s.bounds)
    raise TypeError(f"{table.key(k)}: no reader for {hint!r}: mark the field custom=True")  # a programming error


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


# --------------------------------------------------------------------------- one table


class Table:
    """One TOML table being read: typed getters that name the key path; unknown keys are refused up front.

    Parameters
    ----------
    data : Any
        The table as parsed (anything else: "must be a table").
    path : str
        Its dotted key path ("" for the whole file).
    allowed : iterable of str
        Its keys.
    what : str
        What a key is called in the "unknown ..." message ("key", "table").
    """

    def __init__(self, data: Any, path: str, allowed: Iterable[str], what: str = "key") -> None:
        if not isinstance(data, dict):
            raise Invalid(path, f"must be a table, {got(data)}")
        self.data, self.path = data, path
        allowed = tuple(allowed)
        for k in data:
            if k not in allowed:
                raise Invalid(self.key(k), f"unknown {what}, allowed: {', '.join(sorted(allowed))}")

    def key(self, k: str) -> str:
        """Dotted key path of key ``k``."""
        return f"{self.path}.{k}" if self.path else k

    def get(self, k: str, default: Any) -> Any:
        """The raw value of ``k`` (``default`` if absent)."""
        return self.data.get(k, default)

    def table(self, k: str, allowed: Iterable[str]) -> Table:
        """The sub-table ``k`` (an empty one if absent)."""
        return Table(self.data.get(k, {}), self.key(k), allowed)

    def number(self, k: str, default: float, *, gt=None, ge=None, le=None) -> float:
        """A finite number (an integer is accepted, a boolean never) within the bounds."""
        return number(self.key(k), self.get(k, default), gt=gt, ge=ge, le=le)

    def integer(self, k: str, default: int, *, ge=None, le=None) -> int:
        """An integer (not a boolean) within the bounds."""
        v = self.get(k, default)
        if not isinstance(v, int) or isinstance(v, bool):
            raise Invalid(self.key(k), f"must be an integer, {got(v)}")
        check_range(self.key(k), v, v, ge=ge, le=le)
        return v

    def string(self, k: str, default: str) -> str:
        """A string."""
        v = self.get(k, default)
        if not isinstance(v, str):
            raise Invalid(self.key(k), f"must be a string, {got(v)}")
        return v

    def choice(self, k: str, default: str, choices: Iterable[str]) -> str:
        """One of the strings ``choices``."""
        v = self.get(k, default)
        choices = tuple(choices)
        if v not in choices or not isinstance(v, str):
            raise Invalid(self.key(k), f"must be one of {', '.join(show(c) for c in choices)}, got {show(v)}")
        return v

    def boolean(self, k: str, default: bool) -> bool:
        """true or false."""
        v = self.get(k, default)
        if not isinstance(v, bool):
            raise Invalid(self.key(k), f"must be true or false, {got(v)}")
        return v

    def vector(self, k: str, default: Any, n: int = 3, *, gt=None, ge=None, le=None) -> tuple[float, ...]:
        """A list of ``n`` numbers, each within the bounds."""
        return vector(self.key(k), self.get(k, default), n, gt=gt, ge=ge, le=le)


# --------------------------------------------------------------------------- values and messages


def number(key: str, v: Any, *, gt=None, ge=None, le=None) -> float:
    """``v`` as a finite float within the bounds, else ``Invalid(key, ...)``."""
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise Invalid(key, f"must be a number, {got(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise Invalid(key, f"must be a finite number, got {show(v)}")
    check_range(key, x, v, gt=gt, ge=ge, le=le)
    return x


def vector(key: str, v: Any, n: int, *, gt=None, ge=None, le=None) -> tuple[float, ...]:
    """``v`` as a tuple of ``n`` finite floats within the bounds; items are named ``key[i]``."""
    if not isinstance(v, (list, tuple)) or len(v) != n:
        text = f"got {len(v)} items {show(v)}" if isinstance(v, (list, tuple)) else got(v)
        raise Invalid(key, f"must be a list of {n} numbers, {text}")
    return tuple(number(f"{key}[{i}]", x, gt=gt, ge=ge, le=le) for i, x in enumerate(v))


def check_range(key: str, x: float, raw: Any, gt=None, ge=None, le=None) -> None:
    """``Invalid(key, "must be <range>, got <raw>")`` if ``x`` is outside the bounds."""
    if (gt is not None and not x > gt) or (ge is not None and not x >= ge) or (le is not None and not x <= le):
        raise Invalid(key, f"must be {range_text(gt, ge, le)}, got {show(raw)}")


def range_text(gt=None, ge=None, le=None) -> str:
    """``"between 10 and 500"``, ``"> 0 and <= 20"``, ``">= 0"``."""
    if ge is not None and le is not None:
        return f"between {g(ge)} and {g(le)}"
    parts = [f"> {g(gt)}" if gt is not None else "", f">= {g(ge)}" if ge is not None else ""]
    parts.append(f"<= {g(le)}" if le is not None else "")
    return " and ".join(p for p in parts if p)


def show(v: Any) -> str:
    """A value as the user wrote it in TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(show(x) for x in v) + "]"
    if isinstance(v, dict):
        return "a table"
    return repr(v)


def got(v: Any) -> str:
    """``"got <TOML type> <value>"`` (``"got a table"`` for a table)."""
    return f"got {_kind(v)} {show(v)}" if not isinstance(v, dict) else "got a table"


def _kind(v: Any) -> str:
    names = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}
    return names.get(type(v), type(v).__name__)


def g(x: float) -> str:
    """A number in messages (``%g``)."""
    return f"{x:g}"


def is_union_with_tuple(hint: Any) -> bool:
    """Whether an annotation is ``float | tuple`` (a gain given as one number or one per channel)."""
    if not isinstance(hint, types.UnionType):
        return False
    args = typing.get_args(hint)
    return float in args and any(a is tuple or typing.get_origin(a) is tuple for a in args)
