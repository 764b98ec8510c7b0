"""sd_notify(3) without libsystemd: READY=1, WATCHDOG=1, STOPPING=1, STATUS=... over $NOTIFY_SOCKET.

systemd hands a Type=notify service the path of a datagram socket in $NOTIFY_SOCKET ("@name" is
Linux's abstract namespace). Without that variable (CLI use, tests, `smad run` by hand) every
call is a no-op that returns False.

WATCHDOG=1 is sent from the control loop itself, so a send must never block it: the socket is
non-blocking, and a full receive queue just means this ping is skipped (the next one, a period
later, goes through long before WatchdogSec expires).
"""

from __future__ import annotations

import os
import socket
import threading


class Notifier:
    """One datagram socket to systemd, opened on first use. Thread-safe; never blocks."""

    def __init__(self, address: str | None = None) -> None:
        raw = os.environ.get("NOTIFY_SOCKET", "") if address is None else address
        self._address: str | bytes | None = None
        if raw.startswith("@"):
            self._address = b"\0" + raw[1:].encode()
        elif raw.startswith("/"):
            self._address = raw
        # Anything else (unset, relative, vsock: addresses) is not something we can reach.
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def send(self, *fields: str) -> bool:
        """Send `KEY=VALUE` fields in one datagram; True when systemd's socket accepted it."""
        if self._address is None:
            return False
        payload = "\n".join(fields).encode()
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                    self._sock.setblocking(False)
                self._sock.sendto(payload, self._address)
                return True
            except BlockingIOError:
                return False
            except OSError:
                # systemd restarted or the socket went away: reopen on the next call.
                if self._sock is not None:
                    self._sock.close()
                self._sock = None
                return False

    def ready(self, status: str | None = None) -> bool:
        fields = ["READY=1"]
        if status:
            fields.append(f"STATUS={status}")
        return self.send(*fields)

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        fields = ["STOPPING=1"]
        if status:
            fields.append(f"STATUS={status}")
        return self.send(*fields)

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


def watchdog_interval_s() -> float | None:
    """WatchdogSec as seen by this process, or None when systemd does not watch it.

    systemd sets WATCHDOG_USEC (and WATCHDOG_PID, which must be us). Ping at least twice per
    interval; the control loop pinging every period (40 ms) is far inside any sane WatchdogSec.
    """
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


__all__ = ["Notifier", "watchdog_interval_s"]
