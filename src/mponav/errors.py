"""Typed exceptions.  The CLI turns every one of them into a one-line message and exit 2."""

from __future__ import annotations


class MponavError(Exception):
    """Base of every error mponav raises on purpose (bad input, bad configuration)."""


class LogFormatError(MponavError, ValueError):
    """A log file or folder is missing, malformed, truncated or inconsistent.

    The message names the file and the problem.
    """

    def __init__(self, path, problem: str):
        self.path = str(path) if path is not None else None
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class MissingStreamError(MponavError):
    """A method cannot run at all without a stream that the log does not have."""


class ConfigError(MponavError, ValueError):
    """An unknown method, an impossible parameter, a bad calibration file."""
