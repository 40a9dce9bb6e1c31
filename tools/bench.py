"""``p3dx bench NAME``: performance figures. Speed targets live here, not in tests."""

from __future__ import annotations

import argparse
import importlib

from p3dx.tools.cli import ToolError

# bench name -> (module, function, one-line help)
BENCHES: dict[str, tuple[str, str, str]] = {
    "codec": ("p3dx.tools.bench_codec", "run", "SIP decode/encode throughput"),
    "emulator": ("p3dx.tools.bench_emulator", "run", "lock-step emulator speed, 3 and 100 robots"),
    "driver": ("p3dx.tools.bench_driver", "run", "SIP-to-command latency on ptys, CPU use"),
    "control": ("p3dx.tools.bench_control", "run", "one control step for 3..10,000 robots"),
    "mission": ("p3dx.tools.bench_mission", "run", "the mission step in a lock-step run"),
    "fleet": ("p3dx.tools.bench_fleet", "run", "leader-state latency over Zenoh"),
    "ros2": ("p3dx.tools.bench_ros2", "run", "ROS 2 bridge: SIP to odom, cmd_vel to VEL, CPU"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=sorted(BENCHES), help="which benchmark")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--baud", type=int, choices=(9600, 38400),
                   help="driver: serial line rate (9600: no HOSTBAUD; 38400: HOSTBAUD, the "
                        "default)")
    p.add_argument("--usb-latency-ms", type=float, metavar="MS",
                   help="driver: a USB adapter's latency timer on the emulated robots")
    p.add_argument("--client", metavar="COMMAND",
                   help="driver: also run this client program once per robot against the same "
                        "emulator ({device}: the robot's pty) and compare its CPU with the "
                        "driver's, e.g. an ARIA program that sets a velocity on every SIP")


def run(args: argparse.Namespace) -> int:
    module, func, _ = BENCHES[args.name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            raise ToolError(f"benchmark '{args.name}' is not built yet") from exc
        raise
    return int(getattr(mod, func)(args) or 0)
