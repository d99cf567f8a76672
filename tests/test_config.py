"""The config file: examples load, defaults round-trip, bad files are refused with one line and exit 2."""

from __future__ import annotations

import math

import pytest

from companion.config import (
    EXAMPLES,
    ArmConfig,
    Config,
    ConfigError,
    FlightControllerConfig,
    GeofenceConfig,
    LimitsConfig,
    controller_from_config,
    example_path,
    load_config,
    parse_config,
)
from companion.control import COMPENSATORS, VelocityLimits
from companion.trajectory import Lemniscate
from hil.world import free_udp_port

PORT = free_udp_port()  # parsed only, never bound; still not a port another program may hold
URL = f'url = "udpin://0.0.0.0:{PORT}"'
MINIMAL = f"[flight_controller]\n{URL}\n"


# --------------------------------------------------------------------------- examples


@pytest.mark.parametrize("name", EXAMPLES)
def test_examples_load_and_round_trip(name):
    cfg = load_config(example_path(name))
    assert cfg.source == str(example_path(name))
    assert parse_config(cfg.to_dict(), cfg.source) == cfg
    mission = cfg.trajectory.mission()
    assert mission is not cfg.trajectory.mission()  # a fresh, stateful mission each time
    controller_from_config(cfg)


def test_airframe_example_is_pilot_armed_on_a_serial_link():
    cfg = load_config(example_path("airframe.toml"))
    assert cfg.flight_controller.url == "serial:///dev/ttyAMA0:921600"
    assert cfg.arming.policy == "pilot" and cfg.arming.land_at_end is False
    assert cfg.arm.port == "/dev/dynamixel"
    assert cfg.log.dir == "/var/log/aerial-companion"


def test_sitl_example_flies_the_paper_figure_5x_for_60_s():
    cfg = load_config(example_path("sitl"))
    assert (
        cfg.flight_controller.url == "udpin://0.0.0.0:14540"
    )  # the shipped example (PX4 SITL's port; the runner replaces it)
    assert cfg.arming.policy == "sitl" and cfg.arming.land_at_end is True
    assert cfg.arm.port == ""  # filled in by the SITL runner
    assert cfg.log.dir == "out/logs"
    traj = cfg.trajectory.mission().trajectory
    assert isinstance(traj, Lemniscate)
    assert traj.time_scale == 5.0 and traj.duration == 60.0


def test_example_path_refuses_unknown_names():
    with pytest.raises(ValueError, match="airframe, sitl"):
        example_path("nope")


# --------------------------------------------------------------------------- defaults


def test_defaults_of_a_minimal_file(tmp_path):
    path = tmp_path / "min.toml"
    path.write_text(MINIMAL)
    cfg = load_config(path)
    assert cfg == Config(FlightControllerConfig(f"udpin://0.0.0.0:{PORT}"), source=str(path))
    assert cfg.control.rate_hz == 100.0 and cfg.control.compensator == "lsmc"
    assert cfg.arm.ids == (1, 2, 3) and cfg.arm.baud == 1000000 and cfg.arm.bus_watchdog_ms == 200
    assert cfg.arming.policy == "pilot" and cfg.arming.land_at_end is False
    assert parse_config(cfg.to_dict(), str(path)) == cfg
    assert isinstance(cfg.trajectory.mission().trajectory, Lemniscate)


def test_land_at_end_defaults_to_the_policy():
    cfg = parse_config({"flight_controller": {"url": f"udp://127.0.0.1:{PORT}"}, "arming": {"policy": "sitl"}})
    assert cfg.arming.land_at_end is True


def test_integers_are_accepted_as_numbers():
    cfg = parse_config({"flight_controller": {"url": "tcp://localhost:5760"}, "control": {"rate_hz": 50}})
    assert cfg.control.rate_hz == 50.0 and isinstance(cfg.control.rate_hz, float)


def test_geofence_contains():
    fence = GeofenceConfig()
    assert fence.contains([0.0, 0.0, 2.0])
    assert fence.contains([10.0, -10.0, 0.5])  # edges included
    assert not fence.contains([0.0, 0.0, 0.2])
    assert not fence.contains([11.0, 0.0, 2.0])
    assert not fence.contains([math.nan, 0.0, 2.0])


def test_velocity_limits():
    lim = LimitsConfig(horizontal_mps=1.5, vertical_mps=0.5, yaw_rate_rad_s=0.7, joints_rad_s=(1.0, 2.0, 3.0))
    assert lim.velocity_limits() == VelocityLimits(1.5, 0.5, 0.7, (1.0, 2.0, 3.0))


@pytest.mark.parametrize("name", COMPENSATORS)
def test_controller_from_config(name):
    data = {
        "flight_controller": {"url": f"udpin://0.0.0.0:{PORT}"},
        "arm": {"q_d_rad": [0.1, -0.2, 0.3]},
        "control": {"compensator": name, "preset": "paper", "kinematic": {"W": [2, 2, 2]}},
        "limits": {"horizontal_mps": 1.5},
    }
    if name == "lsmc":
        data["control"]["gains"] = {"k_d": [5, 5, 5, 5, 1, 1, 1], "mode": "bare"}
    ctl = controller_from_config(parse_config(data))
    assert ctl.name == name
    assert ctl.kinematic.gains.q_d == (0.1, -0.2, 0.3)
    assert ctl.kinematic.gains.W == (2.0, 2.0, 2.0)
    assert ctl.limits.horizontal == 1.5
    if name == "lsmc":
        assert ctl.compensator.gains.k_d == (5.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0)
        assert ctl.compensator.gains.mode == "bare"


# --------------------------------------------------------------------------- bad files

# (id, file text, key path named in the message, a fragment of the message). The key path is
# None for problems of the whole file. Texts without a [flight_controller] table get MINIMAL prepended.
BAD = [
    ("unknown-table", "[flight]\nurl = 1", "flight", "unknown table, allowed: arm, arming, control"),
    (
        "unknown-key",
        "[control]\ncompensatr = 'lsmc'",
        "control.compensatr",
        "unknown key, allowed: compensator, gains, kinematic, preset, rate_hz",
    ),
    ("unknown-key-arm", "[arm]\nbaudrate = 1000000", "arm.baudrate", "unknown key, allowed: baud,"),
    ("table-not-table", f"arm = 3\n{MINIMAL}", "arm", "must be a table, got integer 3"),
    ("wrong-type", "[control]\nrate_hz = 'fast'", "control.rate_hz", 'must be a number, got string "fast"'),
    ("bool-not-int", "[arm]\nbaud = true", "arm.baud", "must be an integer, got boolean true"),
    (
        "float-not-int",
        "[timeouts]\nservo_read_failures = 2.5",
        "timeouts.servo_read_failures",
        "must be an integer, got float 2.5",
    ),
    (
        "setpoint-send",
        f'[flight_controller]\nurl = "udpin://0.0.0.0:{PORT}"\nsetpoint_send = "async"',
        "flight_controller.setpoint_send",
        "must be one of",
    ),
    ("bool-not-number", "[limits]\nvertical_mps = true", "limits.vertical_mps", "must be a number, got boolean true"),
    ("nan", "[control]\nrate_hz = nan", "control.rate_hz", "must be a finite number, got nan"),
    ("rate-out-of-range", "[control]\nrate_hz = 1000", "control.rate_hz", "must be between 10 and 500, got 1000"),
    ("negative-limit", "[limits]\nhorizontal_mps = -1", "limits.horizontal_mps", "must be > 0 and <= 12, got -1"),
    (
        "bad-baud",
        "[arm]\nbaud = 9600",
        "arm.baud",
        "must be one of 57600, 115200, 1000000, 2000000, 3000000, 4000000, got 9600",
    ),
    ("slow-baud", "[arm]\nbaud = 57600", "arm.baud", "use 1000000 or more, or a lower rate"),
    ("duplicate-ids", "[arm]\nids = [1, 1, 2]", "arm.ids", "must be 3 distinct integers 0..252, got [1, 1, 2]"),
    ("id-out-of-range", "[arm]\nids = [1, 2, 253]", "arm.ids", "must be 3 distinct integers 0..252"),
    (
        "vector-length",
        "[limits]\njoints_rad_s = [1.0, 2.0]",
        "limits.joints_rad_s",
        "must be a list of 3 numbers, got 2 items [1.0, 2.0]",
    ),
    ("vector-item-type", "[arm]\noffsets_rad = [0, 'x', 0]", "arm.offsets_rad[1]", "must be a number"),
    (
        "joint-min-ge-max",
        "[arm]\njoint_min_rad = [-1, 0.5, -1]\njoint_max_rad = [1, 0.5, 1]",
        "arm.joint_max_rad[1]",
        "must be > arm.joint_min_rad[1] = 0.5, got 0.5",
    ),
    (
        "joint-limit-range",
        "[arm]\njoint_max_rad = [7, 1, 1]",
        "arm.joint_max_rad[0]",
        "must be between -6.28319 and 6.28319, got 7",
    ),
    (
        "stow-outside-limits",
        "[arm]\nstow_rad = [0, 2.0, 0]",
        "arm.stow_rad[1]",
        "must be within the joint limits -1.5708..1.5708, got 2",
    ),
    ("q_d-outside-limits", "[arm]\nq_d_rad = [0, 0, -3]", "arm.q_d_rad[2]", "must be within the joint limits"),
    (
        "direction-not-unit",
        "[arm]\ndirections = [1, 0, -1]",
        "arm.directions",
        "must be 3 integers, each 1 or -1, got [1, 0, -1]",
    ),
    (
        "watchdog-not-multiple",
        "[arm]\nbus_watchdog_ms = 210",
        "arm.bus_watchdog_ms",
        "must be a multiple of 20 (the register's unit) in 20..2540, got 210",
    ),
    ("watchdog-range", "[arm]\nbus_watchdog_ms = 3000", "arm.bus_watchdog_ms", "must be between 20 and 2540"),
    (
        "voltage-window",
        "[arm]\nmin_voltage_v = 12\nmax_voltage_v = 11",
        "arm.max_voltage_v",
        "must be > arm.min_voltage_v = 12, got 11",
    ),
    ("empty-port-on-airframe", "[arm]\nport = ''", "arm.port", '("" only with arming.policy "sitl")'),
    (
        "unknown-compensator",
        "[control]\ncompensator = 'pid'",
        "control.compensator",
        'must be one of "kinematic", "inverse_dynamics", "smc", "lsmc", got "pid"',
    ),
    ("unknown-preset", "[control]\npreset = 'fast'", "control.preset", 'must be one of "default", "paper"'),
    ("unknown-gain", "[control.gains]\nk_x = 1.0", "control.gains.k_x", "unknown gain for lsmc, allowed:"),
    ("gain-out-of-range", "[control.gains]\nalpha = 2", "control.gains.alpha", "must be between 0 and 1, got 2"),
    ("gain-vector-length", "[control.gains]\nk_d = [1, 2, 3]", "control.gains.k_d", "must be a list of 7 numbers"),
    (
        "gain-bad-mode",
        "[control.gains]\nmode = 'hybrid'",
        "control.gains.mode",
        'must be one of "correction", "bare", got "hybrid"',
    ),
    (
        "gains-for-kinematic",
        "[control]\ncompensator = 'kinematic'\n[control.gains]\nk2 = 1",
        "control.gains",
        "has no gains",
    ),
    ("kinematic-q_d", "[control.kinematic]\nq_d = [0, 0, 0]", "control.kinematic.q_d", "comes from arm.q_d_rad"),
    ("kinematic-W", "[control.kinematic]\nW = [1, 0, 1]", "control.kinematic.W[1]", "must be > 0"),
    (
        "trajectory-kind",
        "[trajectory.trajectory]\nkind = 'spiral'",
        "trajectory.trajectory.kind",
        "unknown 'spiral', allowed: helix, lemniscate, multisine, station",
    ),
    (
        "trajectory-value",
        "[trajectory.trajectory]\nkind = 'lemniscate'\ntime_scale = -1",
        "trajectory.trajectory.time_scale",
        "must be > 0, got -1",
    ),
    ("trajectory-missing", "[trajectory]\nstation_time = 5", "trajectory.trajectory", "missing"),
    (
        "trajectory-unknown-key",
        "[trajectory]\nspeed = 1\n[trajectory.trajectory]\nkind = 'lemniscate'",
        "trajectory.speed",
        "unknown key, allowed: approach, approach_speed, ramp_time, station_time, trajectory",
    ),
    (
        "trajectory-outside-geofence",
        "[trajectory.trajectory]\nkind = 'lemniscate'\namplitude_x = 20",
        "trajectory",
        "leaves the geofence at t = 0.0 s",
    ),
    (
        "geofence-min-ge-max",
        "[geofence]\nmin_m = [-5, -5, 3]\nmax_m = [5, 5, 2]",
        "geofence.max_m[2]",
        "must be > geofence.min_m[2] = 3 (z), got 2",
    ),
    (
        "timeout-too-short",
        "[timeouts]\ntelemetry_max_age_s = 0.01",
        "timeouts.telemetry_max_age_s",
        "at least two telemetry periods",
    ),
    ("log-dir-empty", "[log]\ndir = ''", "log.dir", "must not be empty"),
    ("unknown-policy", "[arming]\npolicy = 'auto'", "arming.policy", 'must be one of "pilot", "sitl", got "auto"'),
    ("land-not-bool", "[arming]\nland_at_end = 1", "arming.land_at_end", "must be true or false, got integer 1"),
    (
        "takeoff-outside-geofence",
        "[arming]\npolicy = 'sitl'\ntakeoff_alt_m = 9",
        "arming.takeoff_alt_m",
        "must be inside the geofence's z range 0.5..8, got 9",
    ),
    ("model-table-type", "[model]\nbase_parameter_table = 3", "model.base_parameter_table", "must be a string"),
    (
        "url-scheme",
        f'[flight_controller]\nurl = "http://0.0.0.0:{PORT}"',
        "flight_controller.url",
        f'scheme must be one of udpin, udpout, udp, tcpin, tcpout, tcp, serial, got "http://0.0.0.0:{PORT}"',
    ),
    (
        "url-no-host",
        f'[flight_controller]\nurl = "udpin://:{PORT}"',
        "flight_controller.url",
        "(explicit host, port 1..65535)",
    ),
    (
        "url-serial",
        '[flight_controller]\nurl = "serial://ttyAMA0"',
        "flight_controller.url",
        'must be "serial://<device>[:<baud>]"',
    ),
    (
        "url-missing",
        "[control]\nrate_hz = 100",
        "flight_controller.url",
        'missing (no safe default: it names the autopilot), e.g. "udpin://0.0.0.0:14540"',
    ),
    ("url-missing-in-table", "[flight_controller]\ntelemetry_rate_hz = 50", "flight_controller.url", "missing"),
    (
        "fc-rate-range",
        f"[flight_controller]\n{URL}\ntelemetry_rate_hz = 500",
        "flight_controller.telemetry_rate_hz",
        "must be between 1 and 250, got 500",
    ),
    ("toml-syntax", "[control]\nrate_hz = = 100", None, "not valid TOML: "),
    ("toml-duplicate-key", "[control]\nrate_hz = 100\nrate_hz = 200", None, "not valid TOML: "),
]


@pytest.mark.parametrize("text, key, fragment", [case[1:] for case in BAD], ids=[case[0] for case in BAD])
def test_bad_config_is_refused_with_one_line(tmp_path, text, key, fragment):
    path = tmp_path / "bad.toml"
    missing_url = "[flight_controller]" in text or key == "flight_controller.url"
    path.write_text(text if missing_url else MINIMAL + text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    msg = str(err)
    assert isinstance(err, ValueError)
    assert err.exit_code == 2
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    if key is not None:
        assert msg.startswith(f"{path}: {key}: "), msg
        assert err.key == key
    assert fragment in msg, msg


def test_toml_syntax_error_gives_line_and_column(tmp_path):
    path = tmp_path / "syntax.toml"
    path.write_text(MINIMAL + "[control]\nrate_hz = = 100\n")
    with pytest.raises(ConfigError, match=r"syntax\.toml: not valid TOML: .*line 4, column 11"):
        load_config(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: no such file"
    assert info.value.exit_code == 2


def test_directory_is_not_a_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read") as info:
        load_config(tmp_path)
    assert info.value.exit_code == 2


def test_file_name_as_given():
    with pytest.raises(ConfigError) as info:
        data = {"flight_controller": {"url": f"udpin://0.0.0.0:{PORT}"}, "control": {"rate_hz": 1000}}
        parse_config(data, "sitl.toml")
    assert str(info.value) == "sitl.toml: control.rate_hz: must be between 10 and 500, got 1000"


def test_bad_cases_are_many():
    assert len(BAD) >= 14


def test_defaults_are_valid_values():
    # The dataclass defaults themselves must pass the checks (stow and q_d inside the limits).
    arm = ArmConfig()
    assert all(lo <= s <= hi for lo, s, hi in zip(arm.joint_min_rad, arm.stow_rad, arm.joint_max_rad, strict=True))
    assert all(lo <= s <= hi for lo, s, hi in zip(arm.joint_min_rad, arm.q_d_rad, arm.joint_max_rad, strict=True))
