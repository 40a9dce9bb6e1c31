"""Emulated Pioneer 3-DX robots: the ARCOS firmware with the paper's plant, and its worlds.

* `firmware` — `Firmware`: one robot's ARCOS firmware and plant, a sans-I/O core.
* `world` — `World`: robots of a world file, their links and faults, driven lock-step.
* `server` — `Server`: a World in real time on TCP ports and pseudo-terminals.
* `pacing` — one direction of a link: the wire at the baud, a USB adapter's timer.
* `faults` — link and robot faults (drops, flips, latency, slip, theta …).
"""

from __future__ import annotations

from p3dx.emulator.faults import Faults, WorldError
from p3dx.emulator.firmware import Firmware
from p3dx.emulator.pacing import Pipe
from p3dx.emulator.server import DEFAULT_TCP_BASE, Endpoint, Server, serve
from p3dx.emulator.world import (
    LoopTime,
    RobotSpec,
    World,
    WorldSpec,
    default_robots,
    load_world,
    world_from_mapping,
)

__all__ = [
    "DEFAULT_TCP_BASE",
    "Endpoint",
    "Faults",
    "Firmware",
    "LoopTime",
    "Pipe",
    "RobotSpec",
    "Server",
    "World",
    "WorldError",
    "WorldSpec",
    "default_robots",
    "load_world",
    "serve",
    "world_from_mapping",
]
