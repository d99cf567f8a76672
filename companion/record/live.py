"""The live view: the flight log's channels, as they are written, on a Foxglove WebSocket.

Needs the ``live`` extra (``pip install 'aerial-companion[live]'``: the ``foxglove-sdk``
package, module ``foxglove``), imported here only, and only when a `LiveView` is made: with
the extra absent, ``import companion`` and every command work and nothing imports it.

What it serves: the channels of ``companion.record.writer.log_channels`` (``/companion/cycle``,
``/companion/event``, ``/companion/servo_health``, ``/companion/config``, ``/companion/meta``,
``/tf``, ``/scene``, and the binary ``/companion/diag``), same schemas, same messages (JSON, and
protobuf on ``/companion/diag``), same time stamps as the MCAP file: the
writer hands every message it writes to `LiveView.tap` (``FlightLogWriter(tap=...)``), in its
own thread (never the control thread). The one-off ``/companion/config`` and
``/companion/meta`` messages are kept and sent again to each client that subscribes later.
Foxglove's server queues at most ``BACKLOG`` messages per client and drops the oldest for a
slow one; ``log`` never waits for a client.

Where: a WebSocket server on ``status.live_host``:``status.live_port`` (default
127.0.0.1:8765: this machine only; over SSH, ``ssh -L 8765:127.0.0.1:8765 pi@drone`` and open
``ws://localhost:8765`` in Foxglove). Started by ``companion run`` only with ``status.live``
or ``--live``.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # types only: foxglove is imported when a LiveView is made
    from foxglove.websocket import WebSocketServer

from companion.record.writer import TOPIC_CONFIG, TOPIC_META, log_channels

BACKLOG = 1024
"""Messages queued per client before the oldest is dropped."""
_LATCHED = (TOPIC_CONFIG, TOPIC_META)


class LiveView:
    """A Foxglove WebSocket server with the flight log's channels (see the module docstring).

    Parameters
    ----------
    host : str
        Address to bind (``"127.0.0.1"``: this machine only).
    port : int
        TCP port (0: any free one; `port` tells which).
    name : str
        Server name shown by Foxglove.

    Attributes
    ----------
    port : int
        The port it listens on.
    url : str
        ``ws://HOST:PORT``.
    sent : int
        Messages handed to the server.

    Raises
    ------
    ImportError
        Without the ``live`` extra.
    RuntimeError
        If the server cannot bind (the port is taken).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "aerial-companion") -> None:
        import foxglove

        self._context = foxglove.Context()  # its own: nothing else logs to these channels
        self.channels: dict[str, Any] = {}
        for ch in log_channels():
            fox_schema = foxglove.Schema(name=ch.schema_name, encoding=ch.schema_encoding, data=ch.schema_data)
            self.channels[ch.topic] = foxglove.Channel(
                ch.topic,
                schema=fox_schema,
                message_encoding=ch.message_encoding,
                context=self._context,
                metadata=ch.metadata,
            )
        self._latched: dict[str, tuple[int, bytes]] = {}
        self._resend = threading.Event()
        self.sent = 0
        self._server: WebSocketServer | None = foxglove.start_server(
            name=name,
            host=host,
            port=port,
            context=self._context,
            server_listener=_Listener(self),  # type: ignore[arg-type]  # implements 2 of its callbacks
            message_backlog_size=BACKLOG,
        )
        self.host = host
        self.port = self._server.port
        self.url = f"ws://{host}:{self.port}"

    def tap(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One message of the log (``FlightLogWriter(tap=live.tap)``); never waits for a client."""
        if topic in _LATCHED:
            self._latched[topic] = (log_time_ns, data)
        if self._resend.is_set():  # a client subscribed since: the one-off messages once more
            self._resend.clear()
            for t, (stamp, latched) in list(self._latched.items()):
                if t != topic:
                    self.channels[t].log(latched, log_time=stamp)
        channel = self.channels.get(topic)
        if channel is not None:
            channel.log(data, log_time=log_time_ns)
            self.sent += 1

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        if self._server is not None:
            self._server.stop()
            self._server = None


class _Listener:
    """foxglove's ServerListener: a new subscription to a one-off channel asks for a resend.

    Called from the server's thread; it only sets a flag (no logging from inside the callback).
    """

    def __init__(self, view: LiveView) -> None:
        self._view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic in _LATCHED:
            self._view._resend.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None
