"""The Unix-socket API server with a fake core: protocol, errors, stream, limits, socket hygiene."""

from __future__ import annotations

import grp
import json
import os
import socket
import stat
import threading
import time
from pathlib import Path

import pytest
from test_daemon_fakes import FakeCore, Raw, serve

from smad.daemon.server import ApiServer, ServerError, ServerLimits, encode, server_from_config


def test_commands_change_state_and_refusals_change_nothing(tmp_path: Path) -> None:
    with serve(tmp_path) as (server, core):
        c = Raw(server.path)
        assert c.request({"id": 1, "cmd": "arm"}) == {"id": 1, "ok": True, "result": {"state": "PREHEAT"}}
        refused = c.request({"id": "two", "cmd": "arm", "args": {}})
        assert refused["id"] == "two" and refused["ok"] is False
        assert refused["error"] == {"code": "wrong_state", "message": "arm is not allowed in PREHEAT"}
        assert core.state == "PREHEAT"
        assert c.request({"id": 3, "cmd": "actuate"})["result"] == {"state": "ACTUATE"}
        assert c.request({"id": 4, "cmd": "release"})["result"] == {"state": "COOLDOWN"}
        ok = c.request({"id": 5, "cmd": "set", "args": {"key": "controller.k_e", "value": 10}})
        assert ok["result"] == {"key": "controller.k_e", "value": 10.0}
        bad = c.request({"id": 6, "cmd": "set", "args": {"key": "plant.wire.length_m", "value": 1}})
        assert bad["error"]["code"] == "bad_value"
        assert core.params["controller.k_e"] == 10.0
        status = c.request({"id": 7, "cmd": "status"})["result"]
        assert status["state"] == "COOLDOWN"
        assert status["resistance_ohm"] is None          # NaN is not JSON: sent as null
        assert status["api"]["socket"] == str(server.path)
        assert c.request({"cmd": "ping"})["result"]["pong"] is True
        c.close()


@pytest.mark.parametrize(
    ("request_obj", "code", "fragment"),
    [
        ({"id": 1, "cmd": "fly"}, "unknown_command", "unknown command 'fly'"),
        ({"id": 1}, "bad_request", "'cmd' must be a non-empty string"),
        ({"id": 1, "cmd": 7}, "bad_request", "'cmd' must be"),
        ({"id": 1, "cmd": "arm", "args": []}, "bad_request", "'args' must be an object"),
        ({"id": 1, "cmd": "arm", "args": {"now": True}}, "bad_request", "unexpected argument(s) now"),
        ({"id": 1, "cmd": "set", "args": {"key": "x"}}, "bad_request", "missing argument(s) value"),
        ({"id": 1, "cmd": "set", "args": {"key": "Bad Key", "value": 1}}, "bad_request", "dotted config key"),
        ({"id": 1, "cmd": "set", "args": {"key": "a.b", "value": {"x": 1}}}, "bad_request", "must be a number"),
        ({"id": 1, "cmd": "record-start", "args": {"label": "../etc"}}, "bad_request", "'label'"),
        ({"id": 1, "cmd": "arm", "extra": 1}, "bad_request", "unknown request key(s) extra"),
        ({"id": [1], "cmd": "arm"}, "bad_request", "'id' must be"),
        ({"id": True, "cmd": "arm"}, "bad_request", "'id' must be"),
    ],
)
def test_malformed_requests_are_refused_before_the_core(tmp_path: Path, request_obj, code, fragment) -> None:
    with serve(tmp_path) as (server, core):
        c = Raw(server.path)
        reply = c.request(request_obj)
        assert reply["ok"] is False and reply["error"]["code"] == code
        assert fragment in reply["error"]["message"]
        assert core.calls == [] and core.state == "IDLE"
        assert c.request({"id": 2, "cmd": "ping"})["ok"] is True
        c.close()


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        (b"\xff\xfe\x00garbage", "not valid UTF-8"),
        (b"{not json", "not valid JSON"),
        (b'{"cmd": "set", "args": {"key": "a.b", "value": NaN}}', "NaN is not valid JSON"),
        (b'{"cmd": "ping", "args": {"x": Infinity}}', "Infinity is not valid JSON"),
        (b"[1, 2, 3]", "must be a JSON object"),
        (b'"arm"', "must be a JSON object"),
        (b'{"cmd":"ping","args":{"a":' + b"[" * 20 + b"]" * 20 + b"}}", "nested deeper than 16"),
        (b'{"cmd":"ping","args":{"a":' + b"[" * 5000 + b"]" * 5000 + b"}}", "nested deeper than 16"),
    ],
)
def test_garbage_lines_get_errors_and_the_connection_survives(tmp_path: Path, line: bytes, fragment: str) -> None:
    with serve(tmp_path) as (server, core):
        c = Raw(server.path)
        c.send(line + b"\n")
        reply = c.line()
        assert reply["ok"] is False and reply["error"]["code"] == "bad_request"
        assert fragment in reply["error"]["message"]
        assert c.request({"id": 9, "cmd": "ping"})["id"] == 9
        assert core.calls == []
        c.close()


def test_huge_line_is_refused_and_the_connection_dropped(tmp_path: Path) -> None:
    with serve(tmp_path, max_line_bytes=4096) as (server, core):
        c = Raw(server.path)
        c.send(b'{"cmd":"arm","args":{"pad":"' + b"x" * 10000)   # no newline ever comes
        reply = c.line()
        assert reply["error"]["code"] == "line_too_long"
        assert c.raw_line() is None                                # then the server hangs up
        c.close()
        other = Raw(server.path)
        assert other.request({"id": 1, "cmd": "status"})["ok"] is True
        assert core.calls == []
        assert server.stats()["disconnected_for_abuse"] == 1


def test_pipelined_requests_are_answered_in_order(tmp_path: Path) -> None:
    with serve(tmp_path) as (server, _core):
        c = Raw(server.path)
        c.send(b"".join(json.dumps({"id": i, "cmd": "status"}).encode() + b"\n" for i in range(40)))
        assert [c.line()["id"] for _ in range(40)] == list(range(40))
        c.close()


def test_half_closed_client_gets_its_replies(tmp_path: Path) -> None:
    # `printf '{"cmd":"status"}' | nc -U smad.sock`: no trailing newline, write side shut.
    with serve(tmp_path) as (server, _core):
        c = Raw(server.path)
        c.send(b'{"id":1,"cmd":"arm"}\n{"id":2,"cmd":"status"}')
        c.sock.shutdown(socket.SHUT_WR)
        assert c.line()["result"] == {"state": "PREHEAT"}
        assert c.line()["result"]["state"] == "PREHEAT"
        assert c.raw_line() is None
        c.close()


def test_rate_limit_per_client(tmp_path: Path) -> None:
    with serve(tmp_path, client_rate_hz=1.0, client_burst=5) as (server, core):
        flood = Raw(server.path)
        flood.send(b"".join(json.dumps({"id": i, "cmd": "ping"}).encode() + b"\n" for i in range(30)))
        replies = [flood.line() for _ in range(30)]
        assert [r["id"] for r in replies] == list(range(30))
        limited = [r for r in replies if not r["ok"]]
        assert len(limited) >= 20
        assert all(r["error"]["code"] == "rate_limited" for r in limited)
        # Another client has its own budget.
        calm = Raw(server.path)
        assert calm.request({"id": "x", "cmd": "arm"})["ok"] is True
        assert core.state == "PREHEAT"
        flood.close()
        calm.close()


def test_too_many_clients(tmp_path: Path) -> None:
    with serve(tmp_path, max_clients=2) as (server, _core):
        a, b = Raw(server.path), Raw(server.path)
        assert a.request({"id": 1, "cmd": "ping"})["ok"] and b.request({"id": 1, "cmd": "ping"})["ok"]
        c = Raw(server.path)
        assert c.line()["error"]["code"] == "too_many_clients"
        assert c.raw_line() is None
        a.close()
        time.sleep(0.05)
        d = Raw(server.path)
        assert d.request({"id": 2, "cmd": "ping"})["ok"]
        for conn in (b, c, d):
            conn.close()


def test_core_exception_is_an_internal_error_not_a_dead_server(tmp_path: Path) -> None:
    with serve(tmp_path) as (server, core):
        core.explode = True
        c = Raw(server.path)
        reply = c.request({"id": 1, "cmd": "arm"})
        assert reply["error"]["code"] == "internal"
        assert "simulated bug" in reply["error"]["message"]
        core.explode = False
        assert c.request({"id": 2, "cmd": "arm"})["ok"] is True
        assert server.stats()["errors"]["internal"] == 1
        c.close()


def test_subscription_stream(tmp_path: Path) -> None:
    with serve(tmp_path) as (server, _core):
        server.publish({"state": "IDLE"})           # nobody subscribed: not even counted
        sub = Raw(server.path)
        assert sub.request({"id": "s", "cmd": "subscribe"})["result"] == {"subscribed": True}
        for k in range(5):
            server.publish({"state": "MAINTAIN", "period_index": k, "resistance_ohm": float("nan")})
        got = [sub.line() for _ in range(5)]
        assert [m["data"]["period_index"] for m in got] == list(range(5))
        assert [m["seq"] for m in got] == [1, 2, 3, 4, 5]
        assert all(m["stream"] == "state" and m["dropped"] == 0 for m in got)
        assert got[0]["data"]["resistance_ohm"] is None
        # Requests still work on a subscribed connection; replies are told apart by "id".
        sub.send(b'{"id": 42, "cmd": "status"}\n')
        server.publish({"state": "MAINTAIN", "period_index": 5})
        reply, _stream = sub.until_id(42)
        assert reply["ok"] is True
        sub.close()


def test_slow_subscriber_loses_lines_not_the_publisher(tmp_path: Path) -> None:
    with serve(tmp_path, subscriber_buffer_bytes=8192) as (server, _core):
        slow = Raw(server.path)
        slow.request({"id": 1, "cmd": "subscribe"})
        slow.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        fast = Raw(server.path)
        fast.request({"id": 1, "cmd": "subscribe"})
        state = {"state": "MAINTAIN", "pad": "x" * 2000}

        def publisher() -> None:
            for k in range(3000):
                server.publish({**state, "period_index": k})
                if k % 50 == 0:
                    time.sleep(0.002)   # let the fast reader keep up, as 25 Hz would

        received = []

        def reader() -> None:
            while True:
                msg = fast.line(timeout_s=2.0)
                received.append(msg)
                if msg["data"]["period_index"] == 2999:
                    return

        t_pub, t_read = threading.Thread(target=publisher), threading.Thread(target=reader)
        t_read.start()
        t_pub.start()
        t_pub.join(10.0)
        assert not t_pub.is_alive(), "publish() blocked behind a subscriber that does not read"
        t_read.join(10.0)
        stats = server.stats()
        assert stats["subscriber_dropped"] > 0
        # The slow one, reading now, gets what was buffered; the next line tells it how many it missed.
        seen = []
        while True:
            try:
                seen.append(slow.line(timeout_s=0.3))
            except (TimeoutError, OSError):
                break
        server.publish({**state, "period_index": 3000})
        last = slow.line()
        assert last["data"]["period_index"] == 3000
        assert last["dropped"] > 0
        assert last["dropped"] == last["seq"] - len(seen) - 1     # every line is delivered or counted
        assert received and received[-1]["data"]["period_index"] == 2999
        slow.close()
        fast.close()


def test_publish_counts_drops_when_the_server_thread_lags(tmp_path: Path) -> None:
    server = ApiServer(FakeCore(), tmp_path / "s.sock", limits=ServerLimits(publish_queue=4))
    server._n_subscribers = 1          # not started: nothing drains the queue
    for k in range(10):
        server.publish({"k": k})
    assert server.stats()["publish_dropped"] == 6


def test_socket_mode_group_and_cleanup(tmp_path: Path) -> None:
    group = grp.getgrgid(os.getgid()).gr_name
    old_umask = os.umask(0)            # a careless umask must not widen the socket
    try:
        server = ApiServer(FakeCore(), tmp_path / "d" / "smad.sock", group=group)
        server.start()
    finally:
        os.umask(old_umask)
    try:
        info = os.stat(server.path)
        assert stat.S_ISSOCK(info.st_mode)
        assert stat.S_IMODE(info.st_mode) == 0o660
        assert info.st_gid == os.getgid()
        assert stat.S_IMODE(os.stat(server.path.parent).st_mode) & 0o007 == 0
    finally:
        server.stop()
    assert not server.path.exists()


def test_unknown_group_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ServerError, match="no group named"):
        ApiServer(FakeCore(), tmp_path / "s.sock", group="no-such-group-smad").start()


def test_stale_socket_is_replaced_but_a_live_one_is_not(tmp_path: Path) -> None:
    path = tmp_path / "smad.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()                       # a daemon that died without cleaning up
    with serve_at(path) as server:
        with pytest.raises(ServerError, match="already listening"):
            ApiServer(FakeCore(), path).start()
        assert Raw(server.path).request({"id": 1, "cmd": "ping"})["ok"]
    (tmp_path / "file").write_text("not a socket")
    with pytest.raises(ServerError, match="not a socket"):
        ApiServer(FakeCore(), tmp_path / "file").start()
    assert (tmp_path / "file").read_text() == "not a socket"


class serve_at:
    def __init__(self, path: Path) -> None:
        self.server = ApiServer(FakeCore(), path)

    def __enter__(self) -> ApiServer:
        self.server.start()
        return self.server

    def __exit__(self, *exc: object) -> None:
        self.server.stop()


def test_shutdown_reply_arrives_before_the_server_stops(tmp_path: Path) -> None:
    core = FakeCore()
    server = ApiServer(core, tmp_path / "smad.sock")
    core.on_shutdown = server.stop
    server.start()
    c = Raw(server.path)
    assert c.request({"id": 1, "cmd": "shutdown"})["result"] == {"message": "shutting down"}
    assert c.raw_line(timeout_s=3.0) is None
    deadline = time.monotonic() + 3.0
    while server.path.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not server.path.exists()


def test_stop_from_inside_a_command_does_not_hang(tmp_path: Path) -> None:
    core = FakeCore()
    server = ApiServer(core, tmp_path / "smad.sock")
    core.on_shutdown = None
    original = core.command

    def stop_inline(name: str, args: dict) -> dict:
        server.stop()
        return original(name, args)

    core.command = stop_inline  # type: ignore[method-assign]
    server.start()
    c = Raw(server.path)
    c.send(b'{"id":1,"cmd":"arm"}\n')
    assert c.raw_line(timeout_s=3.0) is None      # torn down, no deadlock ...
    deadline = time.monotonic() + 3.0
    while not core.calls and time.monotonic() < deadline:
        time.sleep(0.01)
    assert core.state == "PREHEAT"                # ... and the command itself still ran


def test_server_from_config(tmp_path: Path) -> None:
    from smad.config import load_config

    cfg = load_config(overrides={"daemon.socket_path": str(tmp_path / "x.sock"), "daemon.socket_mode": "0600",
                                 "daemon.max_line_bytes": 2048})
    server = server_from_config(FakeCore(), cfg)
    assert server.path == tmp_path / "x.sock" and server.mode == 0o600
    assert server.limits.max_line_bytes == 2048
    server.start()
    try:
        assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o600
    finally:
        server.stop()


def test_encode_is_strict_json() -> None:
    import enum

    import numpy as np

    class S(enum.Enum):
        A = "A"

    line = encode({"a": float("inf"), "b": np.float64(1.5), "c": np.int32(3), "d": (1, 2), "e": S.A,
                   "f": np.array([1.0, np.nan]), "g": Path("/x")})
    assert json.loads(line) == {"a": None, "b": 1.5, "c": 3, "d": [1, 2], "e": "A", "f": [1.0, None], "g": "/x"}
