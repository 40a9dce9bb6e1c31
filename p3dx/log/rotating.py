"""A log that a process can write for weeks: one MCAP file after another, the oldest deleted.

An MCAP writer keeps every chunk's index in memory until its file is finished (about 6 MB an
hour for a daemon), and one file grows without end. `RotatingLog` has `LogWriter`'s methods
and starts a new file when the current one reaches ``max_bytes`` or ``max_age_s``, so memory
stays bounded by one file's index and the disk by ``keep`` files. Each file is a whole MCAP
(magic, schemas, chunks, summary, footer) that any reader opens alone.

File names come from a template with ``{robot}`` and ``{time}`` (YYYYmmdd-HHMMSS, the time
the file is started); a template without ``{time}`` gets ``-1``, ``-2`` … before its
extension. A name that exists is never reused: a daemon restarted with the same template
starts a new file, and the earlier one is kept (until retention ages it out). Retention
counts every file the template can name (from earlier runs too), by modification time, and
deletes all but the newest ``keep``.
"""

from __future__ import annotations

import glob
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from p3dx.log.mcap_log import LogWriter

__all__ = ["Rotation", "RotatingLog", "log_path"]


def log_path(template: str, robot: str, now: float | None = None) -> str:
    """``{robot}`` and ``{time}`` (YYYYmmdd-HHMMSS) in a log path."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return template.replace("{robot}", robot).replace("{time}", stamp)


@dataclass(frozen=True)
class Rotation:
    """When a log starts a new file, and how many files it keeps (0: no limit)."""

    max_bytes: int = 100 * 1024 * 1024
    max_age_s: float = 24 * 3600.0
    keep: int = 14


class RotatingLog:
    """`LogWriter`'s interface over a series of files (see the module doc)."""

    def __init__(self, template: str, robot: str, rotation: Rotation = Rotation(), *,
                 clock: Callable[[], float] = time.time) -> None:
        self.template = template
        self.robot = robot
        self.rotation = rotation
        self._clock = clock
        self._lock = threading.RLock()
        self._count = 0
        self.files: list[str] = []  # the files this log started, oldest first
        self._writer = self._open()

    # -- the files -------------------------------------------------------------------------

    def _name(self) -> str:
        """The next file's name: never one that exists (a restarted daemon, two files started
        within one second), so no earlier log is overwritten."""
        base = log_path(self.template, self.robot, self._clock())
        root, ext = os.path.splitext(base)
        name, n = base, self._count if "{time}" not in self.template else 0
        if n:
            name = f"{root}-{n}{ext}"
        while os.path.exists(name):
            n += 1
            name = f"{root}-{n}{ext}"
        return name

    def _open(self) -> LogWriter:
        path = self._name()
        self._count += 1
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        writer = LogWriter(path)
        self.files.append(path)
        self._opened_at = self._clock()
        self._retain()
        return writer

    def _pattern(self) -> str:
        pattern = glob.escape(self.template.replace("{robot}", self.robot))
        pattern = pattern.replace(glob.escape("{time}"), "*").replace("{time}", "*")
        if "{time}" not in self.template:
            root, ext = os.path.splitext(pattern)
            return root + "*" + ext
        return pattern

    def _retain(self) -> None:
        keep = self.rotation.keep
        if keep <= 0:
            return
        current = self.files[-1]
        found = [p for p in glob.glob(self._pattern()) if p != current]
        found.sort(key=lambda p: os.path.getmtime(p))
        for old in found[:max(0, len(found) - (keep - 1))]:
            try:
                os.remove(old)
            except OSError:
                pass  # already gone, or not ours to delete: the next rotation tries again
        self.files = [p for p in self.files if os.path.exists(p)]

    def _due(self) -> bool:
        r = self.rotation
        return (self._writer.bytes_written >= r.max_bytes
                or self._clock() - self._opened_at >= r.max_age_s)

    def _rotate_if_due(self) -> LogWriter:
        if self._due():
            self._writer.close()
            self._writer = self._open()
        return self._writer

    @property
    def path(self) -> str:
        return self._writer.path

    # -- LogWriter's interface -------------------------------------------------------------

    def raw(self, robot: str, direction: str, t: float, data: bytes) -> None:
        with self._lock:
            self._rotate_if_due().raw(robot, direction, t, data)

    def message(self, topic: str, t: float, obj: Mapping[str, Any], schema: str) -> None:
        with self._lock:
            self._rotate_if_due().message(topic, t, obj, schema)

    def pose(self, robot: str, t: float, x: float, y: float, yaw: float,
             **kwargs: Any) -> None:
        with self._lock:
            self._rotate_if_due().pose(robot, t, x, y, yaw, **kwargs)

    def flush(self) -> None:
        with self._lock:
            self._writer.flush()

    def close(self) -> None:
        with self._lock:
            self._writer.close()

    @property
    def closed(self) -> bool:
        return self._writer.closed

    def __enter__(self) -> RotatingLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
