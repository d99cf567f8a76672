"""The names shared by the runtime, the links, the flight log and the command line, each defined once.

A tiny module on purpose (standard library only): ``companion.record`` (the log's schema),
``companion.links`` and ``companion.runtime`` all import it without importing each other.

The members are ``StrEnum`` / ``IntEnum``: they compare equal to (and serialise as) the plain
strings and integers they stand for, so every flight log written before these enums existed reads
and replays unchanged, and ``state == "tracking"`` still holds for ``state = OpState.TRACKING``.
"""

from __future__ import annotations

from enum import IntEnum, StrEnum


class OpState(StrEnum):
    """The operational states (DESIGN.md, "Operational decisions"; ``companion.runtime.state_machine``).

    The order is the one of the log schema's ``enum`` (``companion.record.STATES``).
    """

    STANDBY = "standby"
    READY = "ready"
    TRACKING = "tracking"
    HOLDING = "holding"
    FAILSAFE = "failsafe"
    LANDED = "landed"


class FlightMode(StrEnum):
    """Flight modes as the runtime sees them (PX4 custom modes mapped by the flight link)."""

    OFFBOARD = "offboard"
    HOLD = "hold"
    POSITION = "position"
    ALTITUDE = "altitude"
    MANUAL = "manual"
    TAKEOFF = "takeoff"
    LAND = "land"
    RETURN = "return"
    MISSION = "mission"
    OTHER = "other"
    UNKNOWN = "unknown"


class LandedState(StrEnum):
    """Landed states (MAVLink ``MAV_LANDED_STATE`` mapped by the flight link)."""

    UNKNOWN = "unknown"
    ON_GROUND = "on_ground"
    IN_AIR = "in_air"
    TAKING_OFF = "taking_off"
    LANDING = "landing"


class ExitCode(IntEnum):
    """Process exit codes of every ``companion`` command."""

    OK = 0
    """Success (``run``: shut down cleanly)."""
    RUNTIME = 1
    """A failure while running (the control thread died, a command to the vehicle failed)."""
    CONFIG = 2
    """Bad configuration, usage or input file: nothing was started."""
