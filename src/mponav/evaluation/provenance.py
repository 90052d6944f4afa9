"""Where a result came from: the block every JSON report carries.

``provenance()`` returns a plain dict: the mponav version and, in a git checkout, the commit
(and whether the tree had uncommitted changes); the versions of Python, numpy, scipy, numba
and the optional packages that can change a figure (vqf, imufusion, ahrs, dask); the
platform; the command line; the date (UTC, ISO 8601); the parameters the caller passes; and
a SHA-256 per data file (:func:`file_checksums`).  Nothing in it feeds an estimator.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from mponav._version import __version__

__all__ = ["file_checksums", "git_commit", "package_versions", "provenance", "set_command_line"]

#: the command line as typed, set by the ``mponav`` entry point (else ``sys.argv``)
_command_line: list[str] | None = None


def set_command_line(argv) -> None:
    """Record the command line a report's provenance names (the CLI calls this)."""
    global _command_line
    _command_line = None if argv is None else [str(a) for a in argv]

#: packages whose version can move a figure of a report
_PACKAGES = ("numpy", "scipy", "numba", "llvmlite", "matplotlib", "pygeomag", "vqf",
             "imufusion", "ahrs", "dask", "distributed")


def package_versions() -> dict[str, str | None]:
    """Installed version of each package that can change a result (None: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_commit(path: Path | None = None) -> dict | None:
    """``{"commit", "dirty"}`` of the git checkout holding ``path`` (default: this package),
    or None when it is not in a checkout or git is not installed."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], check=False, cwd=where, capture_output=True,
                                text=True, timeout=10)
        if commit.returncode != 0:
            return None
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                check=False, cwd=where, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit.stdout.strip(),
            "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}


def _sha256(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def file_checksums(paths, base: Path | None = None) -> list[dict]:
    """``[{"path", "bytes", "sha256"}]`` for every file in ``paths`` (a folder: every file
    under it, sorted).  ``path`` is relative to ``base`` when it lies under it."""
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files += sorted(q for q in p.rglob("*") if q.is_file())
        elif p.is_file():
            files.append(p)
    out, seen = [], set()
    for f in files:
        if f in seen:
            continue
        seen.add(f)
        name = str(f)
        if base is not None:
            try:
                name = str(f.resolve().relative_to(Path(base).resolve()))
            except ValueError:
                pass
        out.append({"path": name, "bytes": f.stat().st_size, "sha256": _sha256(f)})
    return out


def provenance(*, argv=None, parameters: dict | None = None, data_files=(),
               data_base: Path | None = None, extra: dict | None = None) -> dict:
    """The provenance block: version, commit, package versions, platform, command line,
    date, ``parameters`` (every method's, as the caller ran them) and data checksums."""
    if argv is None:
        argv = _command_line if _command_line is not None else sys.argv
    argv = list(argv)
    block = {
        "mponav_version": __version__,
        "git": git_commit(),
        "versions": package_versions(),
        "platform": {"system": platform.system(), "release": platform.release(),
                     "machine": platform.machine(), "processor": platform.processor() or None},
        "command_line": argv,
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "parameters": parameters if parameters is not None else {},
        "data_files": file_checksums(data_files, data_base) if data_files else [],
    }
    if extra:
        block.update(extra)
    return block
