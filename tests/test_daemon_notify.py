"""sd_notify without libsystemd: the datagrams systemd would see, and silence when not under systemd."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from smad.daemon.notify import Notifier, watchdog_interval_s


def _listener(address: str | bytes) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(2.0)
    return sock


def test_ready_watchdog_status_stopping(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "notify"
    systemd = _listener(str(path))
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    n = Notifier()
    assert n.enabled
    assert n.ready("first good control period")
    assert systemd.recv(4096) == b"READY=1\nSTATUS=first good control period"
    assert n.watchdog()
    assert systemd.recv(4096) == b"WATCHDOG=1"
    assert n.status("MAINTAIN")
    assert systemd.recv(4096) == b"STATUS=MAINTAIN"
    assert n.stopping()
    assert systemd.recv(4096) == b"STOPPING=1"
    n.close()
    systemd.close()


def test_abstract_namespace_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    name = f"smad-test-notify-{os.getpid()}"
    systemd = _listener(b"\0" + name.encode())
    n = Notifier(f"@{name}")
    assert n.watchdog()
    assert systemd.recv(4096) == b"WATCHDOG=1"
    systemd.close()


def test_no_systemd_is_a_silent_no_op(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert not Notifier().enabled and Notifier().ready() is False
    assert Notifier("relative/path").watchdog() is False
    # systemd went away: the send fails, returns False, never raises into the control loop.
    gone = Notifier(str(tmp_path / "vanished"))
    assert gone.watchdog() is False and gone.watchdog() is False


def test_full_receive_queue_does_not_block(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    systemd = _listener(str(path))            # never reads
    n = Notifier(str(path))
    results = [n.watchdog() for _ in range(5000)]
    assert results[0] is True and results[-1] is False   # the queue filled; later pings are skipped
    systemd.close()


def test_watchdog_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == 2.0
    monkeypatch.setenv("WATCHDOG_PID", "1")          # meant for another process
    assert watchdog_interval_s() is None
    monkeypatch.delenv("WATCHDOG_PID")
    monkeypatch.setenv("WATCHDOG_USEC", "junk")
    assert watchdog_interval_s() is None
    monkeypatch.delenv("WATCHDOG_USEC")
    assert watchdog_interval_s() is None
