"""Hostile input: whatever arrives on the socket, the server answers, changes nothing it should
not, and the next valid request on the same or a new connection still works."""

from __future__ import annotations

import json
import random
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_daemon_fakes import FakeCore, Raw, serve

from smad.daemon.core import ALL_COMMANDS, CORE_COMMANDS
from smad.daemon.server import ApiServer

SERVER_SIDE_CODES = {"bad_request", "unknown_command", "rate_limited", "line_too_long"}
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def running(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ApiServer, FakeCore]]:
    # Generous rate limits: this is about content, test_daemon_server covers floods.
    with serve(tmp_path_factory.mktemp("fuzz"), client_rate_hz=1e6, client_burst=10**6,
               max_line_bytes=8192) as pair:
        yield pair


def _check_reply(msg: dict[str, Any]) -> None:
    assert set(msg) in ({"id", "ok", "result"}, {"id", "ok", "error"})
    if msg["ok"] is False:
        assert isinstance(msg["error"]["code"], str) and isinstance(msg["error"]["message"], str)


def _still_works(server: ApiServer, conn: Raw) -> None:
    """The old connection answers a probe (or was dropped for a too-long line); a new one does."""
    seen: list[dict[str, Any]] = []
    try:
        conn.send(b'\n{"id": "probe", "cmd": "ping"}\n')
        while True:
            msg = conn.line()
            if msg.get("id") == "probe":
                assert msg["ok"] is True
                break
            _check_reply(msg)
            seen.append(msg)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        assert any(m["error"]["code"] == "line_too_long" for m in seen if not m["ok"]), seen
    conn.close()
    fresh = Raw(server.path)
    assert fresh.request({"id": 1, "cmd": "ping"})["ok"] is True
    fresh.close()


@FUZZ
@given(st.lists(
    st.binary(max_size=600)
    # Over the 8 KiB cap, from a seed: drawing that many bytes from hypothesis trips its health checks.
    | st.builds(lambda seed, n: random.Random(seed).randbytes(n).replace(b"\n", b"x"),
                st.integers(0, 2**32), st.integers(9000, 12000)),
    min_size=1, max_size=4,
))
def test_random_bytes(running: tuple[ApiServer, FakeCore], chunks: list[bytes]) -> None:
    server, core = running
    calls = len(core.calls)
    c = Raw(server.path)
    for chunk in chunks:
        c.send(chunk)      # even after a too-long line the server keeps reading (and discarding)
    _still_works(server, c)
    assert len(core.calls) == calls       # random bytes are never a command


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=25,
)
requests = st.fixed_dictionaries(
    {},
    optional={
        "id": st.none() | st.integers() | st.text(max_size=200) | json_values,
        "cmd": st.sampled_from(sorted(ALL_COMMANDS)) | st.text(max_size=70) | json_values,
        "args": json_values | st.dictionaries(st.sampled_from(["key", "value", "label", "x"]), json_values),
        "junk": json_values,
    },
)


@FUZZ
@given(st.lists(requests | json_values, min_size=1, max_size=6))
def test_random_json_requests(running: tuple[ApiServer, FakeCore], items: list[Any]) -> None:
    server, core = running
    core.state = "MAINTAIN"       # so shutdown/record etc. are the only things that could move it
    c = Raw(server.path)
    for item in items:
        calls = len(core.calls)
        c.send(json.dumps(item).encode() + b"\n")      # NaN/Infinity included: must be refused
        while True:
            msg = c.line()
            if "stream" not in msg:
                break
        _check_reply(msg)
        sent_id = item.get("id") if isinstance(item, dict) else None
        if msg["ok"]:
            assert isinstance(item, dict) and item["cmd"] in ALL_COMMANDS
            assert msg["id"] == sent_id
        elif msg["error"]["code"] in SERVER_SIDE_CODES:
            assert len(core.calls) == calls   # refused before it reached the core
        else:
            assert isinstance(item, dict) and item["cmd"] in CORE_COMMANDS
    _still_works(server, c)
