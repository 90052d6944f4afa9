"""Paths of the real datasets for tests: in the configured data directory (MPONAV_DATA, else
../shared/data next to the project, :func:`mponav.io.datadir.data_dir`); a path that does not
exist when there is none, so that the test skips with its reason."""

from __future__ import annotations

from pathlib import Path

from mponav.errors import LogFormatError
from mponav.io.datadir import data_dir


def in_data_dir(*parts: str) -> Path:
    try:
        return data_dir().joinpath(*parts)
    except LogFormatError:
        return Path("no-data-directory").joinpath(*parts)
