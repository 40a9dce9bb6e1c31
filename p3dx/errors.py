"""The errors the library raises on purpose, under one root, and the exit-code rule of every
``p3dx`` command.

`P3dxError` is the root; each kind says what went wrong and whose it is to fix:

* `InputError` (exit status 2): what the user gave cannot be used — a file (mission, params,
  config, world, log), an option, a URL. The message names it and says what was expected.
  Loaders raise subclasses (MissionError, ParamsError, ConfigError, WorldError, UrlError …).
* `RobotConnectionError` (exit 1): a robot that does not connect or answer, a link lost.
* `ProtocolError` (exit 1): bytes or a message that do not follow the protocol (ARCOS frames,
  the fleet's messages).
* `MissionFailure` (exit 1): a mission or a run that could not go on (a robot lost during it,
  a robot that stopped itself, a fleet that refused it).
* `Failure` (exit 1): any other failure while running that the program reports in one line.

A command catches `P3dxError` only: anything else is a bug and shows its traceback.
"""

from __future__ import annotations

__all__ = [
    "EXIT_FAILURE",
    "EXIT_INPUT",
    "EXIT_INTERRUPTED",
    "Failure",
    "InputError",
    "MissionFailure",
    "P3dxError",
    "ProtocolError",
    "RobotConnectionError",
]

EXIT_INPUT = 2
EXIT_FAILURE = 1
EXIT_INTERRUPTED = 130


class P3dxError(Exception):
    """The root of every error p3dx raises on purpose. ``exit_status``: the command's."""

    exit_status = EXIT_FAILURE


class InputError(P3dxError, ValueError):
    """Bad input from the user: exit status 2, one line, no traceback."""

    exit_status = EXIT_INPUT


class RobotConnectionError(P3dxError, ConnectionError):
    """A robot that does not connect or answer, or whose link was lost."""


class ProtocolError(P3dxError, ValueError):
    """Bytes, a frame, an argument or a message that does not follow the protocol."""


class MissionFailure(P3dxError, RuntimeError):
    """A mission or a run that could not go on; the message says why."""


class Failure(P3dxError):
    """Any other failure while running, reported in one line: exit status 1."""
