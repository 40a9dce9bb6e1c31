"""Test clients written from PROTOCOL.md, independent of p3dx.driver.

* `AriaClient`: ARIA's ``ArRobot`` as PROTOCOL.md 2.2 describes it: the modem string on serial,
  SYNC0/1/2 with a 1000 ms wait each, the "robot already open" path (CLOSE 1 for every 0x32),
  the no-reply recovery (CLOSE 1 at every baud on serial, OPEN 1 to dislodge), OPEN 1, the
  subtype check, CONFIG 1 re-sent every 200 ms for up to 1000 ms, the HOSTBAUD switch with its
  900 ms fallback, BATTERYINFO 1, then SETV/SETA/SETRV/SETRA from the config; a cycle chained to
  SIP arrival with VEL/RVEL sent on change and every 500 ms (PULSE after 500 ms of silence), the
  8 s connection timeout, and odometry with the 15-bit unwrap of 4.2, relative to the first SIP.
  ``disconnect`` sends ENABLE 0, CLOSE 1 and keeps the link open, as AriaCoda does.
* `P2osClient`: the ROS p2os driver (2.5): bare SYNCs tried at 9600, 38400, 19200, 115200,
  57600, one bare CLOSE on the first unexpected reply, bare OPEN then PULSE, bare STOP and CLOSE
  at shutdown; 12-bit position wrap and absolute THPOS.

Transports: `TcpTransport`, `SerialTransport` (pyserial on a pty or device), both on the wall
clock, and `LockstepTransport`, on a `p3dx.emulator.World`'s virtual clock: the same client code
runs against real ports and in lock-step.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass, field
from typing import Protocol

from p3dx import protocol as P

MODEM_STRING = b"WMS2\r"
BAUD_CODES = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}
ARIA_SWEEP = (9600, 38400, 115200, 19200, 57600)
P2OS_BAUDS = (9600, 38400, 19200, 115200, 57600)
# Subtypes ARIA has built-in parameters for (a few of its ~50; PROTOCOL.md 6.1).
KNOWN_SUBTYPES = {"p3dx": (0.485, 0.001534), "p3dx-sh": (1.0, 0.001534),
                  "p3dx-sh-lms1xx": (1.0, 0.001534), "p3dx-sh-lms500": (1.0, 0.001534)}
DIFF_CONV = 0.0056


class ConnectError(Exception):
    pass


class Transport(Protocol):
    serial: bool
    baud: int

    def now(self) -> float: ...
    def write(self, data: bytes) -> None: ...
    def read(self, timeout: float) -> bytes: ...
    def sleep(self, dt: float) -> None: ...
    def set_baud(self, baud: int) -> None: ...
    def drain(self) -> None: ...
    def close(self) -> None: ...


class TcpTransport:
    serial = False

    def __init__(self, host: str, port: int, timeout: float = 2.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.baud = 0
        self.written = bytearray()

    def now(self) -> float:
        return time.monotonic()

    def write(self, data: bytes) -> None:
        self.written += data
        self.sock.sendall(data)

    def read(self, timeout: float) -> bytes:
        self.sock.settimeout(max(timeout, 1e-4))
        try:
            data = self.sock.recv(65536)
        except TimeoutError:
            return b""
        if not data:
            raise ConnectionError("robot closed the TCP connection")
        return data

    def sleep(self, dt: float) -> None:
        time.sleep(dt)

    def set_baud(self, baud: int) -> None:
        pass

    def drain(self) -> None:
        while self.read(0.0):
            pass

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    serial = True

    def __init__(self, path: str, baud: int = 9600) -> None:
        import serial

        self.port = serial.Serial(path, baud, timeout=0.0)
        self.baud = baud
        self.written = bytearray()

    def now(self) -> float:
        return time.monotonic()

    def write(self, data: bytes) -> None:
        self.written += data
        self.port.write(data)

    def read(self, timeout: float) -> bytes:
        self.port.timeout = max(timeout, 0.0)
        first = self.port.read(1)
        if not first:
            return b""
        return first + self.port.read(self.port.in_waiting) if self.port.in_waiting else first

    def sleep(self, dt: float) -> None:
        time.sleep(dt)

    def set_baud(self, baud: int) -> None:
        self.port.baudrate = baud
        self.baud = baud

    def drain(self) -> None:
        self.port.reset_input_buffer()

    def close(self) -> None:
        self.port.close()


class LockstepTransport:
    """Robot ``index`` of a lock-step World, on its virtual clock (time moves only in read and
    sleep). Other robots' output is discarded."""

    def __init__(self, world: object, index: int = 0, *, serial: bool = False,
                 baud: int = 9600, start: float = 0.0) -> None:
        self.world = world
        self.index = index
        self.serial = serial
        self.baud = baud
        self.t = start
        self.buf = bytearray()
        self.written = bytearray()
        self.world.set_link(index, "serial" if serial else "tcp")  # type: ignore[attr-defined]
        if serial:
            self.world.set_client_baud(index, baud)  # type: ignore[attr-defined]

    def now(self) -> float:
        return self.t

    def write(self, data: bytes) -> None:
        self.written += data
        self.buf += self.world.feed(self.index, data, self.t)  # type: ignore[attr-defined]

    def _step(self, t_end: float) -> None:
        world = self.world
        while True:
            d = world.next_deadline()  # type: ignore[attr-defined]
            if d > t_end:
                self.t = max(self.t, t_end)
                return
            self.t = max(self.t, d)
            out = world.advance(self.t)[self.index]  # type: ignore[attr-defined]
            if out:
                self.buf += out
                return

    def read(self, timeout: float) -> bytes:
        t_end = self.t + max(timeout, 0.0)
        while not self.buf and self.t < t_end:
            self._step(t_end)
        if not self.buf:
            self._step(t_end)
        data = bytes(self.buf)
        self.buf.clear()
        return data

    def sleep(self, dt: float) -> None:
        t_end = self.t + dt
        while self.t < t_end:
            self._step(t_end)

    def set_baud(self, baud: int) -> None:
        self.baud = baud
        if self.serial:
            self.world.set_client_baud(self.index, baud)  # type: ignore[attr-defined]

    def drain(self) -> None:
        self.buf.clear()

    def close(self) -> None:
        pass


@dataclass
class Odometry:
    """ARIA's pose from SIPs (PROTOCOL.md 4.2): mm and degrees, relative to the first SIP."""

    dist_conv: float = 1.0
    angle_conv: float = 0.001534
    x: float = 0.0
    y: float = 0.0
    th: float = 0.0  # degrees, (-180, 180]
    _last: tuple[int, int, int] | None = None
    _enc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # raw frame, mm, deg
    _origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # encoder pose of the first SIP
    _base: tuple[float, float, float] = (0.0, 0.0, 0.0)  # reported pose at the first SIP

    def update(self, sip: P.Sip) -> None:
        x, y, th = sip.xpos & 0x7FFF, sip.ypos & 0x7FFF, sip.thpos
        if self._last is None:
            self._last = (x, y, th)
            self._origin = (self._enc[0], self._enc[1], self._enc[2])
            self._pose()
            return
        dx, dy = x - self._last[0], y - self._last[1]
        if dx > 0x1000:
            dx -= 0x8000
        elif dx < -0x1000:
            dx += 0x8000
        if dy > 0x1000:
            dy -= 0x8000
        elif dy < -0x1000:
            dy += 0x8000
        dth = th - self._last[2]  # plain 16-bit difference, no wrap handling
        self._last = (x, y, th)
        self._enc[0] += dx * self.dist_conv
        self._enc[1] += dy * self.dist_conv
        self._enc[2] = _fix(self._enc[2] + math.degrees(dth * self.angle_conv))
        self._pose()

    def _pose(self) -> None:
        # pose = base ∘ origin⁻¹ ∘ encoder pose
        ox, oy, oth = self._origin
        c, s = math.cos(math.radians(-oth)), math.sin(math.radians(-oth))
        dx, dy = self._enc[0] - ox, self._enc[1] - oy
        rx, ry = c * dx - s * dy, s * dx + c * dy
        bx, by, bth = self._base
        c, s = math.cos(math.radians(bth)), math.sin(math.radians(bth))
        self.x, self.y = bx + c * rx - s * ry, by + s * rx + c * ry
        self.th = _fix(bth + self._enc[2] - oth)

    def reset_reference(self) -> None:
        """A new connection: the next SIP becomes the reference; the pose stays (ARIA)."""
        self._last = None
        self._base = (self.x, self.y, self.th)


def _fix(deg: float) -> float:
    d = math.fmod(deg, 360.0)
    if d > 180.0:
        d -= 360.0
    elif d <= -180.0:
        d += 360.0
    return d


class AriaClient:
    """ARIA's ArRobot connection and cycle, from PROTOCOL.md 2.2 and 5."""

    def __init__(self, transport: Transport, *, cycle: float = 0.1, try_harder: bool = True,
                 switch_to_baud: int = 38400, keepalive: bool = True,
                 connection_timeout: float = 8.0) -> None:
        self.tr = transport
        self.cycle = cycle
        self.try_harder = try_harder
        self.switch_to_baud = switch_to_baud
        self.keepalive = keepalive
        self.connection_timeout = connection_timeout
        self.decoder = P.Decoder("robot")
        self.pending: list[object] = []
        self.odometry = Odometry()
        self.name = self.robot_type = self.subtype = ""
        self.config: P.Config | None = None
        self.sips: list[tuple[float, P.Sip]] = []
        self.last_sip: P.Sip | None = None
        self.sent: list[tuple[float, P.Command]] = []
        self.connected = False
        self.connect_time = 0.0
        self.start_baud = transport.baud
        self.vel: int | None = None  # mm/s, direct motion
        self.rot_vel: int | None = None  # deg/s
        self._vel_sent = (-1.0, None)
        self._rvel_sent = (-1.0, None)
        self._last_send = -math.inf
        self._last_sip_t = 0.0
        self.lost = False

    # --- bytes -------------------------------------------------------------------------

    def send(self, cmd: P.Command) -> None:
        t = self.tr.now()
        self.sent.append((t, cmd))
        self._last_send = t
        self.tr.write(cmd.encode())

    def _next_packet(self, timeout: float) -> object | None:
        deadline = self.tr.now() + timeout
        while not self.pending:
            left = deadline - self.tr.now()
            if left <= 0:
                return None
            data = self.tr.read(left)
            if data:
                self.pending.extend(self.decoder.feed(data))
        return self.pending.pop(0)

    def _handle(self, pkt: object) -> None:
        if isinstance(pkt, P.Sip):
            self.odometry.update(pkt)
            self.last_sip = pkt
            self._last_sip_t = self.tr.now()
            self.sips.append((self._last_sip_t, pkt))
        elif isinstance(pkt, P.Config) and self.config is None and self._want_config:
            self.config = pkt

    _want_config = False

    # --- connection --------------------------------------------------------------------

    def connect(self) -> None:
        tr = self.tr
        t0 = tr.now()
        if tr.serial:
            tr.write(MODEM_STRING)
        tr.drain()
        self.pending.clear()
        state, no_packet, attempts, ever_answered = 0, 0, 0, False
        sync2: P.Sync2Reply | None = None
        while sync2 is None:
            attempts += 1
            if attempts > 50:
                raise ConnectError("too many attempts")
            self.send(P.Sync(state))
            pkt = self._next_packet(1.0)
            if pkt is None:
                no_packet += 1
                state = 0
                if self.try_harder:
                    if no_packet == 2 and tr.serial and not ever_answered:
                        start = tr.baud
                        for baud in ARIA_SWEEP:
                            tr.set_baud(baud)
                            self.send(P.Close(1))
                            tr.sleep(0.003)
                        tr.set_baud(start)
                    if no_packet > 3:
                        self.send(P.Open(1))
                if (no_packet > 5 and no_packet >= attempts) or no_packet > 10:
                    raise ConnectError("no robot responding")
                continue
            ever_answered = True
            pid = getattr(pkt, "packet_id", None)
            if pid == state:
                if state == 2:
                    if not isinstance(pkt, P.Sync2Reply):
                        state = 0
                        continue
                    sync2 = pkt
                state += 1
            elif pid == 0x32:
                # The robot is open from an earlier session: close it and start over.
                self.send(P.Close(1))
                window = tr.now() + 2 * self.cycle
                while True:
                    more = self._next_packet(max(0.0, window - tr.now()))
                    if more is None:
                        break
                    if getattr(more, "packet_id", None) == 0x32:
                        self.send(P.Close(1))
                state = 0
            elif pid == 0xFF:
                tr.drain()
                self.pending.clear()
                state = 0
            else:
                state = 0
        self.name, self.robot_type = sync2.name, sync2.robot_type
        self.subtype = sync2.subtype.lower()
        tr.sleep(self.cycle)
        self.send(P.Open(1))
        if self.subtype not in KNOWN_SUBTYPES:
            self.send(P.Close(1))
            raise ConnectError(f"unknown subtype {self.subtype!r}")
        dist, angle = KNOWN_SUBTYPES[self.subtype]
        self.odometry.dist_conv, self.odometry.angle_conv = dist, angle
        self.odometry.reset_reference()
        # CONFIG: re-sent every 200 ms, for up to 1000 ms; SIPs go through the handlers.
        self._want_config = True
        self.config = None
        t_cfg = tr.now()
        last_req = -math.inf
        while self.config is None and tr.now() - t_cfg < 1.0:
            if tr.now() - last_req >= 0.2:
                self.send(P.ConfigRequest(1))
                last_req = tr.now()
            pkt = self._next_packet(min(0.05, max(0.0, 1.0 - (tr.now() - t_cfg))))
            if pkt is not None:
                self._handle(pkt)
        self._want_config = False
        cfg = self.config
        if (tr.serial and cfg is not None and cfg.reset_baud == 2
                and self.switch_to_baud in BAUD_CODES and self.switch_to_baud > tr.baud):
            self._switch_baud(self.switch_to_baud)
        self.connected = True
        self.connect_time = tr.now() - t0
        self._last_sip_t = tr.now()
        self.send(P.BatteryInfo(1))
        if cfg is not None:
            # ARIA's state reflector hands the config's working values back to the robot.
            for cmd in (P.SetV(cfg.trans_vel_max), P.SetA(cfg.trans_accel),
                        P.SetA(-cfg.trans_decel), P.SetRV(cfg.rot_vel_max),
                        P.SetRA(cfg.rot_accel), P.SetRA(-cfg.rot_decel)):
                self.send(cmd)

    def _switch_baud(self, baud: int) -> None:
        tr = self.tr
        old = tr.baud
        tr.drain()
        self.pending.clear()
        self.send(P.HostBaud(BAUD_CODES[baud]))
        tr.sleep(0.01)
        tr.set_baud(baud)
        tr.sleep(0.01)
        self.send(P.Pulse())
        start = tr.now()
        while tr.now() - start < 0.9:
            pkt = self._next_packet(0.1)
            if pkt is not None:
                self._handle(pkt)
                return
            self.send(P.Pulse())
        tr.set_baud(old)

    # --- the cycle ---------------------------------------------------------------------

    def enable_motors(self) -> None:
        self.send(P.Enable(1))

    def set_vel(self, mm_s: int | None) -> None:
        self.vel = mm_s

    def set_rot_vel(self, deg_s: int | None) -> None:
        self.rot_vel = deg_s

    def stop(self) -> None:
        self.vel, self.rot_vel = 0, 0

    def run(self, duration: float) -> None:
        """Run ARIA's cycle for ``duration`` seconds: one cycle per SIP (or 2 cycles' wait)."""
        tr = self.tr
        end = tr.now() + duration
        while tr.now() < end:
            wait_until = tr.now() + 2 * self.cycle
            while tr.now() < min(wait_until, end):
                pkt = self._next_packet(max(0.0, min(wait_until, end) - tr.now()))
                if pkt is None:
                    break
                self._handle(pkt)
                if isinstance(pkt, P.Sip):
                    break
            if tr.now() - self._last_sip_t > self.connection_timeout:
                self.lost = True
                return
            self._reflect()

    def _reflect(self) -> None:
        if not self.keepalive:
            return
        now = self.tr.now()
        sent = False
        if self.vel is not None and (self._vel_sent[1] != self.vel
                                     or now - self._vel_sent[0] >= 0.5):
            self.send(P.Vel(self.vel))
            self._vel_sent = (now, self.vel)
            sent = True
        if self.rot_vel is not None and (self._rvel_sent[1] != self.rot_vel
                                         or now - self._rvel_sent[0] >= 0.5):
            self.send(P.RVel(self.rot_vel))
            self._rvel_sent = (now, self.rot_vel)
            sent = True
        if not sent and now - self._last_send > 0.5:
            self.send(P.Pulse())

    # --- readings ----------------------------------------------------------------------

    @property
    def pose(self) -> tuple[float, float, float]:
        o = self.odometry
        return o.x, o.y, o.th

    @property
    def velocity(self) -> float:
        s = self.last_sip
        return 0.0 if s is None else (s.l_vel + s.r_vel) / 2.0

    @property
    def rotational_velocity(self) -> float:
        s = self.last_sip
        if s is None:
            return 0.0
        if s.rotvel is not None:
            return s.rotvel / 10.0
        return math.degrees((s.r_vel - s.l_vel) / 2.0 * DIFF_CONV)

    @property
    def motors_enabled(self) -> bool:
        return self.last_sip is not None and bool(self.last_sip.flags & 1)

    def disconnect(self, close_wait: float = 1.0) -> None:
        self.send(P.Enable(0))
        self.tr.sleep(0.1)
        self.send(P.Close(1))
        self.tr.sleep(close_wait)
        self.tr.set_baud(self.start_baud)
        self.connected = False


class P2osClient:
    """The ROS p2os driver's connection and commands (PROTOCOL.md 2.5)."""

    def __init__(self, transport: Transport, bauds: tuple[int, ...] = P2OS_BAUDS,
                 tries_per_baud: int = 3, wait: float = 0.2) -> None:
        self.tr = transport
        self.bauds = bauds if transport.serial else (transport.baud,)
        self.tries = tries_per_baud
        self.wait = wait
        self.decoder = P.Decoder("robot")
        self.name = self.robot_type = self.subtype = ""
        self.baud_used = 0
        self.sips: list[P.Sip] = []
        self.x = self.y = 0.0  # mm, p2os's 12-bit wrapped integration
        self.th = 0.0  # degrees, absolute THPOS
        self._last: tuple[int, int] | None = None
        self.sent: list[P.Command] = []

    def send(self, cmd: P.Command) -> None:
        self.sent.append(cmd)
        self.tr.write(cmd.encode())

    def _packet(self, timeout: float) -> object | None:
        end = self.tr.now() + timeout
        while True:
            left = end - self.tr.now()
            data = self.tr.read(max(0.0, left))
            pkts = self.decoder.feed(data) if data else []
            if pkts:
                return pkts[0]
            if left <= 0:
                return None

    def connect(self) -> None:
        sent_close = False
        for baud in self.bauds:
            self.tr.set_baud(baud)
            self.tr.drain()
            self.decoder = P.Decoder("robot")
            state, misses = 0, 0
            while misses < self.tries:
                self.send(P.Sync(state))
                pkt = self._packet(self.wait)
                if pkt is None:
                    misses += 1
                    state = 0
                    continue
                pid = getattr(pkt, "packet_id", None)
                if pid == state and (state < 2 or isinstance(pkt, P.Sync2Reply)):
                    if state == 2:
                        assert isinstance(pkt, P.Sync2Reply)
                        self.name, self.robot_type = pkt.name, pkt.robot_type
                        self.subtype = pkt.subtype
                        self.baud_used = baud
                        self.send(P.Open())
                        self.send(P.Pulse())
                        return
                    state += 1
                else:
                    if not sent_close:
                        self.send(P.Close())
                        sent_close = True
                    self.tr.sleep(self.wait)
                    self.tr.drain()
                    self.decoder = P.Decoder("robot")
                    state = 0
        raise ConnectError("p2os: no robot at any baud")

    def enable_motors(self) -> None:
        self.send(P.Enable(1))

    def drive(self, vel: int, rvel: int, duration: float) -> None:
        """Send VEL and RVEL each 100 ms and read SIPs for ``duration`` seconds."""
        end = self.tr.now() + duration
        while self.tr.now() < end:
            self.send(P.Vel(vel))
            self.send(P.RVel(rvel))
            stop = min(end, self.tr.now() + 0.1)
            while self.tr.now() < stop:
                data = self.tr.read(max(0.0, stop - self.tr.now()))
                for pkt in self.decoder.feed(data) if data else []:
                    if isinstance(pkt, P.Sip) and 0x30 <= pkt.packet_id <= 0x34:
                        self._odometry(pkt)

    def _odometry(self, sip: P.Sip) -> None:
        x, y = (sip.xpos & 0xEFFF) % 4096, (sip.ypos & 0xEFFF) % 4096
        if self._last is not None:
            dx, dy = x - self._last[0], y - self._last[1]
            dx = dx - 4096 if dx > 2048 else dx + 4096 if dx < -2048 else dx
            dy = dy - 4096 if dy > 2048 else dy + 4096 if dy < -2048 else dy
            if abs(dx) <= 100 and abs(dy) <= 100:  # p2os rejects bigger jumps
                self.x += dx
                self.y += dy
        self._last = (x, y)
        self.th = math.degrees(sip.thpos * 0.001534)
        self.sips.append(sip)

    def shutdown(self) -> None:
        self.send(P.Stop())
        self.send(P.Close())
