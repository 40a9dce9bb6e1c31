"""A TCP relay that delays: ``python netns_relay.py LISTEN_HOST:PORT TO_HOST:PORT DELAY_FILE``.

Each connection accepted on LISTEN is passed on to TO; every chunk read in either direction
is held a random time in [lo, hi] s (DELAY_FILE: "lo hi", read again every 0.1 s) and sent
in order (a chunk never overtakes the one before it, as on one TCP stream). The network
tests' delay (this machine has no netem). Prints ``ready`` when listening.
"""

from __future__ import annotations

import contextlib
import queue
import random
import socket
import sys
import threading
import time
from pathlib import Path


class Delay:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.lo = self.hi = 0.0
        self.read()
        threading.Thread(target=self._watch, daemon=True).start()

    def read(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            lo, hi = (float(v) for v in self.path.read_text().split())
            self.lo, self.hi = lo, max(lo, hi)

    def _watch(self) -> None:
        while True:
            time.sleep(0.1)
            self.read()

    def draw(self) -> float:
        return random.uniform(self.lo, self.hi)


def pump(src: socket.socket, dst: socket.socket, delay: Delay) -> None:
    held: queue.Queue[tuple[float, bytes]] = queue.Queue()

    def send() -> None:
        while True:
            due, data = held.get()
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            try:
                if not data:
                    dst.shutdown(socket.SHUT_WR)
                    return
                dst.sendall(data)
            except OSError:
                with contextlib.suppress(OSError):
                    src.shutdown(socket.SHUT_RDWR)
                return

    threading.Thread(target=send, daemon=True).start()
    last = 0.0
    while True:
        try:
            data = src.recv(65536)
        except OSError:
            data = b""
        last = max(last, time.monotonic() + delay.draw())
        held.put((last, data))
        if not data:
            return


def serve(listen: tuple[str, int], to: tuple[str, int], delay: Delay) -> None:
    server = socket.create_server(listen, reuse_port=False)
    print("ready", flush=True)
    while True:
        conn, _ = server.accept()
        try:
            upstream = socket.create_connection(to, timeout=5.0)
            upstream.settimeout(None)
        except OSError:
            conn.close()
            continue
        for s in (conn, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        threading.Thread(target=pump, args=(conn, upstream, delay), daemon=True).start()
        threading.Thread(target=pump, args=(upstream, conn, delay), daemon=True).start()


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


if __name__ == "__main__":
    serve(_address(sys.argv[1]), _address(sys.argv[2]), Delay(Path(sys.argv[3])))
