"""``companion signing keygen|provision --config FILE``: make the MAVLink signing key, give it to the autopilot.

- ``keygen`` writes a random 32-byte key (64 hex digits, mode 0600) to the config's
  ``flight_controller.signing_key_file``; it never overwrites one.
- ``provision`` sends that key to the autopilot with SETUP_SIGNING over ``flight_controller.url``
  (stop the service first: the port must be free) and then tells from the autopilot's frames
  whether it now signs with it. Exit 0 when every frame verifies, 1 otherwise, 2 for a bad config
  or key file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.states import ExitCode


def add_signing_parser(sub) -> None:
    s = sub.add_parser(
        "signing",
        help="MAVLink 2 signing: make the key file (keygen) or give the key to the autopilot (provision)",
        description="keygen: write a random key to flight_controller.signing_key_file (mode 0600, never "
        "overwritten). provision: send it to the autopilot with SETUP_SIGNING over flight_controller.url (stop the "
        "service first; the key travels in clear, so use USB or the UART), then check that the autopilot's frames "
        "are signed with it. Firmware: PX4 with PR 25284 (PX4 1.14 has no signing). Exit 0 done, 1 the autopilot "
        "does not sign with the key, 2 bad config or key file.",
    )
    s.add_argument("action", choices=("keygen", "provision"))
    s.add_argument("--config", required=True, type=Path, help="TOML config file")
    s.add_argument("--window", type=float, default=3.0, help="seconds to listen to the autopilot after provisioning")


def cmd_signing(args: argparse.Namespace) -> int:
    from companion.config import ConfigError, load_config
    from companion.links.signing import KeyFileError, provision, read_key_file, write_key_file

    try:
        cfg = load_config(args.config)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return err.exit_code
    fc = cfg.flight_controller
    path = fc.signing_key_file
    if args.action == "keygen":
        try:
            write_key_file(path)
        except FileExistsError:
            print(f"companion signing: {path} exists; not overwritten (remove it first to make a new key)")
            return ExitCode.CONFIG
        except OSError as e:
            print(f"companion signing: cannot create {path}: {e.strerror or e}", file=sys.stderr)
            return ExitCode.CONFIG
        print(
            f"wrote a new key to {path} (mode 0600, 64 hex digits); give it to the autopilot: companion signing "
            f"provision --config {args.config}"
        )
        return 0
    try:
        key = read_key_file(path)
    except KeyFileError as e:
        print(f"companion signing: flight_controller.signing_key_file: {e}", file=sys.stderr)
        return ExitCode.CONFIG
    obs = provision(fc.url, key, window_s=float(args.window))
    if obs.error:
        print(f"companion signing: {obs.error}", file=sys.stderr)
        return 1
    seen = f"{obs.frames} frames: {obs.good} signed with our key, {obs.bad} with another, {obs.unsigned} unsigned"
    if obs.frames and obs.good == obs.frames:
        print(f'the autopilot signs with the key ({seen}); set flight_controller.signing = "on"')
        return 0
    why = (
        "it has another key (a change must be signed with the current one: remove its key first)"
        if obs.bad
        else "it did not take the key (firmware without signing, e.g. PX4 1.14, or SETUP_SIGNING refused on this link)"
    )
    print(f"companion signing: the autopilot does not sign with the key ({seen}): {why}", file=sys.stderr)
    return 1
