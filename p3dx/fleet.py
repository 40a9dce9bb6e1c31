"""The fleet: robots that run one formation mission together over Zenoh, one daemon each.

Pure parts (no Zenoh, no clock, no I/O), testable on their own:

* messages: :func:`encode` / :func:`decode` of the JSON messages of protocol version
  :data:`VERSION`, with a schema check (version, sender, timestamp, finite numbers in range,
  sizes); :class:`MessageError` carries the reason a message is rejected, :class:`Counters`
  counts them;
* :func:`extrapolate`: a leader's offset-point state carried forward with its own velocities
  to the follower's SIP time (time alignment);
* :class:`LeaderTracker`: the freshest leader state and the staleness rule (older than
  ``timeout_cycles`` cycles, or its liveliness token gone: the follower stops);
* :class:`FormationRole`: one robot's part in a mission, SIP state in, command out: the leader
  tracks the reference, a follower runs the decentralised law on its own state and the
  leader's (`p3dx.control.mission.pair_mission`); every command is clamped to the robot's
  limits whatever the mission says;
* :class:`DaemonConfig` / :func:`load_daemon_config` and :class:`BusConfig`: the YAML.

The shell: :class:`Bus`, a Zenoh session with the fleet's key expressions
(``p3dx/<fleet>/<robot>/state``, ``…/event``, ``…/alive`` liveliness tokens and
``p3dx/<fleet>/mission``). Zenoh is imported only when a bus is opened.

Clocks. Every message carries its sender's wall-clock time (``time.time()``, s since the
epoch). On one machine the daemons share that clock. Across machines the fleet assumes the
computers' clocks are synchronised (NTP to a few ms, or PTP); a follower aligns the leader's
state to its own SIP time with the sender's SIP timestamp, so a clock offset between two
computers shows up as an alignment error of (offset x leader speed). States stamped more than
``max_clock_skew_s`` in the receiver's future are rejected (a clock that is badly off).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from p3dx.control import formation as F
from p3dx.control.mission import (
    FormationChange,
    Mission,
    MissionController,
    MissionError,
    StepResult,
    pair_mission,
    parse_mission,
)

__all__ = [
    "VERSION", "MESSAGE_TYPES", "MODES", "Bus", "BusConfig", "ConfigError", "Counters",
    "DaemonConfig", "Decision", "EStopMsg", "EventMsg", "FormationMsg", "FormationRole",
    "LeaderSample", "LeaderTracker", "MessageError", "ShiftedReference", "StartMsg", "StateMsg",
    "StopMsg", "alive_key", "apply_formation_change", "check_fresh", "clamp_command", "decode",
    "encode", "event_key", "extrapolate", "load_daemon_config", "mission_from_text",
    "mission_key", "parse_bus_config", "state_key", "zenoh_config",
]

#: protocol version of every message; a receiver rejects any other
VERSION = 1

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
         "lost")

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


class MessageError(ValueError):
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
    """Start the mission ``mission_yaml`` (the YAML text itself) at wall time ``start_t``."""

    sender: str
    t: float
    seq: int
    id: str
    start_t: float
    mission_yaml: str
    source: str = ""
    type: str = "start"


@dataclass(frozen=True)
class StopMsg:
    sender: str
    t: float
    seq: int
    id: str | None = None
    reason: str = ""
    type: str = "stop"


@dataclass(frozen=True)
class EStopMsg:
    sender: str
    t: float
    seq: int
    reason: str = ""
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
        if not math.isfinite(value) or not lo <= value <= hi:
            raise MessageError("range", f"{self.kind}.{key}: {value!r} outside [{lo:g}, {hi:g}]")
        return float(value)

    def integer(self, key: str, lo: int, hi: int, required: bool = True,
                nullable: bool = False) -> int | None:
        value = self._get(key, required)
        if value is None and (nullable or not required):
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError("schema", f"{self.kind}.{key}: expected an integer")
        if not lo <= value <= hi:
            raise MessageError("range", f"{self.kind}.{key}: {value!r} outside [{lo}, {hi}]")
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
            if not math.isfinite(v) or abs(v) > b:
                raise MessageError("range", f"{self.kind}.{key}[{i}]: {v!r} outside "
                                            f"[-{b:g}, {b:g}]")
            out.append(float(v))
        return tuple(out)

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
    if kind not in _CLASSES:
        raise MessageError("schema", f"unknown message type {str(kind)[:40]!r}")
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
                "battery_v": c.number("battery_v", 0.0, 100.0, required=False)}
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
                "source": c.text("source", 256, required=False) or ""}
    elif kind == "stop":
        body = {"id": c.text("id", 128, required=False, pattern=ID_RE),
                "reason": c.text("reason", MAX_TEXT, required=False) or ""}
    elif kind == "estop":
        body = {"reason": c.text("reason", MAX_TEXT, required=False) or ""}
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
    """Receiver-side time checks: a message stamped in the future beyond the clock skew the
    fleet allows (a clock that is off) or older than ``max_age_s`` (held up somewhere) is
    rejected with reason ``clock``. Stop and e-stop are never too old: late is still safe."""
    if msg.t > now + max_skew_s:
        raise MessageError("clock", f"{msg.type} from {msg.sender} stamped "
                                    f"{msg.t - now:.3f} s in the future (clocks not in sync?)")
    if isinstance(msg, StopMsg | EStopMsg):
        return
    if now - msg.t > max_age_s:
        raise MessageError("clock", f"{msg.type} from {msg.sender} is {now - msg.t:.1f} s old")


class Counters:
    """Rejected messages by reason, and other counts; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.rejected: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self.last_error: str | None = None

    def reject(self, err: MessageError | str, text: str | None = None) -> None:
        reason = err.reason if isinstance(err, MessageError) else err
        message = err.text if isinstance(err, MessageError) else (text or reason)
        with self._lock:
            self.rejected[reason] += 1
            self.last_error = f"rejected ({reason}): {message}"[:MAX_TEXT]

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


# ---------------------------------------------------------------------------------------------
# Time alignment and staleness


def extrapolate(state: Sequence[float], dt: float, a: float) -> tuple[float, float, float,
                                                                        float, float]:
    """The offset-point state ``(x, y, psi, u, w)`` ``dt`` seconds later (or earlier, dt < 0)
    with u and w held: the axle centre moves on the exact arc of a unicycle and the offset
    point stays ``a`` ahead of it. Exact for constant velocities, so extrapolating by ``dt``
    and then by ``-dt`` gives the state back."""
    x, y, psi, u, w = (float(v) for v in state)
    xa, ya = x - a * math.cos(psi), y - a * math.sin(psi)
    dpsi = w * dt
    if abs(dpsi) < 1e-9:
        # sin(d)/d -> 1 and (1 - cos d)/d -> 0: the arc is a straight segment
        dx = u * dt * math.cos(psi + 0.5 * dpsi)
        dy = u * dt * math.sin(psi + 0.5 * dpsi)
    else:
        r = u / w
        dx = r * (math.sin(psi + dpsi) - math.sin(psi))
        dy = -r * (math.cos(psi + dpsi) - math.cos(psi))
    p = psi + dpsi
    psi_new = math.remainder(p, 2 * math.pi)
    return (xa + dx + a * math.cos(p), ya + dy + a * math.sin(p), psi_new, u, w)


@dataclass(frozen=True)
class LeaderSample:
    """A leader state as a follower received it (wall-clock times)."""

    t_sip: float  # the leader's SIP time (its clock)
    state: tuple[float, float, float, float, float]
    a_m: float
    t_pub: float  # when the leader published it (its clock)
    t_rx: float  # when it arrived (the follower's clock)


@dataclass(frozen=True)
class Aligned:
    state: tuple[float, float, float, float, float]  # the leader at the follower's SIP time
    age_s: float  # follower SIP time - leader SIP time
    sample: LeaderSample


class LeaderTracker:
    """The freshest leader state and whether it may be used.

    A leader state older than ``max_age_s`` (3 cycles by default) at the follower's SIP time,
    or a leader whose liveliness token went away, is stale: the follower stops until fresh
    state returns. States older than the one held are ignored (out of order).
    """

    def __init__(self, max_age_s: float) -> None:
        self.max_age_s = float(max_age_s)
        self._lock = threading.Lock()
        self.latest: LeaderSample | None = None
        self.alive = True
        self.received = 0

    def update(self, sample: LeaderSample) -> bool:
        with self._lock:
            if self.latest is not None and sample.t_sip <= self.latest.t_sip:
                return False
            self.latest = sample
            self.received += 1
            # A state arriving is the leader being there, whatever the token said.
            self.alive = True
            return True

    def set_alive(self, alive: bool) -> None:
        with self._lock:
            self.alive = alive

    def aligned(self, t: float) -> Aligned | None:
        """The leader's state extrapolated to wall time ``t``, or None when stale."""
        with self._lock:
            sample, alive = self.latest, self.alive
        if sample is None or not alive:
            return None
        age = t - sample.t_sip
        if age > self.max_age_s:
            return None
        # Never extrapolate backwards by more than the clock skew allows (a follower SIP
        # slightly older than the leader's state): hold the state instead.
        dt = max(age, 0.0)
        return Aligned(extrapolate(sample.state, dt, sample.a_m), age, sample)


# ---------------------------------------------------------------------------------------------
# The formation role


class ShiftedReference:
    """A reference sampled ``shift_s`` later: ``sample(t) = base.sample(t + shift_s)``.

    A daemon steps its controller on its own robot's SIPs, which fall at a fixed phase within
    each cycle of the mission clock. The controller counts samples k (time k*T0); with the
    reference shifted by the SIP phase, step k evaluates the reference at the SIP's true
    mission time, so the leader and every follower agree on where the reference is although
    their SIPs are not simultaneous.
    """

    def __init__(self, base: Any, shift_s: float) -> None:
        self.base = base
        self.shift_s = float(shift_s)

    def sample(self, t: Any) -> Any:
        return self.base.sample(np.asarray(t, dtype=float) + self.shift_s
                                if np.ndim(t) else float(t) + self.shift_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.base, name)


def _shift_mission(mission: Mission, shift_s: float) -> Mission:
    changes = tuple(c if c.t_s == 0 else dataclasses.replace(c, t_s=max(0.0, c.t_s - shift_s))
                    for c in mission.formation)
    return dataclasses.replace(mission, reference=ShiftedReference(mission.reference, shift_s),
                               formation=changes)


def _solo_mission(mission: Mission) -> Mission:
    """The leader's view: itself alone (its row of eq. 30 needs nobody else)."""
    empty = np.zeros(0)
    changes = tuple(FormationChange(c.t_s, F.Shape(empty, empty), c.blend_s)
                    for c in mission.formation)
    scale = mission.emulator.theta_scale
    emulator = dataclasses.replace(mission.emulator, theta_scale=scale[:1] if scale else ())
    return dataclasses.replace(mission, robots=mission.robots[:1], formation=changes,
                               emulator=emulator)


def clamp_command(uc: float, wc: float, v_max: float, w_max: float) -> tuple[float, float]:
    """Clamp to +-v_max, +-w_max; anything not finite becomes zero."""
    if not (math.isfinite(uc) and math.isfinite(wc)):
        return 0.0, 0.0
    return max(-v_max, min(v_max, uc)), max(-w_max, min(w_max, wc))


@dataclass
class Decision:
    """What one SIP leads to. ``command`` None: send nothing (keep the last command)."""

    mode: str
    k: int | None
    command: tuple[float, float] | None
    xi_d: tuple[float, float] | None = None  # this robot's desired offset-point position
    err_m: float | None = None
    result: StepResult | None = None
    leader: Aligned | None = None
    step_s: float = 0.0  # controller time


class FormationRole:
    """One robot's part in a formation mission, pure: SIP states in, commands out.

    ``index`` is the robot's place in the mission (0 = leader). ``start_t`` the mission's
    wall-clock start; ``phase_s`` the offset in [0, T0) of this robot's SIPs after the start
    of each mission cycle (see `ShiftedReference`). ``theta``/``a`` the controller's model of
    this robot; ``v_max``/``w_max`` the limits no command may exceed (the smaller of the
    robot's and the daemon config's); ``accel`` the firmware's (trans, rot) ramps or None.
    A follower's controller rows are [leader, self]; its state vector is the leader's state
    aligned to the follower's SIP time.
    """

    def __init__(self, mission: Mission, index: int, *, start_t: float, phase_s: float,
                 theta: Sequence[float], a: float, v_max: float, w_max: float,
                 accel: tuple[float, float] | None = None, mission_id: str = "") -> None:
        if not 0 <= index < mission.n_robots:
            raise ValueError(f"index {index}: the mission has {mission.n_robots} robots")
        self.full = mission
        self.index = index
        self.id = mission_id
        self.name = mission.robots[index].name
        self.leader = mission.robots[0].name
        self.is_leader = index == 0
        self.start_t = float(start_t)
        self.phase_s = float(phase_s) % mission.t0_s
        self.t0 = mission.t0_s
        self.total = int(round(mission.duration_s / mission.t0_s))
        self.a = float(a)
        self.v_max, self.w_max = float(v_max), float(w_max)
        n = 1 if self.is_leader else 2
        self._theta = np.tile(np.asarray(theta, float), (n, 1))
        self._a = np.full(n, self.a)
        self._vmax = np.full(n, self.v_max)
        self._wmax = np.full(n, self.w_max)
        self._accel = None if accel is None else np.tile(np.asarray(accel, float), (n, 1))
        self.view = self._view(mission)
        self.controller: MissionController | None = self._build()
        self._spare: MissionController | None = self._build()
        self.last_k: int | None = None
        self.finished = False
        self.skipped = 0  # SIPs that fell in a cycle already stepped
        self.missed = 0  # cycles with no SIP
        self.stale_cycles = 0

    # -- building ---------------------------------------------------------------------------

    def _view(self, mission: Mission) -> Mission:
        own = _solo_mission(mission) if self.is_leader else pair_mission(mission, self.index)
        return _shift_mission(own, self.phase_s)

    def _build(self) -> MissionController:
        return MissionController(self.view, self._theta, self._a, self._vmax, self._wmax,
                                 self._accel)

    def refill(self) -> None:
        """Build a spare controller if the last one was used (call outside the control
        thread: it takes a few ms per minute of mission)."""
        if self._spare is None:
            self._spare = self._build()

    @property
    def needs_refill(self) -> bool:
        return self._spare is None

    def change_formation(self, mission: Mission) -> None:
        """The same mission with a new formation schedule (all robots change together)."""
        self.full = mission
        self.view = self._view(mission)
        for ctl in (self.controller, self._spare):
            if ctl is not None:
                ctl.change_formation(self.view)

    # -- the step ---------------------------------------------------------------------------

    def cycle(self, t: float) -> int:
        """The mission sample a SIP at wall time ``t`` belongs to (negative: before start)."""
        return int(math.floor((t - self.start_t - self.phase_s) / self.t0 + 0.5))

    def mission_time(self, t: float) -> float:
        return t - self.start_t

    def step(self, t: float, own: Sequence[float], leader: Aligned | None = None) -> Decision:
        """One SIP of this robot at wall time ``t`` with its offset-point state ``own``."""
        k = self.cycle(t)
        if self.finished:
            return Decision("done", k, None)
        if k < 0:
            return Decision("waiting", k, None)
        if k >= self.total:
            self.finished = True
            return Decision("done", k, (0.0, 0.0))
        if self.last_k is not None and k <= self.last_k:
            self.skipped += 1
            return Decision("skip", k, None)
        if self.last_k is not None and k > self.last_k + 1:
            self.missed += k - self.last_k - 1
        self.last_k = k
        own_state = np.asarray(own, float)
        if self.is_leader:
            states = own_state[None, :]
        else:
            if leader is None:
                # No fresh leader: stop, and start the law afresh when the leader is back
                # (its memory of commands sent would be wrong after a stop).
                self.stale_cycles += 1
                if self.controller is not None:
                    self.controller = None
                return Decision("leader-lost", k, (0.0, 0.0))
            states = np.stack([np.asarray(leader.state, float), own_state])
        if self.controller is None:
            self.controller, self._spare = self._spare or self._build(), None
        started = time.perf_counter()
        res = self.controller.step(k, states)
        step_s = time.perf_counter() - started
        row = 0 if self.is_leader else 1
        cmd = clamp_command(float(res.uc[row]), float(res.wc[row]), self.v_max, self.w_max)
        xi_d = (float(res.xi_d[row, 0]), float(res.xi_d[row, 1]))
        err = math.hypot(own_state[0] - xi_d[0], own_state[1] - xi_d[1])
        mode = res.mode if self.is_leader else "track"
        return Decision(mode, k, cmd, xi_d, err, res, leader, step_s)


# ---------------------------------------------------------------------------------------------
# Missions from the network


def _count_nodes(data: Any, limit: int) -> int:
    """Nodes of a YAML document, counting through aliases; stops past ``limit``."""
    count = 0
    stack = [data]
    while stack:
        item = stack.pop()
        count += 1
        if count > limit:
            return count
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return count


def mission_data(text: str, source: str) -> Any:
    """The YAML of a mission sent over the network, with size checks; MissionError."""
    if len(text) > MAX_MISSION_YAML:
        raise MissionError(f"{source}: mission YAML longer than {MAX_MISSION_YAML} characters")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MissionError(f"{source}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if _count_nodes(data, MAX_MISSION_NODES) > MAX_MISSION_NODES:
        raise MissionError(f"{source}: mission YAML has more than {MAX_MISSION_NODES} nodes")
    return data


def mission_from_text(text: str, source: str, *, max_duration_s: float = 3600.0) -> Mission:
    """Parse and validate a mission sent as YAML text; MissionError names what is wrong."""
    mission = parse_mission(mission_data(text, source), source)
    if mission.duration_s > max_duration_s:
        raise MissionError(f"{source}: duration_s: {mission.duration_s:g} s is longer than "
                           f"this daemon accepts ({max_duration_s:g} s)")
    if mission.n_robots > MAX_MISSION_ROBOTS:
        raise MissionError(f"{source}: robots: at most {MAX_MISSION_ROBOTS}")
    return mission


def apply_formation_change(data: Any, msg: FormationMsg, source: str) -> tuple[Any, Mission]:
    """The mission data with the change at ``msg.t_s`` replacing the schedule from then on;
    validated as a whole. Returns (new data, new mission); MissionError if the shape is bad."""
    if not isinstance(data, dict) or not isinstance(data.get("formation"), list):
        raise MissionError(f"{source}: the running mission has no formation list")
    kept = [c for c in data["formation"] if isinstance(c, dict)
            and isinstance(c.get("t_s"), int | float) and c["t_s"] < msg.t_s]
    entry = {"t_s": msg.t_s, "shape": msg.shape, "blend_s": msg.blend_s}
    new = dict(data)
    new["formation"] = kept + [entry]
    if _count_nodes(new, MAX_MISSION_NODES) > MAX_MISSION_NODES:
        raise MissionError(f"{source}: formation change too large")
    return new, parse_mission(new, source)


# ---------------------------------------------------------------------------------------------
# Configuration


class ConfigError(ValueError):
    """A daemon or fleet config that does not say what it must; names file and field."""


_ENDPOINT_RE = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/(.+)")


@dataclass(frozen=True)
class BusConfig:
    """How a node joins the Zenoh network: peer mode, explicit endpoints, no multicast by
    default (``multicast_scouting: true`` turns it on)."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    multicast_scouting: bool = False


@dataclass(frozen=True)
class DaemonConfig:
    fleet: str
    robot: str
    url: str
    bus: BusConfig
    params: str | None = None
    #: the axle centre's pose (x m, y m, yaw rad) in the fleet's frame when the daemon starts;
    #: None: every mission resets the odometry to the robot's start in that mission
    pose: tuple[float, float, float] | None = None
    log: str | None = None
    v_max_mps: float | None = None
    w_max_radps: float | None = None
    leader_timeout_cycles: float = 3.0
    max_start_ahead_s: float = 60.0
    max_mission_s: float = 3600.0
    max_clock_skew_s: float = 1.0
    source: str = "<config>"


def _fail(source: str, where: str, what: str) -> ConfigError:
    return ConfigError(f"{source}: {where}: {what}")


def _mapping(data: Any, source: str, where: str, known: set[str]) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise _fail(source, where or "top level", f"expected a mapping, got {type(data).__name__}")
    unknown = sorted(str(k) for k in set(data) - known)
    if unknown:
        import difflib

        close = difflib.get_close_matches(unknown[0], sorted(known), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        prefix = f"{where}." if where else ""
        raise _fail(source, f"{prefix}{unknown[0]}", f"unknown field{hint}")
    return data


def _cfg_name(value: Any, source: str, where: str) -> str:
    if not isinstance(value, str) or not NAME_RE.fullmatch(value):
        raise _fail(source, where, f"expected a name of letters, digits, _ and - (at most 64), "
                                   f"got {value!r}")
    return value


def _cfg_number(d: dict[str, Any], key: str, source: str, where: str, default: Any,
                lo: float, hi: float) -> Any:
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
            or not lo <= v <= hi:
        raise _fail(source, f"{where}{key}", f"expected a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _endpoints(value: Any, source: str, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list):
        raise _fail(source, where, f"expected a list of endpoints like tcp/127.0.0.1:7447, "
                                   f"got {value!r}")
    out = []
    for i, ep in enumerate(value):
        m = _ENDPOINT_RE.fullmatch(ep) if isinstance(ep, str) else None
        ok = m is not None
        if m and m.group(1) in ("tcp", "udp", "tls", "quic"):
            host, sep, port = m.group(2).rpartition(":")
            ok = bool(sep and host and port.isdigit() and int(port) <= 65535)
        if not ok:
            raise _fail(source, f"{where}[{i}]", f"expected an endpoint like tcp/127.0.0.1:7447, "
                                                 f"got {ep!r}")
        out.append(ep)
    return tuple(out)


def parse_bus_config(data: Any, source: str, where: str = "zenoh",
                     default_listen: Sequence[str] = ()) -> BusConfig:
    d = _mapping({} if data is None else data, source, where,
                 {"listen", "connect", "mode", "multicast_scouting"})
    mode = d.get("mode", "peer")
    if mode not in ("peer", "client"):
        raise _fail(source, f"{where}.mode", f"expected peer or client, got {mode!r}")
    scouting = d.get("multicast_scouting", False)
    if not isinstance(scouting, bool):
        raise _fail(source, f"{where}.multicast_scouting", f"expected true or false, "
                                                            f"got {scouting!r}")
    listen = (_endpoints(d["listen"], source, f"{where}.listen") if "listen" in d
              else tuple(default_listen))
    connect = _endpoints(d.get("connect"), source, f"{where}.connect")
    if mode == "client" and not connect:
        raise _fail(source, f"{where}.connect", "a client needs at least one endpoint")
    return BusConfig(listen, connect, mode, scouting)


DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
_DAEMON_KEYS = {"fleet", "robot", "url", "params", "pose", "log", "zenoh", "limits", "safety"}


def parse_daemon_config(data: Any, source: str = "<config>",
                        base_dir: Path | None = None) -> DaemonConfig:
    d = _mapping(data, source, "", _DAEMON_KEYS)
    for key in ("fleet", "robot", "url"):
        if key not in d:
            raise _fail(source, key, "required field is missing")
    fleet = _cfg_name(d["fleet"], source, "fleet")
    robot = _cfg_name(d["robot"], source, "robot")
    url = d["url"]
    if not isinstance(url, str) or not url:
        raise _fail(source, "url", f"expected the robot's URL (a device path, "
                                   f"socket://host:port …), got {url!r}")
    base = base_dir or Path(".")

    def path(key: str) -> str | None:
        v = d.get(key)
        if v is None:
            return None
        if not isinstance(v, str) or not v:
            raise _fail(source, key, f"expected a file path, got {v!r}")
        p = Path(v)
        return str(p if p.is_absolute() else base / p)

    pose = None
    if d.get("pose") is not None:
        p = _mapping(d["pose"], source, "pose", {"x_m", "y_m", "yaw_deg"})
        for key in ("x_m", "y_m"):
            if key not in p:
                raise _fail(source, f"pose.{key}", "required field is missing")
        pose = (_cfg_number(p, "x_m", source, "pose.", 0.0, -1e5, 1e5),
                _cfg_number(p, "y_m", source, "pose.", 0.0, -1e5, 1e5),
                math.radians(_cfg_number(p, "yaw_deg", source, "pose.", 0.0, -720, 720)))
    lim = _mapping(d.get("limits") or {}, source, "limits", {"v_max_mps", "w_max_dps"})
    w_max = _cfg_number(lim, "w_max_dps", source, "limits.", None, 1e-3, 1000)
    safety = _mapping(d.get("safety") or {}, source, "safety",
                      {"leader_timeout_cycles", "max_start_ahead_s", "max_mission_s",
                       "max_clock_skew_s"})
    return DaemonConfig(
        fleet=fleet, robot=robot, url=url,
        bus=parse_bus_config(d.get("zenoh"), source, "zenoh", DEFAULT_LISTEN),
        params=path("params"), pose=pose, log=path("log"),
        v_max_mps=_cfg_number(lim, "v_max_mps", source, "limits.", None, 1e-3, 10),
        w_max_radps=None if w_max is None else math.radians(w_max),
        leader_timeout_cycles=_cfg_number(safety, "leader_timeout_cycles", source, "safety.",
                                          3.0, 1.0, 50.0),
        max_start_ahead_s=_cfg_number(safety, "max_start_ahead_s", source, "safety.", 60.0,
                                      0.1, 3600.0),
        max_mission_s=_cfg_number(safety, "max_mission_s", source, "safety.", 3600.0, 1.0,
                                  86400.0),
        max_clock_skew_s=_cfg_number(safety, "max_clock_skew_s", source, "safety.", 1.0,
                                     0.001, 60.0),
        source=source)


def load_daemon_config(path: str | Path) -> DaemonConfig:
    from p3dx.paths import read_yaml

    data, p = read_yaml(path, ConfigError, "config")
    return parse_daemon_config(data, str(p), p.parent)


def zenoh_config(bus: BusConfig) -> dict[str, Any]:
    """The Zenoh configuration (as JSON) of a `BusConfig`: explicit endpoints, multicast
    scouting as configured, gossip on (peers learn each other's endpoints from those they
    reach), quick connect retries (a daemon may start before the one it connects to)."""
    return {
        "mode": bus.mode,
        "listen": {"endpoints": list(bus.listen)},
        "connect": {"endpoints": list(bus.connect),
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000,
                              "period_increase_factor": 2}},
        "scouting": {"multicast": {"enabled": bus.multicast_scouting},
                     "gossip": {"enabled": True}},
    }


# ---------------------------------------------------------------------------------------------
# The Zenoh shell


Handler = Callable[[bytes, str, float], None]


class Bus:
    """A Zenoh session on one fleet's key expressions.

    Callbacks run in Zenoh's threads with ``(payload bytes, key, wall time of arrival)``;
    keep them short. Publishing is thread-safe.
    """

    def __init__(self, fleet: str, config: BusConfig, zenoh: Any = None) -> None:
        if zenoh is None:
            import zenoh  # the 'fleet' extra; CLI paths check it with p3dx.tools.extras first
        self._z = zenoh
        self.fleet = fleet
        self.config = config
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(zenoh_config(config))))
        self._entities: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self.session.declare_publisher(key)
        try:
            pub.put(payload)
        except Exception:
            if self._closed:
                return  # closing under a publishing thread: nothing to deliver any more
            raise

    def subscribe(self, key: str, handler: Handler) -> Any:
        def on_sample(sample: Any) -> None:
            handler(sample.payload.to_bytes(), str(sample.key_expr), time.time())

        sub = self.session.declare_subscriber(key, on_sample)
        self._entities.append(sub)
        return sub

    def unsubscribe(self, sub: Any) -> None:
        if sub in self._entities:
            self._entities.remove(sub)
            sub.undeclare()

    def declare_alive(self, robot: str) -> Any:
        token = self.session.liveliness().declare_token(alive_key(self.fleet, robot))
        self._entities.append(token)
        return token

    def watch_alive(self, robot: str, handler: Callable[[str, bool], None]) -> Any:
        """``handler(robot, alive)`` when ``robot``'s token appears or goes ('*': any)."""
        put = self._z.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            name = robot_of_key(str(sample.key_expr))
            if name is not None:
                handler(name, sample.kind == put)

        sub = self.session.liveliness().declare_subscriber(
            alive_key(self.fleet, robot), on_sample, history=True)
        self._entities.append(sub)
        return sub

    def alive(self, timeout: float = 1.0) -> set[str]:
        """The robots whose daemons hold a liveliness token now."""
        names = set()
        for reply in self.session.liveliness().get(alive_key(self.fleet, "*"), timeout=timeout):
            ok = getattr(reply, "ok", None)
            if ok is not None:
                name = robot_of_key(str(ok.key_expr))
                if name:
                    names.add(name)
        return names

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities = self._entities + list(self._publishers.values())
            self._entities, self._publishers = [], {}
        for e in reversed(entities):
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001 - closing: the session goes anyway
                pass
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

