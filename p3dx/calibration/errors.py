"""Errors of a calibration."""


class CalibrationError(ValueError):
    """Data or settings a calibration cannot use; the message says what and where."""


class SafetyError(RuntimeError):
    """The robot left the area or could not return to its start: the run was stopped."""
