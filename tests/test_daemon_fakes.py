"""Shared pieces of the daemon tests: a fake DaemonCore, a running server, a raw line client.

No tests here; the other test_daemon_*.py files import from this module.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from smad.daemon.core import BAD_VALUE, WRONG_STATE, CommandError
from smad.daemon.server import ApiServer, ServerLimits

# A tiny version of the priming state machine: enough to tell refused from accepted commands.
ALLOWED = {
    "arm": ({"IDLE"}, "PREHEAT"),
    "actuate": ({"PREHEAT", "MAINTAIN"}, "ACTUATE"),
    "release": ({"PREHEAT", "MAINTAIN", "ACTUATE"}, "COOLDOWN"),
    "fault-clear": ({"FAULT"}, "IDLE"),
}


class FakeCore:
    """Implements the DaemonCore protocol; records every call that reached it."""

    def __init__(self) -> None:
        self.state = "IDLE"
        self.params: dict[str, Any] = {"controller.k_e": 8.0, "controller.t_buffer_c": 5.0}
        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.recording: str | None = None
        self.explode = False
        self.on_shutdown: Any = None
        self._lock = threading.Lock()

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {
                "state": self.state,
                "controller": "priming",
                "t_s": 12.5,
                "tamb_c": 20.25,
                "resistance_ohm": float("nan"),   # must travel as null
                "t_est_c": 21.0,
                "t_ref_c": 20.0,
                "duty": 0.0,
                "fault": None,
                "recording": self.recording,
                "params": dict(self.params),
                "loop": {"periods": 312, "overruns": 0, "late_windows": 1, "lateness_us": 140.0,
                         "compute_us": 850.0, "samples_lost": 0},
                "loop_summary": {"periods": 312, "lateness_p50_us": 120.0, "lateness_p99_us": 400.0,
                                 "lateness_max_us": 900.0, "compute_mean_us": 800.0, "compute_max_us": 2100.0},
                "recording_stats": None if self.recording is None else {
                    "written": {"periods": 10, "samples": 2000, "events": 1},
                    "dropped": {"periods": 0, "samples": 0, "events": 0}},
            }

    def command(self, name: str, args: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            self.calls.append((name, args))
            if self.explode:
                raise RuntimeError("simulated bug in the core")
            if name in ALLOWED:
                allowed, target = ALLOWED[name]
                if self.state not in allowed:
                    raise CommandError(WRONG_STATE, f"{name} is not allowed in {self.state}")
                self.state = target
                return {"state": self.state}
            if name == "set":
                key, value = args["key"], args["value"]
                if key not in self.params:
                    raise CommandError(BAD_VALUE, f"{key} is not a runtime-settable key")
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    raise CommandError(BAD_VALUE, f"{key} needs a number")
                self.params[key] = float(value)
                return {"key": key, "value": self.params[key]}
            if name == "record-start":
                if self.recording:
                    raise CommandError(WRONG_STATE, "already recording")
                self.recording = f"/tmp/smad-{args.get('label', 'x')}.h5"
                return {"path": self.recording}
            if name == "record-stop":
                if not self.recording:
                    raise CommandError(WRONG_STATE, "not recording")
                path, self.recording = self.recording, None
                return {"path": path}
            if name == "shutdown":
                if self.on_shutdown is not None:
                    # As the runtime will: answer first, stop the server a moment later.
                    threading.Timer(0.05, self.on_shutdown).start()
                return {"message": "shutting down"}
            raise AssertionError(f"server passed an unvalidated command {name!r}")


@contextlib.contextmanager
def serve(tmp_path: Path, core: FakeCore | None = None, **limits: Any) -> Iterator[tuple[ApiServer, FakeCore]]:
    core = core or FakeCore()
    server = ApiServer(core, tmp_path / "run" / "smad.sock", limits=ServerLimits(**limits))
    server.start()
    try:
        yield server, core
    finally:
        server.stop()


class Raw:
    """A bare socket speaking lines: for hostile input and protocol details."""

    def __init__(self, path: Path, timeout_s: float = 5.0) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.sock.connect(str(path))
        self.buf = bytearray()

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def request(self, obj: dict[str, Any]) -> dict[str, Any]:
        self.send(json.dumps(obj).encode() + b"\n")
        return self.line()

    def line(self, timeout_s: float = 5.0) -> dict[str, Any]:
        raw = self.raw_line(timeout_s)
        if raw is None:
            raise EOFError("connection closed")
        return json.loads(raw)

    def raw_line(self, timeout_s: float = 5.0) -> bytes | None:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self.buf:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = self.sock.recv(65536)
            if not chunk:
                return None
            self.buf += chunk
        i = self.buf.index(b"\n")
        out = bytes(self.buf[:i])
        del self.buf[: i + 1]
        return out

    def until_id(self, req_id: Any, timeout_s: float = 5.0) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """Read until the reply with this id; also return what came before it."""
        before = []
        while True:
            msg = self.line(timeout_s)
            if msg.get("id") == req_id and "stream" not in msg:
                return msg, before
            before.append(msg)

    def close(self) -> None:
        self.sock.close()
