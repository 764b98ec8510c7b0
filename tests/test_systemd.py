"""systemd/smad.service: verifies cleanly and keeps its sandbox.

Needs `systemd-analyze` (Debian package `systemd`); skipped, saying so, when it is missing.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent.parent / "systemd" / "smad.service"
EXEC_START = "ExecStart=/usr/local/bin/smad run --config /etc/smad/smad.yaml"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")

pytestmark = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None, reason="systemd-analyze not installed (apt-get install systemd)"
)

# Threshold 2.0 (systemd calls <= 2.0 "OK"): the unit scores 1.6, and the rest of the exposure
# is what an RT hardware daemon cannot give up. Any check failing that is not in this list fails
# the test, so loosening the sandbox has to be argued here.
ALLOWED_FAILURES = {
    # SCHED_FIFO and mlockall: runtime.rt_priority, runtime.lock_memory
    "AmbientCapabilities=": "CAP_SYS_NICE/CAP_IPC_LOCK for the daemon user",
    "CapabilityBoundingSet=~CAP_SYS_(NICE|RESOURCE)": "SCHED_FIFO for the control thread",
    "CapabilityBoundingSet=~CAP_IPC_LOCK": "mlockall against page faults in the loop",
    "RestrictRealtime=": "SCHED_FIFO",
    "SystemCallFilter=~@resources": "sched_setscheduler/sched_setaffinity are in @resources",
    # hardware
    "PrivateDevices=": "serial board on hot-plugged /dev/ttyUSB*/ttyACM*",
    "DeviceAllow=": "char-ttyUSB, char-ttyACM (+ char-rtc:r that ProtectClock adds)",
    "SupplementaryGroups=": "dialout owns the serial ttys",
    "PrivateNetwork=": "SocketCAN interfaces live in the host network namespace",
    "RestrictAddressFamilies=~…": "AF_CAN counts as 'exotic'",
    "RestrictAddressFamilies=~AF_UNIX": "the API socket, journald, sd_notify",
    "PrivateUsers=": "a user namespace would void the capabilities above",
    "RootDirectory=/RootImage=": "runs the installed Python, not an image",
    "UMask=": "recordings are group-readable for the engineers (UMask=0027)",
}
THRESHOLD = 2.0


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert SYSTEMD_ANALYZE is not None
    # A fixed UTF-8 locale: the report's wording must not depend on the CI machine's LANG.
    env = {**os.environ, "LC_ALL": "C.UTF-8", "SYSTEMD_COLORS": "0"}
    return subprocess.run([SYSTEMD_ANALYZE, *args], capture_output=True, text=True, timeout=60,
                          check=False, env=env)


def test_verify_prints_nothing(tmp_path: Path) -> None:
    text = UNIT.read_text()
    assert [ln for ln in text.splitlines() if ln.startswith("ExecStart")] == [EXEC_START]
    # verify insists that the executable exists. Point exactly that path at a stand-in and
    # change nothing else, so what is verified is the real file's content.
    stand_in = tmp_path / "bin" / "smad"
    stand_in.parent.mkdir()
    stand_in.write_text("#!/bin/sh\nexit 0\n")
    stand_in.chmod(0o755)
    copy = tmp_path / "smad.service"
    copy.write_text(text.replace(EXEC_START, EXEC_START.replace("/usr/local/bin/smad", str(stand_in))))
    changed = [(a, b) for a, b in zip(text.splitlines(), copy.read_text().splitlines(), strict=True) if a != b]
    assert len(changed) == 1
    proc = _analyze("verify", str(copy))
    assert proc.stderr == "", proc.stderr
    assert proc.returncode == 0


def test_security_exposure() -> None:
    proc = _analyze("security", "--offline=yes", str(UNIT))
    assert proc.returncode == 0, proc.stderr
    match = re.search(r"Overall exposure level for smad\.service: (\d+\.\d+)", proc.stdout)
    assert match, proc.stdout[-500:]
    exposure = float(match.group(1))
    checks = json.loads(_analyze("security", "--offline=yes", "--json=short", str(UNIT)).stdout)
    failing = {c["name"] for c in checks if c["set"] is False}
    unexpected = sorted(failing - ALLOWED_FAILURES.keys())
    assert not unexpected, f"sandbox checks newly failing: {unexpected}"
    assert exposure <= THRESHOLD, f"exposure {exposure} > {THRESHOLD}"


def test_unit_essentials() -> None:
    settings = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            key, value = line.split("=", 1)
            settings.setdefault(key, []).append(value)
    assert settings["Type"] == ["notify"] and settings["NotifyAccess"] == ["main"]
    assert settings["Restart"] == ["on-failure"] and "WatchdogSec" in settings
    assert settings["User"] == ["smad"] and settings["RuntimeDirectory"] == ["smad"]
    assert settings["StateDirectory"] == ["smad"]
    assert settings["RestrictAddressFamilies"] == ["AF_UNIX AF_CAN"]   # no TCP listener is possible
    assert settings["AmbientCapabilities"] == ["CAP_SYS_NICE CAP_IPC_LOCK"]
