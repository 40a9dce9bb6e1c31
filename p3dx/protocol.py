"""The ARCOS protocol: frames, checksum, client commands and server packets. Sans-I/O.

Frame layout (PROTOCOL.md 1.1): ``FA FB N ID data… CHK_HI CHK_LO`` with ``N = 1 + len(data) + 2``.
Payload integers are little-endian; the checksum is big-endian (1.2).

Direction matters: the same ID means different things in each direction (ID 0x20 is VEL2
from the client and CONFIG from the robot), so a ``Decoder`` is made for one source:
``"robot"`` (robot → client: SYNC replies, SIPs, CONFIG, …) or ``"client"`` (client → robot:
commands).

Everything here uses protocol units (mm, mm/s, degrees, 1/4096 turn, 0.1 °/s). Conversion to SI
happens at the driver boundary with the robot's parameters.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field, fields
from itertools import chain as _chain
from itertools import repeat
from operator import itemgetter
from typing import Any, ClassVar, Literal, NamedTuple

from p3dx.errors import ProtocolError

HEADER = b"\xfa\xfb"
MIN_COUNT = 3  # ID + two checksum bytes
MAX_COUNT = 255
#: ARIA refuses longer string arguments (PROTOCOL.md 1.1).
MAX_STRING = 199

ARG_INT = 0x3B
ARG_NINT = 0x1B
ARG_STR = 0x2B




# ---------------------------------------------------------------------------------------------
# Framing


_WORDS = [struct.Struct(f">{i}H") for i in range(MAX_COUNT // 2 + 1)]


def checksum(body: bytes) -> int:
    """ARCOS checksum of ``body`` (ID + data): big-endian word sum, odd last byte XORed."""
    n = len(body)
    total = sum(_WORDS[n >> 1].unpack_from(body)) & 0xFFFF
    if n & 1:
        total ^= body[-1]
    return total


def make_frame(body: bytes) -> bytes:
    """Wrap ``body`` (ID + data) into a whole frame with header, count and checksum."""
    count = len(body) + 2
    if not MIN_COUNT <= count <= MAX_COUNT:
        raise ValueError(f"frame body: length {len(body)} out of range 1..{MAX_COUNT - 2}")
    c = checksum(body)
    return HEADER + bytes((count,)) + body + bytes((c >> 8, c & 0xFF))


def split_frame(frame: bytes) -> tuple[int, bytes]:
    """Check one whole frame and return ``(id, data)``; raises ProtocolError if it is bad."""
    frame = bytes(frame)
    if len(frame) < 6:
        raise ProtocolError(f"frame too short: {len(frame)} bytes, a frame has at least 6")
    if frame[:2] != HEADER:
        raise ProtocolError(f"bad header {frame[:2].hex(' ')}, expected fa fb")
    count = frame[2]
    if count < MIN_COUNT:
        raise ProtocolError(f"bad count byte {count}: at least {MIN_COUNT} (ID + checksum)")
    if len(frame) != count + 3:
        raise ProtocolError(
            f"frame length {len(frame)} does not match count byte {count} (expected {count + 3})"
        )
    body = frame[3:-2]
    got = (frame[-2] << 8) | frame[-1]
    want = checksum(body)
    if got != want:
        raise ProtocolError(f"bad checksum {got:04x}, computed {want:04x}")
    return body[0], body[1:]


# ---------------------------------------------------------------------------------------------
# Argument encodings (PROTOCOL.md 1.4)


def _check_range(owner: str, name: str, value: int, lo: int, hi: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"{owner} {name}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{owner} {name}: {value} out of range {lo}..{hi}")


def encode_int_arg(value: int) -> bytes:
    """``3B`` + value for v >= 0, ``1B`` + magnitude for v < 0 (ARIA ``comInt``)."""
    if value >= 0:
        return bytes((ARG_INT, value & 0xFF, (value >> 8) & 0xFF))
    mag = -value
    return bytes((ARG_NINT, mag & 0xFF, (mag >> 8) & 0xFF))


def decode_int_arg(data: bytes) -> int:
    """Inverse of :func:`encode_int_arg`; raises ProtocolError on a malformed argument."""
    if len(data) < 3:
        raise ProtocolError(f"integer argument needs 3 bytes, got {len(data)}")
    kind = data[0]
    mag = data[1] | (data[2] << 8)
    if kind == ARG_INT:
        return mag
    if kind == ARG_NINT:
        return -mag
    raise ProtocolError(f"bad integer argument type byte {kind:#04x}, expected 0x3b or 0x1b")


# ---------------------------------------------------------------------------------------------
# Client commands


@dataclass(frozen=True)
class Command:
    """Base of all client commands. ``number`` is the command ID byte."""

    number: ClassVar[int]

    def payload(self) -> bytes:
        return b""

    def encode(self) -> bytes:
        return make_frame(bytes((self.number,)) + self.payload())

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        return cls()

    @property
    def name(self) -> str:
        return _COMMAND_NAMES.get(type(self), type(self).__name__.upper())


@dataclass(frozen=True)
class NoArgCommand(Command):
    """A command without argument. Any argument received is ignored (PROTOCOL.md 1.4)."""


@dataclass(frozen=True)
class OptionalIntCommand(Command):
    """A command ARIA sends with ``int 1`` and p2os bare: ``arg`` None means bare."""

    arg: int | None = None

    def __post_init__(self) -> None:
        if self.arg is not None:
            _check_range(type(self).__name__, "arg", self.arg, -32768, 32767)

    def payload(self) -> bytes:
        return b"" if self.arg is None else encode_int_arg(self.arg)

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        # The argument is not needed: a missing or malformed one is ignored, not an error.
        try:
            return cls(decode_int_arg(data))
        except ProtocolError:
            return cls()


@dataclass(frozen=True)
class IntCommand(Command):
    """A command with one signed 16-bit argument, sent as ``3B`` value / ``1B`` magnitude."""

    value: int = 0
    value_range: ClassVar[tuple[int, int]] = (-32768, 32767)

    def __post_init__(self) -> None:
        lo, hi = self.value_range
        _check_range(type(self).__name__, "value", self.value, lo, hi)

    def payload(self) -> bytes:
        return encode_int_arg(self.value)

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        return cls(decode_int_arg(data))


@dataclass(frozen=True)
class UIntCommand(IntCommand):
    """A command whose argument is never negative."""

    value_range: ClassVar[tuple[int, int]] = (0, 32767)


@dataclass(frozen=True)
class StrCommand(Command):
    """A string argument: ``2B``, length, bytes; ``nul`` adds ARIA ``comStr``'s trailing NUL.

    ``nul=False`` is ARIA's ``comStrN`` form. A receiver ignores the NUL (it is not counted).
    """

    data: bytes = b""
    nul: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.data, bytes | bytearray):
            raise ValueError(f"{type(self).__name__} data: expected bytes, got {self.data!r}")
        if len(self.data) > MAX_STRING:
            raise ValueError(
                f"{type(self).__name__} data: length {len(self.data)} out of range 0..{MAX_STRING}"
            )

    def payload(self) -> bytes:
        return bytes((ARG_STR, len(self.data))) + bytes(self.data) + (b"\x00" if self.nul else b"")

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        if len(data) < 2 or data[0] != ARG_STR:
            raise ProtocolError("string argument must start with 0x2b and a length byte")
        n = data[1]
        if len(data) < 2 + n:
            raise ProtocolError(f"string argument says {n} bytes, only {len(data) - 2} follow")
        rest = data[2 + n :]
        return cls(bytes(data[2 : 2 + n]), nul=rest[:1] == b"\x00")


def _pack_two_bytes(high: int, low: int) -> bytes:
    """ARIA ``com2Bytes``: the word ``high<<8 | low`` as a signed short, sent like an int."""
    word = ((high & 0xFF) << 8) | (low & 0xFF)
    return encode_int_arg(word - 0x10000 if word & 0x8000 else word)


def _unpack_two_bytes(data: bytes) -> tuple[int, int]:
    """Rebuild the 16-bit pattern from ``3B``/``1B`` + magnitude and split it (unsigned bytes)."""
    word = decode_int_arg(data) & 0xFFFF
    return word >> 8, word & 0xFF


def _s8(b: int) -> int:
    return b - 256 if b > 127 else b


@dataclass(frozen=True)
class Vel2(Command):
    """VEL2: wheel velocities in units of Vel2Divisor (20 mm/s); left is the high byte."""

    number: ClassVar[int] = 32
    left: int = 0
    right: int = 0

    def __post_init__(self) -> None:
        _check_range("Vel2", "left", self.left, -128, 127)
        _check_range("Vel2", "right", self.right, -128, 127)

    def payload(self) -> bytes:
        return _pack_two_bytes(self.left, self.right)

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        high, low = _unpack_two_bytes(data)
        return cls(_s8(high), _s8(low))


@dataclass(frozen=True)
class DigOut(Command):
    """DIGOUT: ``mask`` of outputs to change (high byte), their new ``values`` (low byte)."""

    number: ClassVar[int] = 30
    mask: int = 0
    values: int = 0

    def __post_init__(self) -> None:
        _check_range("DigOut", "mask", self.mask, 0, 255)
        _check_range("DigOut", "values", self.values, 0, 255)

    def payload(self) -> bytes:
        return _pack_two_bytes(self.mask, self.values)

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        return cls(*_unpack_two_bytes(data))


@dataclass(frozen=True)
class PtuPos(Command):
    """PTUPOS: servo ``port`` (high byte) and ``pulse`` width (low byte)."""

    number: ClassVar[int] = 41
    port: int = 0
    pulse: int = 0

    def __post_init__(self) -> None:
        _check_range("PtuPos", "port", self.port, 0, 255)
        _check_range("PtuPos", "pulse", self.pulse, 0, 255)

    def payload(self) -> bytes:
        return _pack_two_bytes(self.port, self.pulse)

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        return cls(*_unpack_two_bytes(data))


@dataclass(frozen=True)
class SimSetPose(Command):
    """SIM_SET_POSE (224): move the true pose. One placeholder byte, then s32 x, y mm, th deg."""

    number: ClassVar[int] = 224
    x: int = 0
    y: int = 0
    th: int = 0

    def __post_init__(self) -> None:
        for name in ("x", "y", "th"):
            _check_range("SimSetPose", name, getattr(self, name), -(2**31), 2**31 - 1)

    def payload(self) -> bytes:
        return b"\x00" + struct.pack("<iii", self.x, self.y, self.th)

    @classmethod
    def from_data(cls, data: bytes) -> Command:
        if len(data) < 13:
            raise ProtocolError(f"SIM_SET_POSE needs 13 data bytes, got {len(data)}")
        return cls(*struct.unpack_from("<iii", data, 1))


@dataclass(frozen=True)
class RawCommand(Command):
    """Any command given by number and raw data bytes (unknown numbers decode to this)."""

    number: int = 0  # type: ignore[misc]
    data: bytes = b""

    def __post_init__(self) -> None:
        _check_range("RawCommand", "number", self.number, 0, 255)
        if len(self.data) > MAX_COUNT - 3:
            raise ValueError(f"RawCommand data: length {len(self.data)} out of range 0..252")

    def payload(self) -> bytes:
        return bytes(self.data)


@dataclass(frozen=True)
class Sync(Command):
    """SYNC0/1/2 of the handshake. Byte-identical to bare PULSE / OPEN / CLOSE (2.3)."""

    step: int = 0

    def __post_init__(self) -> None:
        _check_range("Sync", "step", self.step, 0, 2)

    def encode(self) -> bytes:
        return make_frame(bytes((self.step,)))


# The command table. Names follow PROTOCOL.md section 3 and 3.1.


class Pulse(NoArgCommand):
    """PULSE (#0): keep-alive; resets the watchdog."""

    number: ClassVar[int] = 0


class SetO(NoArgCommand):
    """SETO (#7): reset odometry to 0, 0, 0."""

    number: ClassVar[int] = 7


class Stop(NoArgCommand):
    """STOP (#29): decelerate to zero."""

    number: ClassVar[int] = 29


class SimReset(NoArgCommand):
    """SIM_RESET (#225): back to the start pose, odometry reset."""

    number: ClassVar[int] = 225


class Open(OptionalIntCommand):
    """OPEN (#1): start the servers and the SIP stream. ARIA sends ``OPEN 1``."""

    number: ClassVar[int] = 1


class Close(OptionalIntCommand):
    """CLOSE (#2): end the session, stop motors and SIPs. ARIA sends ``CLOSE 1``."""

    number: ClassVar[int] = 2


class ConfigRequest(OptionalIntCommand):
    """CONFIG (#18): request the 0x20 config packet. ARIA sends ``CONFIG 1``."""

    number: ClassVar[int] = 18


class EStop(OptionalIntCommand):
    """E_STOP (#55): emergency stop at maximum deceleration."""

    number: ClassVar[int] = 55


class Enable(IntCommand):
    """ENABLE (#4): 1 motors on, 0 off."""

    number: ClassVar[int] = 4


class SetA(IntCommand):
    """SETA (#5): > 0 translational acceleration, < 0 deceleration (magnitude), mm/s²."""

    number: ClassVar[int] = 5


class SetV(IntCommand):
    """SETV (#6): maximum translational velocity, mm/s."""

    number: ClassVar[int] = 6


class Move(IntCommand):
    """MOVE (#8): translate ± mm."""

    number: ClassVar[int] = 8


class Rotate(IntCommand):
    """ROTATE (#9): rotate at ± °/s."""

    number: ClassVar[int] = 9


class SetRV(IntCommand):
    """SETRV (#10): maximum rotational velocity, °/s."""

    number: ClassVar[int] = 10


class Vel(IntCommand):
    """VEL (#11): translational velocity, mm/s (+ forward)."""

    number: ClassVar[int] = 11


class Head(IntCommand):
    """HEAD (#12): absolute heading, degrees (+ CCW)."""

    number: ClassVar[int] = 12


class DHead(IntCommand):
    """DHEAD (#13): relative heading change, degrees."""

    number: ClassVar[int] = 13


class JoyInfo(IntCommand):
    """JOYINFO (#17): joystick packets 0: stop, 1: one, 2: continuous."""

    number: ClassVar[int] = 17


class EncoderRequest(IntCommand):
    """ENCODER (#19): encoder packets 0x90; 0 stop, > 0 continuous."""

    number: ClassVar[int] = 19


class SetRVDir(IntCommand):
    """SETRVDIR (#20): maximum rotational velocity per direction, °/s."""

    number: ClassVar[int] = 20


class RVel(IntCommand):
    """RVEL (#21): rotational velocity, °/s (+ CCW)."""

    number: ClassVar[int] = 21


class DCHead(IntCommand):
    """DCHEAD (#22): heading setpoint relative to the last setpoint, degrees."""

    number: ClassVar[int] = 22


class SetRA(IntCommand):
    """SETRA (#23): > 0 rotational acceleration, < 0 deceleration, °/s²."""

    number: ClassVar[int] = 23


class Sonar(IntCommand):
    """SONAR (#28): 1 enable, 0 disable the sonar."""

    number: ClassVar[int] = 28


class Gripper(IntCommand):
    """GRIPPER (#33): gripper command."""

    number: ClassVar[int] = 33


class ADSel(IntCommand):
    """ADSEL (#35): select the analog port reported in the SIP."""

    number: ClassVar[int] = 35


class GripperVal(IntCommand):
    """GRIPPERVAL (#36): gripper value."""

    number: ClassVar[int] = 36


class GripRequest(IntCommand):
    """GRIPREQUEST (#37): gripper packets 0xE0."""

    number: ClassVar[int] = 37


class GyroCalCW(UIntCommand):
    """GYROCALCW (#38): clockwise gyro calibration."""

    number: ClassVar[int] = 38


class GyroCalCCW(UIntCommand):
    """GYROCALCCW (#39): counter-clockwise gyro calibration."""

    number: ClassVar[int] = 39


class IORequest(IntCommand):
    """IOREQUEST (#40): IO packets 0xF0; 0 stop, 1 one, 2 continuous."""

    number: ClassVar[int] = 40


class GetAux(UIntCommand):
    """GETAUX (#43): request 1..200 bytes from AUX1, 0 flush."""

    number: ClassVar[int] = 43


class BumpStall(IntCommand):
    """BUMPSTALL (#44): 0 off, 1 front, 2 rear, 3 both."""

    number: ClassVar[int] = 44


class TCM2(IntCommand):
    """TCM2 (#45): compass mode 0..7."""

    number: ClassVar[int] = 45


class JoyDrive(IntCommand):
    """JOYDRIVE (#47): 1 allows joystick driving while connected."""

    number: ClassVar[int] = 47


class SonarCycle(UIntCommand):
    """SONARCYCLE (#48): sonar cycle time, ms."""

    number: ClassVar[int] = 48


class HostBaud(IntCommand):
    """HOSTBAUD (#50): HOST port baud code 0..4 = 9600, 19200, 38400, 57600, 115200."""

    number: ClassVar[int] = 50
    value_range: ClassVar[tuple[int, int]] = (0, 4)


class Aux1Baud(IntCommand):
    """AUX1BAUD (#51): AUX1 baud code 0..4."""

    number: ClassVar[int] = 51
    value_range: ClassVar[tuple[int, int]] = (0, 4)


class Aux2Baud(IntCommand):
    """AUX2BAUD (#52): AUX2 baud code 0..4."""

    number: ClassVar[int] = 52
    value_range: ClassVar[tuple[int, int]] = (0, 4)


class Aux3Baud(IntCommand):
    """AUX3BAUD (#53): AUX3 baud code 0..4."""

    number: ClassVar[int] = 53
    value_range: ClassVar[tuple[int, int]] = (0, 4)


class EStall(IntCommand):
    """E_STALL (#56): 0 disable, 1 enable the STOP-button stall."""

    number: ClassVar[int] = 56


class Gyro(IntCommand):
    """GYRO (#58): gyro packets 0x98."""

    number: ClassVar[int] = 58


class GetAux3(UIntCommand):
    """GETAUX3 (#61): request bytes from AUX3."""

    number: ClassVar[int] = 61


class BatteryInfo(IntCommand):
    """BATTERYINFO (#62): battery packets 0xFA. ARIA sends 1 at connect."""

    number: ClassVar[int] = 62


class CalComp(IntCommand):
    """CALCOMP (#65): compass calibration."""

    number: ClassVar[int] = 65


class GetAux2(UIntCommand):
    """GETAUX2 (#67): request bytes from AUX2."""

    number: ClassVar[int] = 67


class Charge(IntCommand):
    """CHARGE (#68): 1 deploy, 0 release the autocharger."""

    number: ClassVar[int] = 68


class RevCount(IntCommand):
    """REVCOUNT (#88): differential encoder count."""

    number: ClassVar[int] = 88


class DriftFactor(IntCommand):
    """DRIFTFACTOR (#89)."""

    number: ClassVar[int] = 89


class TicksMM(IntCommand):
    """TICKSMM (#93): encoder ticks per mm."""

    number: ClassVar[int] = 93


class BatTest(IntCommand):
    """BATTEST (#250): fake battery decivolts, 0 = real."""

    number: ClassVar[int] = 250


class SimLrfEnable(IntCommand):
    """SIM_LRF_ENABLE (#230): simulated laser 1 normal, 2 extended, 0 off."""

    number: ClassVar[int] = 230


class SimLrfSetFovStart(IntCommand):
    """SIM_LRF_SET_FOV_START (#231): degrees from centre."""

    number: ClassVar[int] = 231


class SimLrfSetFovEnd(IntCommand):
    """SIM_LRF_SET_FOV_END (#232): degrees from centre."""

    number: ClassVar[int] = 232


class SimLrfSetRes(IntCommand):
    """SIM_LRF_SET_RES (#233): resolution ×100 degrees."""

    number: ClassVar[int] = 233


class SimStatRequest(IntCommand):
    """SIM_STAT (#237): SIMSTAT packets 0x62; 0 stop, 1 one, 2 continuous."""

    number: ClassVar[int] = 237


class SimExit(IntCommand):
    """SIM_EXIT (#239): the simulator exits with this code."""

    number: ClassVar[int] = 239


class Polling(StrCommand):
    """POLLING (#3): sonar firing sequence (sonar numbers 1..32)."""

    number: ClassVar[int] = 3


class Say(StrCommand):
    """SAY (#15): up to 20 (duration ×20 ms, tone) byte pairs."""

    number: ClassVar[int] = 15


class Tty2(StrCommand):
    """TTY2 (#42): bytes to the AUX1 serial port."""

    number: ClassVar[int] = 42


class Message(StrCommand):
    """MESSAGE (#59): MobileSim message, 3 code bytes + text."""

    number: ClassVar[int] = 59


class Tty4(StrCommand):
    """TTY4 (#60): bytes to AUX3."""

    number: ClassVar[int] = 60


class Tty3(StrCommand):
    """TTY3 (#66): bytes to AUX2."""

    number: ClassVar[int] = 66


class SimMessage(StrCommand):
    """SIM_MESSAGE (#238): log text in the simulator."""

    number: ClassVar[int] = 238


_COMMAND_CLASSES: tuple[type[Command], ...] = (
    Pulse, Open, Close, Polling, Enable, SetA, SetV, SetO, Move, Rotate, SetRV, Vel, Head, DHead,
    Say, JoyInfo, ConfigRequest, EncoderRequest, SetRVDir, RVel, DCHead, SetRA, Sonar, Stop,
    DigOut, Vel2, Gripper, ADSel, GripperVal, GripRequest, GyroCalCW, GyroCalCCW, IORequest,
    PtuPos, Tty2, GetAux, BumpStall, TCM2, JoyDrive, SonarCycle, HostBaud, Aux1Baud, Aux2Baud,
    Aux3Baud, EStop, EStall, Gyro, Message, Tty4, GetAux3, BatteryInfo, CalComp, Tty3, GetAux2,
    Charge, RevCount, DriftFactor, TicksMM, BatTest, SimSetPose, SimReset, SimLrfEnable,
    SimLrfSetFovStart, SimLrfSetFovEnd, SimLrfSetRes, SimStatRequest, SimMessage, SimExit,
)

# The command classes add no fields: each inherits its base's frozen dataclass methods, which
# act on the instance's own class (repr names it, eq compares only the same class). Decorating
# each of them again cost a third of a second at every start of a p3dx process.

#: command number -> class
COMMANDS: dict[int, type[Command]] = {c.number: c for c in _COMMAND_CLASSES}

_SPECIAL_NAMES = {
    ConfigRequest: "CONFIG", EncoderRequest: "ENCODER", SimStatRequest: "SIM_STAT",
    EStop: "E_STOP", EStall: "E_STALL", SetO: "SETO", SimSetPose: "SIM_SET_POSE",
    SimReset: "SIM_RESET", SimLrfEnable: "SIM_LRF_ENABLE",
    SimLrfSetFovStart: "SIM_LRF_SET_FOV_START", SimLrfSetFovEnd: "SIM_LRF_SET_FOV_END",
    SimLrfSetRes: "SIM_LRF_SET_RES",
    SimMessage: "SIM_MESSAGE", SimExit: "SIM_EXIT", GyroCalCW: "GYROCALCW",
    GyroCalCCW: "GYROCALCCW",
}
_COMMAND_NAMES: dict[type, str] = {
    c: _SPECIAL_NAMES.get(c, c.__name__.upper()) for c in _COMMAND_CLASSES
}


def decode_command(frame: bytes) -> Command:
    """Decode one whole client→robot frame into its typed command.

    Tolerant as a firmware must be: an argument a command does not need is ignored, OPEN/CLOSE/
    CONFIG/E_STOP come with or without ``3B 01 00``; unknown numbers give a ``RawCommand``.
    Raises ProtocolError for a bad frame or a malformed argument.
    """
    number, data = split_frame(frame)
    return command_from_body(number, data)


def command_from_body(number: int, data: bytes) -> Command:
    cls = COMMANDS.get(number)
    if cls is None:
        return RawCommand(number, bytes(data))
    try:
        return cls.from_data(bytes(data))
    except ValueError as exc:
        raise ProtocolError(f"{_COMMAND_NAMES[cls]} (#{number}): {exc}") from None


# ---------------------------------------------------------------------------------------------
# Server packets (robot → client)


@dataclass(frozen=True)
class SyncReply:
    """The robot's echo of SYNC0 or SYNC1: packet ID 0 or 1, no data (2 only if malformed)."""

    packet_id: int

    def encode(self) -> bytes:
        return make_frame(bytes((self.packet_id,)))


def _cstrings(data: bytes, count: int) -> tuple[list[str], int]:
    """Read ``count`` NUL-terminated strings; returns them and the offset after the last NUL."""
    out = []
    pos = 0
    for _ in range(count):
        end = data.find(b"\x00", pos)
        if end < 0:
            raise ProtocolError(f"string {len(out) + 1} of {count} has no NUL terminator")
        out.append(data[pos:end].decode("latin-1"))
        pos = end + 1
    return out, pos


def _encode_cstr(owner: str, name: str, text: str) -> bytes:
    raw = text.encode("latin-1")
    if b"\x00" in raw:
        raise ValueError(f"{owner} {name}: must not contain NUL")
    return raw + b"\x00"


@dataclass(frozen=True)
class Sync2Reply:
    """The robot's answer to SYNC2: ID 2 + ``name\\0type\\0subtype\\0``."""

    name: str
    robot_type: str = "Pioneer"
    subtype: str = "p3dx-sh"

    packet_id: ClassVar[int] = 2

    def encode(self) -> bytes:
        body = b"\x02" + b"".join(
            _encode_cstr("Sync2Reply", k, v)
            for k, v in (("name", self.name), ("robot_type", self.robot_type),
                         ("subtype", self.subtype))
        )
        return make_frame(body)


#: optional tail fields in order: (name, struct format)
SIP_TAIL: tuple[tuple[str, str], ...] = (
    ("grip_state", "B"), ("anport", "B"), ("analog", "B"), ("digin", "B"), ("digout", "B"),
    ("battery_x10", "H"), ("charge_state", "B"), ("rotvel", "h"), ("fault_flags", "H"),
    ("lat_vel", "h"), ("temperature", "b"), ("state_of_charge", "b"), ("uc_time", "I"),
    ("flags3", "I"),
)


#: the fields of a SIP in order, as the constructor, ``_asdict`` and iteration give them
SIP_FIELDS: tuple[str, ...] = (
    "packet_id", "xpos", "ypos", "thpos", "l_vel", "r_vel", "battery", "stall_bumpers",
    "control", "flags", "compass", "sonar", "grip_state", "anport", "analog", "digin", "digout",
    "battery_x10", "charge_state", "rotvel", "fault_flags", "lat_vel", "temperature",
    "state_of_charge", "uc_time", "flags3", "extra",
)
_SIP_DEFAULTS: tuple[Any, ...] = (0x32,) + (0,) * 10 + ((),) + (None,) * 14 + (b"",)
_CORE_FORMATS = "BHHhhhBHhHB"  # ID and the ten core fields, body offsets 0..18
_CORE_OFFSETS = [struct.calcsize("<" + _CORE_FORMATS[:i]) for i in range(11)]
#: body offset of the sonar count, and of the first reading
_N_SONAR = 19
_SONAR0 = 20

_body_len = bytes.__len__
_body_item = bytes.__getitem__
_new_body = bytes.__new__


class Sip(bytes):
    """Standard server information packet 0x32 (stopped) / 0x33 (moving), PROTOCOL.md 4.1.

    Raw protocol fields. Optional tail fields are ``None`` when the packet ends before them;
    ``extra`` keeps any bytes after the last whole field, so ``encode`` gives back exactly the
    bytes decoded.

    It reads like the NamedTuple it used to be: the same constructor, fields, ``_replace``,
    ``_asdict``, ``_make`` and ``_fields``; iteration, ``len``, indexing and ``repr`` give the
    27 fields. What it stores is the packet's body as sent (ID + data; ``bytes(sip)``), and a
    field is read from it when asked. So decoding a SIP checks its frame and copies its bytes,
    nothing more, and a SIP is one object the garbage collector never walks (bytes hold no
    references): a log of a million SIPs costs no collection time.

    Migration from the NamedTuple (issue 23): a ``Sip`` is made valid or not at all: fields no
    frame can carry (out of range, a tail field after an absent one, over 80 sonar readings)
    raise ``ValueError`` naming the field when it is made, where ``encode`` raised before; a
    packet ID other than 0x32/0x33 is still refused by ``encode`` only. Equality is the bytes'
    (two SIPs are equal when their fields are), ``isinstance(sip, bytes)`` is true, and a SIP
    no longer equals the plain tuple of its fields.
    """

    __slots__ = ()

    _fields: ClassVar[tuple[str, ...]] = SIP_FIELDS
    _field_defaults: ClassVar[dict[str, Any]] = dict(zip(SIP_FIELDS, _SIP_DEFAULTS,
                                                         strict=True))
    __match_args__ = SIP_FIELDS

    # Filled in below: properties reading the body.
    packet_id: int
    xpos: int
    ypos: int
    thpos: int
    l_vel: int
    r_vel: int
    battery: int
    stall_bumpers: int
    control: int
    flags: int
    compass: int
    sonar: tuple[tuple[int, int], ...]
    grip_state: int | None
    anport: int | None
    analog: int | None
    digin: int | None
    digout: int | None
    battery_x10: int | None
    charge_state: int | None
    rotvel: int | None
    fault_flags: int | None
    lat_vel: int | None
    temperature: int | None
    state_of_charge: int | None
    uc_time: int | None
    flags3: int | None
    extra: bytes

    def __new__(cls, packet_id: int = 0x32, xpos: int = 0, ypos: int = 0, thpos: int = 0,
                l_vel: int = 0, r_vel: int = 0, battery: int = 0, stall_bumpers: int = 0,
                control: int = 0, flags: int = 0, compass: int = 0,
                sonar: tuple[tuple[int, int], ...] = (), grip_state: int | None = None,
                anport: int | None = None, analog: int | None = None,
                digin: int | None = None, digout: int | None = None,
                battery_x10: int | None = None, charge_state: int | None = None,
                rotvel: int | None = None, fault_flags: int | None = None,
                lat_vel: int | None = None, temperature: int | None = None,
                state_of_charge: int | None = None, uc_time: int | None = None,
                flags3: int | None = None, extra: bytes = b"") -> Sip:
        return _sip_from_fields((
            packet_id, xpos, ypos, thpos, l_vel, r_vel, battery, stall_bumpers, control, flags,
            compass, sonar, grip_state, anport, analog, digin, digout, battery_x10,
            charge_state, rotvel, fault_flags, lat_vel, temperature, state_of_charge, uc_time,
            flags3, extra))

    @classmethod
    def _make(cls, iterable: Any) -> Sip:
        values = tuple(iterable)
        if len(values) != len(SIP_FIELDS):
            raise TypeError(f"Sip._make: expected {len(SIP_FIELDS)} values, got {len(values)}")
        return _sip_from_fields(values)

    def _values(self) -> tuple[Any, ...]:
        """The 27 fields in order (what iteration gives), read with one ``unpack``."""
        size = _body_len(self)
        n = _body_item(self, _N_SONAR)
        k = _tail_fit(size - _SONAR0 - 3 * n)
        layout = _sip_shape(n, k).layout
        v = layout.unpack_from(self)
        it = iter(v[12 : 12 + 2 * n])
        return (v[:11] + (tuple(zip(it, it, strict=True)),) + v[12 + 2 * n :]
                + (None,) * (len(SIP_TAIL) - k) + (_body_item(self, slice(layout.size, None)),))

    def _asdict(self) -> dict[str, Any]:
        return dict(zip(SIP_FIELDS, self._values(), strict=True))

    def _replace(self, **changes: Any) -> Sip:
        values = self._asdict()
        unknown = changes.keys() - values.keys()
        if unknown:
            raise ValueError(f"Sip._replace: no field(s) {', '.join(sorted(unknown))}")
        values.update(changes)
        return _sip_from_fields(tuple(values.values()))

    def __iter__(self) -> Any:
        return iter(self._values())

    def __len__(self) -> int:
        return len(SIP_FIELDS)

    def __getitem__(self, index: Any) -> Any:
        return self._values()[index]

    def __contains__(self, value: object) -> bool:
        return value in self._values()

    def count(self, value: Any, *args: Any) -> int:  # type: ignore[override]
        return self._values().count(value)

    def index(self, value: Any, *args: Any) -> int:  # type: ignore[override]
        return self._values().index(value, *args)

    def __reduce__(self) -> Any:
        return (_sip_from_body, (bytes(self),))

    def __repr__(self) -> str:
        return "Sip(" + ", ".join(f"{k}={v!r}" for k, v in zip(SIP_FIELDS, self._values(),
                                                             strict=True)) + ")"

    def encode(self) -> bytes:
        return make_frame(encode_sip_body(self))

    @property
    def moving(self) -> bool:
        return _body_item(self, 0) == 0x33


def _sip_from_body(body: bytes) -> Sip:
    return _new_body(Sip, body)


def _core_getter(i: int) -> Any:
    if _CORE_FORMATS[i] == "B":
        offset = _CORE_OFFSETS[i]
        return lambda sip: _body_item(sip, offset)
    read = struct.Struct("<" + _CORE_FORMATS[i]).unpack_from
    offset = _CORE_OFFSETS[i]
    return lambda sip: read(sip, offset)[0]


_READING = struct.Struct("<BH")


def _sonar_of(sip: Sip) -> tuple[tuple[int, int], ...]:
    n = _body_item(sip, _N_SONAR)
    if not n:
        return ()
    return tuple(_READING.iter_unpack(_body_item(sip, slice(_SONAR0, _SONAR0 + 3 * n))))


def _tail_getter(j: int) -> Any:
    read = _TAIL_STRUCTS[j].unpack_from
    start = _TAIL_SIZES[j]
    end = _TAIL_SIZES[j + 1]

    def get(sip: Sip) -> int | None:
        base = _SONAR0 + 3 * _body_item(sip, _N_SONAR)
        if base + end > _body_len(sip):
            return None
        return read(sip, base + start)[0]
    return get


def _extra_of(sip: Sip) -> bytes:
    size = _body_len(sip)
    base = _SONAR0 + 3 * _body_item(sip, _N_SONAR)
    used = base + _TAIL_SIZES[_tail_fit(size - base)]
    return _body_item(sip, slice(used, None)) if used < size else b""


def _sonar_struct(n: int) -> struct.Struct:
    st = _SONAR_STRUCTS.get(n)
    if st is None:
        st = _SONAR_STRUCTS[n] = struct.Struct("<" + "BH" * n)
    return st


_SONAR_STRUCTS: dict[int, struct.Struct] = {}


def _sip_from_fields(values: tuple[Any, ...]) -> Sip:
    """A Sip from its 27 fields in order; ValueError naming the field if no frame carries
    them."""
    sonar = values[11]
    tail = values[12:26]
    extra = values[26]
    k = tail.index(None) if None in tail else len(SIP_TAIL)
    n = len(sonar) if isinstance(sonar, tuple | list) else -1
    if (0 <= n <= 80 and tail.count(None) == len(SIP_TAIL) - k
            and isinstance(extra, bytes | bytearray)):
        try:
            flat = list(_chain(*sonar))
            if len(flat) != 2 * n:
                raise ValueError("a sonar reading is not (number, range)")
            body = _sip_shape(n, k).layout.pack(*values[:11], n, *flat, *tail[:k])
        except (TypeError, ValueError, struct.error):
            pass  # the field check below names the field that does not fit
        else:
            return _new_body(Sip, body + extra if extra else body)
    _check_sip_fields(dict(zip(SIP_FIELDS, values, strict=True)))
    raise ValueError(f"Sip: these fields make no SIP: {values!r}")  # not reached


_SIP_CORE_FIELDS = ("xpos", "ypos", "thpos", "l_vel", "r_vel", "battery", "stall_bumpers",
                    "control", "flags", "compass")
_SIP_CORE_RANGES = ((0, 0xFFFF), (0, 0xFFFF), (-32768, 32767), (-32768, 32767), (-32768, 32767),
                    (0, 255), (0, 0xFFFF), (-32768, 32767), (0, 0xFFFF), (0, 255))
_TAIL_STRUCTS = [struct.Struct("<" + fmt) for _, fmt in SIP_TAIL]
_TAIL_RANGES = {
    "B": (0, 255), "b": (-128, 127), "H": (0, 0xFFFF), "h": (-32768, 32767), "I": (0, 2**32 - 1),
}
#: bytes taken by the first k tail fields, k = 0..14
_TAIL_SIZES = [struct.calcsize("<" + "".join(fmt for _, fmt in SIP_TAIL[:k]))
               for k in range(len(SIP_TAIL) + 1)]
#: number of whole tail fields that fit in ``rest`` bytes after the sonar readings
_TAIL_FIT = [max(k for k, size in enumerate(_TAIL_SIZES) if size <= rest)
             for rest in range(_TAIL_SIZES[-1] + 1)]


# The getters (named fields read from the body).
for _i, _name in enumerate(SIP_FIELDS[:11]):
    setattr(Sip, _name, property(_core_getter(_i)))
Sip.sonar = property(_sonar_of)  # type: ignore[assignment]
for _j, (_name, _) in enumerate(SIP_TAIL):
    setattr(Sip, _name, property(_tail_getter(_j)))
Sip.extra = property(_extra_of)  # type: ignore[assignment]


class _SipShape(NamedTuple):
    """How SIPs of one layout (sonar count, tail fields present) are read and written."""

    layout: struct.Struct  # ID byte and data, field by field (the readings flattened)


#: (sonar count, tail fields present) -> its shape
_SIP_SHAPES: dict[tuple[int, int], _SipShape] = {}


def _sip_shape(n_sonar: int, k: int) -> _SipShape:
    shape = _SIP_SHAPES.get((n_sonar, k))
    if shape is None:
        fmt = "BHHhhhBHhHBB" + "BH" * n_sonar + "".join(fmt for _, fmt in SIP_TAIL[:k])
        shape = _SIP_SHAPES[(n_sonar, k)] = _SipShape(struct.Struct("<" + fmt))
    return shape


def _tail_fit(rest: int) -> int:
    """How many whole tail fields fit in ``rest`` bytes after the sonar readings."""
    return _TAIL_FIT[rest] if rest < len(_TAIL_FIT) else len(SIP_TAIL)


class _FrameShape(NamedTuple):
    """Frames of one count byte, read in runs by the decoder (one ``iter_unpack`` each)."""

    size: int  # whole frame
    odd: bool  # ID + data has an odd length (its last byte is XORed into the checksum)
    #: header and checksum: (0xFAFB, words…, [odd byte,] checksum)
    words: struct.Struct
    body: struct.Struct  # the body (ID + data) as one bytes field


_FRAME_SHAPES: dict[int, _FrameShape] = {}


def _frame_shape(count: int) -> _FrameShape:
    shape = _FRAME_SHAPES.get(count)
    if shape is None:
        m = count - 2
        shape = _FRAME_SHAPES[count] = _FrameShape(
            count + 3, bool(m & 1), struct.Struct(f">Hx{m >> 1}H{'B' if m & 1 else ''}H"),
            struct.Struct(f"3x{m}s2x"))
    return shape


def _decode_sip_at(buf: bytes | bytearray, offset: int, n: int) -> Sip | None:
    """The SIP whose ID byte is at ``offset - 1`` and ``n`` data bytes follow; None if its
    sonar count does not fit."""
    if n - 19 - 3 * buf[offset + 18] < 0:
        return None
    return _new_body(Sip, buf[offset - 1 : offset + n])


def decode_sip(packet_id: int, data: bytes) -> Sip:
    """Decode the data of a 0x32/0x33 packet. Raises ProtocolError if it is too short."""
    n = len(data)
    if n < 19:
        raise ProtocolError(f"SIP data is {n} bytes, the core needs 19")
    sip = _decode_sip_at(bytes((packet_id,)) + bytes(data), 1, n)
    if sip is None:
        raise ProtocolError(f"SIP says {data[18]} sonar readings, only {n - 19} bytes follow")
    return sip


def encode_sip_body(sip: Sip) -> bytes:
    """ID + data of a SIP: the bytes it holds (a Sip is valid when made)."""
    pid = _body_item(sip, 0)
    if pid != 0x32 and pid != 0x33:
        raise ValueError(f"Sip packet_id: {pid:#x} is not 0x32 or 0x33")
    return bytes(sip)


def _check_sip_fields(sip: dict[str, Any]) -> None:
    """Raise ValueError naming the first field of ``sip`` no frame can carry."""
    for name, (lo, hi) in zip(_SIP_CORE_FIELDS, _SIP_CORE_RANGES, strict=False):
        _check_range("Sip", name, sip[name], lo, hi)
    _check_range("Sip", "packet_id", sip["packet_id"], 0, 255)
    sonar = sip["sonar"]
    if not isinstance(sonar, tuple | list):
        raise ValueError(f"Sip sonar: expected a sequence of (number, range), got {sonar!r}")
    if len(sonar) > 80:
        raise ValueError(f"Sip sonar: {len(sonar)} readings out of range 0..80")
    for reading in sonar:
        if not isinstance(reading, tuple | list) or len(reading) != 2:
            raise ValueError(f"Sip sonar: reading {reading!r} is not (number, range)")
        _check_range("Sip", "sonar number", reading[0], 0, 255)
        _check_range("Sip", "sonar range", reading[1], 0, 0xFFFF)
    absent = None
    for name, fmt in SIP_TAIL:
        value = sip[name]
        if value is None:
            absent = absent or name
            continue
        if absent:
            raise ValueError(f"Sip {name}: given, but the earlier tail field {absent} is absent")
        lo, hi = _TAIL_RANGES[fmt]
        _check_range("Sip", name, value, lo, hi)
    if not isinstance(sip["extra"], bytes | bytearray):
        raise ValueError(f"Sip extra: expected bytes, got {sip['extra']!r}")


# CONFIG packet fields in ARIA's reader order (PROTOCOL.md 4.4). "s" = NUL-terminated string.
CONFIG_FIELDS: tuple[tuple[str, str], ...] = (
    ("robot_type", "s"), ("subtype", "s"), ("serial", "s"), ("four_mots", "B"),
    ("rot_vel_top", "H"), ("trans_vel_top", "H"), ("rot_accel_top", "H"),
    ("trans_accel_top", "H"), ("pwm_max", "H"), ("name", "s"), ("sip_cycle", "B"),
    ("host_baud", "B"), ("aux1_baud", "B"), ("has_gripper", "H"), ("front_sonar", "H"),
    ("rear_sonar", "B"), ("low_battery", "H"), ("rev_count", "H"), ("watchdog", "H"),
    ("normal_mpacs", "B"), ("stall_val", "H"), ("stall_count", "H"), ("joy_vel", "H"),
    ("joy_rot_vel", "H"), ("rot_vel_max", "H"), ("trans_vel_max", "H"), ("rot_accel", "H"),
    ("rot_decel", "H"), ("rot_kp", "H"), ("rot_kv", "H"), ("rot_ki", "H"),
    ("trans_accel", "H"), ("trans_decel", "H"), ("trans_kp", "H"), ("trans_kv", "H"),
    ("trans_ki", "H"), ("front_bumps", "B"), ("rear_bumps", "B"), ("has_charger", "B"),
    ("sonar_cycle", "B"), ("reset_baud", "B"), ("gyro_type", "B"), ("drift_factor", "h"),
    ("aux2_baud", "B"), ("aux3_baud", "B"), ("ticks_mm", "H"), ("shutdown_voltage", "H"),
    ("firmware_version", "s"), ("gyro_cw", "H"), ("gyro_ccw", "H"), ("kinematics_delay", "B"),
    ("lat_vel_top", "H"), ("lat_accel_top", "H"), ("lat_vel_max", "H"), ("lat_accel", "H"),
    ("lat_decel", "H"), ("powerbot_charge_threshold", "H"), ("pdb_port", "B"),
    ("gyro_rate_limit", "H"), ("high_temperature_shutdown", "b"), ("power_bits", "H"),
    ("battery_type", "B"), ("state_of_charge_low", "H"), ("state_of_charge_shutdown", "H"),
    ("bootloader_version", "s"), ("config_flags", "I"), ("gyro_fw_version", "h"),
)


@dataclass(frozen=True)
class Config:
    """CONFIG packet 0x20, the robot's FLASH configuration (PROTOCOL.md 4.4).

    Fields keep protocol units (°/s, mm/s, mm/s², ms, decivolts). A field is ``None`` when the
    packet ended before it (MobileSim stops after ``powerbot_charge_threshold``); ``extra`` keeps
    trailing bytes that do not form a whole field, so ``encode`` is exact.
    """

    robot_type: str | None = None
    subtype: str | None = None
    serial: str | None = None
    four_mots: int | None = None
    rot_vel_top: int | None = None
    trans_vel_top: int | None = None
    rot_accel_top: int | None = None
    trans_accel_top: int | None = None
    pwm_max: int | None = None
    name: str | None = None
    sip_cycle: int | None = None
    host_baud: int | None = None
    aux1_baud: int | None = None
    has_gripper: int | None = None
    front_sonar: int | None = None
    rear_sonar: int | None = None
    low_battery: int | None = None
    rev_count: int | None = None
    watchdog: int | None = None
    normal_mpacs: int | None = None
    stall_val: int | None = None
    stall_count: int | None = None
    joy_vel: int | None = None
    joy_rot_vel: int | None = None
    rot_vel_max: int | None = None
    trans_vel_max: int | None = None
    rot_accel: int | None = None
    rot_decel: int | None = None
    rot_kp: int | None = None
    rot_kv: int | None = None
    rot_ki: int | None = None
    trans_accel: int | None = None
    trans_decel: int | None = None
    trans_kp: int | None = None
    trans_kv: int | None = None
    trans_ki: int | None = None
    front_bumps: int | None = None
    rear_bumps: int | None = None
    has_charger: int | None = None
    sonar_cycle: int | None = None
    reset_baud: int | None = None
    gyro_type: int | None = None
    drift_factor: int | None = None
    aux2_baud: int | None = None
    aux3_baud: int | None = None
    ticks_mm: int | None = None
    shutdown_voltage: int | None = None
    firmware_version: str | None = None
    gyro_cw: int | None = None
    gyro_ccw: int | None = None
    kinematics_delay: int | None = None
    lat_vel_top: int | None = None
    lat_accel_top: int | None = None
    lat_vel_max: int | None = None
    lat_accel: int | None = None
    lat_decel: int | None = None
    powerbot_charge_threshold: int | None = None
    pdb_port: int | None = None
    gyro_rate_limit: int | None = None
    high_temperature_shutdown: int | None = None
    power_bits: int | None = None
    battery_type: int | None = None
    state_of_charge_low: int | None = None
    state_of_charge_shutdown: int | None = None
    bootloader_version: str | None = None
    config_flags: int | None = None
    gyro_fw_version: int | None = None
    extra: bytes = b""

    packet_id: ClassVar[int] = 0x20

    def encode(self) -> bytes:
        out = bytearray(b"\x20")
        absent = None
        for name, fmt in CONFIG_FIELDS:
            value = getattr(self, name)
            if value is None:
                absent = absent or name
                continue
            if absent:
                raise ValueError(f"Config {name}: given, but the earlier field {absent} is absent")
            if fmt == "s":
                out += _encode_cstr("Config", name, value)
            else:
                lo, hi = _TAIL_RANGES[fmt]
                _check_range("Config", name, value, lo, hi)
                out += struct.pack("<" + fmt, value)
        out += self.extra
        return make_frame(bytes(out))

    @classmethod
    def filled(cls, **values: Any) -> Config:
        """A config with every field present: the given values, zeros and empty strings else."""
        full = {n: ("" if f == "s" else 0) for n, f in CONFIG_FIELDS}
        unknown = set(values) - set(full)
        if unknown:
            raise ValueError(f"Config: unknown fields {sorted(unknown)}")
        full.update(values)
        return cls(**full)


def decode_config(data: bytes) -> Config:
    values: dict[str, Any] = {}
    pos = 0
    n = len(data)
    for name, fmt in CONFIG_FIELDS:
        if pos >= n:
            break
        if fmt == "s":
            end = data.find(b"\x00", pos)
            if end < 0:
                break
            values[name] = data[pos:end].decode("latin-1")
            pos = end + 1
        else:
            size = struct.calcsize(fmt)
            if pos + size > n:
                break
            (values[name],) = struct.unpack_from("<" + fmt, data, pos)
            pos += size
    return Config(**values, extra=bytes(data[pos:]))


@dataclass(frozen=True)
class EncoderPacket:
    """ENCODER packet 0x90: raw encoder ticks, s32 left and right."""

    left: int = 0
    right: int = 0

    packet_id: ClassVar[int] = 0x90

    def encode(self) -> bytes:
        _check_range("EncoderPacket", "left", self.left, -(2**31), 2**31 - 1)
        _check_range("EncoderPacket", "right", self.right, -(2**31), 2**31 - 1)
        return make_frame(b"\x90" + struct.pack("<ii", self.left, self.right))


@dataclass(frozen=True)
class SimStat:
    """SIMSTAT packet 0x62 (MobileSim): the true pose (mm, mm, mm, degrees) and timing.

    ``extra`` holds the optional s32 groups (georeference, odometry error) as raw values.
    """

    flags: int = 0
    sim_interval: int = 100
    real_interval: int = 100
    last_interval: int = 100
    true_x: int = 0
    true_y: int = 0
    true_z: int = 0
    true_th: int = 0
    extra: tuple[int, ...] = ()

    packet_id: ClassVar[int] = 0x62
    _layout: ClassVar[struct.Struct] = struct.Struct("<BBIHHHiiii")

    def encode(self) -> bytes:
        head = self._layout.pack(0, 0, self.flags, self.sim_interval, self.real_interval,
                                 self.last_interval, self.true_x, self.true_y, self.true_z,
                                 self.true_th)
        return make_frame(b"\x62" + head + struct.pack(f"<{len(self.extra)}i", *self.extra))


def decode_simstat(data: bytes) -> SimStat:
    size = SimStat._layout.size
    if len(data) < size or (len(data) - size) % 4:
        raise ProtocolError(f"SIMSTAT data is {len(data)} bytes, expected {size} + 4k")
    v = SimStat._layout.unpack_from(data)
    extra = struct.unpack_from(f"<{(len(data) - size) // 4}i", data, size)
    return SimStat(*v[2:], extra=extra)


@dataclass(frozen=True)
class Unknown:
    """Any other robot packet, kept as raw data."""

    packet_id: int
    data: bytes = b""

    def encode(self) -> bytes:
        return make_frame(bytes((self.packet_id,)) + self.data)


ServerPacket = SyncReply | Sync2Reply | Sip | Config | EncoderPacket | SimStat | Unknown


def packet_from_body(packet_id: int, data: bytes) -> ServerPacket:
    """Typed server packet for an ID and its data; raises ProtocolError if malformed."""
    if packet_id == 0x32 or packet_id == 0x33:
        return decode_sip(packet_id, data)
    if packet_id in (0, 1, 2) and not data:
        return SyncReply(packet_id)
    if packet_id == 2 and data:
        (name, rtype, sub), _ = _cstrings(data, 3)
        return Sync2Reply(name, rtype, sub)
    if packet_id == 0x20:
        return decode_config(data)
    if packet_id == 0x90:
        if len(data) != 8:
            raise ProtocolError(f"ENCODER packet data is {len(data)} bytes, expected 8")
        return EncoderPacket(*struct.unpack("<ii", data))
    if packet_id == 0x62:
        return decode_simstat(data)
    return Unknown(packet_id, bytes(data))


def decode_packet(frame: bytes) -> ServerPacket:
    """Decode one whole robot→client frame; raises ProtocolError if it is bad."""
    packet_id, data = split_frame(frame)
    return packet_from_body(packet_id, data)


Source = Literal["robot", "client"]


def decode_frame(frame: bytes, source: Source = "robot") -> ServerPacket | Command:
    """Decode one whole frame sent by ``source``; raises ProtocolError with the reason."""
    return decode_packet(frame) if source == "robot" else decode_command(frame)


# ---------------------------------------------------------------------------------------------
# Stream decoder


@dataclass(frozen=True)
class Rejected:
    """A frame the decoder threw away (only given when ``Decoder.keep_rejects`` is set)."""

    reason: str
    frame: bytes


@dataclass
class DecoderStats:
    frames: int = 0
    skipped_bytes: int = 0
    bad_checksums: int = 0
    bad_lengths: int = 0
    malformed: int = 0
    truncated: int = 0


def _good_run(shape: _FrameShape, run: bytes) -> int:
    """How many of the back-to-back frames of one size in ``run`` have a good header and
    checksum, up to the first that has not: all read with one ``iter_unpack``."""
    good = 0
    if shape.odd:
        # (0xFAFB, words…, odd byte, checksum): the words' sum with the odd byte XORed in
        for t in shape.words.iter_unpack(run):
            if t[0] != 0xFAFB or ((sum(t) - 0xFAFB - t[-2] - t[-1]) & 0xFFFF) ^ t[-2] != t[-1]:
                break
            good += 1
    else:
        # (0xFAFB, words…, checksum): the words' sum is the checksum modulo 2**16
        for t in shape.words.iter_unpack(run):
            if t[0] != 0xFAFB or (sum(t) - 0xFAFB - (t[-1] << 1)) & 0xFFFF:
                break
            good += 1
    return good


@dataclass
class Decoder:
    """Incremental frame decoder for one direction. ``feed`` never raises.

    It hunts ``FA FB``; a frame with a bad checksum or count costs only its first byte, so a
    false header that fails its checks never hides the real frame behind it (unlike ARIA's
    receiver). One whose count and 16-bit checksum match by chance (about 1 in 65,536 false
    headers in random bytes) is accepted, and the up to 255 bytes it spans, real frames
    included, are taken as its data: inherent to the protocol. The driver never acts on such a
    SIP (`p3dx.driver.sip_check`). The result
    depends only on the bytes, not on how they were chunked. A checksum-valid frame whose data
    does not parse (a SIP too short for its sonar count, say) is counted as ``malformed`` and
    given as an ``Unknown`` (or ``RawCommand``) so that nothing is lost.
    """

    source: Source = "robot"
    stats: DecoderStats = field(default_factory=DecoderStats)
    #: give a ``Rejected`` in the output, in stream order, for each bad-checksum frame
    keep_rejects: bool = False
    _buf: bytearray = field(default_factory=bytearray, repr=False)

    @property
    def skipped_bytes(self) -> int:
        return self.stats.skipped_bytes

    @property
    def bad_checksums(self) -> int:
        return self.stats.bad_checksums

    @property
    def bad_lengths(self) -> int:
        return self.stats.bad_lengths

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Any]:
        """Packets completed by ``data``; an unfinished frame waits for its remaining bytes."""
        return self._scan(data, final=False)

    def flush(self) -> list[Any]:
        """End of stream, or a silence longer than a frame takes (ARIA aborts after 100 ms).

        A frame still waiting for bytes is given up (``truncated``); any whole frame found
        inside its bytes is still decoded. This is how a false header with a large count at
        the end of a capture releases the real frames behind it.
        """
        return self._scan(b"", final=True)

    def _scan(self, data: bytes, final: bool) -> list[Any]:
        buf = self._buf
        buf += data
        stats = self.stats
        robot = self.source == "robot"
        out: list[Any] = []
        pos = 0
        n = len(buf)
        words = _WORDS
        new_sip = _new_body
        first = itemgetter(0)
        general = 0  # items given by the general path (the fast path's are all SIPs)
        while True:
            # Fast path: a SIP starts right here (a stream of SIPs back to back, the common
            # case): checked, and its body kept as it is. Anything else takes the general path.
            if (robot and n - pos >= 25 and buf[pos] == 0xFA and buf[pos + 1] == 0xFB
                    and (buf[pos + 3] | 1) == 0x33):
                count = buf[pos + 2]
                size = count + 3
                end = pos + size
                if end <= n and 3 * buf[pos + 22] <= count - 22:
                    last = end
                    while (last + size <= n and buf[last + 2] == count
                           and (buf[last + 3] | 1) == 0x33 and 3 * buf[last + 22] <= count - 22):
                        last += size
                    if last > end:
                        # A run of SIP frames of this size: checked and cut at once.
                        shape = _FRAME_SHAPES.get(count) or _frame_shape(count)
                        good = _good_run(shape, bytes(buf[pos:last]))
                        if good:
                            run = bytes(buf[pos : pos + good * size])
                            out.extend(map(new_sip, repeat(Sip),
                                           map(first, shape.body.iter_unpack(run))))
                            pos += good * size
                            continue
                    else:
                        m = count - 2
                        c = sum(words[m >> 1].unpack_from(buf, pos + 3)) & 0xFFFF
                        if m & 1:
                            c ^= buf[end - 3]
                        if c == (buf[end - 2] << 8) | buf[end - 1]:
                            out.append(new_sip(Sip, buf[pos + 3 : end - 2]))
                            pos = end
                            continue
            start = buf.find(HEADER, pos)
            if start < 0:
                # Keep a trailing FA: it may be the start of a header.
                keep = n - 1 if n > pos and buf[n - 1] == 0xFA and not final else n
                stats.skipped_bytes += keep - pos
                pos = keep
                break
            stats.skipped_bytes += start - pos
            pos = start
            if n - pos < 3:
                if final:
                    stats.truncated += 1
                    stats.skipped_bytes += n - pos
                    pos = n
                break
            count = buf[pos + 2]
            if count < MIN_COUNT:
                stats.bad_lengths += 1
                stats.skipped_bytes += 1
                pos += 1
                continue
            end = pos + 3 + count
            if end > n:
                if not final:
                    break
                stats.truncated += 1
                stats.skipped_bytes += 1
                pos += 1
                continue
            # Checksum over ID + data, read in place (no copy): the hot path of every SIP.
            m = count - 2
            c = sum(words[m >> 1].unpack_from(buf, pos + 3)) & 0xFFFF
            if m & 1:
                c ^= buf[end - 3]
            if c != (buf[end - 2] << 8) | buf[end - 1]:
                stats.bad_checksums += 1
                if self.keep_rejects:
                    out.append(Rejected("bad checksum", bytes(buf[pos:end])))
                    general += 1
                stats.skipped_bytes += 1
                pos += 1
                continue
            stats.frames += 1
            pid = buf[pos + 3]
            if robot and (pid == 0x32 or pid == 0x33) and m > 19:
                sip = _decode_sip_at(buf, pos + 4, m - 1)
                if sip is not None:
                    out.append(sip)
                    general += 1
                    pos = end
                    continue
            body = bytes(buf[pos + 4 : end - 2])
            out.append(self._parse(pid, body))
            general += 1
            pos = end
        stats.frames += len(out) - general
        del buf[:pos]
        return out

    def _parse(self, pid: int, body: bytes) -> Any:
        try:
            if self.source == "robot":
                return packet_from_body(pid, body)
            return command_from_body(pid, body)
        except ProtocolError:
            self.stats.malformed += 1
            return Unknown(pid, body) if self.source == "robot" else RawCommand(pid, body)


def packet_fields(packet: Any) -> dict[str, Any]:
    """The fields of a packet or command as a plain dict (for JSON output and logs)."""
    if isinstance(packet, Sip):
        d = packet._asdict()
        d["sonar"] = [list(r) for r in packet.sonar]
    else:
        d = {f.name: getattr(packet, f.name) for f in fields(packet)}
    return {k: (v.hex() if isinstance(v, bytes | bytearray) else v) for k, v in d.items()}


def packet_name(packet: Any) -> str:
    """A short direction-free name: ``SIP``, ``CONFIG``, ``VEL``, ``SYNC2_REPLY``…"""
    if isinstance(packet, Command):
        return packet.name
    return {
        Sip: "SIP", Config: "CONFIG", EncoderPacket: "ENCODER_PACKET", SimStat: "SIMSTAT",
        Sync2Reply: "SYNC2_REPLY", SyncReply: "SYNC_REPLY", Unknown: "UNKNOWN",
    }[type(packet)]


def packet_id_of(packet: Any) -> int:
    if isinstance(packet, Command):
        return packet.number
    return packet.packet_id
