"""A driver node's events on ``/rosout`` (rcl_interfaces/msg/Log), where ROS users look for them.

Every ROS node publishes its log there (``ros2 topic echo /rosout``, rqt_console, rosbag2), named
by the node's logger name: its namespace and name joined by dots (``r1.p3dx``). `Rosout` writes
the node's own events (`Rosout.event`) and, as a `logging.Handler`, the warnings of the robot's
driver that name the robot. The QoS is rcl's for ``/rosout``: reliable, transient-local,
keep-last 1000, so that a console started late still sees what happened.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from p3dx.ros2 import maps as M
from p3dx.ros2 import messages as R

__all__ = ["Rosout", "log_message", "ros_level"]

_LEVELS = ((logging.CRITICAL, R.LOG_FATAL), (logging.ERROR, R.LOG_ERROR),
           (logging.WARNING, R.LOG_WARN), (logging.INFO, R.LOG_INFO))


def ros_level(level: int) -> int:
    """A Python logging level → rcl_interfaces/Log's level (DEBUG 10 … FATAL 50)."""
    for py, ros in _LEVELS:
        if level >= py:
            return ros
    return R.LOG_DEBUG


def log_message(level: int, logger_name: str, text: str, t_s: float, *, file: str = "",
                function: str = "", line: int = 0) -> R.Log:
    """One ``rcl_interfaces/Log`` (pure)."""
    return R.Log(stamp=M.stamp(t_s), level=ros_level(level), name=logger_name, msg=text,
                 file=file, function=function, line=line)


class Rosout(logging.Handler):
    """``/rosout`` of one node. As a handler (attach it to ``p3dx.driver``) it forwards the
    records at WARNING and above whose text starts with one of ``prefixes`` (``'r1: '``)."""

    def __init__(self, writer: Any, logger_name: str, prefixes: tuple[str, ...] = ()) -> None:
        super().__init__(logging.WARNING)
        self.writer = writer
        self.logger_name = logger_name
        self.prefixes = prefixes
        self.errors = 0

    def event(self, level: int, text: str) -> None:
        """One of the node's own events (never raises: logging must not stop the node)."""
        try:
            self.writer.write(log_message(level, self.logger_name, text, time.time()))
        except Exception:  # noqa: BLE001
            self.errors += 1

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        for prefix in self.prefixes:
            if text.startswith(prefix):
                text = text[len(prefix):]
                break
        else:
            return
        try:
            self.writer.write(log_message(record.levelno, self.logger_name, text, record.created,
                                          file=record.pathname, function=record.funcName,
                                          line=record.lineno))
        except Exception:  # noqa: BLE001
            self.errors += 1
