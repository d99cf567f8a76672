"""Write a derived copy of a TOML config: ``IN OUT key.path=VALUE ...`` (VALUE in TOML syntax).

Used by ``.ci/aarch64-check.sh`` to run ``companion run --sim`` under emulation
at a low rate from the shipped SITL example, without editing the example's
text (the keys are addressed by name, so a reordered file still works; a key
that is not in the file is an error, so a renamed key is noticed).
Standard library only (runs on the host's Python >= 3.11).
"""

from __future__ import annotations

import json
import sys
import tomllib


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump(data: dict, prefix: str = "") -> str:
    """TOML text of nested tables of scalars and lists (what the configs hold)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            out += f"\n[{name}]\n" + dump(v, name + ".")
    return out


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, *sets = argv
    with open(src, "rb") as f:
        data = tomllib.load(f)
    for item in sets:
        key, _, raw = item.partition("=")
        *path, leaf = key.split(".")
        table = data
        for p in path:
            table = table[p]
        if leaf not in table:
            print(f"aarch64_derive_config: {key} is not in {src}", file=sys.stderr)
            return 2
        table[leaf] = tomllib.loads(f"v = {raw}")["v"]
    text = dump(data)
    tomllib.loads(text)  # what we wrote parses
    with open(dst, "w") as f:
        f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
