"""Build trajectories and missions from plain dicts (as they come from a TOML config).

Errors are ``ValueError("<key path>: <what is wrong and what is allowed>")``,
e.g. ``trajectory.time_scale: must be > 0, got -1``; a config loader prefixes
the file name. The value checks themselves live in the dataclasses
(``companion.trajectory.base``); this module adds the key paths and refuses
unknown or missing keys.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from companion.trajectory.base import Trajectory
from companion.trajectory.helix import Helix
from companion.trajectory.lemniscate import Lemniscate
from companion.trajectory.mission import Mission
from companion.trajectory.multisine import Multisine
from companion.trajectory.station import Station

KINDS: dict[str, type[Trajectory]] = {
    "helix": Helix,
    "lemniscate": Lemniscate,
    "multisine": Multisine,
    "station": Station,
}
"""Trajectory classes by their config name (``kind``)."""

_T = TypeVar("_T")

MISSION_KEYS: dict[str, Any] = {
    "trajectory": None,
    "approach_speed": 0.5,
    "station_time": 10.0,
    "approach": True,
    "ramp_time": 2.0,
}
"""Keys of a mission table and their defaults (None: required)."""


def make_trajectory(cfg: Mapping[str, Any], path: str = "trajectory") -> Trajectory:
    """Build a trajectory from ``{"kind": ..., <constructor arguments>}``.

    Parameters
    ----------
    cfg : mapping
        ``kind`` (one of ``KINDS``) plus any of the class's fields; vectors as
        lists of 3 numbers. Example: ``{"kind": "lemniscate", "time_scale": 5.0}``.
    path : str
        Key path of ``cfg`` in the config, used in error messages.

    Raises
    ------
    ValueError
        ``"<path>.<key>: ..."`` for an unknown/missing kind or key, a wrong type or value.
    """
    _require_table(cfg, path)
    kind = cfg.get("kind")
    if not isinstance(kind, str) or kind not in KINDS:
        what = "missing" if kind is None else f"unknown {kind!r}"
        raise ValueError(f"{path}.kind: {what}, allowed: {', '.join(sorted(KINDS))}")
    cls = KINDS[kind]
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]  # every kind is a dataclass
    _refuse_unknown(cfg, ["kind", *fields], path)
    args = {k: v for k, v in cfg.items() if k != "kind"}
    for name, f in fields.items():
        if name not in args and f.default is dataclasses.MISSING:
            raise ValueError(f"{path}.{name}: missing (required for kind {kind!r})")
    return _build(cls, args, path)


def make_mission(cfg: Mapping[str, Any], path: str = "") -> Mission:
    """Build a mission from ``{"trajectory": {...}, "approach_speed", "station_time", "approach", "ramp_time"}``.

    Parameters
    ----------
    cfg : mapping
        ``trajectory`` (required, see ``make_trajectory``); ``approach_speed``
        [m/s] (default 0.5), ``station_time`` [s] (default 10.0), ``approach``
        (bool, default true), ``ramp_time`` [s] (default 2.0: the trajectory starts and ends at rest,
        ``Mission``).
    path : str
        Key path of ``cfg`` in the config ("" when it is the whole file).

    Raises
    ------
    ValueError
        ``"<path>.<key>: ..."`` as in ``make_trajectory``.
    """
    _require_table(cfg, path or "mission")
    prefix = f"{path}." if path else ""
    _refuse_unknown(cfg, MISSION_KEYS, path)
    if "trajectory" not in cfg:
        raise ValueError(f"{prefix}trajectory: missing (required)")
    trajectory = make_trajectory(cfg["trajectory"], f"{prefix}trajectory")
    args = {k: cfg.get(k, default) for k, default in MISSION_KEYS.items() if k != "trajectory"}
    return _build(lambda **kw: Mission(trajectory, **kw), args, path)


def _require_table(cfg: Any, path: str) -> None:
    if not isinstance(cfg, Mapping):
        raise ValueError(f"{path}: must be a table (dict), got {type(cfg).__name__}")


def _refuse_unknown(cfg: Mapping[str, Any], allowed: Iterable[str], path: str) -> None:
    prefix = f"{path}." if path else ""
    for key in cfg:
        if key not in allowed:
            raise ValueError(f"{prefix}{key}: unknown key, allowed: {', '.join(sorted(allowed))}")


def _build(factory: Callable[..., _T], args: dict[str, Any], path: str) -> _T:
    """Call ``factory(**args)``, prefixing the ``"<field>: ..."`` of its ValueError with ``path``."""
    try:
        return factory(**args)
    except ValueError as err:
        raise ValueError(f"{path}.{err}" if path else str(err)) from None
