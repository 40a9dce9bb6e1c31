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
* :class:`DaemonConfig` / :func:`load_daemon_config` and :class:`BusConfig`: the YAML;
* :class:`SecurityConfig` (`p3dx.fleet.security`): mutual TLS and access control, and
  :func:`authorize`, the daemon's own check of who sent a message.

The shell: :class:`Bus`, a Zenoh session with the fleet's key expressions
(``p3dx/<fleet>/<robot>/state``, ``…/event``, ``…/alive`` liveliness tokens and
``p3dx/<fleet>/mission``). Zenoh is imported only when a bus is opened.

Clocks. Every message carries its sender's wall-clock time (``time.time()``, s since the
epoch). On one machine the daemons share that clock. Across machines a follower aligns the
leader's state to its own SIP time with the sender's SIP timestamp, so a clock offset between
two computers shows up as an alignment error of (offset x leader speed). States and starts
stamped more than ``max_clock_skew_s`` in the receiver's future are rejected (a clock that is
badly off). Stop and e-stop never depend on the clocks: an e-stop is known by its id (latched
until a start names it in ``clears``), and each state carries the latest e-stop its daemon
knows, so that a daemon that was away learns it from its peers.

The package's modules: :mod:`~p3dx.fleet.messages`, :mod:`~p3dx.fleet.role`,
:mod:`~p3dx.fleet.missions`, :mod:`~p3dx.fleet.config`, :mod:`~p3dx.fleet.security`,
:mod:`~p3dx.fleet.bus`; their public names are re-exported here.
"""

from p3dx.fleet.bus import Bus, Handler
from p3dx.fleet.config import (
    DEFAULT_LISTEN,
    BusConfig,
    ConfigError,
    DaemonConfig,
    load_daemon_config,
    parse_bus_config,
    parse_daemon_config,
    zenoh_config,
)
from p3dx.fleet.messages import (
    ID_RE,
    MAX_CONTROL_BYTES,
    MAX_MISSION_NODES,
    MAX_MISSION_ROBOTS,
    MAX_MISSION_YAML,
    MAX_STATE_BYTES,
    MAX_TEXT,
    MESSAGE_TYPES,
    MODES,
    NAME_RE,
    VERSION,
    Counters,
    EStopMsg,
    EventMsg,
    FormationMsg,
    Message,
    MessageError,
    StartMsg,
    StateMsg,
    StopMsg,
    alive_key,
    check_fresh,
    decode,
    encode,
    event_key,
    mission_key,
    new_id,
    robot_of_key,
    state_key,
)
from p3dx.fleet.missions import apply_formation_change, mission_data, mission_from_text
from p3dx.fleet.role import (
    Aligned,
    Decision,
    FormationRole,
    LeaderSample,
    LeaderTracker,
    ShiftedReference,
    clamp_command,
    extrapolate,
)
from p3dx.fleet.security import (
    SecurityConfig,
    SecurityError,
    authorize,
    check_exposure,
    is_loopback,
    parse_security,
)

__all__ = [
    "SecurityConfig",
    "SecurityError",
    "authorize",
    "check_exposure",
    "is_loopback",
    "parse_security",
    "Aligned",
    "Bus",
    "BusConfig",
    "ConfigError",
    "Counters",
    "DEFAULT_LISTEN",
    "DaemonConfig",
    "Decision",
    "EStopMsg",
    "EventMsg",
    "FormationMsg",
    "FormationRole",
    "Handler",
    "ID_RE",
    "LeaderSample",
    "LeaderTracker",
    "MAX_CONTROL_BYTES",
    "MAX_MISSION_NODES",
    "MAX_MISSION_ROBOTS",
    "MAX_MISSION_YAML",
    "MAX_STATE_BYTES",
    "MAX_TEXT",
    "MESSAGE_TYPES",
    "MODES",
    "Message",
    "MessageError",
    "NAME_RE",
    "ShiftedReference",
    "StartMsg",
    "StateMsg",
    "StopMsg",
    "VERSION",
    "alive_key",
    "apply_formation_change",
    "check_fresh",
    "clamp_command",
    "decode",
    "encode",
    "event_key",
    "extrapolate",
    "load_daemon_config",
    "mission_data",
    "mission_from_text",
    "mission_key",
    "new_id",
    "parse_bus_config",
    "parse_daemon_config",
    "robot_of_key",
    "state_key",
    "zenoh_config",
]
