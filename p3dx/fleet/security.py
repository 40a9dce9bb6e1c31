"""Fleet security: mutual TLS and access control over Zenoh, from the YAML's ``security:``.

What is enforced where (the README's "Fleet security" says the same to users):

* **TLS (Zenoh's link layer).** Every endpoint is ``tls/``; each node shows a certificate
  signed by the fleet CA and requires one from its peer (``enable_mtls``). A session without
  one, or with one from another CA, never gets a link: it sends and receives nothing.
* **Access control (Zenoh's ACL, in every node's own session, default deny).** A peer is
  known by its certificate's common name (CN). Robot ``rN`` may put and declare liveliness
  only on ``p3dx/<fleet>/rN/**``; operators may put only on ``p3dx/<fleet>/mission``; the
  fleet's robots and operators may subscribe to ``p3dx/<fleet>/**``. Anything else, and
  anything from a CN that is neither, is dropped by Zenoh before the application sees it.
  Zenoh's Python wheel does not report those drops (no statistics; its trace log only, with
  ``RUST_LOG=zenoh::net::routing::interceptor::access_control=trace``), so the daemon
  cannot count them one by one; it counts and reports each link of a CN without a role
  (`peer_refusal`, reason ``role``) when it comes up.
* **The daemon's own check (defence in depth; counted and logged).** A control message's
  ``sender`` must be an operator's CN and a state's ``sender`` a robot of the fleet and the
  robot of its key; anything else is rejected with reason ``auth`` (or ``sender``), counted
  in the ``rej`` column of ``p3dx fleet status`` and logged on ``/fleet/rejected``.

Pure apart from reading the certificate files (with the ``cryptography`` package, which
checks them here so that a wrong file gives one clear message instead of a TLS handshake
that silently never succeeds).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import stat
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from p3dx.errors import InputError
from p3dx.fleet.messages import NAME_RE, EStopMsg, FormationMsg, MessageError, StartMsg, StopMsg

#: the Zenoh message kinds of the ACL rules (names from Zenoh's access_control schema):
#: what a member may ask for, and what a robot may say on its own keys (a reply answers a
#: liveliness query: only the robot itself says it is alive)
_LISTEN = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_SPEAK = ["put", "liveliness_token", "reply"]

#: how a user sees Zenoh's ACL decisions (it logs them at trace level only)
ACL_TRACE = "RUST_LOG=zenoh::net::routing::interceptor::access_control=trace"


@dataclass(frozen=True)
class SecurityConfig:
    """A node's TLS identity and the fleet's roles. Paths are absolute (or relative to the
    process's directory); ``identity`` is the CN of ``certificate``."""

    ca: str
    certificate: str
    private_key: str
    identity: str
    robots: tuple[str, ...]
    operators: tuple[str, ...]
    verify_name: bool = True
    #: when ``certificate`` expires (UTC); None: not read from the file
    expires: datetime.datetime | None = None

    def expires_in_days(self, now: datetime.datetime | None = None) -> float | None:
        if self.expires is None:
            return None
        now = now or datetime.datetime.now(datetime.timezone.utc)
        return (self.expires - now).total_seconds() / 86400.0

    @property
    def is_operator(self) -> bool:
        return self.identity in self.operators


class SecurityError(InputError):
    """A security section, certificate or key that is not what it must be; names the file
    and field."""


# ---------------------------------------------------------------------------------------------
# Endpoints: what counts as loopback


def endpoint_host(endpoint: str) -> str | None:
    """The host of ``proto/host:port`` (brackets of IPv6 removed); None for endpoints with
    no host (unix sockets)."""
    proto, _, rest = endpoint.partition("/")
    if proto == "unixsock-stream":
        return None
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host = rest.rpartition(":")[0]
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback(endpoint: str) -> bool:
    """True when ``endpoint`` can only be reached from this computer."""
    host = endpoint_host(endpoint)
    if host is None:
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: resolves to who knows what


def check_exposure(listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool,
                   mode: str, security: SecurityConfig | None, source: str) -> None:
    """Security is on for anything that is not loopback: raise SecurityError for a node
    that would talk to other computers without it, or with it on plain endpoints."""
    if security is None:
        exposed = [ep for ep in (*listen, *connect) if not is_loopback(ep)]
        if exposed:
            raise SecurityError(
                f"{source}: zenoh: endpoint {exposed[0]} is not loopback: a fleet off this "
                "computer needs a security section (certificates from `p3dx fleet keys`, "
                "tls/ endpoints); see the README's Fleet security")
        if multicast_scouting:
            raise SecurityError(
                f"{source}: zenoh.multicast_scouting: finds peers on the network: needs a "
                "security section (see the README's Fleet security)")
        tls = [ep for ep in (*listen, *connect) if ep.startswith(("tls/", "quic/"))]
        if tls:
            raise SecurityError(f"{source}: zenoh: endpoint {tls[0]} needs a security "
                                "section (the fleet CA and this node's certificate)")
        return
    plain = [ep for ep in (*listen, *connect) if not ep.startswith("tls/")]
    if plain:
        raise SecurityError(f"{source}: zenoh: endpoint {plain[0]}: with security every "
                            "endpoint is tls/ (a plain one would let anybody in)")
    if mode != "peer":
        # A client's messages reach the others through its peer, under that peer's CN:
        # the access control would refuse them or, worse, grant them that peer's rights.
        raise SecurityError(f"{source}: zenoh.mode: with security every node is a peer "
                            f"(connects directly), got {mode!r}")


# ---------------------------------------------------------------------------------------------
# The YAML section


_KEYS = {"ca", "certificate", "private_key", "robots", "operators", "verify_name"}


def _fail(source: str, where: str, what: str) -> SecurityError:
    return SecurityError(f"{source}: {where}: {what}")


def _names(d: dict[str, Any], key: str, source: str, where: str) -> tuple[str, ...]:
    value = d.get(key)
    if not isinstance(value, list) or not value:
        raise _fail(source, f"{where}.{key}", f"expected a non-empty list of names, "
                                              f"got {value!r}")
    for i, name in enumerate(value):
        if not isinstance(name, str) or not NAME_RE.fullmatch(name):
            raise _fail(source, f"{where}.{key}[{i}]", f"expected a name of letters, digits, "
                                                        f"_ and -, got {name!r}")
    if len(set(value)) != len(value):
        raise _fail(source, f"{where}.{key}", "a name is listed twice")
    return tuple(value)


def parse_security(data: Any, source: str, base_dir: Path | None = None,
                   where: str = "security") -> SecurityConfig:
    """Check a ``security:`` mapping and the files it names (see fixtures/fleet/r1.yaml)."""
    if not isinstance(data, dict):
        raise _fail(source, where, f"expected a mapping, got {type(data).__name__}")
    unknown = sorted(str(k) for k in set(data) - _KEYS)
    if unknown:
        import difflib

        close = difflib.get_close_matches(unknown[0], sorted(_KEYS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise _fail(source, f"{where}.{unknown[0]}", f"unknown field{hint}")
    base = base_dir or Path(".")
    paths: dict[str, str] = {}
    for key in ("ca", "certificate", "private_key"):
        v = data.get(key)
        if not isinstance(v, str) or not v:
            raise _fail(source, f"{where}.{key}", f"expected a file path (PEM), got {v!r}")
        p = Path(v).expanduser()
        paths[key] = str(p if p.is_absolute() else base / p)
    robots = _names(data, "robots", source, where)
    operators = _names(data, "operators", source, where)
    both = sorted(set(robots) & set(operators))
    if both:
        raise _fail(source, f"{where}.operators", f"{both[0]!r} is also a robot: a robot's "
                                                   "certificate must not command the fleet")
    verify = data.get("verify_name", True)
    if not isinstance(verify, bool):
        raise _fail(source, f"{where}.verify_name", f"expected true or false, got {verify!r}")
    identity = check_identity(paths["ca"], paths["certificate"], paths["private_key"],
                              f"{source}: {where}")
    expires = load_certificate(paths["certificate"], where).not_valid_after_utc
    return SecurityConfig(paths["ca"], paths["certificate"], paths["private_key"], identity,
                          robots, operators, verify, expires)


# ---------------------------------------------------------------------------------------------
# Certificates


def _crypto() -> Any:
    try:
        from cryptography import x509
    except ImportError:  # pragma: no cover - an install without the 'fleet' extra
        raise SecurityError("fleet security needs the 'cryptography' package: "
                            "pip install 'p3dx-bridge[fleet]'") from None
    return x509


def _read(path: str, what: str, where: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise SecurityError(f"{where}: {what} {path}: cannot read ({exc.strerror})") from None


def load_certificate(path: str, where: str, what: str = "certificate") -> Any:
    x509 = _crypto()
    data = _read(path, what, where)
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise SecurityError(f"{where}: {what} {path}: not a PEM certificate") from None


def common_name(cert: Any) -> str | None:
    from cryptography.x509.oid import NameOID

    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else None


def check_identity(ca_path: str, cert_path: str, key_path: str, where: str,
                   now: datetime.datetime | None = None) -> str:
    """The CN of ``cert_path`` once it is shown to be signed by the CA, valid now, and the
    certificate of ``key_path``'s private key; SecurityError otherwise."""
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    ca = load_certificate(ca_path, where, "ca")
    cert = load_certificate(cert_path, where, "certificate")
    key_data = _read(key_path, "private_key", where)
    mode = os.stat(key_path).st_mode
    if os.name == "posix" and mode & 0o077:
        # As ssh does: a key others can read is somebody else's identity too.
        raise SecurityError(f"{where}: private_key {key_path} is readable by other users "
                            f"(mode {stat.S_IMODE(mode):o}): chmod 600 {key_path}")
    try:
        key = load_pem_private_key(key_data, password=None)
    except (ValueError, TypeError) as exc:
        raise SecurityError(f"{where}: private_key {key_path}: not an unencrypted PEM private "
                            f"key ({exc})") from None
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise SecurityError(f"{where}: certificate {cert_path} is not signed by the fleet CA "
                            f"{ca_path}") from None
    now = now or datetime.datetime.now(datetime.timezone.utc)
    for path, c in ((ca_path, ca), (cert_path, cert)):
        if not c.not_valid_before_utc <= now <= c.not_valid_after_utc:
            raise SecurityError(f"{where}: {path}: valid from {c.not_valid_before_utc:%Y-%m-%d}"
                                f" to {c.not_valid_after_utc:%Y-%m-%d}, not now")
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise SecurityError(f"{where}: private_key {key_path} is not the key of certificate "
                            f"{cert_path}")
    cn = common_name(cert)
    if cn is None or not NAME_RE.fullmatch(cn):
        raise SecurityError(f"{where}: certificate {cert_path}: its common name {cn!r} is not "
                            "a robot or operator name (letters, digits, _ and -)")
    return cn


# ---------------------------------------------------------------------------------------------
# Zenoh configuration


def zenoh_security(sec: SecurityConfig, fleet: str) -> dict[str, Any]:
    """The ``transport.link.tls`` and ``access_control`` sections of a node's Zenoh config."""
    tls = {"root_ca_certificate": sec.ca, "enable_mtls": True,
           "listen_certificate": sec.certificate, "listen_private_key": sec.private_key,
           "connect_certificate": sec.certificate, "connect_private_key": sec.private_key,
           "verify_name_on_connect": sec.verify_name,
           # a certificate that expires closes its links (renewed ones reconnect)
           "close_link_on_expiration": True}
    prefix = f"p3dx/{fleet}"
    rules: list[dict[str, Any]] = [
        {"id": "member-listen", "messages": _LISTEN, "flows": ["ingress"],
         "permission": "allow", "key_exprs": [f"{prefix}/**"]},
        # What this node sends out is its own business; the receiver's ACL judges it.
        {"id": "member-out", "messages": _LISTEN + _SPEAK, "flows": ["egress"],
         "permission": "allow", "key_exprs": [f"{prefix}/**"]},
        {"id": "operator-mission", "messages": ["put"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": [f"{prefix}/mission"]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "members", "cert_common_names": list(sec.robots + sec.operators)},
        {"id": "operators", "cert_common_names": list(sec.operators)},
    ]
    policies: list[dict[str, Any]] = [
        {"id": "members", "rules": ["member-listen", "member-out"], "subjects": ["members"]},
        {"id": "operators", "rules": ["operator-mission"], "subjects": ["operators"]},
    ]
    for robot in sec.robots:
        rules.append({"id": f"robot-{robot}", "messages": _SPEAK, "flows": ["ingress"],
                      "permission": "allow", "key_exprs": [f"{prefix}/{robot}/**"]})
        subjects.append({"id": f"robot-{robot}", "cert_common_names": [robot]})
        policies.append({"id": f"robot-{robot}", "rules": [f"robot-{robot}"],
                         "subjects": [f"robot-{robot}"]})
    return {
        "transport": {"link": {"tls": tls}},
        "access_control": {"enabled": True, "default_permission": "deny", "rules": rules,
                           "subjects": subjects, "policies": policies},
    }


# ---------------------------------------------------------------------------------------------
# The application's own check (defence in depth)


_CONTROL = (StartMsg, StopMsg, EStopMsg, FormationMsg)


def authorize(sec: SecurityConfig | None, msg: Any) -> None:
    """Raise MessageError("auth") unless ``msg``'s sender has the role its message needs:
    an operator for control messages, a robot of the fleet for states and events (the key's
    robot is checked against the sender by the receivers already). No-op without security."""
    if sec is None:
        return
    if isinstance(msg, _CONTROL):
        if msg.sender not in sec.operators:
            raise MessageError("auth", f"{msg.type} from {msg.sender[:64]}: not an operator "
                                       "of this fleet")
    elif msg.sender not in sec.robots:
        raise MessageError("auth", f"{msg.type} from {msg.sender[:64]}: not a robot of this "
                                   "fleet")


def peer_refusal(sec: SecurityConfig, common_name: str | None,
                 where: str) -> MessageError | None:
    """For a link that came up: MessageError("role") when its certificate is of the fleet CA
    (TLS let it in) but names neither a robot nor an operator, so that the access control
    refuses everything it sends; None for a member."""
    if common_name in sec.robots or common_name in sec.operators:
        return None
    name = "no common name" if common_name is None else repr(common_name[:64])
    return MessageError("role", f"peer {name} at {where[:80]} is neither a robot nor an "
                                "operator: the access control refuses all it sends")
