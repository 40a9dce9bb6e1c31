"""Signals, in one place: how a p3dx program ends on Ctrl-C, SIGTERM and SIGHUP.

A robot must be stopped (stop, ENABLE 0, CLOSE) whichever way its program ends, so every
program handles the signals that end a program by default. Three patterns, one each:

* `on_signals(callback)`: a serving program (``emulate``, ``ros2``, ``daemon``) ends its loop
  at SIGINT, SIGTERM or SIGHUP (the terminal closed) and then closes in order.
* `Unwind`: an interactive program (``teleop``) unwinds its main thread at the first SIGTERM or
  SIGHUP like a quit key; later signals are only recorded so they cannot cut the stop short.
* `install_unwind`: the driver's default, for a user's own program that set no handler:
  SIGTERM and SIGHUP unwind the main thread (``with`` blocks and atexit close the robots)
  instead of killing the process and leaving the robot to the firmware's 2 s watchdog.

Handlers can only be set from the main thread; elsewhere these do nothing.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

__all__ = ["ENDING", "UNWIND", "Terminated", "Unwind", "install_unwind", "on_signals"]

#: the signals that end a program by default
ENDING = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: those Python does not turn into KeyboardInterrupt itself
UNWIND = (signal.SIGTERM, signal.SIGHUP)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def on_signals(callback: Callable[[int], None],
               signals: tuple[int, ...] = ENDING) -> Iterator[None]:
    """Call ``callback(signum)`` on each of ``signals`` while inside; restore after."""
    if not _main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        callback(signum)

    previous = {sig: signal.signal(sig, handler) for sig in signals}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


class Terminated(SystemExit):
    """Raised in the main thread by `Unwind` at the first signal: the program unwinds (robot
    closed, terminal restored) and exits with status 128 + the signal."""


class Unwind:
    """While ``armed``, the first of ``signals`` raises `Terminated` in the main thread; once
    disarmed (the cleanup has begun) a signal is only recorded in ``received``."""

    def __init__(self, signals: tuple[int, ...] = UNWIND) -> None:
        self.signals = signals
        self.armed = True
        self.received: int | None = None
        self._saved: dict[int, Any] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signum
        if self.armed:
            self.armed = False
            raise Terminated(128 + signum)

    def __enter__(self) -> Unwind:
        if _main_thread():
            self._saved = {s: signal.signal(s, self._handler) for s in self.signals}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._saved.items():
            signal.signal(s, h)


_unwind_installed = False


def _unwind(signum: int, frame: FrameType | None) -> None:
    # Unwind the main thread like SIGINT does, so that `with` blocks and atexit close robots.
    # Only once: a second signal during the unwinding must not cut the stop and CLOSE short.
    for sig in UNWIND:
        if signal.getsignal(sig) is _unwind:
            signal.signal(sig, signal.SIG_IGN)
    raise SystemExit(128 + signum)


def install_unwind() -> None:
    """SIGTERM and SIGHUP unwind the main thread, where the program left them at default."""
    global _unwind_installed
    if _unwind_installed or not _main_thread():
        return
    _unwind_installed = True
    for sig in UNWIND:
        try:
            if signal.getsignal(sig) is signal.SIG_DFL:
                signal.signal(sig, _unwind)
        except (ValueError, OSError):
            pass  # a signal this platform does not have or lets no one set: nothing to unwind
