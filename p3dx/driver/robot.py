"""`Robot`: the threaded shell that moves bytes between a `DriverCore` and a pyserial port.

One reader thread per robot waits in ``select`` on the port (no busy loop) until bytes come or
the core's next deadline; it feeds the core, runs its timers (keep-alive, command timeout,
Lost), writes what the core wants written and publishes the states. It never runs user code:
listeners (`on_state`, `on_event`) run on a second thread, the dispatcher, so a callback that
blocks delays neither the safety timers nor the link (issue 9). A listener call that takes
longer than ``slow_callback_s`` is reported (warning log, ``slow_callbacks`` counter, once per
call, while it is still running); a dispatcher that falls behind hands a listener only the
newest of the states that queued up (``states_skipped``), since acting on an old state is
worse than skipping it. Commands from any thread run the core under a lock and write their
bytes at once, so a controller called back on a fresh SIP gets its command on the wire one
thread hand-off after the SIP arrived.

Any URL pyserial opens works: a device path (opened with ``exclusive=True``), ``hwgrep://…``,
``socket://host:port`` (TCP, e.g. the emulator or MobileSim), a pty path.

Safety: `close` (also on context exit, SIGINT's KeyboardInterrupt, SIGTERM and SIGHUP — turned
into SystemExit when the program has no handler of its own; SIGHUP is the terminal being closed —
and at interpreter exit) stops the robot, disables the motors, sends CLOSE 1 and closes the port.
"""

from __future__ import annotations

import atexit
import collections
import errno
import logging
import os
import queue
import re
import select
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

import serial

from p3dx import protocol as P
from p3dx.driver.core import DriverCore
from p3dx.driver.interface import Listener, RobotInterface
from p3dx.driver.state import (
    CommandTimeout,
    Connected,
    ConnectError,
    ConnectFailed,
    Event,
    Lost,
    RobotState,
    State,
    describe,
)
from p3dx.driver.urls import UrlError, check_url, no_device
from p3dx.params import RobotParams, load_params
from p3dx.signals import install_unwind

__all__ = ["Robot", "UrlError", "check_url", "open_port", "set_low_latency"]

log = logging.getLogger("p3dx.driver")

# The reader wakes at least this often even with no deadline (to notice a stop request on
# ports it cannot select on, and deadlines moved by commands from other threads).
_MAX_WAIT_S = 0.1
_REOPEN_BACKOFF_S = (0.1, 0.2, 0.5, 1.0, 2.0)
# Link errors before the first connection after which `connect` gives up (another client
# probably holds the robot); a robot that is there answers the first SYNC within milliseconds.
_HANDSHAKE_LINK_ERRORS = 3


def _is_tcp(url: str) -> bool:
    return url.startswith(("socket://", "rfc2217://"))


def _is_device(url: str) -> bool:
    return "://" not in url or url.startswith("hwgrep://")


def _open_error(url: str, exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return no_device(url)
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return (f"{url}: permission denied (on Linux add yourself to the 'dialout' group, "
                f"then log in again)")
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text:
        return f"{url}: port busy (another program has it open)"
    if "Connection refused" in text:
        return f"{url}: connection refused (nothing listens there)"
    if code == errno.ENOTTY or "Inappropriate ioctl" in text:
        return f"{url}: not a serial port (the device takes no serial line settings)"
    if "Name or service not known" in text or "nodename nor servname" in text:
        return f"{url}: unknown host (the name does not resolve)"
    return f"{url}: cannot open: {text}"


def open_port(url: str, baud: int) -> serial.SerialBase:
    """Open ``url`` raw 8N1, no flow control, non-blocking reads; raises UrlError for a URL
    that cannot work, ConnectError when the port does not open."""
    check_url(url)
    kwargs: dict[str, Any] = {"baudrate": baud, "timeout": 0, "write_timeout": 1.0}
    if _is_device(url):
        kwargs["exclusive"] = True
    try:
        port = serial.serial_for_url(url, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise ConnectError(_open_error(url, exc)) from exc
    return port


def set_low_latency(port: serial.SerialBase, url: str) -> str:
    """Ask a serial device's kernel driver for low latency, where the platform allows: on Linux
    the ASYNC_LOW_LATENCY flag, which makes an FTDI adapter's latency timer 1 ms instead of its
    16 ms default (every SIP would otherwise wait up to 16 ms in the adapter). Returns "on" or
    why not; never fails the connection (a pty or a plain UART has no such setting)."""
    if not _is_device(url):
        return "n/a (not a serial device)"
    setter = getattr(port, "set_low_latency_mode", None)
    if setter is None:
        return "not available on this platform"
    try:
        setter(True)
    except (ValueError, OSError, serial.SerialException) as exc:
        reason = re.sub(r"^.*?(\[Errno \d+\] )", "", str(exc))  # pyserial wraps the OSError
        return f"not available ({reason})"
    return "on"



_OPEN_ROBOTS: weakref.WeakSet[Robot] = weakref.WeakSet()


def _close_all_at_exit() -> None:
    for robot in list(_OPEN_ROBOTS):
        try:
            robot.close()
        except Exception:  # noqa: BLE001 - exit path: never mask the real exit
            log.exception("closing %s at exit", robot.url)


atexit.register(_close_all_at_exit)


class Robot(RobotInterface):
    """A connected Pioneer. Use `Robot.connect`; close it (or use ``with``) when done.

    State: `state` (latest `RobotState`), `wait_state`, `states`, `on_state` callbacks (run in
    the dispatcher thread, never in the reader: a slow one is reported and skips states, it
    cannot stop the timers; commands from them go out at once). Events (`Lost`,
    `Reconnected`, `CommandTimeout` …): `on_event`, every one, in order. Commands return False
    when the robot is not connected (during a reconnection, say): they are dropped, not queued.
    """

    def __init__(
        self,
        url: str,
        *,
        params: RobotParams | str | os.PathLike[str] | None = None,
        baud: int | None = None,
        log: Any = None,
        name: str = "robot",
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        command_timeout: float | None = 0.6,
        reconnect: bool = True,
        slow_callback_s: float = 0.2,
        **core_options: Any,
    ) -> None:
        if isinstance(params, (str, os.PathLike)):
            params = load_params(params)
        self.url = str(url)
        self.name = name
        tcp = _is_tcp(self.url)
        self.core = DriverCore(
            params,
            link="tcp" if tcp else "serial",
            baud=baud or 9600,
            initial_pose=initial_pose,
            command_timeout=command_timeout,
            reconnect=reconnect,
            **core_options,
        )
        self._lock = threading.Lock()  # guards the core and port writes
        self._cond = threading.Condition()  # state/event arrival
        self._port: serial.SerialBase | None = None
        self._port_baud = self.core.baud
        self._selectable = False
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._listeners: list[Listener] = []
        self._queues: list[queue.Queue[RobotState | None]] = []
        self._latest: RobotState | None = None
        self._connected_event: Connected | None = None
        self._failure: str | None = None
        self._io_error: BaseException | None = None
        self._closed = False
        #: monotonic time right after the last write to the port returned
        self.last_tx_time = 0.0
        self.callback_errors = 0
        self._handshake_link_errors = 0
        #: listener calls that ran longer than ``slow_callback_s``
        self.slow_callbacks = 0
        #: states a lagging dispatcher did not hand to listeners (a newer one was waiting)
        self.states_skipped = 0
        self.slow_callback_s = slow_callback_s
        # The dispatcher: events for listeners, handed over by the reader thread.
        self._pending: collections.deque[Event] = collections.deque()
        self._pending_cond = threading.Condition()
        self._dispatcher: threading.Thread | None = None
        self._dispatch_stop = False
        # (listener, start time, reported) of the listener call running now, if any
        self._running_call: tuple[Callable[[Any], None], float, list[bool]] | None = None
        self._wall_offset = time.time() - time.monotonic()
        self._log, self._own_log = self._make_log(log)
        self._tx_decoder = P.Decoder("client")

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def connect(
        cls,
        url: str,
        params: RobotParams | str | os.PathLike[str] | None = None,
        baud: int | None = None,
        log: Any = None,
        timeout: float = 12.0,
        **options: Any,
    ) -> Robot:
        """Open ``url`` and connect as ARIA does; raises ConnectError with the reason.

        ``params``: RobotParams or a YAML/.p path (default: chosen by the SYNC2 subtype).
        ``baud``: starting baud on serial links (9600). ``log``: an MCAP path or a
        `p3dx.log.LogWriter`. Other options: ``name`` (log topics), ``initial_pose``,
        ``command_timeout`` (None = off), ``reconnect``, and the `DriverCore` options.
        """
        robot = cls(url, params=params, baud=baud, log=log, **options)
        try:
            robot._connect(timeout)
        except BaseException:
            robot._shutdown(graceful=True)
            raise
        return robot

    def _make_log(self, log_arg: Any) -> tuple[Any, bool]:
        if log_arg is None:
            return None, False
        if isinstance(log_arg, (str, Path)):
            from p3dx.log.mcap_log import LogWriter

            return LogWriter(log_arg), True
        return log_arg, False

    def _connect(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        port = open_port(self.url, self.core.baud)
        self._attach(port)
        with self._lock:
            now = time.monotonic()
            self.core.start(now)
            self._pump(now)
        _OPEN_ROBOTS.add(self)
        install_unwind()
        self._dispatcher = threading.Thread(target=self._dispatch_loop,
                                            name=f"p3dx-{self.name}-callbacks", daemon=True)
        self._dispatcher.start()
        self._thread = threading.Thread(target=self._run, name=f"p3dx-{self.name}",
                                        daemon=True)
        self._thread.start()
        with self._cond:
            ok = self._cond.wait_for(
                lambda: self._connected_event is not None or self._failure is not None,
                max(0.0, deadline - time.monotonic()))
            if self._failure is not None:
                raise ConnectError(f"{self.url}: {self._failure}")
            if not ok:
                raise ConnectError(f"{self.url}: no connection within {timeout:g} s "
                                   f"(handshake stage: {self.core.phase})")
            # Return with a state in hand: the first SIP follows OPEN within a cycle or two.
            self._cond.wait_for(lambda: self._latest is not None,
                                min(max(0.0, deadline - time.monotonic()),
                                    3 * self.core.sip_cycle_s))

    def _attach(self, port: serial.SerialBase) -> None:
        try:
            port.fileno()
            self._selectable = True
        except (AttributeError, NotImplementedError, OSError, serial.SerialException):
            # No file descriptor (loop://, rfc2217://): short blocking reads instead.
            self._selectable = False
            port.timeout = 0.02
        self._port = port
        self._port_baud = port.baudrate
        #: the serial device's low-latency flag: "on", or why not (see `set_low_latency`)
        self.low_latency = set_low_latency(port, self.url)

    # -- properties ------------------------------------------------------------------------

    def clock(self) -> float:
        """The time base of ``state.t`` and of events: `time.monotonic`."""
        return time.monotonic()

    def counters(self) -> dict[str, int]:
        with self._lock:
            out = self.core.counters()
        out["callback_errors"] = self.callback_errors
        out["slow_callbacks"] = self.slow_callbacks
        out["states_skipped"] = self.states_skipped
        return out

    # -- state access ----------------------------------------------------------------------

    def wait_state(self, timeout: float = 1.0, newer_than: int | None = None) -> RobotState:
        """The next state newer than ``newer_than`` (a seq; default: the latest now).

        Raises TimeoutError if none comes within ``timeout`` s, ConnectError once closed.
        """
        with self._cond:
            latest = self._latest
            seq = newer_than if newer_than is not None else (latest.seq if latest else 0)
            self._cond.wait_for(
                lambda: (self._latest is not None and self._latest.seq > seq) or self._closed,
                timeout)
            state = self._latest
            if state is not None and state.seq > seq:
                return state
            if self._closed:
                raise ConnectError(f"{self.url}: robot closed")
        raise TimeoutError(f"{self.url}: no SIP within {timeout:g} s "
                           f"(link {'up' if self.connected else self.core.phase})")

    def states(self, maxsize: int = 1000) -> Iterator[RobotState]:
        """Every state from now on, in order, until the robot is closed. A consumer more than
        ``maxsize`` states behind loses the oldest."""
        q: queue.Queue[RobotState | None] = queue.Queue(maxsize)
        with self._cond:
            self._queues.append(q)
        try:
            while True:
                item = q.get()
                if item is None:
                    return
                yield item
        finally:
            with self._cond:
                if q in self._queues:
                    self._queues.remove(q)


    # -- commands --------------------------------------------------------------------------

    def _command(self, method: str, *args: Any, **kwargs: Any) -> bool:
        with self._lock:
            now = time.monotonic()
            ok = getattr(self.core, method)(*args, now=now, **kwargs)
            self._pump(now)
            return bool(ok)

    def reset_odometry(self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        with self._lock:
            self.core.reset_odometry(pose, now=time.monotonic())

    # -- the byte pump ---------------------------------------------------------------------

    def _pump(self, now: float) -> None:
        """Run the core's timers and write its bytes (call with the lock held)."""
        core = self.core
        for _ in range(32):
            out = core.poll(now)
            port = self._port
            if port is None or self._io_error is not None:
                break
            try:
                if core.baud != self._port_baud:
                    port.flush()  # the bytes before the change go out at the old baud
                    port.baudrate = core.baud
                    self._port_baud = core.baud
                if out:
                    port.write(out)
                    self.last_tx_time = time.monotonic()
                    if self._log is not None:
                        self._log_tx(out)
            except (serial.SerialException, OSError) as exc:
                self._io_error = exc
                break
            if core.next_deadline() > now:
                break

    def _log_tx(self, data: bytes) -> None:
        t = self.last_tx_time + self._wall_offset
        lw = self._log
        try:
            lw.raw(self.name, "tx", t, data)
            for cmd in self._tx_decoder.feed(data):
                _records().write_command(lw, self.name, t, cmd)
        except Exception:  # noqa: BLE001 - a failing log must not stop the robot
            log.exception("%s: log write failed", self.name)

    # -- the reader thread -----------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            port = self._port
            if port is None or self._io_error is not None:
                if not self._recover():
                    break
                continue
            with self._lock:
                wait = self.core.next_deadline() - time.monotonic()
            wait = min(max(wait, 0.0), _MAX_WAIT_S)
            try:
                data = self._read(port, wait)
            except (serial.SerialException, OSError, TypeError, ValueError) as exc:
                if self._stop.is_set():
                    break
                self._io_error = exc
                continue
            now = time.monotonic()
            with self._lock:
                events = self.core.feed(data, now) if data else []
                self._pump(now)
                events += self.core.take_events()
            if events:
                self._dispatch(events)
            if self._running_call is not None:
                self._check_slow_call(now)
            if data and self._log is not None:
                # After the callbacks: a controller's command does not wait for the log.
                self._log_rx(now, data)

    def _read(self, port: serial.SerialBase, wait: float) -> bytes:
        if self._selectable:
            ready, _, _ = select.select([port.fileno(), self._wake_r], [], [], wait)
            if self._wake_r in ready:
                os.read(self._wake_r, 64)
            if port.fileno() not in ready:
                return b""
            return port.read(4096)
        data = port.read(max(1, port.in_waiting))
        if data and port.in_waiting:
            data += port.read(port.in_waiting)
        return data

    def _recover(self) -> bool:
        """After an I/O error: tell the core, reopen the port with backoff. False: give up."""
        exc = self._io_error
        now = time.monotonic()
        with self._lock:
            if exc is not None:
                self.core.link_lost(now, f"{type(exc).__name__}: {exc}")
            events = self.core.take_events()
            port, self._port = self._port, None
            self._io_error = None
        self._close_port(port)
        self._dispatch(events)
        if exc is not None and not self.core.was_connected:
            # Never connected yet, and the link keeps failing: a TCP robot server that takes
            # one client at a time accepts and closes at once while another client holds the
            # robot. Say so after a few tries rather than after the whole connect timeout.
            self._handshake_link_errors += 1
            if self._handshake_link_errors >= _HANDSHAKE_LINK_ERRORS:
                seen = (f"the link failed {self._handshake_link_errors} times during the "
                        f"handshake ({type(exc).__name__}: {exc})")
                if _is_tcp(self.url):
                    seen += (": another client may hold the robot (a robot server serves one "
                             "client at a time); stop that client and try again")
                with self._cond:
                    self._failure = seen
                    self._cond.notify_all()
                return False
        if self.core.closed or (self.core.was_connected and not self.core.reconnect):
            if not self.core.closed:
                with self._cond:
                    self._failure = self._failure or "link lost"
                    self._cond.notify_all()
            return False
        attempt = 0
        while not self._stop.is_set():
            try:
                new = open_port(self.url, self.core.start_baud)
            except ConnectError as err:
                delay = _REOPEN_BACKOFF_S[min(attempt, len(_REOPEN_BACKOFF_S) - 1)]
                attempt += 1
                if attempt == 1:
                    log.warning("%s: reopening: %s", self.name, err)
                self._stop.wait(delay)
                continue
            with self._lock:
                self._attach(new)
                now = time.monotonic()
                self.core.restart(now)
                self._pump(now)
                events = self.core.take_events()
            self._dispatch(events)
            return True
        return False

    @staticmethod
    def _close_port(port: serial.SerialBase | None) -> None:
        if port is None:
            return
        try:
            port.close()
        except Exception:  # noqa: BLE001 - the port is already broken
            pass

    def _dispatch(self, events: list[Event]) -> None:
        """Publish events (reader thread): the latest state, the state queues, the connect
        result and the log at once; listeners get them on the dispatcher thread."""
        for ev in events:
            if isinstance(ev, State):
                st = ev.state
                with self._cond:
                    self._latest = st
                    for q in self._queues:
                        try:
                            q.put_nowait(st)
                        except queue.Full:
                            try:
                                q.get_nowait()
                                q.put_nowait(st)
                            except (queue.Empty, queue.Full):
                                pass
                    self._cond.notify_all()
                if self._log is not None:
                    self._log_state(st)
                continue
            self._log_event(ev)
            if isinstance(ev, Connected):
                with self._cond:
                    self._connected_event = ev
                    self._cond.notify_all()
            elif isinstance(ev, ConnectFailed):
                with self._cond:
                    self._failure = ev.reason
                    self._cond.notify_all()
        if self._listeners:
            with self._pending_cond:
                self._pending.extend(events)
                self._pending_cond.notify()

    def _dispatch_loop(self) -> None:
        """The dispatcher thread: run the listeners on the events the reader published."""
        while True:
            with self._pending_cond:
                self._pending_cond.wait_for(lambda: self._pending or self._dispatch_stop)
                if not self._pending:
                    return
                batch = list(self._pending)
                self._pending.clear()
            newest_state = max((i for i, ev in enumerate(batch) if isinstance(ev, State)),
                               default=-1)
            for i, ev in enumerate(batch):
                if isinstance(ev, State):
                    if i != newest_state:
                        self.states_skipped += 1
                        continue
                    for listener in self._listeners:
                        self._call(listener.callback, ev.state)
                    continue
                for listener in self._listeners:
                    if not listener.states_only:
                        self._call(listener.callback, ev)

    def _call(self, callback: Callable[[Any], None], arg: Any) -> None:
        reported = [False]
        started = time.monotonic()
        self._running_call = (callback, started, reported)
        try:
            callback(arg)
        except Exception:  # noqa: BLE001 - a listener's bug must not kill the dispatcher
            self.callback_errors += 1
            log.exception("%s: listener %r failed", self.name, callback)
        finally:
            self._running_call = None
        took = time.monotonic() - started
        if not reported[0] and took > self.slow_callback_s:
            self._report_slow(callback, took, done=True)

    def _check_slow_call(self, now: float) -> None:
        """Reader thread: report a listener call still running past ``slow_callback_s``."""
        running = self._running_call
        if running is None:
            return
        callback, started, reported = running
        if not reported[0] and now - started > self.slow_callback_s:
            reported[0] = True
            self._report_slow(callback, now - started, done=False)

    def _report_slow(self, callback: Callable[[Any], None], took: float, done: bool) -> None:
        self.slow_callbacks += 1
        log.warning("%s: slow callback %r: %s %.2f s (limit %.2f s); the driver's timers run "
                    "regardless, newer states replace the ones it misses", self.name, callback,
                    "took" if done else "running for", took, self.slow_callback_s)

    # -- logging ---------------------------------------------------------------------------

    def _log_rx(self, now: float, data: bytes) -> None:
        try:
            self._log.raw(self.name, "rx", now + self._wall_offset, data)
        except Exception:  # noqa: BLE001
            log.exception("%s: log write failed", self.name)

    def _log_state(self, st: RobotState) -> None:
        t = st.t + self._wall_offset
        lw = self._log
        try:
            _records().write_state(lw, self.name, t, st)
        except Exception:  # noqa: BLE001
            log.exception("%s: log write failed", self.name)

    def _log_event(self, ev: Event) -> None:
        text = describe(ev)
        # ConnectFailed is not a warning here: `connect` raises it as ConnectError, and the
        # program says it once (a bare logging setup would print it a second time).
        level = logging.WARNING if isinstance(ev, Lost | CommandTimeout) else logging.INFO
        log.log(level, "%s: %s", self.name, text)
        if self._log is None:
            return
        try:
            _records().write_event(self._log, self.name, ev.t + self._wall_offset,
                                type(ev).__name__, text)
        except Exception:  # noqa: BLE001
            log.exception("%s: log write failed", self.name)

    # -- shutdown --------------------------------------------------------------------------

    def close(self, timeout: float = 2.0) -> None:
        """Stop, ENABLE 0, CLOSE 1, close the port (and an owned log). Idempotent."""
        self._shutdown(graceful=True, timeout=timeout)

    def _shutdown(self, graceful: bool, timeout: float = 2.0) -> None:
        if self._closed:
            return
        if graceful and self._port is not None and self._io_error is None:
            end = time.monotonic() + timeout
            with self._lock:
                self.core.close(time.monotonic())
                self._pump(time.monotonic())
            while not self.core.closed and self._io_error is None:
                now = time.monotonic()
                if now >= end:
                    break
                with self._lock:
                    wait = self.core.next_deadline() - now
                if wait > 0:
                    time.sleep(min(wait, end - now, 0.05))
                with self._lock:
                    self._pump(time.monotonic())
            if self._port is not None and self._io_error is None:
                try:
                    self._port.flush()
                except (serial.SerialException, OSError):
                    pass
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        # The dispatcher delivers what the reader published, then ends; a listener stuck
        # for good is not waited for past 2 s (the robot is already stopped and closed).
        with self._pending_cond:
            self._dispatch_stop = True
            self._pending_cond.notify()
        dispatcher = self._dispatcher
        if dispatcher is not None and dispatcher is not threading.current_thread():
            dispatcher.join(timeout=2.0)
        with self._lock:
            port, self._port = self._port, None
        self._close_port(port)
        with self._cond:
            self._closed = True
            for q in self._queues:
                try:
                    q.put_nowait(None)
                except queue.Full:
                    pass
            self._cond.notify_all()
        _OPEN_ROBOTS.discard(self)
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        if self._own_log and self._log is not None:
            try:
                self._log.close()
            except Exception:  # noqa: BLE001
                log.exception("%s: closing the log failed", self.name)

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        ident = self.identity
        who = f" {ident.name} ({ident.subtype})" if ident else ""
        return f"<Robot {self.url}{who} {self.core.phase}>"



def _records() -> Any:
    # The log's record shapes pull in the MCAP library: only a robot that logs needs them.
    from p3dx.log import records

    return records
