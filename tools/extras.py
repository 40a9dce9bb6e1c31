"""Optional dependencies: import them with a message that names the extra to install."""

from __future__ import annotations

import importlib
from types import ModuleType

from p3dx.tools.cli import ToolError


def require(module: str, extra: str) -> ModuleType:
    """Import ``module`` or fail with ``pip install 'p3dx-bridge[extra]'`` in the message."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ToolError(
            f"this command needs the '{extra}' extra ({module} is not installed): "
            f"pip install 'p3dx-bridge[{extra}]'"
        ) from exc
