"""Structured logging for the daemon and the CLI: structlog in front, one writer thread behind.

Output is JSON lines when stderr is not a terminal (journald, pipes, CI) and structlog's
readable console renderer on a terminal. Both structlog loggers and plain stdlib `logging`
loggers (h5py, python-can, ...) come out in the same format.

Why a queue: the control thread logs transitions and faults, and a write to stderr can block
when journald is slow. So loggers only time-stamp the event and put it on a bounded queue;
rendering and writing happen in a listener thread. If the queue is full the event is dropped
and counted (`dropped_events()`) instead of stalling the caller.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import os
import queue
import sys
import threading
from typing import IO, Any

import structlog

LEVELS = ("debug", "info", "warning", "error", "critical")
QUEUE_EVENTS = 10_000

_lock = threading.Lock()
_listener: _Listener | None = None
_handler: logging.Handler | None = None
_dropped = 0


class _NonBlockingQueueHandler(logging.handlers.QueueHandler):
    """Enqueue the record untouched: the stock prepare() would render it in the caller's thread
    and flatten structlog's event dict to a string before the ProcessorFormatter sees it."""

    def prepare(self, record: logging.LogRecord) -> logging.LogRecord:
        return record

    def enqueue(self, record: logging.LogRecord) -> None:
        global _dropped
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            _dropped += 1


class _Listener(logging.handlers.QueueListener):
    """The stock stop() raises queue.Full when the queue is full and waits forever for a stuck
    stream; at exit we wait a bounded time for the backlog, then let the daemon thread go."""

    def stop(self, timeout_s: float = 2.0) -> None:
        if self._thread is None:
            return
        try:
            self.queue.put(self._sentinel, timeout=timeout_s)
        except queue.Full:
            pass
        else:
            self._thread.join(timeout_s)
        self._thread = None


def _capture_exc_info(_logger: Any, _name: str, event_dict: dict[str, Any]) -> dict[str, Any]:
    """log.exception() stores exc_info=True; resolve it here, in the thread that has the
    exception, because the listener thread that renders the event has none."""
    if event_dict.get("exc_info") is True:
        event_dict["exc_info"] = sys.exc_info()
    return event_dict


def _want_json(stream: IO[str]) -> bool:
    # journald sets JOURNAL_STREAM for a service's stderr; a pipe or file is not a TTY either.
    if os.environ.get("JOURNAL_STREAM"):
        return True
    try:
        return not stream.isatty()
    except (AttributeError, ValueError):
        return True


def configure_logging(level: str = "info", json: bool | None = None, stream: IO[str] | None = None) -> None:
    """Route structlog and stdlib logging to `stream` (default stderr) through a writer thread.

    level: one of LEVELS. json: True = JSON lines, False = console, None = JSON unless the
    stream is a TTY. Calling it again replaces the previous configuration.
    """
    global _listener, _handler
    if level not in LEVELS:
        raise ValueError(f"log level {level!r} is not one of {', '.join(LEVELS)}")
    out = stream if stream is not None else sys.stderr
    as_json = _want_json(out) if json is None else json

    # Run in the caller's thread: cheap, and the time stamp must be taken when the event happens.
    pre_chain: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.stdlib.add_log_level,
        structlog.stdlib.add_logger_name,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    renderer: Any = (
        structlog.processors.JSONRenderer(default=str)
        if as_json
        else structlog.dev.ConsoleRenderer(colors=_colors_ok(out))
    )
    render_chain: list[Any] = [structlog.stdlib.ProcessorFormatter.remove_processors_meta]
    if as_json:
        render_chain.append(structlog.processors.format_exc_info)  # one string; no locals leak
    render_chain.append(renderer)
    formatter = structlog.stdlib.ProcessorFormatter(foreign_pre_chain=pre_chain, processors=render_chain)
    writer = logging.StreamHandler(out)
    writer.setFormatter(formatter)

    with _lock:
        _stop_listener()
        q: queue.Queue[logging.LogRecord] = queue.Queue(maxsize=QUEUE_EVENTS)
        handler = _NonBlockingQueueHandler(q)
        root = logging.getLogger()
        root.addHandler(handler)
        root.setLevel(level.upper())
        listener = _Listener(q, writer, respect_handler_level=False)
        listener.start()
        _listener, _handler = listener, handler

    structlog.configure(
        processors=[
            structlog.stdlib.filter_by_level,
            *pre_chain,
            structlog.processors.StackInfoRenderer(),
            _capture_exc_info,
            structlog.stdlib.PositionalArgumentsFormatter(),
            structlog.stdlib.ProcessorFormatter.wrap_for_formatter,
        ],
        logger_factory=structlog.stdlib.LoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=False,
    )


def _colors_ok(stream: IO[str]) -> bool:
    try:
        return stream.isatty() and "NO_COLOR" not in os.environ
    except (AttributeError, ValueError):
        return False


def _stop_listener() -> None:
    """Flush what is queued and detach our handler. Caller holds _lock."""
    global _listener, _handler
    if _handler is not None:
        logging.getLogger().removeHandler(_handler)
        _handler = None
    if _listener is not None:
        _listener.stop()   # drains the queue before returning
        _listener = None


def shutdown_logging() -> None:
    """Write out everything queued. Registered with atexit; safe to call more than once."""
    with _lock:
        _stop_listener()


def dropped_events() -> int:
    """Log events dropped because the writer queue was full (reported in daemon status)."""
    return _dropped


def get_logger(name: str | None = None, **context: Any) -> Any:
    """A structlog logger, e.g. get_logger("smad.daemon").info("command", cmd="arm")."""
    log = structlog.get_logger(name)
    return log.bind(**context) if context else log


def _quiet_default() -> None:
    """Until configure_logging() runs (CLI commands, tests, library use), route structlog into
    stdlib logging: warnings and worse reach stderr through logging's last-resort handler, the
    rest is dropped, and nothing is ever printed to stdout, where CLI output goes."""
    if structlog.is_configured():
        return
    structlog.configure(
        processors=[
            structlog.stdlib.filter_by_level,
            structlog.stdlib.add_log_level,
            structlog.stdlib.add_logger_name,
            structlog.processors.format_exc_info,
            structlog.processors.KeyValueRenderer(key_order=["level", "logger", "event"]),
        ],
        logger_factory=structlog.stdlib.LoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=False,
    )


_quiet_default()
atexit.register(shutdown_logging)

__all__ = ["LEVELS", "configure_logging", "dropped_events", "get_logger", "shutdown_logging"]
