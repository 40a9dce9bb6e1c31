"""Logs of robot sessions in MCAP: the writer and readers (`mcap_log`) and the missions a log
holds, one at a time (`missions`: what `p3dx plot` draws)."""

from __future__ import annotations

from p3dx.log.mcap_log import (
    COMMAND,
    EVENT,
    FORMATION,
    FRAME_TRANSFORM,
    MISSION_EVENT,
    POSE_IN_FRAME,
    RAW_BYTES,
    REFERENCE,
    SIP,
    LogFormatError,
    LogRecord,
    LogWriter,
    RawRecord,
    read,
    read_raw,
)

__all__ = [
    "COMMAND",
    "EVENT",
    "FORMATION",
    "FRAME_TRANSFORM",
    "MISSION_EVENT",
    "POSE_IN_FRAME",
    "RAW_BYTES",
    "REFERENCE",
    "SIP",
    "LogFormatError",
    "LogRecord",
    "LogWriter",
    "RawRecord",
    "read",
    "read_raw",
]
