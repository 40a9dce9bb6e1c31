"""Daemon and bus configuration (YAML): :class:`DaemonConfig`, :class:`BusConfig`, and the
Zenoh configuration they give."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from p3dx.driver.urls import UrlError, check_url
from p3dx.errors import InputError
from p3dx.fleet.messages import NAME_RE
from p3dx.fleet.security import SecurityConfig, SecurityError, check_exposure, parse_security
from p3dx.fleet.security import zenoh_security as _zenoh_security
from p3dx.log.rotating import Rotation

# ---------------------------------------------------------------------------------------------
# Configuration


class ConfigError(InputError):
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
    #: mutual TLS and access control (`p3dx.fleet.security`); None: loopback only
    security: SecurityConfig | None = None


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
    #: a mission peer's clock measured further off than this refuses the start
    #: (`p3dx.fleet.clock`)
    max_clock_offset_s: float = 1.0
    #: when the log starts a new file and how many it keeps (`p3dx.log.rotating`)
    log_rotation: Rotation = Rotation()
    #: the ``ros2:`` section (`p3dx.ros2.maps.Ros2Settings`): serve the robot on ROS 2 too
    ros2: Any = None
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
_DAEMON_KEYS = {"fleet", "robot", "url", "params", "pose", "log",
                "log_rotate", "zenoh", "limits", "safety", "ros2", "security"}


def with_security(bus: BusConfig, data: Any, source: str, base_dir: Path | None,
                  identity: str | None = None) -> BusConfig:
    """``bus`` with the ``security:`` section ``data`` (None: none), checked against the
    endpoints: anything not loopback needs security (`check_exposure`). ``identity``: the
    name the certificate must carry (a daemon's robot)."""
    try:
        sec = None if data is None else parse_security(data, source, base_dir)
        if sec is not None and identity is not None:
            if sec.identity != identity:
                raise SecurityError(f"{source}: security.certificate: {sec.certificate} is "
                                    f"{sec.identity!r}'s, this is robot {identity!r}")
            if identity not in sec.robots:
                raise SecurityError(f"{source}: security.robots: robot {identity!r} is not "
                                    "in the list")
        check_exposure(bus.listen, bus.connect, bus.multicast_scouting, bus.mode, sec, source)
    except SecurityError as exc:
        raise ConfigError(str(exc)) from None
    return dataclasses.replace(bus, security=sec)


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
    try:
        check_url(url)
    except UrlError as exc:
        raise _fail(source, "url", str(exc)) from None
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
                       "max_clock_skew_s", "max_clock_offset_s"})
    # With security the default listen endpoint is the same port over TLS.
    default_listen = DEFAULT_LISTEN if d.get("security") is None else \
        tuple(ep.replace("tcp/", "tls/", 1) for ep in DEFAULT_LISTEN)
    bus = with_security(parse_bus_config(d.get("zenoh"), source, "zenoh", default_listen),
                        d.get("security"), source, base, identity=robot)
    rot = _mapping(d.get("log_rotate") or {}, source, "log_rotate",
                   {"max_mb", "max_hours", "keep"})
    rotation = Rotation(
        max_bytes=int(_cfg_number(rot, "max_mb", source, "log_rotate.", 100.0, 0.1, 1e6)
                      * 1024 * 1024),
        max_age_s=_cfg_number(rot, "max_hours", source, "log_rotate.", 24.0, 0.001, 1e5) * 3600,
        keep=int(_cfg_number(rot, "keep", source, "log_rotate.", 14, 0, 1e6)))
    return DaemonConfig(
        fleet=fleet, robot=robot, url=url, bus=bus,
        params=path("params"), pose=pose, log=path("log"), log_rotation=rotation,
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
        max_clock_offset_s=_cfg_number(safety, "max_clock_offset_s", source, "safety.", 1.0,
                                       0.001, 60.0),
        ros2=_ros2(d, robot, source),
        source=source)


def _ros2(d: dict[str, Any], robot: str, source: str) -> Any:
    if "ros2" not in d:
        return None
    try:
        from p3dx.ros2.maps import parse_ros2_settings
    except ImportError:
        raise ConfigError(f"{source}: ros2: serving on ROS 2 needs the 'ros2' extra "
                          f"(cyclonedds): pip install 'p3dx-bridge[ros2]'") from None
    try:
        settings = parse_ros2_settings(d["ros2"], robot)
        if settings.domain is None:  # ROS_DOMAIN_ID then: checked now, not after connecting
            from p3dx.ros2.node import domain_id

            domain_id(None)
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return settings


def load_daemon_config(path: str | Path) -> DaemonConfig:
    from p3dx.paths import read_yaml

    data, p = read_yaml(path, ConfigError, "config")
    return parse_daemon_config(data, str(p), p.parent)


def with_overrides(cfg: DaemonConfig, *, url: str | None = None,
                   listen: Sequence[str] | None = None,
                   connect: Sequence[str] | None = None) -> DaemonConfig:
    """The config with another robot URL and other endpoints in place of its own (``p3dx
    daemon --url --listen --connect``), checked as in a file and keeping its security
    section: with security every endpoint given must be tls/, and without it every endpoint
    loopback (ConfigError, before anything connects)."""
    if url:
        cfg = dataclasses.replace(cfg, url=url)
    if listen or connect:
        given = {"mode": cfg.bus.mode, "multicast_scouting": cfg.bus.multicast_scouting,
                 "listen": list(listen or cfg.bus.listen),
                 "connect": list(connect or cfg.bus.connect)}
        bus = dataclasses.replace(parse_bus_config(given, "command line", "zenoh"),
                                  security=cfg.bus.security)
        try:
            check_exposure(bus.listen, bus.connect, bus.multicast_scouting, bus.mode,
                           bus.security, f"{cfg.source} with --listen/--connect")
        except SecurityError as exc:
            raise ConfigError(str(exc)) from None
        cfg = dataclasses.replace(cfg, bus=bus)
    return cfg


def zenoh_config(bus: BusConfig, fleet: str | None = None) -> dict[str, Any]:
    """The Zenoh configuration (as JSON) of a `BusConfig`: explicit endpoints, multicast
    scouting as configured, gossip on (peers learn each other's endpoints from those they
    reach), quick connect retries (a daemon may start before the one it connects to); with
    security, mutual TLS and the access control of ``fleet`` (`p3dx.fleet.security`)."""
    try:
        check_exposure(bus.listen, bus.connect, bus.multicast_scouting, bus.mode, bus.security,
                       "zenoh")
    except SecurityError as exc:
        raise ConfigError(str(exc)) from None
    extra: dict[str, Any] = {}
    if bus.security is not None:
        if fleet is None:
            raise ValueError("zenoh_config: a secured bus needs the fleet name")
        extra = _zenoh_security(bus.security, fleet)
    return {
        "mode": bus.mode,
        "listen": {"endpoints": list(bus.listen)},
        "connect": {"endpoints": list(bus.connect),
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000,
                              "period_increase_factor": 2}},
        "scouting": {"multicast": {"enabled": bus.multicast_scouting},
                     "gossip": {"enabled": True}},
        **extra,
    }
