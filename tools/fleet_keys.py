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
from collections.abc import Sequence
from pathlib import Path

from p3dx.fleet.keys import CA_CERT, CA_KEY, issue, load_ca, make_ca
from p3dx.tools.cli import ToolError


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
        ignore = directory / ".gitignore"
        if not ignore.exists():
            # keys/ made inside a clone (the walkthrough does) must not be committed with it
            ignore.write_text("# written by p3dx fleet keys: private keys never go into a "
                              "repository\n*.key\n")
            print(f"{ignore}: the private keys (*.key) are kept out of git")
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
