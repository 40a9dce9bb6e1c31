"""`Robot`'s API on a virtual clock: driver cores and emulated firmwares in lock-step.

A `LockstepWorld` owns an emulated `p3dx.emulator.World` and one virtual clock; each of its
`LockstepRobot` objects is a `DriverCore` wired to one of the world's firmwares by in-memory
byte pipes. Nothing runs in a thread and nothing sleeps: time moves only when a caller waits
(`LockstepRobot.wait_state`, `LockstepWorld.sleep`, `LockstepWorld.run_until`), and then it
jumps from one event (a SIP due, a byte delivered, a driver timer) to the next. Every byte of
the protocol passes, so what runs here runs on a real robot; a mission runs hundreds of times
faster than real time.

The robot objects have `p3dx.driver.Robot`'s methods and properties (state, `wait_state`,
`states`, `on_state`/`on_event`, commands, `close`, ``with``), so a program written for one
runs on the other: `p3dx.connect("sim://")` gives a `LockstepRobot` on a world of its own.
Differences, by nature: callbacks run synchronously inside the waiting call (there is no
other thread to run them); a timeout is virtual seconds; `clock()` is the virtual time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import Any

from p3dx import protocol as P
from p3dx.driver.core import DriverCore
from p3dx.driver.interface import Listener, RobotInterface
from p3dx.driver.state import (
    ConnectError,
    Event,
    RobotState,
    State,
    describe,
)
from p3dx.params import RobotParams

__all__ = ["LockstepRobot", "LockstepStall", "LockstepWorld", "RawSink", "connect_sim"]

#: ``on_raw(robot name, "rx" | "tx", t, bytes)``: every byte, as it passes
RawSink = Callable[[str, str, float, bytes], None]


class LockstepStall(RuntimeError):
    """Nothing happened for the given span of virtual time while waiting for something."""



class LockstepWorld:
    """An emulated world and the driver cores connected to it, on one virtual clock.

    ``world``: a `p3dx.emulator.World`. Robots are added with `robot` (then connected
    together with `connect`) or `connect_robot`; index ``i`` is the world's robot ``i``.
    """

    def __init__(self, world: Any) -> None:
        self.world = world
        #: the virtual time (s), from 0
        self.now = 0.0
        self.robots: list[LockstepRobot] = []
        self._by_index: dict[int, LockstepRobot] = {}

    def robot(self, index: int, *, params: RobotParams | None = None, name: str | None = None,
              log: Any = None, on_raw: RawSink | None = None,
              initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
              command_timeout: float | None = 0.6, **core_options: Any) -> LockstepRobot:
        """A robot on the world's robot ``index``, not yet connected."""
        if index in self._by_index:
            raise ValueError(f"robot {index}: already has a driver")
        spec = self.world.specs[index]
        link = core_options.pop("link", spec.link)
        core = DriverCore(params, link=link, initial_pose=initial_pose,
                          command_timeout=command_timeout, **core_options)
        robot = LockstepRobot(self, index, core, name=name or spec.name, log=log,
                              on_raw=on_raw)
        if link == "serial":
            # The driver's port runs at the baud it asks for, from its next write on.
            self.world.set_client_baud(index, lambda: core.baud)
        self.robots.append(robot)
        self._by_index[index] = robot
        return robot

    def connect(self, robots: Sequence[LockstepRobot], timeout: float = 30.0) -> None:
        """Connect ``robots`` at the same virtual time, as robots powered on together."""
        for r in robots:
            r.core.start(self.now)
            r._flush()  # SYNC0 goes out now (next_deadline does not count queued bytes)
        self.run_until(lambda: all(r.core.connected or r.core.failure for r in robots),
                       timeout, "connecting")
        failed = [r for r in robots if not r.core.connected]
        if failed:
            raise ConnectError("; ".join(f"{r.url}: {r.core.failure or 'no connection'}"
                                         for r in failed))
        self.run_until(lambda: all(r.state is not None for r in robots),
                       3 * max(r.core.sip_cycle_s for r in robots), "the first SIP")

    def connect_robot(self, index: int, **options: Any) -> LockstepRobot:
        robot = self.robot(index, **options)
        self.connect([robot])
        return robot

    # -- time ------------------------------------------------------------------------------

    def _next_event(self) -> float:
        t = self.world.next_deadline()
        for fw in self.world.firmwares:
            t = min(t, fw.next_deadline())
        for r in self.robots:
            t = min(t, r.core.next_deadline())
        return t

    def _step(self, t: float) -> None:
        self.now = max(self.now, t)
        for i, data in enumerate(self.world.advance(self.now)):
            if data:
                robot = self._by_index.get(i)
                if robot is not None:
                    robot._receive(data)
        for robot in self.robots:
            for _ in range(5):  # a reply may make the driver answer at once
                if not robot._flush():
                    break

    def run_until(self, done: Callable[[], bool], limit_s: float, what: str = "") -> None:
        """Advance the virtual clock event by event until ``done()``; `LockstepStall` if
        nothing happens for ``limit_s`` virtual seconds first."""
        end = self.now + limit_s
        while not done():
            t = self._next_event()
            if t > end:
                raise LockstepStall(f"lock-step: nothing happened for {limit_s:g} s of virtual "
                                    f"time{' (' + what + ')' if what else ''}")
            self._step(t)

    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Like `run_until`, but the clock stops at ``now + timeout`` if ``done()`` is still
        false then (returns False): a virtual wait with a timeout."""
        end = self.now + timeout
        while not done():
            t = self._next_event()
            if t > end:
                self.now = max(self.now, end)
                return False
            self._step(t)
        return True

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of virtual time pass (the robots run meanwhile)."""
        self.wait_until(lambda: False, seconds)


class LockstepRobot(RobotInterface):
    """One robot of a `LockstepWorld`, with `p3dx.driver.Robot`'s API (see the module doc)."""

    def __init__(self, world: LockstepWorld, index: int, core: DriverCore, *, name: str,
                 log: Any = None, on_raw: RawSink | None = None) -> None:
        self.lockstep = world
        self.index = index
        self.core = core
        self.name = name
        self.url = f"sim://{name}"
        self.log = log
        self.on_raw = on_raw
        self._listeners: list[Listener] = []
        self._closed = False
        self._owns_world = False
        self._tx_decoder = P.Decoder("client") if log is not None else None
        self.callback_errors = 0

    # -- the byte pipes --------------------------------------------------------------------

    def _receive(self, data: bytes) -> None:
        now = self.lockstep.now
        if self.on_raw is not None:
            self.on_raw(self.name, "rx", now, data)
        if self.log is not None:
            self.log.raw(self.name, "rx", now, data)
        self._dispatch(self.core.feed(data, now))

    def _flush(self) -> bool:
        """Write what the driver has to send; True if it sent anything."""
        now = self.lockstep.now
        out = self.core.poll(now)
        events = self.core.take_events()
        if events:
            self._dispatch(events)
        if not out:
            return False
        if self.on_raw is not None:
            self.on_raw(self.name, "tx", now, out)
        if self.log is not None:
            self.log.raw(self.name, "tx", now, out)
            assert self._tx_decoder is not None
            for cmd in self._tx_decoder.feed(out):
                _records().write_command(self.log, self.name, now, cmd)
        reply = self.lockstep.world.feed(self.index, out, now)
        if reply:
            self._receive(reply)
        return True

    def _dispatch(self, events: list[Event]) -> None:
        for ev in events:
            if isinstance(ev, State):
                if self.log is not None:
                    _records().write_state(self.log, self.name, ev.t, ev.state)
            elif self.log is not None:
                _records().write_event(self.log, self.name, ev.t, type(ev).__name__,
                                     describe(ev))
            for listener in list(self._listeners):
                if listener.states_only and not isinstance(ev, State):
                    continue
                try:
                    listener.callback(ev.state if listener.states_only else ev)  # type: ignore[attr-defined]
                except Exception:  # noqa: BLE001 - as Robot: a failing callback is counted
                    self.callback_errors += 1

    # -- properties ------------------------------------------------------------------------

    def clock(self) -> float:
        """The time base of ``state.t``: the world's virtual time."""
        return self.lockstep.now

    def counters(self) -> dict[str, int]:
        out = self.core.counters()
        out["callback_errors"] = self.callback_errors
        out["slow_callbacks"] = 0
        out["states_skipped"] = 0
        return out

    # -- state access ----------------------------------------------------------------------

    def wait_state(self, timeout: float = 1.0, newer_than: int | None = None) -> RobotState:
        """The next state newer than ``newer_than`` (a seq; default: the latest now), running
        the virtual clock; TimeoutError after ``timeout`` virtual seconds."""
        if self._closed:
            raise ConnectError(f"{self.url}: robot closed")
        latest = self.core.state
        seq = newer_than if newer_than is not None else (latest.seq if latest else 0)

        def fresh() -> bool:
            st = self.core.state
            return st is not None and st.seq > seq

        if not self.lockstep.wait_until(fresh, timeout):
            raise TimeoutError(f"{self.url}: no SIP within {timeout:g} s "
                               f"(link {'up' if self.connected else self.core.phase})")
        assert self.core.state is not None
        return self.core.state

    def states(self, maxsize: int = 1000) -> Iterator[RobotState]:
        """Every state from now on, in order, until the robot is closed or stays silent."""
        seq = self.core.state.seq if self.core.state else 0
        while not self._closed:
            try:
                st = self.wait_state(8 * self.core.sip_cycle_s, newer_than=seq)
            except (TimeoutError, ConnectError):
                return
            seq = st.seq
            yield st


    # -- commands --------------------------------------------------------------------------

    def _command(self, method: str, *args: Any, **kwargs: Any) -> bool:
        ok = getattr(self.core, method)(*args, now=self.lockstep.now, **kwargs)
        self._flush()
        return bool(ok)

    def reset_odometry(self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.core.reset_odometry(pose, now=self.lockstep.now)

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of virtual time pass (what `time.sleep` is to a `Robot`)."""
        self.lockstep.sleep(seconds)

    # -- shutdown --------------------------------------------------------------------------

    def close(self, timeout: float = 2.0) -> None:
        """Stop, ENABLE 0, CLOSE 1, as `Robot.close`. Idempotent."""
        if self._closed:
            return
        self.core.close(self.lockstep.now)
        self._flush()
        try:
            self.lockstep.run_until(lambda: self.core.closed, timeout, "closing")
        except LockstepStall:
            pass  # a firmware that never answers CLOSE: the core is closing, nothing to wait for
        self._closed = True
        if self._owns_world and self.log is not None and hasattr(self.log, "close"):
            self.log.close()

    def __enter__(self) -> LockstepRobot:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<LockstepRobot {self.name} t={self.lockstep.now:.3f} {self.core.phase}>"



def connect_sim(url: str = "sim://", *, params: RobotParams | None = None, log: Any = None,
                faults: Any = None, seed: int = 1,
                initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                **options: Any) -> LockstepRobot:
    """``sim://[NAME]``: one emulated P3-DX at the origin of a world of its own, connected
    over TCP-like unpaced pipes; ``faults`` (`p3dx.emulator.Faults`) act on it. The robot owns
    its world: closing it ends the simulation."""
    from p3dx.emulator import Faults, RobotSpec, World

    if not url.startswith("sim://"):
        raise ValueError(f"{url}: expected a sim:// URL")
    name = url[len("sim://"):].strip("/") or "robot"
    spec = RobotSpec(name=name, pose=(0.0, 0.0, 0.0), params=params,
                     faults=faults or Faults(), link="tcp")
    world = LockstepWorld(World([spec], seed=seed))
    robot = world.robot(0, params=params, name=name, log=log, initial_pose=initial_pose,
                        **options)
    robot._owns_world = True
    world.connect([robot])
    return robot


def _records() -> Any:
    # The log's record shapes pull in the MCAP library: only a robot that logs needs them.
    from p3dx.log import records

    return records
