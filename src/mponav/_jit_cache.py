"""A numba on-disk cache that cannot go stale across files.

Numba's ``cache=True`` keys each cached function on the source of *its own file* only.  A
kernel in one file that calls an ``@njit`` function or reads an index constant of another
file keeps the inlined, old copy after only the other file changes.  So the cache directory
itself is keyed here on every source file of the package (relative paths and contents)
that compiled code can see (all but :data:`NOT_COMPILED`),
on the numba and numpy installs and on the Python version: any edit of those files
selects a fresh, empty folder, and the caches in it can only hold code compiled from the
current sources.

``configure()`` runs from ``mponav/__init__.py`` before any module that compiles is
imported.  It does not import numba (that costs ~0.2 s; many commands never compile):

* it sets ``NUMBA_CACHE_DIR``, which numba reads when ``numba.core.config`` is first
  imported, and which subprocesses inherit;
* if numba is already imported it also sets ``numba.core.config.CACHE_DIR``.  That is
  enough: numba picks a function's cache locator when the decorator runs
  (``Dispatcher.enable_caching`` -> ``CacheImpl.__init__`` ->
  ``_UserProvidedCacheLocator.from_function``, which reads ``config.CACHE_DIR``), i.e. at
  import of the module that defines the kernel, not at compile time.  Its record of the
  environment is updated too, so the compiler's ``reload_config()`` neither reverts the
  setting nor re-reads every other NUMBA_* variable because of it.

Where the folder lies (``<key>`` = 16 hex digits):

* ``$XDG_CACHE_HOME/mponav/numba/<key>/`` (``~/.cache/mponav/numba/<key>/``) by default;
* ``$NUMBA_CACHE_DIR/mponav-<key>/`` if the user set NUMBA_CACHE_DIR (their choice is kept,
  and other projects' caches in it are not touched);
* ``<tmp>/mponav-numba-<uid>/<key>/`` when the above is not writable.

Only the newest ``KEEP`` key folders are kept (pruned when a new one is created).
``MPONAV_NUMBA_CACHE=off`` disables the persistent cache: the kernels then compile into a
temporary folder removed at exit.

Note: NUMBA_CACHE_DIR applies to every ``cache=True`` function in the process, so other
libraries' cached kernels (if any) also land in, and are keyed with, this folder.

This module imports nothing from mponav, so it can be copied into another package (the
tests do) and then keys on that package.
"""

from __future__ import annotations

import os
import re
import sys

try:  # the builtin module: hashlib would also load OpenSSL (~2-3 ms at every import)
    from _blake2 import blake2b
except ImportError:  # pragma: no cover
    from hashlib import blake2b

__all__ = ["KEEP", "NOT_COMPILED", "PACKAGE_DIR", "cache_key", "configure", "mark_ready", "ready", "resolve",
           "source_files"]

#: the package whose sources key the cache (the folder holding this file)
PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
#: how many key folders to keep (the current one included)
KEEP = 4

ENV_SWITCH = "MPONAV_NUMBA_CACHE"  # "off" (or 0/no/false/none): no persistent cache
_ENV_SET = "_MPONAV_NUMBA_CACHE_DIR"  # the NUMBA_CACHE_DIR we set (seen by child processes)
_ENV_USER = "_MPONAV_NUMBA_CACHE_USER"  # the user's own NUMBA_CACHE_DIR, "" if none
_OFF = {"off", "0", "no", "false", "none", "disable", "disabled"}
_KEY_RE = re.compile(r"[0-9a-f]{16}")

#: the cache folder in effect after configure() (None: numba's default locators)
active_dir: str | None = None
#: whether ``active_dir`` outlives the process (False with MPONAV_NUMBA_CACHE=off)
persistent = False
_READY = ".ready-"  # marker files: the kernels of one method are in this key's folder


#: parts of the package that no module holding or feeding compiled code imports (the
#: command line, evaluation and reports, readers, simulator, plots, the streaming facade):
#: an edit there cannot make a cached kernel stale, so it does not key the cache (and does
#: not cost a full recompile).  tests/test_jit_cache.py checks the import graph for it.
NOT_COMPILED = ("cli/", "evaluation/", "io/", "sim/", "plots.py", "streaming.py")


def source_files(package_dir: str = PACKAGE_DIR, *, everything: bool = False) -> list[str]:
    """The package's ``*.py`` files that key the cache (all of them with ``everything``),
    as sorted '/'-separated paths relative to it."""
    out: list[str] = []

    def walk(path: str, rel: str) -> None:
        with os.scandir(path) as it:
            for entry in it:
                name = entry.name
                if entry.is_dir(follow_symlinks=False):
                    if name != "__pycache__" and not name.startswith("."):
                        walk(entry.path, rel + name + "/")
                elif name.endswith(".py"):
                    out.append(rel + name)

    walk(package_dir, "")
    if not everything:
        out = [f for f in out if not f.startswith(NOT_COMPILED)]
    out.sort()
    return out


def _install_stamp(module: str) -> bytes:
    """Which install of numba / numpy: its path and version file, found without importing."""
    from importlib.util import find_spec

    try:
        spec = find_spec(module)
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.origin:
        return module.encode() + b":absent"
    folder = os.path.dirname(spec.origin)
    parts = [module.encode(), folder.encode()]
    for name in ("_version.py", "version.py", "__init__.py"):
        try:
            with open(os.path.join(folder, name), "rb") as f:
                parts.append(name.encode() + b"=" + blake2b(f.read()).digest())
            break  # the first version file found fixes the version
        except OSError:
            continue
    return b"\0".join(parts)


def cache_key(package_dir: str = PACKAGE_DIR, files: list[str] | None = None) -> str:
    """16 hex digits that change with any source file of the package (its relative path or
    contents; not its mtime), the numba/numpy installs or the Python version."""
    h = blake2b(digest_size=8)
    h.update(sys.version.encode() + b"\0" + sys.implementation.cache_tag.encode() + b"\0")
    h.update(_install_stamp("numba") + b"\0" + _install_stamp("numpy") + b"\0")
    for rel in source_files(package_dir) if files is None else files:
        with open(os.path.join(package_dir, rel), "rb") as f:
            data = f.read()
        h.update(b"%s\0%d\0" % (rel.encode(), len(data)))
        h.update(data)
    return h.hexdigest()


def _user_cache_base(environ) -> str:
    xdg = environ.get("XDG_CACHE_HOME", "")
    root = xdg if os.path.isabs(xdg) else os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "mponav", "numba")


def _usable(path: str) -> bool:
    """Create *path* and check it is writable, as numba's ``ensure_cache_path`` does (a
    failure there would send numba back to the stale in-tree cache)."""
    probe = os.path.join(path, f".probe-{os.getpid()}")
    try:
        os.makedirs(path, exist_ok=True)
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        os.unlink(probe)
    except OSError:
        return False
    return True


def prune(base: str, current: str, prefix: str = "", keep: int = KEEP) -> list[str]:
    """Remove all but the newest *keep* key folders ``<prefix><key>`` of *base* (never
    *current*, never anything else); returns the removed paths."""
    entries = []
    try:
        with os.scandir(base) as it:
            for e in it:
                name = e.name
                if (
                    name.startswith(prefix)
                    and _KEY_RE.fullmatch(name[len(prefix) :])
                    and e.path != current
                    and e.is_dir(follow_symlinks=False)
                ):
                    try:
                        entries.append((e.stat(follow_symlinks=False).st_mtime, e.path))
                    except OSError:
                        pass
    except OSError:
        return []
    entries.sort(reverse=True)
    removed = [p for _, p in entries[max(keep - 1, 0) :]]
    if removed:
        import shutil
    for p in removed:
        shutil.rmtree(p, ignore_errors=True)
    return removed


def resolve(package_dir: str = PACKAGE_DIR, environ=None) -> str | None:
    """The cache folder to use (created); None if no writable folder was found."""
    environ = os.environ if environ is None else environ
    user = environ.get("NUMBA_CACHE_DIR", "")
    if user and user == environ.get(_ENV_SET):  # set by mponav in a parent process
        user = environ.get(_ENV_USER, "")
    if environ.get(ENV_SWITCH, "").strip().lower() in _OFF:
        import atexit
        import shutil
        import tempfile

        path = tempfile.mkdtemp(prefix="mponav-numba-off-")
        atexit.register(shutil.rmtree, path, True)
        return path
    key = cache_key(package_dir)
    uid = os.getuid() if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    candidates = [(user, "mponav-")] if user else [(_user_cache_base(environ), "")]
    candidates.append((None, ""))  # the temporary folder
    for base, prefix in candidates:
        if base is None:  # only now, as the tempfile module costs ~4 ms to import
            import tempfile

            base = os.path.join(tempfile.gettempdir(), f"mponav-numba-{uid}")
        path = os.path.join(base, prefix + key)
        existed = os.path.isdir(path)
        if not _usable(path):
            continue
        if existed:
            try:
                os.utime(path)  # newest used, for pruning
            except OSError:
                pass
        else:
            prune(base, path, prefix)
        return path
    return None


def configure(package_dir: str = PACKAGE_DIR, environ=None) -> str | None:
    """Point numba's cache at the keyed folder (see the module docstring); returns it."""
    global active_dir, persistent
    environ = os.environ if environ is None else environ
    path = resolve(package_dir, environ)
    if path is None:
        import warnings

        warnings.warn(
            "mponav: no writable numba cache folder; numba falls back to its per-file "
            "cache, which can go stale (delete src/**/__pycache__/*.nb[ic] after edits)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    user = environ.get("NUMBA_CACHE_DIR", "")
    if user == environ.get(_ENV_SET):
        user = environ.get(_ENV_USER, "")
    environ[_ENV_USER] = user
    environ[_ENV_SET] = path
    environ["NUMBA_CACHE_DIR"] = path
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba already imported: its config has read the environment
        config.CACHE_DIR = path
        old = getattr(getattr(config, "_env_reloader", None), "old_environ", None)
        if isinstance(old, dict):
            old["NUMBA_CACHE_DIR"] = path
    active_dir = path
    persistent = environ.get(ENV_SWITCH, "").strip().lower() not in _OFF
    return path


# ---- which methods' kernels this key's folder already holds --------------------------------
# A marker per method, written after a compiled run of it (the folder is keyed on every
# source, so an edit starts with no marker).  Reading one costs a stat, not a numba import:
# the command line decides with it whether a short log runs uncompiled (mponav.cli.compile).

def _marker(name: str) -> str | None:
    if active_dir is None or not persistent or not re.fullmatch(r"[a-z0-9-]+", name):
        return None
    return os.path.join(active_dir, _READY + name)


def ready(name: str) -> bool:
    """Whether method ``name``'s kernels were compiled into the persistent cache."""
    m = _marker(name)
    return m is not None and os.path.exists(m)


def mark_ready(name: str) -> None:
    """Record that method ``name`` ran compiled with this cache (no-op without one)."""
    m = _marker(name)
    if m is not None and not os.path.exists(m):
        try:
            os.close(os.open(m, os.O_CREAT | os.O_WRONLY, 0o644))
        except OSError:
            pass
