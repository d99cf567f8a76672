"""One source of truth per config key: default, bounds and doc live in the section dataclasses' metadata."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import typing

import pytest

import companion.config as config_module
import companion.links.config as links_config
from companion.config import SECTIONS, Config, ConfigError, example_path, parse_config
from companion.schema import Setting, Table, keys_of, read_section, setting, setting_of
from hil.world import free_udp_port

URL = f"udpin://0.0.0.0:{free_udp_port()}"

# Section name -> (module that reads it, class name there). [trajectory]'s keys are companion.trajectory's.
CLASSES = {
    f.name: (links_config if f.name in ("arm", "flight_controller") else config_module, f.type)
    for f in dataclasses.fields(Config)
    if f.name not in ("source", "trajectory")
}

# Vectors without bounds of their own: each is checked against another key instead.
CROSS_CHECKED = {"arm.stow_rad", "arm.q_d_rad", "geofence.min_m", "geofence.max_m"}


def _cls(section: str) -> type:
    module, name = CLASSES[section]
    return getattr(module, name)


def _numeric(hint) -> bool:
    return hint in (int, float) or (typing.get_origin(hint) is tuple and all(a is float for a in typing.get_args(hint)))


def test_every_section_is_covered():
    assert set(CLASSES) | {"trajectory"} == set(SECTIONS)
    expected = "arm arming control flight_controller geofence limits log model safety status timeouts trajectory"
    assert set(SECTIONS) == set(expected.split())


@pytest.mark.parametrize("section", sorted(CLASSES))
def test_every_key_has_its_doc_and_bounds_in_the_metadata(section):
    cls = _cls(section)
    hints = typing.get_type_hints(cls)
    keys = keys_of(cls)
    assert keys, section
    for f in dataclasses.fields(cls):
        s = setting_of(f)
        if s is None:  # not a TOML key: only ControlConfig's record of which overrides the file set
            assert (section, f.name) in {("control", "gains_keys"), ("control", "kinematic_keys")}, f.name
            continue
        key = f"{section}.{f.name}"
        assert isinstance(s, Setting)
        assert len(s.doc) > 10, key
        if _numeric(hints[f.name]) and not s.custom and not s.choices and key not in CROSS_CHECKED:
            assert s.le is not None and (s.ge is not None or s.gt is not None), f"{key}: no bounds"
            assert s.unit or f.name in ("queue_size", "servo_read_failures", "live_port"), f"{key}: no unit"


def test_defaults_of_every_section_are_the_dataclass_defaults():
    cfg = parse_config({"flight_controller": {"url": URL}})
    for section in CLASSES:
        if section != "flight_controller":
            assert getattr(cfg, section) == _cls(section)(), section


def _candidates(value, s: Setting, hint) -> list:
    """Other valid-looking values for a default: towards each bound, or scaled."""
    if s.choices:
        return [c for c in s.choices if c != value]
    if hint is bool:
        return [not value]
    if hint is str:
        return [value + "x"]
    if hint is int:
        return [value + d for d in (20, -20, 1, -1)]
    if isinstance(value, tuple):
        every = [tuple(x) for x in zip(*(_candidates(v, s, float) for v in value), strict=True)]
        # the last item alone: the others may be held by a rule (joint 1's +-pi limits need its offset pi)
        return every + [(*value[:-1], c) for c in _candidates(value[-1], s, float)]
    lo = s.ge if s.ge is not None else s.gt
    out = [(value + lo) / 2] if lo is not None else []
    out += [(value + s.le) / 2] if s.le is not None else []
    return out + [0.9 * value + 0.05, 1.1 * value + 0.05]


@pytest.mark.parametrize("section", sorted(CLASSES))
def test_parser_defaults_follow_the_dataclass(section, monkeypatch):
    """Change a default in a copy of the section: parse_config of a file without the key follows."""
    module, name = CLASSES[section]
    cls = getattr(module, name)
    hints = typing.get_type_hints(cls)
    changed = 0
    for f in dataclasses.fields(cls):
        s = setting_of(f)
        if s is None or s.custom or f.default is dataclasses.MISSING or f.name == "base_parameter_table":
            continue  # (a table path must name a file: tests/test_identification.py)
        for new in _candidates(f.default, s, hints[f.name]):
            kw = dict(doc=s.doc, unit=s.unit, gt=s.gt, ge=s.ge, le=s.le, choices=s.choices)
            copy = dataclasses.make_dataclass(name, [(f.name, f.type, setting(new, **kw))], bases=(cls,), frozen=True)
            copy.__module__ = cls.__module__
            monkeypatch.setattr(module, name, copy)
            try:
                got = getattr(parse_config({"flight_controller": {"url": URL}}), section)
            except ConfigError:
                continue  # this value breaks a rule between keys: try the next one
            finally:
                monkeypatch.setattr(module, name, cls)
            assert getattr(got, f.name) == new, f"{section}.{f.name}"
            assert isinstance(got, copy)
            changed += 1
            break
        else:
            pytest.fail(f"{section}.{f.name}: no other default could be tried")
    assert changed >= 1 or section == "model"


def test_read_section_reads_any_dataclass():
    @dataclasses.dataclass(frozen=True)
    class Demo:
        rate_hz: float = setting(100.0, ge=10, le=500, unit="Hz", doc="A rate")
        n: int = setting(3, ge=1, le=5, doc="A count")
        on: bool = setting(True, doc="A switch")
        mode: str = setting("a", choices=("a", "b"), doc="A mode")
        v: tuple[float, float] = setting((1.0, 2.0), gt=0, le=10, unit="m", doc="A vector")

    t = Table({"rate_hz": 50, "v": [3, 4]}, "demo", keys_of(Demo))
    assert read_section(Demo, t) == Demo(rate_hz=50.0, v=(3.0, 4.0))
    from companion.schema import Invalid

    with pytest.raises(Invalid, match="must be between 10 and 500, got 1000") as info:
        read_section(Demo, Table({"rate_hz": 1000}, "demo", keys_of(Demo)))
    assert info.value.key == "demo.rate_hz"
    with pytest.raises(Invalid, match=r'must be one of "a", "b", got "c"'):
        read_section(Demo, Table({"mode": "c"}, "demo", keys_of(Demo)))
    with pytest.raises(Invalid, match=r"must be > 0 and <= 10, got 0") as info:
        read_section(Demo, Table({"v": [1, 0]}, "demo", keys_of(Demo)))
    assert info.value.key == "demo.v[1]"
    with pytest.raises(Invalid, match="unknown key, allowed: mode, n, on, rate_hz, v"):
        Table({"x": 1}, "demo", keys_of(Demo))


def test_section_docstrings_list_every_key():
    for section in CLASSES:
        cls = _cls(section)
        for k in keys_of(cls):
            assert re.search(rf"^{k} : ", cls.__doc__, re.M), f"{section}.{k} not in the docstring"


def test_annotated_example_documents_every_key():
    """companion/configs/airframe.toml is the commented reference: every key appears in its table."""
    seen: dict[str, set[str]] = {}
    table = ""
    for line in example_path("airframe").read_text().splitlines():
        if m := re.match(r"^\[([\w.]+)\]", line):
            table = m[1]
            seen.setdefault(table, set())
        elif m := re.match(r"^#?\s*(\w+)\s*=", line):
            seen.setdefault(table, set()).add(m[1])
    for section in CLASSES:
        for k in keys_of(_cls(section)):
            assert k in seen.get(section, set()) or f"{section}.{k}" in seen, f"{section}.{k} not in airframe.toml"


def test_gains_are_typed_records_checked_once():
    from companion.control import LSMCGains, SMCGains

    cfg = parse_config({"flight_controller": {"url": URL}, "control": {"gains": {"k_c": 0.2}}})
    assert isinstance(cfg.control.gains, LSMCGains) and cfg.control.gains.k_c == 0.2
    assert cfg.to_dict()["control"]["gains"] == {"k_c": 0.2}  # written back as the file said it
    smc = parse_config({"flight_controller": {"url": URL}, "control": {"compensator": "smc", "preset": "paper"}})
    assert isinstance(smc.control.gains, SMCGains) and smc.control.gains.delta == 0.6
    kin = parse_config({"flight_controller": {"url": URL}, "control": {"compensator": "kinematic"}})
    assert kin.control.gains is None
    # a scalar-only gain given per channel is refused by its type (it used to crash the controller's build)
    with pytest.raises(ConfigError, match=r"control\.gains\.tau_mu: must be a number, got array"):
        parse_config({"flight_controller": {"url": URL}, "control": {"gains": {"tau_mu": [0.0] * 7}}})


def test_importing_a_link_loads_no_controller():
    code = (
        "import sys, companion.links.arm_dynamixel, companion.links.config;"
        "print(sorted(m for m in sys.modules if m.split('.')[:2] in "
        "(['companion', 'control'], ['companion', 'model'], ['companion', 'trajectory'], ['companion', 'config'])))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
