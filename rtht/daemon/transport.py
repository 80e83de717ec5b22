"""The control socket's transport: a UNIX stream listener with peer credentials, capped
clients and lines, and replies in request order; the daemon's command semantics stay in
:mod:`rtht.daemon.server`, which hands it a ``handler(line, answer)``.

Non-blocking throughout (one thread, one ``selectors`` loop, shared with the daemon's
signal wake-up fd). What it guarantees (docs/daemon.md): beyond ``max_clients`` the idlest
connection makes room, so idle connections never lock an operator out; a request line must
complete within ``line_timeout``; a connection that asks nothing for ``idle_timeout`` is
closed; one client's pipelined lines are served at most ``LINES_PER_TURN`` a turn and it is
not read meanwhile, so memory per client stays bounded by ``max_line``; a refused line is
answered, then the connection's input is discarded until it closes (no reset loses the
reply); replies, deferred ones included, leave in request order.
"""

from __future__ import annotations

import contextlib
import grp
import json
import os
import pwd
import selectors
import socket
import struct
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rtht.config import DaemonConfig
from rtht.errors import RthtError

MAX_OUT = 1 << 20  # reply bytes queued for a client that does not read: then it is dropped
LINES_PER_TURN = 32  # requests served from one client before the others get their turn
LINGER_S = 2.0  # a closed connection's input is discarded this long before it is closed
_PEERCRED = struct.Struct("3i")

Reply = dict[str, Any]


class TransportError(RthtError):
    """The socket cannot be served (bind, group); one line for the operator."""


@dataclass(eq=False)  # identity: clients live in sets
class Client:
    sock: socket.socket
    uid: int
    last_active: float
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    # One slot per request, in order; a slot is filled now or later (START, e-stop), and
    # replies leave in request order, so a pipelining client reads them in the order it asked.
    slots: deque[list[Reply | None]] = field(default_factory=deque)
    line_started: float | None = None  # when the first byte of the unfinished line came
    closing: bool = False  # serve no more requests; what it sends is read and discarded
    eof: bool = False  # the peer will send nothing more
    linger_until: float | None = None  # replies sent and FIN sent: closed at EOF or then
    events: int = 0  # what the selector watches for it now

    @property
    def waiting(self) -> bool:
        return bool(self.slots)


@dataclass
class Answer:
    """Where a deferred reply goes: a client's slot, or nowhere (an internal request)."""

    client: Client | None = None
    slot: list[Reply | None] | None = None


class LineServer:
    """The listener and its clients. ``handler(line, answer)`` returns a reply, or None when
    the reply comes later through :meth:`fill`."""

    def __init__(
        self,
        path: Path,
        cfg: DaemonConfig,
        handler: Callable[[bytes, Answer], Reply | None],
        log: Callable[[str], None],
    ) -> None:
        self.path, self.cfg, self.handler, self.log = path, cfg, handler, log
        self.group = cfg.group
        self.sel = selectors.DefaultSelector()
        self.clients: dict[int, Client] = {}
        self.backlog: set[Client] = set()  # clients with whole lines not yet served
        self.refused = self.evicted = self.bad_requests = 0
        self.allowed_gid = self._group_gid()
        self.listener: socket.socket | None = None

    def open(self, wakeup_fd: int) -> None:
        """Bind and listen; ``wakeup_fd`` (the signal pipe) wakes the selector too."""
        self.listener = self._listen()
        self.sel.register(self.listener, selectors.EVENT_READ, "listen")
        self.sel.register(wakeup_fd, selectors.EVENT_READ, "signal")

    def poll(self, timeout: float) -> None:
        """Serve whatever is ready within ``timeout`` (at once while lines wait their turn)."""
        for key, mask in self.sel.select(0 if self.backlog else timeout):
            try:
                self.io(key, mask)
            except Exception:  # noqa: BLE001 - one connection must not end the daemon
                self.log(f"internal error on a connection: {traceback.format_exc()}")
                if isinstance(key.data, Client):
                    self._drop(key.data)
        self.serve_backlog()

    def close(self) -> None:
        for c in list(self.clients.values()):
            self._flush(c)
            self._drop(c)
        if self.listener is not None:
            self.listener.close()
        with contextlib.suppress(OSError):
            self.path.unlink()

    def _group_gid(self) -> int | None:
        if self.group is None:
            return None
        try:
            return grp.getgrnam(self.group).gr_gid
        except KeyError:
            raise TransportError(f"daemon.group: no group named {self.group!r}") from None

    def _listen(self) -> socket.socket:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(str(self.path))
            except OSError:
                self.path.unlink()  # left by a daemon that died: nobody answers on it
            else:
                raise TransportError(f"{self.path}: another daemon is serving this socket")
            finally:
                probe.close()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o117)  # created 0660: no window in which others could connect
        try:
            sock.bind(str(self.path))
        except OSError as exc:
            raise TransportError(f"{self.path}: cannot bind: {exc.strerror}") from None
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        if self.allowed_gid is not None:
            try:
                os.chown(self.path, -1, self.allowed_gid)
            except OSError as exc:
                raise TransportError(
                    f"{self.path}: cannot give it group {self.group}: {exc.strerror}"
                ) from None
        sock.listen(64)
        sock.setblocking(False)
        return sock

    def io(self, key: selectors.SelectorKey, mask: int) -> None:
        """One selector event: the listener, the wake-up fd, or a client."""
        if key.data == "listen":
            if self.listener is None:  # registered by open() with the listener: a bug
                raise RuntimeError("control socket: a listener event before open()")
            self._accept(self.listener)
        elif key.data == "signal":
            with contextlib.suppress(OSError):
                os.read(key.fd, 512)
        else:
            client = key.data  # may have been dropped earlier in this batch (an eviction)
            if mask & selectors.EVENT_READ and self._connected(client):
                self._read(client)
            if mask & selectors.EVENT_WRITE and self._connected(client):
                self._flush(client)

    def _connected(self, client: Client) -> bool:
        return self.clients.get(client.sock.fileno()) is client

    def _accept(self, listener: socket.socket) -> None:
        for _ in range(64):
            try:
                sock, _ = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.log(f"accept failed: {exc}")
                return
            sock.setblocking(False)
            pid, uid, gid = _PEERCRED.unpack(
                sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _PEERCRED.size)
            )
            now = time.monotonic()
            client = Client(sock, uid, now)
            if not self._permitted(uid, gid):
                self.refused += 1
                self.log(f"refused connection from pid {pid} uid {uid} gid {gid}: not permitted")
                self._send_now(client, {"ok": False, "error": "permission denied"})
                sock.close()
                continue
            if len(self.clients) >= self.cfg.max_clients and not self._evict_idlest():
                self.refused += 1
                self._send_now(client, {"ok": False, "error": "too many clients"})
                sock.close()
                continue
            self.clients[sock.fileno()] = client
            self._interest(client)
            self._read(client)  # most clients send at once: serve before the next accept

    def _evict_idlest(self) -> bool:
        """Make room for a new connection: close the client that has waited longest since it
        last asked anything and has no reply outstanding. Idle connections can never lock an
        operator out of stop or e-stop."""
        idle = [
            c for c in self.clients.values()
            if not c.waiting and not c.outbuf and c not in self.backlog
        ]  # fmt: skip
        if not idle:
            return False
        # one in the middle of a line only if nothing else can go
        victim = min(idle, key=lambda c: (c.line_started is not None, c.last_active))
        self.evicted += 1
        self._send_now(victim, {"ok": False, "error": "closed to make room for a new client"})
        self._drop(victim)
        return True

    def _permitted(self, uid: int, gid: int) -> bool:
        if uid in (0, os.getuid()):
            return True
        want = self.allowed_gid
        if want is None:
            return False
        if gid == want:
            return True
        try:
            user = pwd.getpwuid(uid)
            return want in os.getgrouplist(user.pw_name, user.pw_gid)
        except (KeyError, OSError):
            return False

    def _read(self, client: Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:  # the peer sends no more: its whole lines are still served
            client.eof = True
            if client.closing:
                client.inbuf.clear()
            else:
                nl = client.inbuf.rfind(b"\n")
                del client.inbuf[nl + 1 :]  # half a line is discarded
                self._serve_lines(client)
            self._flush(client)
            return
        if client.closing:  # discarded: a closing client's memory stays bounded
            return
        if not client.inbuf:
            client.line_started = time.monotonic()
        client.inbuf += data
        self._serve_lines(client)

    def _serve_lines(self, client: Client) -> None:
        """Serve up to LINES_PER_TURN whole lines; the rest waits for the next turn, and the
        client is not read meanwhile (a stream of short lines cannot grow its buffer)."""
        limit = self.cfg.max_line
        self.backlog.discard(client)
        for _ in range(LINES_PER_TURN):
            if client.closing or not self._connected(client):
                return
            nl = client.inbuf.find(b"\n")
            if nl < 0:
                if len(client.inbuf) > limit:  # memory per client stays within the cap
                    self._refuse_line(client, f"request longer than {limit} B")
                elif not client.inbuf:
                    client.line_started = None
                break
            line = bytes(client.inbuf[:nl])
            del client.inbuf[: nl + 1]
            client.line_started = time.monotonic() if client.inbuf else None
            client.last_active = time.monotonic()
            if len(line) > limit:
                self.bad_requests += 1
                self._reply(client, {"ok": False, "error": f"request longer than {limit} B"})
                continue
            answer = Answer(client, self._slot(client))
            reply = self.handler(line, answer)
            if reply is not None:
                self.fill(answer, reply)
        else:
            if client.inbuf.find(b"\n") >= 0 and self._connected(client):
                self.backlog.add(client)
        if client.eof:
            self._flush(client)  # closes it once every reply is out
        elif self._connected(client):
            self._interest(client)

    def serve_backlog(self) -> None:
        for client in list(self.backlog):
            if self._connected(client):
                self._serve_lines(client)
            else:
                self.backlog.discard(client)

    def _refuse_line(self, client: Client, error: str) -> None:
        """Answer, then close: nothing more is read from this connection (replies still
        outstanding on it are abandoned; what they asked for goes on)."""
        self.bad_requests += 1
        client.closing = True
        client.inbuf.clear()
        client.slots.clear()
        self.backlog.discard(client)
        self._reply(client, {"ok": False, "error": error})

    def _slot(self, client: Client) -> list[Reply | None]:
        slot: list[Reply | None] = [None]
        client.slots.append(slot)
        return slot

    def _reply(self, client: Client, reply: Reply) -> None:
        self.fill(Answer(client, self._slot(client)), reply)

    def fill(self, answer: Answer, reply: Reply) -> None:
        """Put a reply in its slot; send every reply whose turn has come."""
        client = answer.client
        if client is None or answer.slot is None:
            return
        answer.slot[0] = reply
        if client.sock.fileno() not in self.clients:
            return
        while client.slots and client.slots[0][0] is not None:
            ready = client.slots.popleft()[0]
            client.outbuf += json.dumps(ready, allow_nan=False, default=str).encode() + b"\n"
        if len(client.outbuf) > MAX_OUT:
            self._drop(client)  # it does not read its replies
            return
        self._flush(client)

    def _flush(self, client: Client) -> None:
        if not self._connected(client):
            return
        try:
            n = client.sock.send(client.outbuf)
            del client.outbuf[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(client)
            return
        done = not client.outbuf and not client.slots and client not in self.backlog
        if done and client.eof:  # the peer is gone or half-closed, and has all its replies
            self._drop(client)
            return
        if done and client.closing and client.linger_until is None:
            # FIN after the replies, then read and discard until the peer closes: closing
            # with its unread bytes pending would reset the connection and lose the reply
            with contextlib.suppress(OSError):
                client.sock.shutdown(socket.SHUT_WR)
            client.linger_until = time.monotonic() + LINGER_S
        self._interest(client)

    def _interest(self, client: Client) -> None:
        """Watch for reading until the peer's EOF (not while its lines wait their turn), for
        writing while replies are queued."""
        if not self._connected(client):
            return
        reading = not client.eof and client not in self.backlog
        ev = selectors.EVENT_READ if reading else 0
        if client.outbuf:
            ev |= selectors.EVENT_WRITE
        if ev == client.events:
            return
        if client.events == 0:
            self.sel.register(client.sock, ev, client)
        elif ev == 0:
            self.sel.unregister(client.sock)
        else:
            self.sel.modify(client.sock, ev, client)
        client.events = ev

    @staticmethod
    def _send_now(client: Client, reply: Reply) -> None:
        with contextlib.suppress(OSError):
            client.sock.send(json.dumps(reply).encode() + b"\n")

    def _drop(self, client: Client) -> None:
        fd = client.sock.fileno()
        if self.clients.get(fd) is client:
            del self.clients[fd]
            if client.events:
                with contextlib.suppress(KeyError, ValueError):
                    self.sel.unregister(client.sock)
        client.events = 0
        client.closing = client.eof = True
        self.backlog.discard(client)
        client.sock.close()
        client.slots.clear()
        client.inbuf.clear()
        client.outbuf.clear()

    def expire(self) -> None:
        """Close a connection whose request line has been coming for longer than
        ``line_timeout`` (one byte at a time holds no slot for ever), or that has asked
        nothing for ``idle_timeout``."""
        now = time.monotonic()
        line_t, idle_t = self.cfg.line_timeout, self.cfg.idle_timeout
        for client in list(self.clients.values()):
            if client.linger_until is not None and now > client.linger_until:
                self._drop(client)
                continue
            if client.closing or client.waiting:
                continue
            if client.line_started is not None and now - client.line_started > line_t:
                self._refuse_line(client, f"request line not completed within {line_t:g} s")
            elif client.line_started is None and now - client.last_active > idle_t:
                self._drop(client)
