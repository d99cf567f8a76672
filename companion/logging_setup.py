"""Console output a person can read: one line width, one time base, MAVSDK's log routed through `logging`.

Every line the companion writes to a console fits in `WIDTH` characters
(`fit` shortens a one-line status, `wrap` folds a long message onto indented
continuation lines, nothing is lost) and carries no ANSI escape unless the
stream is a terminal.

MAVSDK (the C++ library behind the ``mavsdk`` binding) writes its own lines to
stdout with a colour code and a wall clock (``[12:19:26|Info ] ...``).
`route_mavsdk` subscribes to its log callback (``mavsdk.log_subscribe``,
binding 4.x), which hands over the bare message and suppresses MAVSDK's own
printing; the message goes to the ``mavsdk`` logger, whose console handler
(`configure`) prints it as ``mavsdk: [   2.345] warning: ...`` with the
companion's relative time (`rel_time`): seconds since the process started,
and from the moment the flight log opens (`set_time_origin`) seconds since the
log's start, the ``t`` of its records and of the events the companion prints.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import textwrap
import time
from typing import TextIO

WIDTH = 100
"""The longest console line [characters]."""

ANSI_RE = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")
"""An ANSI CSI escape sequence (colours, cursor movement)."""
MAVSDK_PREFIX_RE = re.compile(r"^\s*\[\d{2}:\d{2}:\d{2}\|\s*(\w+)\s*\]\s*")
"""MAVSDK's own line prefix: wall clock and level, ``[12:19:26|Info ]``."""
MAVSDK_SOURCE_RE = re.compile(r"\s*\([\w./-]+\.(?:cpp|h|hpp):\d+\)\s*$")
"""The C++ source location MAVSDK appends, ``(serial_connection.cpp:118)``."""

_origin_ns = time.perf_counter_ns()
_mavsdk_routed = False


def set_time_origin(t0_ns: int) -> None:
    """From now on `rel_time` counts from ``t0_ns`` (``time.perf_counter_ns``; the flight log's start)."""
    global _origin_ns
    _origin_ns = int(t0_ns)


def rel_time() -> float:
    """Seconds since the time origin (the process start, then the flight log's start) [s]."""
    return (time.perf_counter_ns() - _origin_ns) * 1e-9


def strip_ansi(text: str) -> str:
    """``text`` without ANSI escape sequences."""
    return ANSI_RE.sub("", text)


def clean_mavsdk_line(text: str) -> tuple[str, str]:
    """A line MAVSDK printed itself -> (level, message): no colour, no wall clock, no source location.

    ``level`` is MAVSDK's (``"info"``, ``"warn"``, ``"error"``, ``"debug"``), ``""`` if the line had none.
    """
    text = strip_ansi(text).strip()
    m = MAVSDK_PREFIX_RE.match(text)
    level = m.group(1).lower() if m else ""
    text = text[m.end() :] if m else text
    return level, MAVSDK_SOURCE_RE.sub("", text)


def fit(line: str, width: int = WIDTH) -> str:
    """``line`` cut to ``width`` characters, ending in ``...`` when cut (a status line: the log has it whole)."""
    return line if len(line) <= width else line[: width - 3].rstrip() + "..."


def wrap(text: str, width: int = WIDTH, indent: int = 4) -> str:
    """``text`` folded onto lines of at most ``width`` characters, continuation lines indented (nothing lost)."""
    out = []
    for line in text.splitlines() or [""]:
        if len(line) <= width:
            out.append(line)
            continue
        out += textwrap.wrap(
            line,
            width=width,
            subsequent_indent=" " * indent,
            break_long_words=True,
            break_on_hyphens=False,
        )
    return "\n".join(out)


def is_terminal(stream: TextIO) -> bool:
    """Whether ``stream`` is an interactive terminal (colours and carriage-return redraws are fine)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class ConsoleFormatter(logging.Formatter):
    """``name: [   t.ttt] level: message``, `rel_time`, folded to `WIDTH`, ANSI stripped off a terminal."""

    def __init__(self, terminal: bool = False) -> None:
        super().__init__()
        self.terminal = terminal

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        if not self.terminal:
            msg = strip_ansi(msg)
        name = record.name.split(".", 1)[0]
        t = getattr(record, "rel_t", None)
        t = rel_time() if t is None else t
        return wrap(f"{name}: [{t:8.3f}] {record.levelname.lower()}: {msg}")


_handler: logging.Handler | None = None


def configure(stream: TextIO | None = None, level: int = logging.INFO) -> logging.Handler:
    """One console handler for the ``companion`` and ``mavsdk`` loggers (idempotent); returns it."""
    global _handler
    stream = stream if stream is not None else sys.stdout
    if _handler is not None and getattr(_handler, "stream", None) is stream:
        return _handler
    handler = logging.StreamHandler(stream)
    handler.setFormatter(ConsoleFormatter(terminal=is_terminal(stream)))
    for name in ("companion", "mavsdk"):
        lg = logging.getLogger(name)
        if _handler is not None:
            lg.removeHandler(_handler)
        lg.addHandler(handler)
        lg.setLevel(level)
        lg.propagate = False
    _handler = handler
    return handler


_MAVSDK_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warn": logging.WARNING, "error": logging.ERROR}


def mavsdk_log(level_name: str, message: str) -> None:
    """One MAVSDK message into the ``mavsdk`` logger (level names as MAVSDK's ``LogLevel``)."""
    lvl, msg = clean_mavsdk_line(message)
    logging.getLogger("mavsdk").log(_MAVSDK_LEVELS.get(level_name.lower(), _MAVSDK_LEVELS.get(lvl, 20)), "%s", msg)


def route_mavsdk() -> bool:
    """MAVSDK's log through the ``mavsdk`` logger instead of its own coloured stdout (once per process).

    Returns False when the binding has no log callback (then MAVSDK prints as before).
    """
    global _mavsdk_routed
    if _mavsdk_routed:
        return True
    try:
        from mavsdk import log_subscribe
    except ImportError:
        return False

    def on_log(level, message: str, file: str | None, line: int) -> bool:
        mavsdk_log(getattr(level, "name", str(level)), message)
        return True  # MAVSDK does not print it itself

    log_subscribe(on_log)
    _mavsdk_routed = True
    return True


class HelpFormatter(argparse.HelpFormatter):
    """``--help`` with each default said once: ``(default: X)`` appended where there is one to say.

    Not appended when the help already names its default (``default`` in the text), nor for a
    default of None or False (an option that is off, or whose absence the help describes).
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text.lower() or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        return text + " (default: %(default)s)"
