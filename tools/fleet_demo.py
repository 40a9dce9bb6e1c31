"""``p3dx fleet demo``: a whole fleet on this computer, for trying `p3dx fleet` without robots.

One background process serves N emulated robots on free TCP ports and runs one daemon per
robot (each its own robot link and Zenoh session, on free loopback ports, no multicast), and
writes ``./fleet.yaml`` so that every other ``p3dx fleet`` command finds the fleet without
flags. ``p3dx fleet demo --stop`` stops it (each daemon stops its robot: stop, ENABLE 0,
CLOSE) and removes the file. Daemon logs (one MCAP per robot, missions delimited) go to
``--dir`` (default ``./fleet-demo``). Two demos on one computer do not meet: their ports differ.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from p3dx.fleet.demo import FLEET
from p3dx.tools.cli import ToolError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=3, metavar="N",
                   help="emulated robots r1..rN (default 3: the bundled missions' robots)")
    p.add_argument("--dir", default="fleet-demo", metavar="DIR",
                   help="daemon logs and the demo's output (default ./fleet-demo)")
    p.add_argument("--stop", action="store_true", help="stop the demo fleet of ./fleet.yaml")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier demo's daemon logs in DIR")
    p.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)  # the child


def _fleet_file(args: argparse.Namespace) -> Path:
    from p3dx.fleet.operator import DEFAULT_FLEET_FILE

    return Path(args.config) if args.config else Path(DEFAULT_FLEET_FILE)


def _demo_of(path: Path) -> dict[str, Any] | None:
    """The ``demo`` section of a fleet file written by `p3dx fleet demo` (None if not one)."""
    from p3dx.safe_yaml import load_file

    try:
        data, _ = load_file(path, ValueError, "fleet config")
    except ValueError:
        return None
    demo = data.get("demo") if isinstance(data, dict) else None
    return demo if isinstance(demo, dict) and isinstance(demo.get("pid"), int) else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run(args: argparse.Namespace) -> int:
    if args.serve:
        return serve(args)
    path = _fleet_file(args)
    if args.stop:
        return stop(path)
    if not 1 <= args.robots <= 32:
        raise ToolError(f"--robots: expected 1 to 32, got {args.robots}")
    if path.exists():
        demo = _demo_of(path)
        if demo is None:
            raise ToolError(f"{path} exists and is not a demo fleet's; run the demo in another "
                            "directory (it writes ./fleet.yaml there)")
        if _alive(demo["pid"]):
            raise ToolError(f"a demo fleet is already running here (pid {demo['pid']}); "
                            "`p3dx fleet demo --stop` stops it")
        path.unlink()  # a demo that died: its file is stale
    out_dir = Path(args.dir)
    # The daemons' logs of an earlier demo are not replaced unasked (p3dx.paths.check_output).
    earlier = [str(out_dir / f"r{i}.mcap") for i in range(1, args.robots + 1)
               if (out_dir / f"r{i}.mcap").exists()]
    if earlier and not getattr(args, "overwrite", False):
        raise ToolError(f"{', '.join(earlier)}: an earlier demo's logs exist; not replacing "
                        "them (--overwrite replaces them, --dir DIR writes elsewhere)")
    out_dir.mkdir(parents=True, exist_ok=True)
    log = open(out_dir / "demo.log", "w")  # noqa: SIM115 - handed to the child
    child = subprocess.Popen(
        [sys.executable, "-m", "p3dx", "fleet", "--config", str(path), "demo", "--serve",
         "--robots", str(args.robots), "--dir", str(out_dir)],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    log.close()
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if child.poll() is not None:
            text = (out_dir / "demo.log").read_text()[-1500:]
            raise ToolError(f"the demo fleet did not start (see {out_dir / 'demo.log'}):\n{text}")
        demo = _demo_of(path) if path.exists() else None
        if demo is not None and demo.get("ready"):
            robots = ", ".join(demo["robots"])
            print(f"demo fleet {FLEET!r} up: robots {robots} emulated and their daemons, "
                  f"Zenoh on {', '.join(demo['zenoh'])}; wrote {path} (p3dx fleet finds it); "
                  f"daemon logs in {out_dir}/; stop with `p3dx fleet demo --stop`", flush=True)
            return 0
        time.sleep(0.1)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(child.pid, signal.SIGTERM)
    raise ToolError("the demo fleet did not come up within 60 s")


def stop(path: Path) -> int:
    demo = _demo_of(path) if path.exists() else None
    if demo is None:
        raise ToolError(f"no demo fleet here ({path} missing or not written by `p3dx fleet "
                        "demo`)")
    pid = demo["pid"]
    if _alive(pid):
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + 15.0
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
            print(f"demo fleet (pid {pid}) did not stop in 15 s: killed", flush=True)
    path.unlink(missing_ok=True)
    print(f"demo fleet stopped (robots stopped, links closed); removed {path}", flush=True)
    return 0


def serve(args: argparse.Namespace) -> int:
    """The demo's process: emulator + daemons until SIGTERM/SIGINT."""
    from p3dx.fleet.demo import serve as serve_demo

    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, lambda *_: done.set())
    serve_demo(_fleet_file(args), Path(args.dir), args.robots, done,
               lambda line: print(line, flush=True))
    return 0
