"""The ``p3dx`` command: one argparse program with a subcommand per tool.

Each tool lives in its own module of ``p3dx.tools`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``. Modules import their optional
extras (matplotlib, zenoh) inside ``run`` so that ``p3dx --help`` works on a bare
install and a missing extra is reported by name (see ``p3dx.tools.extras``).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from p3dx import __version__
from p3dx.errors import EXIT_INTERRUPTED, Failure, InputError, P3dxError

#: output-path options of each command: checked before the command starts (a run on real
#: robots must not fail at its end because it cannot write its plot)
OUTPUT_OPTIONS: dict[str, tuple[str, ...]] = {
    "run": ("log", "plot"),
    "calibrate": ("out", "plot"),  # and --log when it records a run (_outputs)
    "daemon": ("log",),
    "plot": ("out",),
    "emulate": ("loop_stats",),
}

# name -> (module in p3dx.tools, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("run", "run a formation mission (emulated robots by default)"),
    "check": ("check", "is a mission feasible for its robots (speeds, accelerations, distances)"),
    "emulate": ("emulate", "serve emulated Pioneer 3-DX robots on TCP ports and pseudo-terminals"),
    "info": ("info", "connect to a robot and print its identity, config and battery"),
    "decode": ("decode", "decode a raw serial capture, hex dump or MCAP log into JSON lines"),
    "teleop": ("teleop", "drive a robot from the keyboard"),
    "calibrate": ("calibrate", "identify the dynamic-model parameters theta from a run or a log"),
    "daemon": ("daemon", "on-robot daemon: driver, formation role, fleet bus and log"),
    "fleet": ("fleet", "start, stop or e-stop a mission on a fleet of daemons"),
    "plot": ("plot", "plot trajectories and errors of logged missions as PNG, one per mission"),
    "ros2": ("ros2", "serve a robot on a ROS 2 network as a driver node (DDS, no ROS install)"),
    "bench": ("bench", "measure codec, emulator, driver, control and fleet performance"),
    "doctor": ("doctor", "check a robot computer's setup: serial device, latency, certificates, "
                         "endpoints, clock"),
}


class ToolError(InputError):
    """Bad input or usage (an option, a file, a URL), shown as one line without a traceback:
    exit status 2 (p3dx.errors)."""


class ToolFailure(Failure):
    """A failure while running (a robot that does not connect or answer, a fleet with no
    mission, a benchmark's peer that did not start), shown as one line: exit status 1."""


def _available() -> dict[str, tuple[str, str]]:
    found = {}
    for name, (module, text) in SUBCOMMANDS.items():
        if importlib.util.find_spec(f"p3dx.tools.{module}") is not None:
            found[name] = (module, text)
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="p3dx",
        description="Pioneer 3-DX bridge: driver, emulator, formation controllers and tools.",
    )
    parser.add_argument("--version", action="version", version=f"p3dx-bridge {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, text) in _available().items():
        mod = importlib.import_module(f"p3dx.tools.{module}")
        p = sub.add_parser(name, help=text, description=text)
        mod.add_arguments(p)
        if name in OUTPUT_OPTIONS:
            # one rule for every file a command writes (p3dx.paths.check_output)
            p.add_argument("--overwrite", action="store_true",
                           help="replace output files that exist (without: refused, exit 2)")
        p.set_defaults(_run=mod.run)
    return parser


def _outputs(args: argparse.Namespace) -> tuple[str, ...]:
    options = OUTPUT_OPTIONS.get(args.command, ())
    if args.command == "calibrate" and (args.url or args.emulated):
        options += ("log",)  # it records the run there (alone, --log is the log to fit)
    return options


def _overwrite(args: argparse.Namespace) -> bool:
    # `plot --force` meant "overwrite" before --overwrite was everyone's (kept for scripts);
    # elsewhere --force overrides a safety or validation check, never a file.
    return bool(getattr(args, "overwrite", False)
                or (args.command == "plot" and getattr(args, "force", False)))


def _check_inputs(args: argparse.Namespace) -> None:
    """What can be refused before a command starts: its robot URL and its output paths."""
    from p3dx.driver.urls import check_url
    from p3dx.paths import check_output

    url = getattr(args, "url", None)
    if isinstance(url, str):
        check_url(url)
    for option in _outputs(args):
        value = getattr(args, option, None)
        if value:
            check_output(value, "--" + option.replace("_", "-"), overwrite=_overwrite(args))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        from p3dx.tools.extras import check_extras

        check_extras(args)
        _check_inputs(args)
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return 0
    except P3dxError as exc:
        # What the library raises on purpose says what is wrong in one line, and its kind
        # the exit status (p3dx.errors): 2 the user's input, 1 a failure while running.
        # Anything else is a bug: its traceback shows.
        print(f"p3dx {args.command}: {exc}", file=sys.stderr)
        return exc.exit_status


if __name__ == "__main__":
    # Run through the package module so that exception classes are the same objects.
    from p3dx.tools.cli import main as package_main

    sys.exit(package_main())
