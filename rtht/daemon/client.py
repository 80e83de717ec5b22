"""The client side of the control socket: one request, one reply (docs/daemon.md).

The e-stop's path: ``rtht estop`` imports this and the argument parser, nothing else, so this
module imports the standard library only (no numpy, scipy, pydantic, hal or rtht.config;
tests/test_cli.py checks it in a fresh process).
"""

from __future__ import annotations

import contextlib
import errno
import grp
import json
import os
import pwd
import socket
from typing import Any

from rtht.errors import RthtError

DEFAULT_SOCKET = "/run/rtht/rtht.sock"
MAX_REPLY = 1 << 22  # a status reply is a few kB; a peer that sends more is not the daemon


class ClientError(RthtError):
    """No daemon answering, or a reply that is not the protocol; one line."""


def default_socket() -> str:
    return os.environ.get("RTHT_SOCKET") or DEFAULT_SOCKET


def permission_hint(path: str, strerror: str) -> str:
    """Why a connect was refused with EACCES, and what to do: the socket is there (the daemon
    may well be running) and only its group's members may connect (docs/daemon.md)."""
    try:
        st = os.stat(path)
    except OSError as exc:  # a directory on the way that we may not search
        return f"{path}: {strerror}, and it cannot be looked at: {exc.strerror or exc}"
    try:
        entry = grp.getgrgid(st.st_gid)
        group, members = entry.gr_name, entry.gr_mem
    except KeyError:
        group, members = str(st.st_gid), []
    try:
        user = pwd.getpwuid(os.getuid()).pw_name
    except KeyError:
        user = str(os.getuid())
    head = (
        f"{path}: {strerror}: the socket exists (mode {st.st_mode & 0o777:04o}) and belongs to "
        f"group {group}"
    )
    if st.st_gid in (os.getegid(), *os.getgroups()):  # in it: the mode keeps the group out
        return f"{head}, which {user} is in, but its mode lets no group member connect"
    if user in members:  # added to the group after this session began
        return f"{head}; {user} was added to {group} after logging in: log in again"
    return f"{head}; join it: sudo usermod -aG {group} {user}, then log in again"


def request(path: str, req: dict[str, Any], timeout: float = 30.0) -> dict[str, Any]:
    """Send one JSON line and read one JSON line back."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout)
    try:
        try:
            sock.connect(path)
        except OSError as exc:
            if exc.errno == errno.EACCES:
                raise ClientError(permission_hint(path, exc.strerror or str(exc))) from None
            raise ClientError(f"no daemon at {path}: {exc.strerror or exc}") from None
        buf = bytearray()
        try:
            # Refused at once (permission, too many clients): the send may fail, but the
            # daemon's one-line reason is queued for us to read.
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                sock.sendall(json.dumps(req).encode() + b"\n")
            while True:
                data = sock.recv(65536)
                buf += data
                if not data or b"\n" in data:
                    break
                if len(buf) > MAX_REPLY:
                    raise ClientError(f"{path}: reply of over {MAX_REPLY} bytes, not the daemon's")
        except OSError as exc:
            if b"\n" not in buf:
                raise ClientError(f"{path}: {exc.strerror or exc}") from None
    finally:
        sock.close()
    line = bytes(buf).split(b"\n", 1)[0]
    if not line.strip():
        raise ClientError(f"{path}: the daemon closed the connection without a reply")
    try:
        reply = json.loads(line)
    except (ValueError, RecursionError):  # RecursionError: nesting deeper than any reply's
        raise ClientError(f"{path}: the reply is not one JSON line") from None
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        raise ClientError(f"{path}: reply is not the rtht protocol (no true or false 'ok')")
    return reply
