"""The one exit-code rule of every ``p3dx`` command, as exception classes.

* `InputError` (exit status 2): what the user gave cannot be used — a file (mission, params,
  config, world, log), an option, a URL. The message names it and says what was expected.
* Any other failure while running (a robot that does not answer, a link lost, a mission that
  diverged): exit status 1.

Loaders raise a subclass of `InputError` (MissionError, ParamsError, ConfigError, WorldError)
so that `p3dx.tools.cli` needs no list of them.
"""

from __future__ import annotations

__all__ = ["EXIT_FAILURE", "EXIT_INPUT", "InputError"]

EXIT_INPUT = 2
EXIT_FAILURE = 1


class InputError(ValueError):
    """Bad input from the user: exit status 2, one line, no traceback."""
