"""A small blocking client for the daemon's Unix-socket API (see smad/daemon/server.py).

Errors are typed so the CLI can say what is wrong and exit with a code that scripts can test:
DaemonNotRunning (no socket, or a stale one), DaemonPermissionDenied (socket exists, we may not
use it), CommandRefused (the daemon answered ok=false), ProtocolFailure (timeout, lost
connection, a reply that is not ours).
"""

from __future__ import annotations

import grp
import itertools
import json
import os
import socket
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from smad.daemon.paths import client_socket_candidates

MAX_REPLY_BYTES = 16 << 20
START_HINT = "Start it with `sudo systemctl start smad` (service) or `smad run --config FILE` (by hand)"


class ClientError(Exception):
    exit_code = 5


class DaemonNotRunning(ClientError):
    exit_code = 3


class DaemonPermissionDenied(ClientError):
    exit_code = 4


class ProtocolFailure(ClientError):
    exit_code = 5


class CommandRefused(ClientError):
    """The daemon refused the request; nothing was changed."""

    exit_code = 1

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{message} [{code}]")
        self.code = code
        self.message = message


def _group_hint(path: Path) -> str:
    for candidate in (path, path.parent):
        try:
            gid = os.stat(candidate).st_gid
        except OSError:
            continue
        try:
            name = grp.getgrgid(gid).gr_name
        except KeyError:
            name = str(gid)
        if name != "root":
            return (f"your user must be in group '{name}' "
                    f"(sudo usermod -aG {name} $USER, then log in again)")
    return "run as a user allowed to use the daemon (group smad)"


class Client:
    """One connection. Requests are answered in order; state lines of a subscription are
    delivered by subscribe() and skipped by request()."""

    def __init__(
        self,
        path: str | Path | None = None,
        *,
        candidates: Sequence[Path] | None = None,
        timeout_s: float = 5.0,
    ) -> None:
        if path is not None:
            self._candidates = [Path(path)]
        else:
            self._candidates = list(candidates) if candidates else client_socket_candidates()
        self.timeout_s = timeout_s
        self.path: Path | None = None
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._ids = itertools.count(1)

    # ------------------------------------------------------------------ connection

    def connect(self) -> Client:
        reasons: list[str] = []
        for path in self._candidates:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
            sock.settimeout(self.timeout_s)
            try:
                self._connect_retrying(sock, path)
            except FileNotFoundError:
                reasons.append(f"{path} does not exist")
            except ConnectionRefusedError:
                reasons.append(f"{path}: connection refused (a stale socket: the daemon is not running)")
            except PermissionError:
                sock.close()
                raise DaemonPermissionDenied(f"permission denied on {path}: {_group_hint(path)}") from None
            except OSError as exc:
                reasons.append(f"{path}: {exc.strerror or exc}")
            else:
                self._sock, self.path = sock, path
                return self
            sock.close()
        raise DaemonNotRunning("no smad daemon is running: " + "; ".join(reasons) + f". {START_HINT}")

    def _connect_retrying(self, sock: socket.socket, path: Path) -> None:
        # A Unix socket whose listen backlog is full (a flood of other clients) answers EAGAIN:
        # that daemon is alive and busy, so keep trying until the timeout rather than give up.
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                sock.connect(str(path))
                return
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.01)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Client:
        return self.connect() if self._sock is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ requests

    def request(self, cmd: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        """Send one request, return its result; CommandRefused when ok is false."""
        req_id = next(self._ids)
        self._send({"id": req_id, "cmd": cmd, "args": args or {}})
        deadline = time.monotonic() + self.timeout_s
        while True:
            msg = self._read_message(deadline, what=f"a reply to {cmd!r}")
            if "stream" in msg:
                continue
            if msg.get("id") != req_id:
                # A reply without our id: e.g. too_many_clients or line_too_long sent with id null.
                if msg.get("ok") is False and isinstance(msg.get("error"), dict):
                    raise CommandRefused(str(msg["error"].get("code")), str(msg["error"].get("message")))
                raise ProtocolFailure(f"unexpected message from the daemon: {str(msg)[:200]}")
            if msg.get("ok") is True:
                result = msg.get("result", {})
                return result if isinstance(result, dict) else {"value": result}
            error = msg.get("error") if isinstance(msg.get("error"), dict) else {}
            raise CommandRefused(str(error.get("code", "?")), str(error.get("message", "refused")))

    def subscribe(self, idle_timeout_s: float | None = None) -> Iterator[dict[str, Any]]:
        """Yield stream messages {"stream","seq","dropped","data"} until the daemon goes away.

        idle_timeout_s: raise ProtocolFailure if no state arrives for this long (default: the
        client timeout), i.e. the daemon is up but its control loop publishes nothing.
        """
        self.request("subscribe")
        idle = self.timeout_s if idle_timeout_s is None else idle_timeout_s
        while True:
            msg = self._read_message(time.monotonic() + idle, what="a state line")
            if msg.get("stream") == "state":
                yield msg

    # ------------------------------------------------------------------ wire

    def _send(self, obj: dict[str, Any]) -> None:
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        try:
            self._sock.sendall(json.dumps(obj, allow_nan=False).encode() + b"\n")
        except OSError as exc:
            raise ProtocolFailure(f"lost the connection to the daemon at {self.path}: {exc}") from None

    def _read_message(self, deadline: float, what: str) -> dict[str, Any]:
        assert self._sock is not None
        while True:
            newline = self._buf.find(b"\n")
            if newline >= 0:
                line = bytes(self._buf[:newline])
                del self._buf[: newline + 1]
                try:
                    msg = json.loads(line)
                except ValueError:
                    raise ProtocolFailure(f"the daemon sent invalid JSON: {line[:120]!r}") from None
                if not isinstance(msg, dict):
                    raise ProtocolFailure(f"the daemon sent a non-object: {line[:120]!r}")
                return msg
            if len(self._buf) > MAX_REPLY_BYTES:
                raise ProtocolFailure("the daemon sent a line longer than 16 MiB")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ProtocolFailure(f"no {what} from the daemon at {self.path} within the timeout")
            self._sock.settimeout(remaining)
            try:
                chunk = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError as exc:
                raise ProtocolFailure(f"lost the connection to the daemon at {self.path}: {exc}") from None
            if not chunk:
                raise ProtocolFailure(f"the daemon at {self.path} closed the connection")
            self._buf += chunk


__all__ = [
    "Client",
    "ClientError",
    "CommandRefused",
    "DaemonNotRunning",
    "DaemonPermissionDenied",
    "ProtocolFailure",
]
