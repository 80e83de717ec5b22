"""The Foxglove live stream: a test's log topics, served while it runs (docs/live.md).

The logger process owns it (:mod:`rtht.rt.logger`): the rig file's ``live`` section
(:class:`rtht.config.LiveConfig`) makes each test's logger start a Foxglove WebSocket server
(the ``foxglove-sdk`` package) and publish, beside the MCAP it writes, the same topics with
the same schemas and the same CDR payloads: ``/rtht/cycle``, ``/rtht/model``, ``/rtht/sim``
(with truth) every ``every``-th record, and every ``/rtht/events`` message. A client decodes a
live message exactly as it decodes the log's message with the same ``seq``.

Nothing here can hold the logger up: ``foxglove-sdk``'s server runs in its own threads (a
tokio runtime), and :meth:`LiveStream.record` only queues each message for each subscribed
client; a client that falls behind loses its oldest queued messages (``send_lossy`` in the
SDK: a bounded queue per client, ``message_backlog_size``), it never makes a ``log`` call
wait. A client that dies is dropped by the server's threads.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, TextIO

from rtht.config import LiveConfig
from rtht.errors import RthtError
from rtht.log.schema import (
    LOG_SCHEMA,
    LOG_SCHEMA_NAME,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_MODEL,
    TOPIC_SIM,
    LogLayout,
    encode_event,
    format_event_message,
    loads_bounded,
)

__all__ = ["EVENT_STARTED", "EVENT_WARNING", "LiveError", "LiveStream", "decimation", "live_config"]

#: The log's event when the server is up (details: host, port, url, rate_hz, every).
EVENT_STARTED = "live.started"
#: The log's event when it could not start (details: host, port, error); the test goes on.
EVENT_WARNING = "warning.live"

SERVER_NAME = "rtht"
BACKLOG_S = 1.0  # each client's queue holds at least this long of the stream (or 1024 messages)
_MIN_BACKLOG = 1024  # foxglove-sdk's default

#: foxglove-sdk logs through Python logging under this name (a client's every bad message, every
#: failed handshake: one line each, 1500 a second from one misbehaving client).
SDK_LOGGER = "foxglove"
SDK_LINES = 5  #: lines shown per kind (logger and level) per interval; the rest are counted
SDK_INTERVAL_S = 10.0


class RateLimitedLines(logging.Handler):
    """The SDK's log lines, to ``stream``, at most ``lines`` per kind (logger name and level)
    per ``interval_s``: the others are counted and said once, ``N similar messages
    suppressed``, with the last of them, when the interval is over (at the kind's next line,
    or at :meth:`flush`). A flooding client costs the journal a few lines per interval."""

    def __init__(
        self,
        stream: TextIO | None = None,
        lines: int = SDK_LINES,
        interval_s: float = SDK_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(logging.WARNING)
        self.stream, self.lines, self.interval_s, self.clock = stream, lines, interval_s, clock
        self._kinds: dict[tuple[str, int], list[Any]] = {}  # [start, shown, suppressed, last]

    def _write(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            stream = self.stream or sys.stderr
            stream.write(text + "\n")
            stream.flush()

    def _suppressed(self, kind: tuple[str, int], state: list[Any]) -> None:
        if state[2]:
            span = self.clock() - state[0]
            self._write(
                f"rtht logger: {kind[0]}: {state[2]} similar messages suppressed in {span:.0f} s "
                f"(last: {state[3]})"
            )

    def emit(self, record: logging.LogRecord) -> None:
        kind, now = (record.name, record.levelno), self.clock()
        state = self._kinds.get(kind)
        if state is None or now - state[0] >= self.interval_s:
            if state is not None:
                self._suppressed(kind, state)
            state = self._kinds[kind] = [now, 0, 0, ""]
        text = record.getMessage().replace("\n", " ")
        if state[1] < self.lines:
            state[1] += 1
            self._write(f"rtht logger: {record.name} {record.levelname.lower()}: {text}")
        else:
            state[2] += 1
            state[3] = text

    def flush(self) -> None:
        """Say what is suppressed so far (the stream is closing)."""
        for kind, state in self._kinds.items():
            self._suppressed(kind, state)
            state[:] = [self.clock(), 0, 0, ""]


def _sdk_lines() -> RateLimitedLines:
    """The one rate-limited handler of the SDK's logger in this process (installed once)."""
    sdk = logging.getLogger(SDK_LOGGER)
    for h in sdk.handlers:
        if isinstance(h, RateLimitedLines):
            return h
    handler = RateLimitedLines()
    sdk.addHandler(handler)
    sdk.setLevel(logging.WARNING)
    sdk.propagate = False  # not also through the root logger (or logging's last resort)
    return handler


class LiveError(RthtError):
    """The live stream could not start (port in use, foxglove-sdk missing); the test goes on."""


def live_config(metadata: Mapping[str, str]) -> LiveConfig | None:
    """The rig's ``live`` section, from the log metadata the logger is given (the resolved rig
    file: ``rtht sim --realtime`` and ``rtht serve`` both pass it), or None when it has none."""
    try:
        section = loads_bounded(metadata["rig"], "metadata 'rig'").get("live")
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    return None if section is None else LiveConfig.model_validate(section)


def decimation(loop_rate_hz: float, rate_hz: float | None) -> int:
    """Publish every k-th record: k = loop rate / ``rate_hz`` rounded (at least 1); 1 for
    None (every record)."""
    if rate_hz is None or rate_hz >= loop_rate_hz:
        return 1
    return max(1, round(loop_rate_hz / rate_hz))


class LiveStream:
    """One test's Foxglove WebSocket server and its channels (start with :meth:`start`)."""

    def __init__(self, cfg: LiveConfig, layout: LogLayout, loop_rate_hz: float) -> None:
        import foxglove  # only a logger with a live section pays for the import

        self.cfg = cfg
        self._lines = _sdk_lines()
        self.every = decimation(loop_rate_hz, cfg.rate_hz)
        self.rate_hz = loop_rate_hz / self.every
        per_s = self.rate_hz * (3 if layout.sim is not None else 2)
        backlog = max(_MIN_BACKLOG, math.ceil(BACKLOG_S * per_s))
        # A context of its own: nothing else in the process (an MCAP sink) sees these channels.
        self._ctx = ctx = foxglove.Context()

        def channel(topic: str, name: str, text: str) -> foxglove.Channel:
            schema = foxglove.Schema(name=name, encoding=SCHEMA_ENCODING, data=text.encode())
            return foxglove.Channel(
                topic, message_encoding=MESSAGE_ENCODING, schema=schema, context=ctx
            )

        # The channels first: if the server cannot bind, nothing is left serving.
        self._cycle = channel(TOPIC_CYCLE, layout.cycle.schema_name, layout.cycle.text)
        self._model = channel(TOPIC_MODEL, layout.model.schema_name, layout.model.text)
        self._events = channel(TOPIC_EVENTS, LOG_SCHEMA_NAME, LOG_SCHEMA)
        self._sim = None
        if layout.sim is not None:
            self._sim = channel(TOPIC_SIM, layout.sim.schema_name, layout.sim.text)
        try:
            self._server = foxglove.start_server(
                name=SERVER_NAME,
                host=cfg.host,
                port=cfg.port,
                context=ctx,
                message_backlog_size=backlog,
            )
        except (RuntimeError, OSError, ValueError) as exc:  # FoxgloveError: bind failed
            raise LiveError(str(exc).replace("FoxgloveError: ", "")) from None
        self.port: int = self._server.port
        self.sent = 0  # records published (each: its cycle, model and sim messages)
        self.error: str | None = None  # set when publishing failed: the stream is then off
        self._closed = False

    @classmethod
    def start(cls, cfg: LiveConfig, layout: LogLayout, loop_rate_hz: float) -> LiveStream:
        """Bind and serve; LiveError (with the reason) if it cannot."""
        try:
            return cls(cfg, layout, loop_rate_hz)
        except ImportError as exc:
            raise LiveError(f"foxglove-sdk is not installed ({exc})") from None
        except LiveError:
            raise
        except Exception as exc:  # whatever the SDK raises: the log goes on without it
            raise LiveError(f"{type(exc).__name__}: {exc}") from None

    @property
    def url(self) -> str:
        host = self.cfg.host
        return f"ws://{f'[{host}]' if ':' in host else host}:{self.port}"

    def details(self) -> dict[str, Any]:
        """What the ``live.started`` event says."""
        return {
            "host": self.cfg.host,
            "port": self.port,
            "url": self.url,
            "rate_hz": self.rate_hz,
            "every": self.every,
        }

    def record(self, log_time_ns: int, cycle: Any, model: Any, sim: Any) -> None:
        """Publish one record's payloads (bytes-like views of the ring slot: copied here, so
        the slot may be released once this returns). A failure turns the stream off and
        sets :attr:`error`; it never reaches the logger."""
        try:
            self._cycle.log(bytes(cycle), log_time=log_time_ns)
            self._model.log(bytes(model), log_time=log_time_ns)
            if self._sim is not None:
                self._sim.log(bytes(sim), log_time=log_time_ns)
        except Exception as exc:
            self._fail(exc)
            return
        self.sent += 1

    def event(
        self,
        log_time_ns: int,
        level: int,
        name: str,
        message: str,
        details: dict[str, Any] | None = None,
    ) -> None:
        """Publish one ``/rtht/events`` message, encoded as the log writer encodes it."""
        payload = encode_event(log_time_ns, level, name, format_event_message(message, details))
        try:
            self._events.log(payload, log_time=log_time_ns)
        except Exception as exc:
            self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        self.record = self.event = _ignore  # type: ignore[method-assign]

    def close(self) -> None:
        """Stop the server (its clients see the connection close). Safe to call twice; never
        raises (the log is closed after it)."""
        if self._closed:
            return
        self._closed = True
        for ch in (self._cycle, self._model, self._sim, self._events):
            if ch is not None:
                with contextlib.suppress(Exception):
                    ch.close()
        with contextlib.suppress(Exception):
            self._server.stop()
        self._lines.flush()


def _ignore(*args: Any, **kw: Any) -> None:
    return None
