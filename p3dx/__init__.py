"""p3dx-bridge: talk to Pioneer 3-DX robots (ARCOS) from Python.

The only top-level import name is ``p3dx``; the controllers live in ``p3dx.control``
and the programs behind the ``p3dx`` command in ``p3dx.tools``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from p3dx.driver import ConnectError as ConnectError
    from p3dx.driver import Robot as Robot
    from p3dx.driver import RobotState as RobotState


def __getattr__(name: str) -> Any:
    # Lazy so that `import p3dx.protocol` does not pull in threads and pyserial.
    if name in ("Robot", "RobotState", "ConnectError"):
        from p3dx import driver

        return getattr(driver, name)
    raise AttributeError(f"module 'p3dx' has no attribute {name!r}")
