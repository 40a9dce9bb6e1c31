"""Errors of a calibration."""

from p3dx.errors import InputError, MissionFailure


class CalibrationError(InputError):
    """Data or settings a calibration cannot use; the message says what and where."""


class SafetyError(MissionFailure):
    """The robot left the area or could not return to its start: the run was stopped."""
