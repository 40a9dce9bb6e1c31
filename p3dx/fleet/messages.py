"""Fleet messages: key expressions, the JSON messages of protocol version :data:`VERSION`
with their schema check, receiver-side time checks and rejection counters. Pure."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import secrets
import threading
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from p3dx.errors import ProtocolError

#: protocol version of every message; a receiver rejects any other (2: e-stops carry an id,
#: states the latest e-stop their robot knows and their daemon's instance, starts the e-stop
#: they clear: safety messages that do not depend on the clocks agreeing)
VERSION = 2

#: the largest payloads accepted (bytes): a state is a few hundred bytes, a mission its YAML
MAX_STATE_BYTES = 4096
MAX_CONTROL_BYTES = 128 * 1024
MAX_MISSION_YAML = 64 * 1024
#: a mission's YAML may hold at most this many nodes (aliases can multiply a small text)
MAX_MISSION_NODES = 20_000
MAX_MISSION_ROBOTS = 32
MAX_TEXT = 500

NAME_RE = re.compile(r"[A-Za-z0-9_\-]{1,64}")
ID_RE = re.compile(r"[A-Za-z0-9_\-.:]{1,128}")

MESSAGE_TYPES = ("state", "event", "start", "stop", "estop", "formation")
#: what a daemon is doing (the ``mode`` of its state)
MODES = ("idle", "waiting", "track", "posture", "leader-lost", "done", "stopped", "estop",
         "lost", "motors-off", "stalled")

# Physical bounds a state from the network must respect (a P3-DX does 1.2 m/s, 5.2 rad/s).
_POS_MAX_M = 1.0e5
_PSI_MAX = 4 * math.pi
_U_MAX = 5.0
_W_MAX = 20.0
# Wall-clock timestamps: after 2001-09-09, before 2286.
_T_MIN, _T_MAX = 1.0e9, 1.0e10


# ---------------------------------------------------------------------------------------------
# Key expressions


def state_key(fleet: str, robot: str) -> str:
    return f"p3dx/{fleet}/{robot}/state"


def event_key(fleet: str, robot: str) -> str:
    return f"p3dx/{fleet}/{robot}/event"


def alive_key(fleet: str, robot: str) -> str:
    return f"p3dx/{fleet}/{robot}/alive"


def mission_key(fleet: str) -> str:
    return f"p3dx/{fleet}/mission"


def robot_of_key(key: str) -> str | None:
    """The robot segment of ``p3dx/<fleet>/<robot>/<what>`` (None for other keys)."""
    parts = key.split("/")
    return parts[2] if len(parts) == 4 and parts[0] == "p3dx" else None


# ---------------------------------------------------------------------------------------------
# Messages


class MessageError(ProtocolError):
    """A message rejected; ``reason`` is the counter it goes to."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(f"{reason}: {text}")
        self.reason = reason
        self.text = text


@dataclass(frozen=True)
class StateMsg:
    """A robot's state, published on every SIP (10 Hz).

    ``state`` is the offset point a ahead of the axle in the fleet's frame: x m, y m, psi rad,
    u m/s, w rad/s, measured at ``t_sip`` (the sender's wall clock when the SIP arrived).
    """

    sender: str
    t: float
    seq: int
    t_sip: float
    state: tuple[float, float, float, float, float]
    a_m: float
    mode: str
    cmd: tuple[float, float] = (0.0, 0.0)
    mission: str | None = None
    k: int | None = None
    t_s: float | None = None  # mission time of the SIP (s since the mission's start)
    err_m: float | None = None
    rejected: int = 0
    error: str | None = None
    battery_v: float | None = None
    #: the robots of ``mission`` (leader first) while the sender is on it: a daemon that
    #: restarted learns from its peers that a mission it is in runs without it
    robots: tuple[str, ...] | None = None
    #: the id of the latest e-stop the sender's daemon knows (latched or cleared since): a
    #: daemon that does not know it was away when it was issued, and latches it
    estop: str | None = None
    #: the sender daemon's instance (random, one per process): two daemons of one robot name
    #: tell each other apart; ``up_s`` how long it has run (its own monotonic clock)
    instance: str | None = None
    up_s: float | None = None
    type: str = "state"


@dataclass(frozen=True)
class EventMsg:
    sender: str
    t: float
    seq: int
    level: str
    text: str
    ref: str | None = None  # "<type>:<sender>:<seq>" of the control message it answers
    type: str = "event"


@dataclass(frozen=True)
class StartMsg:
    """Start the mission ``mission_yaml`` (the YAML text itself) at wall time ``start_t``.

    ``clears``: the e-stops this start clears (the ids the operator saw in the robots'
    states); a daemon latched on an e-stop starts nothing that does not name it."""

    sender: str
    t: float
    seq: int
    id: str
    start_t: float
    mission_yaml: str
    source: str = ""
    clears: tuple[str, ...] = ()
    type: str = "start"


@dataclass(frozen=True)
class StopMsg:
    sender: str
    t: float
    seq: int
    id: str | None = None
    reason: str = ""
    type: str = "stop"


def new_id(prefix: str) -> str:
    """An id no other message has (random, not from a clock): ``<prefix>-<16 hex digits>``."""
    return f"{prefix[:100]}-{secrets.token_hex(8)}"


@dataclass(frozen=True)
class EStopMsg:
    """Emergency stop, latched by every daemon until a start that names ``id`` in its
    ``clears``. Its re-sent copies carry the same id; each e-stop a new one."""

    sender: str
    t: float
    seq: int
    reason: str = ""
    id: str = dataclasses.field(default_factory=lambda: new_id("estop"))
    type: str = "estop"


@dataclass(frozen=True)
class FormationMsg:
    """From mission time ``t_s`` on, blend to ``shape`` (a mission-file shape mapping)."""

    sender: str
    t: float
    seq: int
    id: str
    t_s: float
    shape: dict[str, Any]
    blend_s: float = 4.0
    type: str = "formation"


Message = StateMsg | EventMsg | StartMsg | StopMsg | EStopMsg | FormationMsg

_CLASSES: dict[str, type] = {"state": StateMsg, "event": EventMsg, "start": StartMsg,
                             "stop": StopMsg, "estop": EStopMsg, "formation": FormationMsg}


def encode(msg: Message) -> bytes:
    """A message as compact JSON bytes (finite numbers only)."""
    obj: dict[str, Any] = {"v": VERSION}
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        obj[f.name] = list(value) if isinstance(value, tuple) else value
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a finite number")


def _short(value: Any) -> str:
    """A value for an error message, cut to a sane length (a 400-digit number stays short)."""
    text = repr(value) if not isinstance(value, int) or abs(value) < 10**30 else \
        f"a {len(str(abs(value)))}-digit integer"
    return text if len(text) <= 40 else text[:37] + "..."


def _as_float(value: int | float, where: str) -> float:
    """JSON integers are unbounded; one past a double's range is out of range, not a crash."""
    try:
        return float(value)
    except OverflowError:
        raise MessageError("range", f"{where}: {_short(value)} is out of range") from None


class _Check:
    """Field checks of one message object; each failure is a MessageError."""

    def __init__(self, obj: dict[str, Any], kind: str) -> None:
        self.obj = obj
        self.kind = kind
        self.used = {"v", "type"}

    def _get(self, key: str, required: bool) -> Any:
        self.used.add(key)
        if key not in self.obj:
            if required:
                raise MessageError("schema", f"{self.kind}: field {key!r} is missing")
            return None
        return self.obj[key]

    def number(self, key: str, lo: float, hi: float, required: bool = True,
               nullable: bool = False) -> float | None:
        value = self._get(key, required)
        if value is None and (nullable or not required):
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise MessageError("schema", f"{self.kind}.{key}: expected a number, "
                                         f"got {type(value).__name__}")
        number = _as_float(value, f"{self.kind}.{key}")
        if not math.isfinite(number) or not lo <= number <= hi:
            raise MessageError("range", f"{self.kind}.{key}: {_short(value)} outside "
                                        f"[{lo:g}, {hi:g}]")
        return number

    def integer(self, key: str, lo: int, hi: int, required: bool = True,
                nullable: bool = False) -> int | None:
        value = self._get(key, required)
        if value is None and (nullable or not required):
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError("schema", f"{self.kind}.{key}: expected an integer")
        if not lo <= value <= hi:
            raise MessageError("range", f"{self.kind}.{key}: {_short(value)} outside "
                                        f"[{lo}, {hi}]")
        return value

    def text(self, key: str, max_len: int = MAX_TEXT, required: bool = True,
             nullable: bool = False, pattern: re.Pattern[str] | None = None,
             choices: Sequence[str] | None = None) -> str | None:
        value = self._get(key, required)
        if value is None and (nullable or not required):
            return None
        if not isinstance(value, str):
            raise MessageError("schema", f"{self.kind}.{key}: expected a string")
        if len(value) > max_len:
            raise MessageError("range", f"{self.kind}.{key}: longer than {max_len} characters")
        if pattern is not None and not pattern.fullmatch(value):
            raise MessageError("schema", f"{self.kind}.{key}: {value[:40]!r} is not a name "
                                         "(letters, digits, _ and -)")
        if choices is not None and value not in choices:
            raise MessageError("schema", f"{self.kind}.{key}: {value[:40]!r} is not one of "
                                         f"{', '.join(choices)}")
        return value

    def numbers(self, key: str, bounds: Sequence[float]) -> tuple[float, ...]:
        value = self._get(key, True)
        if not isinstance(value, list) or len(value) != len(bounds):
            raise MessageError("schema", f"{self.kind}.{key}: expected a list of "
                                         f"{len(bounds)} numbers")
        out = []
        for i, (v, b) in enumerate(zip(value, bounds, strict=True)):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise MessageError("schema", f"{self.kind}.{key}[{i}]: expected a number")
            number = _as_float(v, f"{self.kind}.{key}[{i}]")
            if not math.isfinite(number) or abs(number) > b:
                raise MessageError("range", f"{self.kind}.{key}[{i}]: {_short(v)} outside "
                                            f"[-{b:g}, {b:g}]")
            out.append(number)
        return tuple(out)

    def names(self, key: str, max_len: int) -> tuple[str, ...] | None:
        """An optional list of at most ``max_len`` robot names."""
        value = self._get(key, False)
        if value is None:
            return None
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise MessageError("schema", f"{self.kind}.{key}: expected a list of names")
        if len(value) > max_len:
            raise MessageError("range", f"{self.kind}.{key}: more than {max_len} names")
        for v in value:
            if not NAME_RE.fullmatch(v):
                raise MessageError("schema", f"{self.kind}.{key}: {v[:40]!r} is not a name "
                                             "(letters, digits, _ and -)")
        return tuple(value)

    def ids(self, key: str, max_len: int) -> tuple[str, ...]:
        """An optional list of at most ``max_len`` ids (empty when absent)."""
        value = self._get(key, False)
        if value is None:
            return ()
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise MessageError("schema", f"{self.kind}.{key}: expected a list of ids")
        if len(value) > max_len:
            raise MessageError("range", f"{self.kind}.{key}: more than {max_len} ids")
        for v in value:
            if not ID_RE.fullmatch(v):
                raise MessageError("schema", f"{self.kind}.{key}: {v[:40]!r} is not an id")
        return tuple(value)

    def mapping(self, key: str) -> dict[str, Any]:
        value = self._get(key, True)
        if not isinstance(value, dict):
            raise MessageError("schema", f"{self.kind}.{key}: expected an object")
        return value

    def done(self) -> None:
        extra = sorted(set(self.obj) - self.used)
        if extra:
            raise MessageError("schema", f"{self.kind}: unknown field {extra[0][:40]!r}")


def decode(payload: bytes, max_bytes: int = MAX_CONTROL_BYTES) -> Message:
    """Parse and check one message; raises MessageError (reason: malformed, version, schema,
    range) for anything that is not exactly a message of this protocol version."""
    if len(payload) > max_bytes:
        raise MessageError("malformed", f"{len(payload)} bytes, more than {max_bytes}")
    try:
        obj = json.loads(payload.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise MessageError("malformed", f"not JSON: {str(exc)[:80]}") from None
    if not isinstance(obj, dict):
        raise MessageError("malformed", "not a JSON object")
    v = obj.get("v")
    if isinstance(v, bool) or not isinstance(v, int):
        raise MessageError("version", "field 'v' (protocol version) missing or not an integer")
    if v != VERSION:
        raise MessageError("version", f"protocol version {v}, this daemon speaks {VERSION}")
    kind = obj.get("type")
    if not isinstance(kind, str) or kind not in _CLASSES:
        raise MessageError("schema", f"unknown message type {_short(kind)}")
    try:
        return _decode_fields(obj, kind)
    except MessageError:
        raise
    except (TypeError, ValueError, OverflowError, RecursionError) as exc:
        # A check that meets a value of a type it did not foresee: still a rejected
        # message (counted, dropped), never an exception in the receiver's callback.
        raise MessageError("schema", f"{kind}: {type(exc).__name__}: {str(exc)[:80]}") from None


def _decode_fields(obj: dict[str, Any], kind: str) -> Message:
    c = _Check(obj, kind)
    head = {"sender": c.text("sender", 64, pattern=NAME_RE),
            "t": c.number("t", _T_MIN, _T_MAX),
            "seq": c.integer("seq", 0, 2**63)}
    body: dict[str, Any]
    if kind == "state":
        t_sip = c.number("t_sip", _T_MIN, _T_MAX)
        state = c.numbers("state", (_POS_MAX_M, _POS_MAX_M, _PSI_MAX, _U_MAX, _W_MAX))
        body = {"t_sip": t_sip, "state": state,
                "a_m": c.number("a_m", 0.0, 2.0),
                "mode": c.text("mode", 20, choices=MODES),
                "cmd": c.numbers("cmd", (_U_MAX, _W_MAX)),
                "mission": c.text("mission", 128, required=False, pattern=ID_RE),
                "k": c.integer("k", -(2**31), 2**31, required=False),
                "t_s": c.number("t_s", -1.0e6, 1.0e6, required=False),
                "err_m": c.number("err_m", 0.0, 2 * _POS_MAX_M, required=False),
                "rejected": c.integer("rejected", 0, 2**63),
                "error": c.text("error", MAX_TEXT, required=False),
                "battery_v": c.number("battery_v", 0.0, 100.0, required=False),
                "robots": c.names("robots", MAX_MISSION_ROBOTS),
                "estop": c.text("estop", 128, required=False, pattern=ID_RE),
                "instance": c.text("instance", 64, required=False, pattern=ID_RE),
                "up_s": c.number("up_s", 0.0, 1.0e10, required=False)}
        if t_sip > head["t"] + 1.0:  # type: ignore[operator]
            raise MessageError("range", "state.t_sip: measured after it was sent")
    elif kind == "event":
        body = {"level": c.text("level", 10, choices=("info", "warning", "error")),
                "text": c.text("text", MAX_TEXT),
                "ref": c.text("ref", 200, required=False)}
    elif kind == "start":
        body = {"id": c.text("id", 128, pattern=ID_RE),
                "start_t": c.number("start_t", _T_MIN, _T_MAX),
                "mission_yaml": c.text("mission_yaml", MAX_MISSION_YAML),
                "source": c.text("source", 256, required=False) or "",
                "clears": c.ids("clears", 16)}
    elif kind == "stop":
        body = {"id": c.text("id", 128, required=False, pattern=ID_RE),
                "reason": c.text("reason", MAX_TEXT, required=False) or ""}
    elif kind == "estop":
        body = {"reason": c.text("reason", MAX_TEXT, required=False) or "",
                "id": c.text("id", 128, pattern=ID_RE)}
    else:
        body = {"id": c.text("id", 128, pattern=ID_RE),
                "t_s": c.number("t_s", 0.0, 1.0e6),
                "shape": c.mapping("shape"),
                "blend_s": c.number("blend_s", 0.0, 600.0, required=False)}
        if body["blend_s"] is None:
            body["blend_s"] = 4.0
    c.done()
    return _CLASSES[kind](**head, **body)  # type: ignore[no-any-return]


def check_fresh(msg: Message, now: float, *, max_skew_s: float = 1.0,
                max_age_s: float = 10.0) -> None:
    """Receiver-side time checks of the messages whose meaning is a time (a state's SIP, a
    start's start time, a formation change): one stamped in the future beyond the clock skew
    the fleet allows (a clock that is off) or older than ``max_age_s`` (held up somewhere)
    is rejected with reason ``clock``. Stop and e-stop are never checked against a clock:
    early or late, a stop is safe; they are told apart by their ids, not their times."""
    if isinstance(msg, StopMsg | EStopMsg):
        return
    if msg.t > now + max_skew_s:
        raise MessageError("clock", f"{msg.type} from {msg.sender} stamped "
                                    f"{msg.t - now:.3f} s in the future (clocks not in sync?)")
    if now - msg.t > max_age_s:
        raise MessageError("clock", f"{msg.type} from {msg.sender} is {now - msg.t:.1f} s old")


class Counters:
    """Rejected messages by reason, and other counts; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.rejected: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self.last_error: str | None = None

    def reject(self, err: MessageError | str, text: str | None = None, *,
               remember: bool = True) -> None:
        """Count a rejection; ``remember``: it becomes `last_error` (False for a request
        answered to its sender, which must leave no stale error behind)."""
        reason = err.reason if isinstance(err, MessageError) else err
        message = err.text if isinstance(err, MessageError) else (text or reason)
        with self._lock:
            self.rejected[reason] += 1
            if remember:
                self.last_error = f"rejected ({reason}): {message}"[:MAX_TEXT]

    def clear_error(self) -> None:
        with self._lock:
            self.last_error = None

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counts[name] += n

    @property
    def total_rejected(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"rejected": dict(self.rejected), "counts": dict(self.counts)}
