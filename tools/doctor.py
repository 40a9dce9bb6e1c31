"""``p3dx doctor CONFIG.yaml``: check a robot computer's setup for its daemon.

One line per finding (``ok``, ``warn``, ``FAIL``, ``skip``) and, for what is wrong, how to put
it right: the serial device and its permissions (dialout), the USB adapter's latency timer,
the certificates, the configured endpoints, the clock against the fleet's. Exit status 0 when
nothing failed, 1 otherwise. The checks are `p3dx.doctor`'s; see docs/deployment.md.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="the daemon's config YAML (as given to p3dx daemon)")
    p.add_argument("--no-clock", action="store_true",
                   help="skip the clock check (it joins the fleet's bus for a few seconds)")


def run(args: argparse.Namespace) -> int:
    from p3dx.doctor import run_checks

    findings = run_checks(args.config, clock=not args.no_clock)
    for f in findings:
        for line in f.lines():
            print(line, flush=True)
    failed = [f for f in findings if f.level == "FAIL"]
    print(f"{len(failed)} problem(s) found" if failed else "all checks passed", flush=True)
    return 1 if failed else 0
