"""Where the API socket lives, for the daemon that binds it and for the CLI that looks for it.

`daemon.socket_path` in the config wins when set; then $SMAD_SOCKET. Otherwise the daemon uses
  $RUNTIME_DIRECTORY/smad.sock      under systemd (RuntimeDirectory=smad gives /run/smad)
  /run/smad/smad.sock               when run as root by hand
  $XDG_RUNTIME_DIR/smad/smad.sock   for an engineer running `smad run` in a session
  /tmp/smad-$UID/smad.sock          otherwise
and a client tries its own user's path first, then the system service's /run/smad/smad.sock.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Mapping
from pathlib import Path

SYSTEM_SOCKET = Path("/run/smad/smad.sock")
SOCKET_NAME = "smad.sock"


class SocketPathError(OSError):
    """The socket's directory is missing, unsafe or not ours."""


def _env_path(env: Mapping[str, str]) -> Path | None:
    value = env.get("SMAD_SOCKET", "").strip()
    return Path(value).expanduser() if value else None


def _user_socket(env: Mapping[str, str]) -> Path:
    runtime = env.get("XDG_RUNTIME_DIR", "").strip()
    if runtime:
        return Path(runtime) / "smad" / SOCKET_NAME
    return Path(f"/tmp/smad-{os.getuid()}") / SOCKET_NAME


def server_socket_path(configured: str = "", env: Mapping[str, str] | None = None) -> Path:
    """The path the daemon binds."""
    env = os.environ if env is None else env
    if configured:
        return Path(configured).expanduser()
    from_env = _env_path(env)
    if from_env is not None:
        return from_env
    runtime_dirs = env.get("RUNTIME_DIRECTORY", "").strip()
    if runtime_dirs:
        # systemd lists one directory per RuntimeDirectory= entry, colon-separated.
        return Path(runtime_dirs.split(":")[0]) / SOCKET_NAME
    if os.geteuid() == 0:
        return SYSTEM_SOCKET
    return _user_socket(env)


def client_socket_candidates(configured: str = "", env: Mapping[str, str] | None = None) -> list[Path]:
    """The paths a client tries, in order; an explicit path (config or $SMAD_SOCKET) is the only one."""
    env = os.environ if env is None else env
    if configured:
        return [Path(configured).expanduser()]
    from_env = _env_path(env)
    if from_env is not None:
        return [from_env]
    out: list[Path] = []
    for path in (server_socket_path("", {k: v for k, v in env.items() if k != "RUNTIME_DIRECTORY"}),
                 SYSTEM_SOCKET):
        if path not in out:
            out.append(path)
    return out


def ensure_socket_dir(path: Path, group_id: int | None = None) -> None:
    """Create the socket's directory (0750) if missing; refuse a directory others could tamper with.

    A shared /tmp is the case that matters: someone else could pre-create /tmp/smad-$UID and
    swap our socket for theirs, so a directory we did not create must be ours and not writable
    by group or others (systemd's /run/smad, 0750 smad:smad, passes).
    """
    parent = path.parent
    try:
        info = os.lstat(parent)
    except FileNotFoundError:
        parent.mkdir(parents=True, mode=0o750, exist_ok=True)
        if group_id is not None:
            os.chown(parent, -1, group_id)
        info = os.lstat(parent)
    if not stat.S_ISDIR(info.st_mode):
        raise SocketPathError(f"{parent}: not a directory (a symlink or file is there)")
    if info.st_uid != os.geteuid() and info.st_uid != 0:
        raise SocketPathError(f"{parent}: owned by uid {info.st_uid}, not by us (uid {os.geteuid()})")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not info.st_mode & stat.S_ISVTX:
        raise SocketPathError(f"{parent}: writable by group or others (mode {stat.filemode(info.st_mode)})")


__all__ = [
    "SYSTEM_SOCKET",
    "SocketPathError",
    "client_socket_candidates",
    "ensure_socket_dir",
    "server_socket_path",
]
