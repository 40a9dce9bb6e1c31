"""systemd's service notification, without a dependency: one datagram to ``$NOTIFY_SOCKET``.

A unit of ``Type=notify`` (docs/deployment.md) learns that ``p3dx daemon`` or ``p3dx ros2``
is up from ``READY=1`` (sent once the robot is connected and the node is on its network, not
when the process started), and, with ``WatchdogSec=``, that it still works from a
``WATCHDOG=1`` at least every half of ``$WATCHDOG_USEC``; a ping missed and systemd restarts
the service (``Restart=``). Outside systemd (no ``$NOTIFY_SOCKET``) every call does nothing.
"""

from __future__ import annotations

import os
import socket
import threading
from collections.abc import Callable, Mapping


def notify(message: str, env: Mapping[str, str] | None = None) -> bool:
    """Send ``message`` (e.g. ``"READY=1"``, ``"STATUS=..."``, ``"WATCHDOG=1"``,
    ``"STOPPING=1"``; several lines at once) to the service manager; False when there is
    none or the socket refused it."""
    path = (os.environ if env is None else env).get("NOTIFY_SOCKET")
    if not path:
        return False
    if path.startswith("@"):  # an abstract socket
        path = "\0" + path[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.connect(path)
            s.sendall(message.encode())
        return True
    except OSError:
        return False


def watchdog_interval(env: Mapping[str, str] | None = None) -> float | None:
    """How often to ping (s): half of ``$WATCHDOG_USEC`` when it is set for this process
    (``$WATCHDOG_PID``, if given, is ours); else None."""
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None


def serve(stop: threading.Event, duration_s: float | None = None,
          healthy: Callable[[], bool] | None = None, period_s: float = 0.5) -> None:
    """Wait for ``stop`` (at most ``duration_s``), pinging the watchdog meanwhile while
    ``healthy()`` holds (a service that stops pinging is restarted by systemd)."""
    interval = watchdog_interval()
    step = min(period_s, interval) if interval else period_s
    waited = 0.0
    since_ping = float("inf")
    while not stop.wait(step if duration_s is None else max(0.0, min(step,
                                                                     duration_s - waited))):
        waited += step
        since_ping += step
        if interval is not None and since_ping >= interval and (healthy is None or healthy()):
            notify("WATCHDOG=1")
            since_ping = 0.0
        if duration_s is not None and waited >= duration_s:
            return
