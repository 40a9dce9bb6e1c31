"""Emulated robots in real time: a `p3dx.emulator.World` served on TCP ports and ptys.

`Server` serves every robot on a TCP port (8101, 8102, … like MobileSim) and/or a
pseudo-terminal in raw mode behind a symlink, with one thread and a selector. Any serial client
can open the pty; the emulator reads the line settings the client set on it, paces the bytes
both ways at the baud in force (the world's serial links, `p3dx.emulator.pacing`) and garbles
them while the two ends disagree, like a real UART at the wrong rate.
TCP links are unpaced unless the
world was made with ``pace_tcp``.

Disconnects: a TCP client that goes away without CLOSE leaves the firmware as it was, as when a
serial cable is pulled from a real robot (SIPs keep being produced and are dropped; the watchdog
stops the motion). The next client finds it open, and ARIA's "robot already open" path (CLOSE,
then a new handshake) takes over. One client per robot at a time: a second TCP connection to a
busy robot is closed at once, unless the current client has ended its session with CLOSE or
has been silent for a watchdog period: then the newcomer replaces it (AriaCoda keeps its socket
open after CLOSE and may come back on a new one).
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import termios
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from p3dx.emulator.firmware import BAUDS

if TYPE_CHECKING:
    from p3dx.emulator.world import World

__all__ = ["DEFAULT_TCP_BASE", "Endpoint", "Server", "serve"]

DEFAULT_TCP_BASE = 8101

_SPEED_TO_BAUD = {getattr(termios, f"B{b}"): b for b in (*BAUDS, 1200, 2400, 4800, 230400)}


@dataclass
class Endpoint:
    """Where robot ``index`` is served."""

    index: int
    name: str
    tcp: tuple[str, int] | None = None
    pty_link: str | None = None
    pty_device: str | None = None

    def describe(self) -> str:
        parts = [f"robot {self.index} {self.name}:"]
        if self.tcp:
            parts.append(f"tcp {self.tcp[0]}:{self.tcp[1]}")
        if self.pty_link:
            parts.append(f"pty {self.pty_link} -> {self.pty_device}")
        return " ".join(parts)


class _Pty:
    def __init__(self, link: str) -> None:
        self.master, self.slave = os.openpty()
        # Raw, 8N1, no echo, 9600 until the client sets its own rate.
        tty.setraw(self.slave)
        attrs = termios.tcgetattr(self.slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.link = link
        p = Path(link)
        if p.is_symlink():
            p.unlink()
        elif p.exists():
            self.close_fds()
            raise OSError(f"pty link {link}: a file of that name exists and is not a symlink")
        try:
            os.symlink(self.device, link)
        except OSError:
            self.close_fds()
            raise

    def baud(self) -> int | None:
        try:
            return _SPEED_TO_BAUD.get(termios.tcgetattr(self.master)[4])
        except termios.error:
            return None

    def close_fds(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def close(self) -> None:
        p = Path(self.link)
        with contextlib.suppress(OSError):
            if p.is_symlink() and os.readlink(p) == self.device:
                p.unlink()
        self.close_fds()


class Server:
    """Serve a `World` in real time on TCP ports and/or ptys, from one thread.

    ``tcp_base``: port of the first robot (the others follow); 0 picks free ports; None: no
    TCP. ``pty_prefix``: make a pty per robot with a symlink named ``prefix + index`` (or
    ``prefix.format(i=index, name=name)`` if it has braces); None: no ptys. The world's clock
    is ``clock() - start``. Use as a context manager, or call `close` (removes the links).
    """

    def __init__(
        self,
        world: World,
        *,
        tcp_base: int | None = DEFAULT_TCP_BASE,
        pty_prefix: str | None = None,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if tcp_base is None and pty_prefix is None:
            raise ValueError("serve: give a TCP base port, a pty prefix or both")
        self.world = world
        self._clock = clock
        self._start = clock()
        world.clock_origin = self._start  # so that clients' timestamps map to world time
        self._sel = selectors.DefaultSelector()
        self._listeners: list[socket.socket | None] = []
        self._clients: list[socket.socket | None] = [None] * len(world)
        self._last_rx = [0.0] * len(world)  # when each TCP client last sent something
        self._ptys: list[_Pty | None] = []
        self.endpoints: list[Endpoint] = []
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", -1))
        self._stopping = False
        self.dropped_out = 0  # bytes a transport would not take (client not reading)
        try:
            for i, fw in enumerate(world.firmwares):
                ep = Endpoint(i, fw.name)
                if tcp_base is not None:
                    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    try:
                        s.bind((host, 0 if tcp_base == 0 else tcp_base + i))
                    except OSError as exc:
                        s.close()
                        raise OSError(f"robot {i}: cannot listen on {host}:"
                                      f"{tcp_base + i}: {exc.strerror or exc}") from None
                    s.listen(4)
                    s.setblocking(False)
                    self._sel.register(s, selectors.EVENT_READ, ("listen", i))
                    self._listeners.append(s)
                    ep.tcp = (host, s.getsockname()[1])
                else:
                    self._listeners.append(None)
                if pty_prefix is not None:
                    name = (pty_prefix.format(i=i, name=fw.name) if "{" in pty_prefix
                            else f"{pty_prefix}{i}")
                    pty = _Pty(name)
                    self._ptys.append(pty)
                    self._sel.register(pty.master, selectors.EVENT_READ, ("pty", i))
                    world.set_client_baud(i, pty.baud)
                    ep.pty_link, ep.pty_device = pty.link, pty.device
                else:
                    self._ptys.append(None)
                self.endpoints.append(ep)
        except BaseException:
            self.close()
            raise

    def now(self) -> float:
        return self._clock() - self._start

    def stop(self) -> None:
        """Make `serve_forever` return (safe from other threads and signal handlers)."""
        self._stopping = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def serve_forever(self) -> None:
        world = self.world
        while not self._stopping:
            now = self.now()
            timeout = min(max(world.next_deadline() - now, 0.0), 0.5)
            for key, _ in self._sel.select(timeout):
                kind, i = key.data
                if kind == "wake":
                    with contextlib.suppress(OSError):
                        os.read(self._wake_r, 512)
                elif kind == "listen":
                    self._accept(i)
                elif kind == "tcp":
                    self._read_tcp(i)
                elif kind == "pty":
                    self._read_pty(i)
            outs = world.advance(self.now())
            for i, data in enumerate(outs):
                if data:
                    self._write(i, data)

    def _accept(self, i: int) -> None:
        listener = self._listeners[i]
        assert listener is not None
        try:
            conn, _ = listener.accept()
        except OSError:
            return
        if self._clients[i] is not None:
            # One client per robot. The newcomer takes over if the current client has no
            # session (it sent CLOSE: AriaCoda keeps its socket open after disconnecting and
            # may reconnect on a new one) or has been silent for a watchdog period; otherwise
            # it is turned away.
            fw = self.world.firmwares[i]
            idle = self.now() - self._last_rx[i] >= fw.params.watchdog_s
            if fw.state == "open" and fw.link == "tcp" and not idle:
                conn.close()
                return
            self._drop_client(i)
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._clients[i] = conn
        self._last_rx[i] = self.now()
        self._sel.register(conn, selectors.EVENT_READ, ("tcp", i))

    def _drop_client(self, i: int) -> None:
        conn = self._clients[i]
        if conn is not None:
            with contextlib.suppress(Exception):
                self._sel.unregister(conn)
            conn.close()
            self._clients[i] = None

    def _read_tcp(self, i: int) -> None:
        conn = self._clients[i]
        if conn is None:
            return
        try:
            data = conn.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop_client(i)  # the firmware keeps its state, like a pulled cable
            return
        self._last_rx[i] = now = self.now()
        self.world.set_link(i, "tcp")
        out = self.world.feed(i, data, now)
        if out:
            self._write(i, out)

    def _read_pty(self, i: int) -> None:
        pty = self._ptys[i]
        assert pty is not None
        try:
            data = os.read(pty.master, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if not data:
            return
        self.world.set_link(i, "serial")
        out = self.world.feed(i, data, self.now())
        if out:
            self._write(i, out)

    def _write(self, i: int, data: bytes) -> None:
        # Output goes to the transport of the robot's current link; nothing waits for a slow
        # reader (a serial line has no flow control here either): what does not fit is dropped.
        if self.world.firmwares[i].link == "tcp":
            conn = self._clients[i]
            if conn is None:
                return
            try:
                n = conn.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop_client(i)
                return
        else:
            pty = self._ptys[i]
            if pty is None:
                return
            try:
                n = os.write(pty.master, data)
            except BlockingIOError:
                n = 0
            except OSError:
                return
        self.dropped_out += len(data) - n

    def close(self) -> None:
        for i in range(len(self._clients)):
            self._drop_client(i)
        for s in self._listeners:
            if s is not None:
                with contextlib.suppress(Exception):
                    self._sel.unregister(s)
                s.close()
        self._listeners = []
        for pty in self._ptys:
            if pty is not None:
                with contextlib.suppress(Exception):
                    self._sel.unregister(pty.master)
                pty.close()
        self._ptys = []
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1
        with contextlib.suppress(Exception):
            self._sel.close()

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(world: World, tcp_base: int | None = DEFAULT_TCP_BASE, pty_prefix: str | None = None,
          **kwargs: Any) -> None:
    """Serve ``world`` until `Server.stop` or KeyboardInterrupt; links are removed on exit."""
    with Server(world, tcp_base=tcp_base, pty_prefix=pty_prefix, **kwargs) as server:
        with contextlib.suppress(KeyboardInterrupt):
            server.serve_forever()
