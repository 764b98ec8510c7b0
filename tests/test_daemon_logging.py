"""smad.logging: JSON lines for journald, console on a terminal, nothing blocks the caller."""

from __future__ import annotations

import io
import json
import logging
import threading
from collections.abc import Iterator

import pytest
import structlog

from smad import logging as smad_logging
from smad.logging import configure_logging, dropped_events, get_logger, shutdown_logging


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def restore() -> Iterator[None]:
    saved = structlog.get_config()
    level = logging.getLogger().level
    yield
    shutdown_logging()
    structlog.configure(**saved)
    logging.getLogger().setLevel(level)


def test_json_lines_when_not_a_tty(restore) -> None:
    out = io.StringIO()
    configure_logging("info", stream=out)
    log = get_logger("smad.test", run="r1")
    log.info("transition", from_state="IDLE", to_state="PREHEAT", t_s=2.0)
    log.debug("too detailed")
    logging.getLogger("h5py").warning("stdlib %s", "too")
    try:
        raise ValueError("bad wire")
    except ValueError:
        log.exception("fault", reason="r_sma out of range")
    shutdown_logging()
    events = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [e["event"] for e in events] == ["transition", "stdlib too", "fault"]
    first = events[0]
    assert first["level"] == "info" and first["logger"] == "smad.test" and first["run"] == "r1"
    assert first["to_state"] == "PREHEAT" and first["timestamp"].endswith("Z")
    assert events[1]["logger"] == "h5py" and events[1]["level"] == "warning"
    assert "ValueError: bad wire" in events[2]["exception"]


def test_console_on_a_tty(restore) -> None:
    out = _Tty()
    configure_logging("debug", stream=out)
    get_logger("smad.test").debug("hello", k_e=8)
    shutdown_logging()
    text = out.getvalue()
    assert "hello" in text and "k_e" in text and not text.lstrip().startswith("{")


def test_explicit_json_flag_and_bad_level(restore) -> None:
    out = _Tty()
    configure_logging("warning", json=True, stream=out)
    get_logger("x").warning("w")
    shutdown_logging()
    assert json.loads(out.getvalue())["event"] == "w"
    with pytest.raises(ValueError, match="not one of"):
        configure_logging("loud")


class _Stuck(io.StringIO):
    """A stderr that blocks, as a pipe to a stalled journald would."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()

    def write(self, s: str) -> int:
        self.gate.wait()
        return super().write(s)


def test_a_stuck_writer_never_blocks_the_caller(restore, monkeypatch) -> None:
    monkeypatch.setattr(smad_logging, "QUEUE_EVENTS", 50)
    out = _Stuck()
    configure_logging("info", json=True, stream=out)
    before = dropped_events()
    done = threading.Event()

    def control_thread() -> None:
        log = get_logger("smad.control")
        for k in range(500):
            log.info("period", k=k)
        done.set()

    t = threading.Thread(target=control_thread)
    t.start()
    assert done.wait(10.0), "logging blocked the caller"
    assert dropped_events() - before >= 400          # the queue held ~50, the rest were counted
    out.gate.set()
    t.join()
