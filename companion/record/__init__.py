"""The per-cycle record and the MCAP flight log (see DESIGN.md, "Layout").

Used alike by the lockstep simulator (``FlightLogWriter(..., blocking=True)``),
the onboard runtime (``blocking=False``: the control loop never waits on disk)
and log replay (`read_log`).
"""

from .cycle import (
    CONFIG_JSON_SCHEMA,
    CYCLE_JSON_SCHEMA,
    EVENT_JSON_SCHEMA,
    EVENT_KINDS,
    META_JSON_SCHEMA,
    PHASES,
    SCHEMA_VERSION,
    SERVO_HEALTH_JSON_SCHEMA,
    STATES,
    CycleBlock,
    CycleRecord,
    EventRecord,
    ServoHealth,
)
from .reader import FlightLog, LogError, read_log
from .writer import (
    COMPRESSION,
    TOPIC_CONFIG,
    TOPIC_CYCLE,
    TOPIC_DIAG,
    TOPIC_EVENT,
    TOPIC_META,
    TOPIC_SERVO_HEALTH,
    FlightLogWriter,
)

__all__ = [
    "COMPRESSION",
    "CONFIG_JSON_SCHEMA",
    "CYCLE_JSON_SCHEMA",
    "EVENT_JSON_SCHEMA",
    "EVENT_KINDS",
    "META_JSON_SCHEMA",
    "PHASES",
    "SCHEMA_VERSION",
    "SERVO_HEALTH_JSON_SCHEMA",
    "STATES",
    "TOPIC_CONFIG",
    "TOPIC_CYCLE",
    "TOPIC_DIAG",
    "TOPIC_EVENT",
    "TOPIC_META",
    "TOPIC_SERVO_HEALTH",
    "CycleBlock",
    "CycleRecord",
    "EventRecord",
    "FlightLog",
    "FlightLogWriter",
    "LogError",
    "ServoHealth",
    "read_log",
]
