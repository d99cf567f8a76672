"""companion.states: the states, modes, landed states and exit codes, each defined once."""

from __future__ import annotations

import subprocess
import sys

import orjson

from companion import config, record
from companion.links import base
from companion.record import CYCLE_JSON_SCHEMA, CycleRecord
from companion.runtime import state_machine
from companion.runtime.app import EXIT_CONFIG, EXIT_OK, EXIT_RUNTIME
from companion.states import ExitCode, FlightMode, LandedState, OpState


def test_the_logged_names_are_the_ones_old_logs_carry():
    # the strings every flight log written so far uses: they must not change (old logs still replay)
    assert [s.value for s in OpState] == ["standby", "ready", "tracking", "holding", "failsafe", "landed"]
    assert record.STATES == state_machine.STATES == tuple(s.value for s in OpState)
    assert CYCLE_JSON_SCHEMA["properties"]["state"]["enum"] == list(record.STATES)
    assert base.MODES == tuple(m.value for m in FlightMode) and "offboard" in base.MODES
    assert base.LANDED_STATES == ("unknown", "on_ground", "in_air", "taking_off", "landing")
    assert [s.value for s in LandedState] == list(base.LANDED_STATES)


def test_members_are_their_strings():
    assert OpState.TRACKING == "tracking" and "tracking" == OpState.TRACKING
    assert {"holding": 1}[OpState.HOLDING] == 1 and f"{OpState.FAILSAFE}" == "failsafe"
    assert OpState("landed") is OpState.LANDED and FlightMode("offboard") is FlightMode.OFFBOARD
    nan3 = [float("nan")] * 3
    rec = CycleRecord(0, 0.0, OpState.READY, "", nan3, nan3, nan3, nan3, [0.0] * 7, [0.0] * 7, [0.0] * 7, [0.0] * 7)
    assert orjson.loads(rec.to_json_bytes())["state"] == "ready"
    back = CycleRecord.from_dict(orjson.loads(rec.to_json_bytes()))
    back.validate()
    assert back.state == OpState.READY


def test_exit_codes_keep_their_values():
    assert (ExitCode.OK, ExitCode.RUNTIME, ExitCode.CONFIG) == (0, 1, 2)
    assert (EXIT_OK, EXIT_RUNTIME, EXIT_CONFIG) == (0, 1, 2)
    assert config.ConfigError.exit_code is ExitCode.CONFIG


def test_the_module_is_light():
    code = (
        "import sys, companion.states; print(sorted(m for m in sys.modules if m.startswith(('numpy', 'companion.'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['companion.states']"
