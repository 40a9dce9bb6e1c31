"""Fleet security: `p3dx fleet keys`, the security section and its loopback rule, and each
refusal with real Zenoh sessions on loopback TLS: no certificate or another CA's cannot
connect; a certificate without the operator role cannot start, stop, e-stop or change the
formation; a robot cannot publish as another; and an operator's e-stop reaches every robot
within 0.2 s over TLS."""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx import fleet as FL
from p3dx.control.mission import load_mission
from p3dx.fleet import keys as K
from p3dx.paths import fixture
from p3dx.tools.bench_fleet import free_ports
from p3dx.tools.cli import main

ROBOTS = ["r1", "r2", "r3"]
FLEET = "sec"


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fleet's CA and certificates made by `p3dx fleet keys`; then, with the same CA,
    certificates of 'viewer' and 'carol', who are in no role; and another CA's 'alice'."""
    d = tmp_path_factory.mktemp("keys")
    assert main(["fleet", "keys", str(d / "fleet"), "--robots", *ROBOTS, "--operators", "alice",
                 "--host", "r1=10.0.0.11", "--fleet", FLEET]) == 0
    assert main(["fleet", "keys", str(d / "fleet"), "--robots", "viewer",
                 "--operators", "carol"]) == 0  # the CA in the directory is reused
    rogue = d / "rogue"
    ca = K.make_ca(rogue, "rogue")
    K.issue(rogue, ca, "alice", "operator")
    K.issue(rogue, ca, "r1", "robot")
    return d


def _section(keys: Path, name: str, ca_dir: str = "fleet", cert_dir: str = "fleet",
             **changes: Any) -> dict[str, Any]:
    sec = {"ca": str(keys / ca_dir / "ca.pem"), "certificate": str(keys / cert_dir / f"{name}.pem"),
           "private_key": str(keys / cert_dir / f"{name}.key"), "robots": list(ROBOTS),
           "operators": ["alice"]}
    sec.update(changes)
    return sec


def _bus_config(keys: Path, name: str, listen: tuple[str, ...] = (),
                connect: tuple[str, ...] = ()) -> FL.BusConfig:
    from p3dx.fleet.config import with_security

    return with_security(FL.BusConfig(listen, connect), _section(keys, name), "test", None)


def _rogue(keys: Path, name: str, connect: str) -> FL.Bus:
    """A session with another CA's certificate (checked against its own CA: it believes it
    is fine)."""
    sec = FL.parse_security(_section(keys, name, "rogue", "rogue"), "rogue")
    return FL.Bus(FLEET, FL.BusConfig((), (connect,), security=sec))


def _raw_session(connect: str, tls: dict[str, Any] | None) -> Any:
    """A Zenoh session configured by hand: no certificate, or plain TCP to a TLS port."""
    import zenoh

    conf: dict[str, Any] = {"mode": "peer", "connect": {"endpoints": [connect]},
                            "listen": {"endpoints": []},
                            "scouting": {"multicast": {"enabled": False}}}
    if tls is not None:
        conf["transport"] = {"link": {"tls": tls}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def _wait(pred: Any, timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


# ---------------------------------------------------------------------------------------------
# p3dx fleet keys


def test_keys_make_a_ca_and_certificates_a_node_accepts(keys: Path) -> None:
    from cryptography import x509

    d = keys / "fleet"
    for name in [*ROBOTS, "alice", "viewer", "carol"]:
        where = f"{name}'s files"
        assert FL.security.check_identity(str(d / "ca.pem"), str(d / f"{name}.pem"),
                                          str(d / f"{name}.key"), where) == name
        assert stat.S_IMODE(os.stat(d / f"{name}.key").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(d / "ca.key").st_mode) == 0o600
    cert = x509.load_pem_x509_certificate((d / "r1.pem").read_bytes())
    alt = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(a) for a in alt.get_values_for_type(x509.IPAddress)} == \
        {"127.0.0.1", "::1", "10.0.0.11"}
    # An existing certificate is not replaced silently; a bad --host is refused.
    assert main(["fleet", "keys", str(d), "--robots", "r1", "--operators", "dave"]) == 2
    assert not (d / "dave.pem").exists()
    assert main(["fleet", "keys", str(keys / "x"), "--robots", "r1", "--operators", "a",
                 "--host", "r9=1.2.3.4"]) == 2


def _readme_openssl_recipe(name: str) -> str:
    """The fleet page's openssl recipe (an indented block), for robot r1 and then ``name``."""
    text = (Path(__file__).parents[1] / "docs" / "fleet.md").read_text()
    block = text[text.index("    openssl req -x509"):]
    end = block.find("\n\n")  # the indented block ends at a blank line or the page's end
    block = "\n".join(line[4:] for line in (block if end < 0 else block[:end]).splitlines())
    ca, leaf = block.split("\nopenssl req -newkey", 1)
    leaf = "openssl req -newkey" + leaf
    return "\n".join(["set -e", ca, leaf, leaf.replace("r1", name)]) + "\n"


def test_the_readmes_openssl_recipe_makes_certificates_zenoh_accepts(tmp_path: Path) -> None:
    run = subprocess.run(["bash", "-c", _readme_openssl_recipe("alice")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    from p3dx.fleet.config import with_security

    def bus(name: str, **kw: Any) -> FL.Bus:
        sec = {"ca": "ca.pem", "certificate": f"{name}.pem", "private_key": f"{name}.key",
               "robots": ["r1"], "operators": ["alice"]}
        return FL.Bus(FLEET, with_security(FL.BusConfig(**kw), sec, name, tmp_path))

    (port,) = free_ports(1)
    r1 = bus("r1", listen=(f"tls/127.0.0.1:{port}",))
    alice = bus("alice", connect=(f"tls/127.0.0.1:{port}",))
    try:
        got: list[str] = []
        r1.subscribe(FL.mission_key(FLEET), lambda p, k, t: got.append(k))
        assert _wait(lambda: alice.publish(FL.mission_key(FLEET), b"x") or bool(got), 5.0,
                     0.1)
    finally:
        alice.close()
        r1.close()


def test_the_documented_security_section_loads(keys: Path, tmp_path: Path) -> None:
    """fixtures/fleet/r1.yaml's commented section, uncommented, with `keys`'s files."""
    text = Path(fixture("fleet", "r1.yaml")).read_text()
    lines = text[text.index("# security:"):].splitlines()
    block = []
    for line in lines:
        if not line.startswith("# ") or (block and not line.startswith("#   ")):
            break
        block.append(line[2:].split("#")[0].rstrip())
    data = yaml.safe_load("\n".join(block))["security"]
    assert set(data) == FL.security._KEYS  # every field is documented there
    (tmp_path / "keys").symlink_to(keys / "fleet")  # its paths: keys/ next to the file
    sec = FL.parse_security(data, "r1.yaml", tmp_path)
    assert sec.identity == "r1" and sec.robots == ("r1", "r2", "r3")


# ---------------------------------------------------------------------------------------------
# The security section and the loopback rule


def _daemon_yaml(tmp_path: Path, **fields: Any) -> Path:
    data = {"fleet": FLEET, "robot": "r1", "url": "socket://127.0.0.1:8101",
            "zenoh": {"listen": ["tcp/127.0.0.1:7447"]}}
    data.update(fields)
    p = tmp_path / "r1.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@settings(max_examples=300, deadline=None)
@given(st.ip_addresses(), st.integers(0, 65535), st.sampled_from(["tcp", "udp", "tls"]))
def test_only_loopback_addresses_count_as_loopback(address: Any, port: int,
                                                   proto: str) -> None:
    host = f"[{address}]" if address.version == 6 else str(address)
    assert FL.is_loopback(f"{proto}/{host}:{port}") == address.is_loopback
    assert FL.is_loopback(f"{proto}/{host}:{port}#iface=lo") == address.is_loopback


def test_loopback_fleets_run_without_security(tmp_path: Path) -> None:
    for eps in (["tcp/127.0.0.1:7447"], ["tcp/[::1]:7447"], ["tcp/localhost:7447"],
                ["tcp/127.0.0.2:7447"]):
        cfg = FL.load_daemon_config(_daemon_yaml(tmp_path, zenoh={"listen": eps}))
        assert cfg.bus.security is None
    assert not FL.is_loopback("tcp/0.0.0.0:7447") and not FL.is_loopback("tcp/robot1:7447")


def test_a_secured_daemon_config_gives_zenoh_tls_and_access_control(keys: Path,
                                                                    tmp_path: Path) -> None:
    cfg = FL.load_daemon_config(_daemon_yaml(
        tmp_path, zenoh={"listen": ["tls/10.0.0.11:7447"], "connect": ["tls/10.0.0.12:7447"]},
        security=_section(keys, "r1")))
    sec = cfg.bus.security
    assert sec is not None and sec.identity == "r1" and not sec.is_operator
    assert 364.9 < (sec.expires_in_days() or 0) <= 365.0  # `keys`'s default, told at start
    z = FL.zenoh_config(cfg.bus, cfg.fleet)
    tls = z["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"] == sec.ca
    assert tls["listen_certificate"] == tls["connect_certificate"] == sec.certificate
    acl = z["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    with pytest.raises(ValueError, match="fleet name"):
        FL.zenoh_config(cfg.bus)


@pytest.mark.parametrize("fields, message", [
    ({"zenoh": {"listen": ["tcp/192.168.1.10:7447"]}},
     "endpoint tcp/192.168.1.10:7447 is not loopback: a fleet off this computer needs a "
     "security section"),
    ({"zenoh": {"listen": ["tcp/127.0.0.1:7447"], "connect": ["tcp/robot2.lab:7447"]}},
     "tcp/robot2.lab:7447 is not loopback"),
    ({"zenoh": {"listen": ["tcp/0.0.0.0:7447"]}}, "tcp/0.0.0.0:7447 is not loopback"),
    ({"zenoh": {"multicast_scouting": True}}, "multicast_scouting: finds peers on the network"),
    ({"zenoh": {"listen": ["tls/127.0.0.1:7447"]}}, "needs a security section"),
])
def test_exposure_without_security_is_refused(tmp_path: Path, fields: dict[str, Any],
                                              message: str) -> None:
    path = _daemon_yaml(tmp_path, **fields)
    with pytest.raises(FL.ConfigError, match=message.replace(".", r"\.")) as info:
        FL.load_daemon_config(path)
    assert str(path) in str(info.value)


def _expired(keys: Path) -> str:
    d = keys / "expired"
    d.mkdir(exist_ok=True)
    old = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(days=30)
    K.issue(d, K.load_ca(keys / "fleet"), "r1", "robot", days=1, not_before=old)
    return str(d / "r1")


@pytest.mark.parametrize("case, message", [
    ("tcp", "endpoint tcp/127.0.0.1:7447: with security every endpoint is tls/"),
    ("client", "zenoh.mode: with security every node is a peer"),
    ("other robot", "is 'r2''s, this is robot 'r1'"),
    ("not listed", "security.robots: robot 'r1' is not in the list"),
    ("other CA", "is not signed by the fleet CA"),
    ("wrong key", "is not the key of certificate"),
    ("missing", "security: ca .*nope.pem: cannot read"),
    ("open key", "r2.key is readable by other users .mode 644.: chmod 600"),
    ("expired", "valid from .* not now"),
    ("operator robot", "security.operators: 'r1' is also a robot"),
    ("no operators", r"security.operators: expected a non-empty list"),
    ("typo", "security.operator: unknown field .did you mean 'operators'"),
    ("verify", "security.verify_name: expected true or false"),
])
def test_bad_security_sections_are_refused_naming_file_and_field(
        keys: Path, tmp_path: Path, case: str, message: str) -> None:
    sec = _section(keys, "r1")
    zenoh = {"listen": ["tls/127.0.0.1:7447"]}
    if case == "tcp":
        zenoh = {"listen": ["tcp/127.0.0.1:7447"]}
    elif case == "client":
        zenoh = {"mode": "client", "connect": ["tls/127.0.0.1:7447"]}
    elif case == "other robot":
        sec = _section(keys, "r2")
    elif case == "not listed":
        sec["robots"] = ["r2", "r3"]
    elif case == "other CA":
        sec = _section(keys, "r1", cert_dir="rogue")
    elif case == "wrong key":
        sec["private_key"] = str(keys / "fleet" / "r2.key")
    elif case == "open key":
        other = tmp_path / "r2"  # a copy of a key and its certificate, left world-readable
        other.mkdir()
        for ext in ("pem", "key"):
            (other / f"r2.{ext}").write_bytes((keys / "fleet" / f"r2.{ext}").read_bytes())
        os.chmod(other / "r2.key", 0o644)
        sec = _section(keys, "r2", cert_dir=str(other))
        sec["robots"] = ["r1", "r2"]
    elif case == "missing":
        sec["ca"] = str(keys / "nope.pem")
    elif case == "expired":
        base = _expired(keys)
        sec.update(certificate=base + ".pem", private_key=base + ".key")
    elif case == "operator robot":
        sec["operators"] = ["alice", "r1"]
    elif case == "no operators":
        sec["operators"] = []
    elif case == "typo":
        sec["operator"] = sec.pop("operators")
    elif case == "verify":
        sec["verify_name"] = "yes"
    path = _daemon_yaml(tmp_path, zenoh=zenoh, security=sec)
    with pytest.raises(FL.ConfigError, match=message) as info:
        FL.load_daemon_config(path)
    assert str(path) in str(info.value)


def test_the_fleet_cli_refuses_exposure_and_non_operators_before_sending(
        keys: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fleet", "--fleet", FLEET, "--connect", "tcp/10.1.2.3:7447", "stop"]) == 2
    assert "tcp/10.1.2.3:7447 is not loopback" in capsys.readouterr().err
    (port,) = free_ports(1)
    viewer = tmp_path / "viewer.yaml"
    viewer.write_text(yaml.safe_dump({"fleet": FLEET,
                                      "zenoh": {"connect": [f"tls/127.0.0.1:{port}"]},
                                      "security": _section(keys, "viewer")}))
    for action in ("stop", "estop"):
        assert main(["fleet", "--config", str(viewer), action]) == 2
        err = capsys.readouterr().err
        assert "'viewer''s, not an operator's" in err, err


def test_endpoint_overrides_keep_the_security_section_or_are_refused(
        keys: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: `p3dx daemon CONFIG --listen tcp/... --connect tcp/...` dropped the config's
    security section and ran "no security (loopback)"; with --listen tls/... it failed
    after connecting to the robot. Now: refused before anything connects (no robot listens
    at the config's URL: an attempt to connect would fail differently, exit 1), or kept."""
    from p3dx.fleet.config import with_overrides

    (port,) = free_ports(1)
    path = _daemon_yaml(tmp_path, url=f"socket://127.0.0.1:{port}",
                        zenoh={"listen": ["tls/127.0.0.1:7447"]}, security=_section(keys, "r1"))
    for option in (["--listen", "tcp/127.0.0.1:7450"], ["--connect", "tcp/127.0.0.1:7450"],
                   ["--listen", "tls/127.0.0.1:7450", "--connect", "tcp/127.0.0.1:7451"]):
        assert main(["daemon", str(path), *option]) == 2, option
        err = capsys.readouterr().err
        assert "with security every endpoint is tls/" in err and "tcp/127.0.0.1:745" in err, err
    cfg = with_overrides(FL.load_daemon_config(path), listen=["tls/127.0.0.1:7450"],
                         connect=["tls/127.0.0.1:7451"])
    assert cfg.bus.security is not None and cfg.bus.security.identity == "r1"
    assert cfg.bus.listen == ("tls/127.0.0.1:7450",) and cfg.bus.connect == ("tls/127.0.0.1:7451",)
    # Without a security section, an override off loopback is refused as in a file.
    plain = _daemon_yaml(tmp_path, url=f"socket://127.0.0.1:{port}")
    assert main(["daemon", str(plain), "--listen", "tcp/10.0.0.11:7447"]) == 2
    assert "is not loopback" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# Real Zenoh sessions on loopback TLS: who gets through


def test_only_certified_sessions_connect_and_each_puts_only_where_its_role_allows(
        keys: Path) -> None:
    (port,) = free_ports(1)
    ep = f"tls/127.0.0.1:{port}"
    node = FL.Bus(FLEET, _bus_config(keys, "r1", listen=(ep,)))  # a daemon's session
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_sample(payload: bytes, key: str, t: float) -> None:
        with lock:
            got.append((key, payload))

    node.subscribe(f"p3dx/{FLEET}/**", on_sample)
    members = {n: FL.Bus(FLEET, _bus_config(keys, n, connect=(ep,)))
               for n in ("r2", "alice", "viewer", "carol")}
    outsiders = {"another CA's alice": _rogue(keys, "alice", ep),
                 "no certificate": _raw_session(ep, {"root_ca_certificate":
                                                     str(keys / "fleet" / "ca.pem")}),
                 "plain TCP": _raw_session(f"tcp/127.0.0.1:{port}", None)}
    try:
        keys_ = {"mission": FL.mission_key(FLEET), "r1 state": FL.state_key(FLEET, "r1"),
                 "r2 state": FL.state_key(FLEET, "r2"), "own state": None}
        allowed = {("alice", "mission"), ("r2", "r2 state"), ("r2", "own state")}

        def put_all() -> None:
            for name, bus in members.items():
                for what, key in keys_.items():
                    bus.publish(key or FL.state_key(FLEET, name), f"{name}|{what}".encode())
            for name, s in outsiders.items():
                for what, key in keys_.items():
                    getattr(s, "session", s).put(key or FL.state_key(FLEET, "r3"),
                                                 f"{name}|{what}".encode())

        # Until every allowed put has arrived (the links are up), then a while longer.
        def arrived() -> set[tuple[str, str]]:
            with lock:
                return {tuple(p.decode().split("|")) for _, p in got}  # type: ignore[misc]

        deadline = time.monotonic() + 10.0
        while not allowed <= arrived() and time.monotonic() < deadline:
            put_all()
            time.sleep(0.1)
        for _ in range(5):
            put_all()
            time.sleep(0.1)
        time.sleep(0.3)
        assert arrived() == allowed
        # Liveliness is a put too: only a robot's own token is seen.
        members["r2"].declare_alive("r2")
        members["viewer"].declare_alive("viewer")
        members["alice"].declare_alive("r1")
        assert _wait(lambda: node.alive(0.5) == {"r2"}, 3.0)
        assert node.alive(0.5) == {"r2"}
        # The outsiders never got a link: nobody answers them.
        assert not list(outsiders["no certificate"].info.peers_zid())
        assert not list(outsiders["plain TCP"].info.peers_zid())
        assert not list(outsiders["another CA's alice"].session.info.peers_zid())
        assert len(list(node.session.info.peers_zid())) == len(members)
    finally:
        for s in outsiders.values():
            s.close()
        for b in members.values():
            b.close()
        node.close()


# ---------------------------------------------------------------------------------------------
# Three daemons over TLS with emulated robots: refusals, and the e-stop's latency

MISSION = load_mission(fixture("missions", "exp-line.yaml"))


class SecureFleet:
    """Three emulated robots served here, three `Daemon`s in this process on loopback TLS
    (each its own Zenoh session with its robot's certificate), and a fleet file for the
    operator alice."""

    def __init__(self, keys: Path, workdir: Path) -> None:
        from p3dx.emulator import RobotSpec, Server
        from p3dx.mission.runner import axle_start
        from p3dx.params import builtin_params
        from p3dx.tools.bench_fleet import RecordingWorld

        self.keys, self.dir = keys, workdir
        a = builtin_params("p3dx-sh").a_m
        self.poses = [axle_start(r.start, a) for r in MISSION.robots]
        self.world = RecordingWorld([RobotSpec(name=n, pose=p)
                                     for n, p in zip(ROBOTS, self.poses, strict=True)])
        self.server = Server(self.world, tcp_base=0)
        self._thread: threading.Thread | None = threading.Thread(
            target=self.server.serve_forever, daemon=True)
        self._thread.start()
        self.endpoints = [f"tls/127.0.0.1:{p}" for p in free_ports(len(ROBOTS))]
        self.daemons: dict[str, Any] = {}
        self.fleet_file = workdir / "fleet.yaml"
        self.fleet_file.write_text(yaml.safe_dump({
            "fleet": FLEET, "zenoh": {"connect": self.endpoints},
            "security": _section(keys, "alice")}))

    def start(self) -> None:
        from p3dx.fleet.daemon import Daemon

        for i, (name, ep) in enumerate(zip(ROBOTS, self.server.endpoints, strict=True)):
            assert ep.tcp is not None
            x, y, yaw = self.poses[i]
            cfg = FL.parse_daemon_config({
                "fleet": FLEET, "robot": name, "url": f"socket://127.0.0.1:{ep.tcp[1]}",
                "pose": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)},
                "zenoh": {"listen": [self.endpoints[i]], "connect": self.endpoints[:i]},
                "security": _section(self.keys, name)}, f"{name}.yaml")
            d = Daemon(cfg, log_file=str(self.dir / f"{name}.mcap"))
            self.daemons[name] = d
            d.start()

    def cli(self, *args: str, config: Path | None = None) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "p3dx", "fleet", "--config",
                               str(config or self.fleet_file), *args],
                              capture_output=True, text=True, timeout=60)

    def commands(self, name: str, after: float) -> list[tuple[float, str, dict[str, Any]]]:
        return [c for c in list(self.world.commands[ROBOTS.index(name)]) if c[0] >= after]

    def records(self, name: str, topic: str) -> list[Any]:
        from p3dx.log import read

        return [r for r in read(self.dir / f"{name}.mcap") if r.topic == topic]

    def close(self) -> None:
        if self._thread is None:
            return
        for d in self.daemons.values():
            d.close()
        self.server.stop()
        self._thread.join(2.0)
        self.server.close()
        self._thread = None


@pytest.mark.timeout(120)
def test_non_operators_cannot_command_and_an_operators_estop_is_fast_over_tls(
        keys: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    fleet = SecureFleet(keys, tmp_path)
    watch: dict[str, FL.StateMsg] = {}
    estops: list[FL.EStopMsg] = []  # the e-stops alice's own session hears
    bus_in = None
    intruders: dict[str, FL.Bus] = {}
    try:
        fleet.start()
        daemons = fleet.daemons
        # The test watches as alice; r2's and viewer's certificates try their luck.
        bus_in = FL.Bus(FLEET, _bus_config(keys, "alice", connect=tuple(fleet.endpoints)))

        def on_state(payload: bytes, key: str, t: float) -> None:
            msg = FL.decode(payload)
            watch[msg.sender] = msg  # type: ignore[assignment]

        def on_mission(payload: bytes, key: str, t: float) -> None:
            msg = FL.decode(payload)
            if isinstance(msg, FL.EStopMsg):
                estops.append(msg)

        bus_in.subscribe(f"p3dx/{FLEET}/*/state", on_state)
        bus_in.subscribe(FL.mission_key(FLEET), on_mission)
        for name in ("r2", "viewer"):
            intruders[name] = FL.Bus(FLEET, _bus_config(keys, name,
                                                        connect=tuple(fleet.endpoints)))
        assert _wait(lambda: set(watch) == set(ROBOTS), 10.0), watch.keys()
        text = Path(fixture("missions", "exp-line.yaml")).read_text()

        def forge(kind: str, sender: str = "alice") -> bytes:
            now = time.time()
            msg: FL.Message
            if kind == "start":
                msg = FL.StartMsg(sender, now, 7, "forged", now + 1.0, text)
            elif kind == "stop":
                msg = FL.StopMsg(sender, now, 8, None, "forged")
            elif kind == "estop":
                msg = FL.EStopMsg(sender, now, 9, "forged")
            else:
                msg = FL.FormationMsg(sender, now, 10, str(watch["r1"].mission), 1.0,
                                      {"column": {"spacing_m": 2.0}})
            return FL.encode(msg)

        def intrude(kinds: tuple[str, ...]) -> None:
            # Forged as alice's, on the mission key, and a leader state on r1's key.
            for _ in range(5):
                for bus in intruders.values():
                    for kind in kinds:
                        bus.publish(FL.mission_key(FLEET), forge(kind))
                    fake = FL.StateMsg("r1", time.time(), 10**6, time.time(),
                                       (50.0, 50.0, 0.0, 1.0, 0.0), 0.2, "track",
                                       mission=watch["r1"].mission)
                    bus.publish(FL.state_key(FLEET, "r1"), FL.encode(fake))
                time.sleep(0.1)

        # 1. Non-operators cannot start a mission.
        intrude(("start",))
        time.sleep(0.5)  # a start that got through is acted on within milliseconds
        assert all(d.role is None and d.mission_id is None for d in daemons.values())
        assert all(watch[r].mode == "idle" for r in ROBOTS)

        # 2. The operator can (the CLI, as alice, through TLS).
        started = fleet.cli("start", fixture("missions", "exp-line.yaml"), "--in", "1.0",
                            "--detach")
        assert started.returncode == 0, started.stdout + started.stderr
        assert _wait(lambda: all(watch[r].mode == "track" for r in ROBOTS), 5.0), \
            {r: watch[r].mode for r in ROBOTS}
        mission_id = watch["r1"].mission
        t_running = time.time()

        # 3. Non-operators cannot stop, e-stop or change the formation; nor can r2 pass
        # for the leader: the followers keep their formation with the real one.
        shapes = {r: d.mission_data for r, d in daemons.items()}
        intrude(("stop", "estop", "formation"))
        time.sleep(0.5)
        for r in ROBOTS:
            assert watch[r].mode == "track" and watch[r].mission == mission_id, watch[r]
            assert daemons[r].mission_data is shapes[r]  # no formation change installed
            assert not [c for c in fleet.commands(r, t_running) if c[1] == "E_STOP"]
        for r in ("r2", "r3"):  # the leader state they use is the real leader's
            latest = daemons[r].leader.tracker.latest
            assert latest is not None and abs(latest.state[0]) < 40.0, latest
        assert not estops  # the forged e-stops never reached alice's session either

        # 4. Past the access control, the daemon's own check: alice's certificate sending
        # as someone else is refused, counted and shown in the state.
        before = {r: d.counters.snapshot()["rejected"].get("auth", 0)
                  for r, d in daemons.items()}
        for _ in range(3):
            bus_in.publish(FL.mission_key(FLEET), forge("estop", sender="mallory"))
        assert _wait(lambda: all(d.counters.snapshot()["rejected"].get("auth", 0)
                                 == before[r] + 3 for r, d in daemons.items()), 3.0)
        assert _wait(lambda: all(watch[r].rejected >= 3 and "not an operator" in
                                 (watch[r].error or "") for r in ROBOTS), 2.0)
        assert all(watch[r].mode == "track" for r in ROBOTS)
        warned = [m for m in caplog.messages if "refused (auth): estop from mallory" in m]
        assert sorted(m.split(":")[0] for m in warned) == ROBOTS  # once each, not 3 times

        # 5. The operator's e-stop: E_STOP at every robot within 0.2 s of the message.
        estop = fleet.cli("estop")
        assert estop.returncode == 0, estop.stdout + estop.stderr
        assert "estop: accepted by r1, r2, r3" in estop.stdout, estop.stdout
        assert _wait(lambda: all(watch[r].mode == "estop" for r in ROBOTS), 2.0)
        fleet.close()  # the logs complete
        latency = {}
        for r in ROBOTS:
            control = [c.data for c in fleet.records(r, "/fleet/control")
                       if c.data["type"] == "estop" and c.data["sender"] == "alice"]
            t_msg = control[0]["t"]  # the first copy the CLI sent
            first = [c[0] for c in fleet.commands(r, t_msg - 0.01) if c[1] == "E_STOP"]
            assert first, r
            latency[r] = first[0] - t_msg
        print({f"{r} E_STOP after message s": round(v, 4) for r, v in latency.items()})
        assert all(v <= 0.2 for v in latency.values()), latency
        # Each refusal the daemon sees is in its log, with the reason: the three forged
        # e-stops, and viewer's link (a fleet certificate without a role), not r2's.
        # (The first of each reason per second in full, the others summed up.)
        for r in ROBOTS:
            refused = [c.data for c in fleet.records(r, "/fleet/rejected")]
            summed: dict[str, int] = {}
            for c in fleet.records(r, "/fleet/rejected/summary"):
                for reason, n in c.data["suppressed"].items():
                    summed[reason] = summed.get(reason, 0) + n
            auth = [x for x in refused if x["reason"] == "auth"]
            assert auth and len(auth) + summed.get("auth", 0) == 3, (refused, summed)
            roles = [x["text"] for x in refused if x["reason"] == "role"]
            assert roles and all("peer 'viewer' at tls/127.0.0.1:" in t for t in roles), refused
            assert set(summed) <= {"auth", "role"} and len(refused) == len(auth) + len(roles)
    finally:
        for b in intruders.values():
            b.close()
        if bus_in is not None:
            bus_in.close()
        fleet.close()


def test_the_daemons_own_check_without_the_network() -> None:
    sec = FL.SecurityConfig("ca", "c", "k", "r1", ("r1", "r2"), ("alice",))
    now = time.time()
    FL.authorize(sec, FL.EStopMsg("alice", now, 1))
    FL.authorize(sec, FL.StateMsg("r2", now, 1, now, (0, 0, 0, 0, 0), 0.2, "track"))
    FL.authorize(None, FL.EStopMsg("anyone", now, 1))  # loopback fleets: no roles
    for msg in (FL.EStopMsg("r2", now, 1), FL.StartMsg("bob", now, 1, "m", now, "x"),
                FL.StateMsg("alice", now, 1, now, (0, 0, 0, 0, 0), 0.2, "track"),
                dataclasses.replace(FL.StopMsg("viewer", now, 1))):
        with pytest.raises(FL.MessageError) as info:
            FL.authorize(sec, msg)
        assert info.value.reason == "auth"
    # A link up from a certificate of the fleet CA: members pass, anybody else is reported.
    assert FL.security.peer_refusal(sec, "r2", "tls/127.0.0.1:1") is None
    assert FL.security.peer_refusal(sec, "alice", "tls/127.0.0.1:1") is None
    for cn in ("viewer", None, "R1"):
        err = FL.security.peer_refusal(sec, cn, "tls/10.0.0.9:7447")
        assert err is not None and err.reason == "role" and "tls/10.0.0.9:7447" in err.text
