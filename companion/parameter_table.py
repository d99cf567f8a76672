"""The base-parameter table file (TOML): written by ``companion identify``, read by ``[model]``.

``table[channel][parameter] = theta_parameter / Kv_channel`` (eq. 8 in velocity references,
``docs/model.md``), 7 rows (``companion.model.identify.CHANNELS``) of 12 base parameters
(``companion.model.BASE_PARAMETERS``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from companion.model import BASE_PARAMETERS, N_BASE
from companion.model.identify import CHANNELS, IdentResult

TABLE_FORMAT = "companion.base_parameters/1"
"""The ``format`` string of a table file."""


def table_to_toml(table: np.ndarray, result: IdentResult | None = None, source: str = "") -> str:
    """The base-parameter table as a TOML document that ``load_table`` reads back."""
    lines = [
        "# aerial-companion base-parameter table: table[channel][parameter] = theta_parameter / Kv_channel",
        "# (eq. 8 in velocity references; docs/model.md). Written by `companion identify`.",
        f'format = "{TABLE_FORMAT}"',
        f"source = {source!r}".replace("'", '"'),
        "channels = [" + ", ".join(f'"{c}"' for c in CHANNELS) + "]",
        "parameters = [" + ", ".join(f'"{p}"' for p in BASE_PARAMETERS) + "]",
        "table = [",
    ]
    for i, row in enumerate(table):
        lines.append("    [" + ", ".join(repr(float(v)) for v in row) + f"],  # {CHANNELS[i]}")
    lines.append("]")
    if result is not None:
        lines.append("\n[fit]")
        lines.append(
            "identified = ["
            + ", ".join("[" + ", ".join("true" if v else "false" for v in r) + "]" for r in result.identified)
            + "]"
        )
        lines.append("condition_number = [" + ", ".join(f"{c:.4g}" for c in result.cond) + "]")
        lines.append("r2_fit = [" + ", ".join(f"{c:.4f}" for c in result.r2_fit) + "]")
        lines.append("r2_validation = [" + ", ".join(f"{c:.4f}" for c in result.r2_validation) + "]")
        for k, v in result.rms_validation.items():
            lines.append(f"rms_validation_{k} = [" + ", ".join(f"{c:.5g}" for c in v) + "]")
    return "\n".join(lines) + "\n"


def load_table(path: str | Path) -> np.ndarray:
    """Read a base-parameter table file; ``ValueError`` naming the file and the problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a table file") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:
        raise ValueError(f"{path}: not valid TOML: nested too deeply") from None
    if data.get("format") != TABLE_FORMAT:
        raise ValueError(f"{path}: format: expected {TABLE_FORMAT!r}, got {data.get('format')!r}")
    parameters = data.get("parameters", [])
    if not isinstance(parameters, list) or parameters != list(BASE_PARAMETERS):
        raise ValueError(f"{path}: parameters: must be {list(BASE_PARAMETERS)}")
    rows: Any = data.get("table")
    ok = isinstance(rows, list) and len(rows) == 7
    ok = ok and all(isinstance(r, list) and len(r) == N_BASE for r in rows)
    ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) for r in rows for x in r)
    table = np.asarray(rows, dtype=float) if ok else np.zeros(0)
    if table.shape != (7, N_BASE) or not np.all(np.isfinite(table)):
        raise ValueError(f"{path}: table: must be 7 rows of {N_BASE} finite numbers")
    return table
