"""A fleet's certificates: the fleet CA and, signed by it, one certificate and key per robot
and operator (ECDSA P-256, X.509 v3 for both TLS roles: a Zenoh peer listens and connects;
common name = the name; valid for localhost, 127.0.0.1, ::1 and the addresses given).
``p3dx fleet keys`` (tools/fleet_keys.py) makes them; the README's "Fleet security" gives the
same with the openssl command line."""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

CA_CERT, CA_KEY = "ca.pem", "ca.key"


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
