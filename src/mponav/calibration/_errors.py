"""Typed errors of the calibration package (kept here, not in :mod:`mponav.errors`)."""

from __future__ import annotations

from mponav.errors import ConfigError

__all__ = ["CalibrationError", "CalibrationFileError"]


class CalibrationError(ConfigError):
    """A calibration cannot be fitted from the data given (too few samples, too little
    heading or orientation coverage, an ill-conditioned regressor, a zero field, ...).

    The message says which guard refused and by how much.
    """


class CalibrationFileError(ConfigError):
    """A calibration file is missing, malformed, of another format/version, or in other units.

    The message names the file and the problem.
    """

    def __init__(self, path, problem: str):
        self.path = str(path) if path is not None else None
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)
