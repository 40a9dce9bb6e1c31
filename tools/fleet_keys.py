"""``p3dx fleet keys DIR --robots r1 r2 r3 --operators alice``: a fleet CA and certificates.

Writes into DIR the fleet CA (``ca.pem``, and ``ca.key``, which signs certificates: keep it
off the robots) and, for each robot and operator, ``<name>.pem`` (its certificate, common
name = the name) and ``<name>.key`` (its private key, mode 0600). Keys are ECDSA P-256;
certificates are X.509 v3 for both TLS roles (a Zenoh peer listens and connects), valid for
``--days``. A CA already in DIR is reused, so a robot added later gets a certificate of the
same fleet; an existing certificate is kept unless ``--force``.

Each certificate names the addresses it may be reached at (subject alternative names):
localhost, 127.0.0.1 and ::1, plus every ``--host NAME=ADDRESS`` given (an IP or a DNS
name): a peer connecting to ``tls/10.0.0.11:7447`` checks that the certificate there names
10.0.0.11 (``verify_name: false`` in the YAML turns that check off).

The same with the openssl command line is in the README ("Fleet security").
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from p3dx.tools.cli import ToolError

CA_CERT, CA_KEY = "ca.pem", "ca.key"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="directory for the CA and the certificates")
    p.add_argument("--robots", nargs="+", default=[], metavar="NAME",
                   help="robot names (each daemon's certificate)")
    p.add_argument("--operators", nargs="+", default=[], metavar="NAME",
                   help="operator names (who may start, stop, e-stop, change the formation)")
    p.add_argument("--host", action="append", default=[], metavar="NAME=ADDRESS",
                   help="an address NAME's daemon is reached at (IP or DNS name; repeat)")
    p.add_argument("--days", type=int, default=365, help="validity in days (default 365)")
    p.add_argument("--force", action="store_true", help="replace existing certificates")


def _write(path: Path, data: bytes, secret: bool) -> None:
    # A private key is created 0600 from the start, never readable by others in between.
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if secret:
        os.chmod(path, 0o600)


def _key() -> Any:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization as S

    return key.private_bytes(S.Encoding.PEM, S.PrivateFormat.PKCS8, S.NoEncryption())


def _pem_cert(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization as S

    return cert.public_bytes(S.Encoding.PEM)


def make_ca(directory: Path, fleet: str = "p3dx", days: int = 3650) -> tuple[Any, Any]:
    """A new CA in ``directory`` (ca.pem, ca.key); returns (certificate, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    key = _key()
    now = datetime.datetime.now(datetime.timezone.utc)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{fleet} fleet CA"),
                      x509.NameAttribute(NameOID.ORGANIZATION_NAME, "p3dx-bridge")])
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    directory.mkdir(parents=True, exist_ok=True)
    _write(directory / CA_KEY, _pem_key(key), True)
    _write(directory / CA_CERT, _pem_cert(cert), False)
    return cert, key


def load_ca(directory: Path) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    return (x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes()),
            load_pem_private_key((directory / CA_KEY).read_bytes(), password=None))


def _san(address: str) -> Any:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(address))
    except ValueError:
        return x509.DNSName(address)


def issue(directory: Path, ca: tuple[Any, Any], name: str, role: str,
          hosts: Sequence[str] = (), days: int = 365,
          not_before: datetime.datetime | None = None) -> Path:
    """``<name>.pem`` and ``<name>.key`` signed by ``ca``; returns the certificate's path."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    ca_cert, ca_key = ca
    key = _key()
    start = not_before or datetime.datetime.now(datetime.timezone.utc) \
        - datetime.timedelta(minutes=5)
    alt = [x509.DNSName("localhost"), _san("127.0.0.1"), _san("::1")]
    alt += [_san(h) for h in hosts]
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name),
                                     x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME,
                                                        role)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(start + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            # Both TLS roles: a Zenoh peer accepts links and opens them.
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write(directory / f"{name}.key", _pem_key(key), True)
    path = directory / f"{name}.pem"
    _write(path, _pem_cert(cert), False)
    return path


def _hosts(values: Sequence[str], names: set[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for v in values:
        name, sep, address = v.partition("=")
        if not sep or not address or name not in names:
            raise ToolError(f"--host {v!r}: expected NAME=ADDRESS with NAME one of "
                            f"{', '.join(sorted(names)) or 'the --robots/--operators'}")
        out.setdefault(name, []).append(address)
    return out


def run(args: argparse.Namespace) -> int:
    from p3dx.fleet.messages import NAME_RE
    from p3dx.tools.extras import require

    require("cryptography", "fleet")
    names = list(args.robots) + list(args.operators)
    if not args.robots or not args.operators:
        raise ToolError("keys: give --robots NAME... and --operators NAME... (a fleet needs "
                        "both; the YAML's security section lists the same names)")
    for n in names:
        if not NAME_RE.fullmatch(n):
            raise ToolError(f"keys: {n!r}: expected a name of letters, digits, _ and -")
    if len(set(names)) != len(names):
        raise ToolError("keys: a name is given twice (robots and operators are distinct)")
    if n_reserved := [n for n in names if n == "ca"]:
        raise ToolError(f"keys: {n_reserved[0]!r} is the CA's file name; choose another")
    if not 1 <= args.days <= 36500:
        raise ToolError(f"--days: expected 1 to 36500, got {args.days}")
    hosts = _hosts(args.host, set(names))
    directory = Path(args.dir)
    exists = [n for n in names if (directory / f"{n}.pem").exists()]
    if exists and not args.force:
        raise ToolError(f"keys: {directory / (exists[0] + '.pem')} exists (--force replaces "
                        "it)")
    try:
        if (directory / CA_CERT).exists() and (directory / CA_KEY).exists():
            ca = load_ca(directory)
            print(f"CA: {directory / CA_CERT} (existing)")
        else:
            ca = make_ca(directory, args.fleet or "p3dx")
            print(f"CA: {directory / CA_CERT} (new; {directory / CA_KEY} signs certificates: "
                  "keep it off the robots)")
        for n in names:
            role = "robot" if n in args.robots else "operator"
            path = issue(directory, ca, n, role, hosts.get(n, ()), args.days)
            print(f"{role} {n}: {path}, {directory / (n + '.key')}")
    except OSError as exc:
        raise ToolError(f"keys: {exc.filename}: {exc.strerror}") from None
    print("\nIn each daemon's YAML (certificate and key of that robot), and in the fleet "
          "file (an operator's):\n"
          "security:\n"
          f"  ca: {directory / CA_CERT}\n"
          f"  certificate: {directory / (args.robots[0] + '.pem')}\n"
          f"  private_key: {directory / (args.robots[0] + '.key')}\n"
          f"  robots: [{', '.join(args.robots)}]\n"
          f"  operators: [{', '.join(args.operators)}]")
    return 0
