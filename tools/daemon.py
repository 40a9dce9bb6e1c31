"""``p3dx daemon CONFIG.yaml``: one robot's part of the fleet, on the robot's own computer.

Parses the options, runs a `p3dx.fleet.daemon.Daemon` until SIGTERM or SIGINT (which stop
the robot and close the link: stop, ENABLE 0, CLOSE), prints what it runs and ``ready``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from typing import Any

from p3dx.tools.cli import ToolError, ToolFailure


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="daemon config YAML (see fixtures/fleet/*.yaml)")
    p.add_argument("--log", metavar="FILE.mcap", help="MCAP log (overrides the config's log)")
    p.add_argument("--quiet", action="store_true", help="no event lines on stderr")
    # A config's robot URL and endpoints are one fleet's: these run the same file elsewhere
    # (a second fleet on one computer, another port) without editing it.
    p.add_argument("--url", help="the robot's URL (overrides the config's url)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, instead of the config's (repeat)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, instead of the config's (repeat)")


def _banner(cfg: Any, log_file: str | None) -> str:
    sec = cfg.bus.security
    return (f"robot {cfg.robot} of fleet {cfg.fleet} on {cfg.url}; zenoh {cfg.bus.mode}, "
            f"listen {', '.join(cfg.bus.listen) or '-'}, connect "
            f"{', '.join(cfg.bus.connect) or '-'}"
            + (f"; TLS as {sec.identity}, certificate valid until {sec.expires:%Y-%m-%d}"
               if sec else "; no security (loopback)")
            + (f"; log {log_file}" if log_file else ""))


def run(args: argparse.Namespace) -> int:
    from p3dx.tools.extras import require

    require("zenoh", "fleet")
    from p3dx.driver import ConnectError
    from p3dx.fleet import ConfigError, load_daemon_config
    from p3dx.fleet.config import with_overrides
    from p3dx.fleet.daemon import Daemon

    try:
        cfg = with_overrides(load_daemon_config(args.config), url=args.url,
                             listen=args.listen, connect=args.connect)
    except ConfigError as exc:
        raise ToolError(str(exc)) from None
    # a template ({robot}, {time}): the log starts a new file by size or age (log_rotate)
    log_file = args.log or cfg.log
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGTERM, signal.SIGINT)}
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")

    def echo(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    daemon = Daemon(cfg, log_file=log_file, echo=None if args.quiet else echo)
    try:
        try:
            daemon.start()
        except ConnectError as exc:
            raise ToolFailure(str(exc)) from None
        except ConfigError as exc:
            raise ToolError(str(exc)) from None
        print(_banner(cfg, daemon.writer.path if daemon.writer else None), flush=True)
        days = cfg.bus.security.expires_in_days() if cfg.bus.security else None
        if days is not None and days < 30:
            # An expired certificate closes the links: the robot would drop off the fleet.
            print(f"warning: certificate {cfg.bus.security.certificate} expires in "
                  f"{days:.0f} days (p3dx fleet keys --force makes a new one)", file=sys.stderr,
                  flush=True)
        print("ready", flush=True)
        from p3dx import systemd

        # Type=notify units (docs/deployment.md): up once the robot and the bus are.
        systemd.notify(f"READY=1\nSTATUS=robot {cfg.robot} of fleet {cfg.fleet}")
        systemd.serve(stop, healthy=daemon.healthy)
    finally:
        from p3dx import systemd

        systemd.notify("STOPPING=1")
        daemon.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
