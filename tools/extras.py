"""Optional dependencies: import them with a message that names the extra to install.

Every command that needs an extra says so the same way, before it starts (`check_extras`,
called by `p3dx.tools.cli`): which extra, which module is missing, and the install command.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from types import ModuleType

from p3dx.errors import InputError

#: the extras of the distribution: (module to import, extra that installs it)
PLOT = ("matplotlib", "plot")
FLEET = ("zenoh", "fleet")
ROS2 = ("cyclonedds", "ros2")
CERTIFICATES = ("cryptography", "fleet")

#: what each command needs whatever its options
COMMAND_EXTRAS: dict[str, tuple[tuple[str, str], ...]] = {
    "plot": (PLOT,),
    "daemon": (FLEET,),
    "fleet": (FLEET,),  # `fleet keys`: CERTIFICATES only (_needed)
    "ros2": (ROS2,),
}
#: what an option brings: (command, option attribute) -> extra
OPTION_EXTRAS: dict[tuple[str, str], tuple[str, str]] = {
    ("run", "plot"): PLOT,
    ("run", "ros2"): ROS2,
    ("calibrate", "plot"): PLOT,
}


def _install(extra: str) -> str:
    return f"pip install 'p3dx-bridge[{extra}]' (in a clone: pip install -e '.[{extra}]')"


def require(module: str, extra: str, what: str = "this command") -> ModuleType:
    """Import ``module`` or fail with the extra and its install command in the message."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise InputError(f"{what} needs the '{extra}' extra ({module} is not installed): "
                        f"{_install(extra)}") from exc


def needed(args: argparse.Namespace) -> list[tuple[str, str, str]]:
    """(module, extra, what needs it) for a parsed command line."""
    command = getattr(args, "command", None)
    if command == "fleet" and getattr(args, "action", None) == "keys":
        return [(*CERTIFICATES, "this command")]
    found = [(m, e, "this command") for m, e in COMMAND_EXTRAS.get(str(command), ())]
    for (cmd, option), (module, extra) in OPTION_EXTRAS.items():
        if cmd == command and getattr(args, option, None):
            found.append((module, extra, "--" + option.replace("_", "-")))
    return found


def installed(module: str) -> bool:
    """Whether ``module`` can be imported, without importing it (matplotlib takes a while)."""
    if module in sys.modules:
        return sys.modules[module] is not None  # None: known not importable
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def check_extras(args: argparse.Namespace) -> None:
    """Refuse, before anything runs or is written, a command whose extra is missing."""
    for module, extra, what in needed(args):
        if not installed(module):
            raise InputError(f"{what} needs the '{extra}' extra ({module} is not installed): "
                            f"{_install(extra)}")
