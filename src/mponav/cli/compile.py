"""``mponav compile``, and the first ``mponav run`` of a method before its kernels are compiled.

The estimators' kernels are numba functions, compiled on their first call and cached on
disk (:mod:`mponav._jit_cache`): about a minute per method, once per install and source
version.  Waiting that minute for a one-minute log is the wrong trade, so ``mponav run``
of a short log (:data:`UNCOMPILED_MAX_BYTES` of IMU data, ~20 000 rows) whose method is not
compiled yet runs **the same Python code uncompiled** (numba's ``NUMBA_DISABLE_JIT``: each
kernel is then its own plain-Python function; ``tests/test_nojit_reference.py`` holds the
two to 1e-9, and the CSV they write is the same) and starts ``mponav compile`` for that
method in the background, at low priority, so the next run is compiled.  It says so in a
note.  A longer log, or ``MPONAV_UNCOMPILED_FIRST_RUN=0``, compiles in the run as before.

``mponav compile [--methods ...]`` builds the kernels in the foreground (e.g. right after
``pip install``): it runs each method on a short simulated log with every sensor.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from mponav import _jit_cache

#: the methods whose kernels are compiled numba code (the peers are other packages)
COMPILED_METHODS = ("ekf", "mpo", "mpo-paper", "ins-ekf", "ins-mpo")
#: a log with at most this many bytes of IMU data runs uncompiled while its method's kernels
#: are not built: ~20 000 rows of a native imu.csv (200 s at 100 Hz), which the plain-Python
#: kernels (1 500 to 6 000 samples/s) finish in less time than the compile takes
UNCOMPILED_MAX_BYTES = 3 << 20
#: "0" / "off" / "no": never run uncompiled (compile in the run, as for a long log)
ENV_FIRST_RUN = "MPONAV_UNCOMPILED_FIRST_RUN"
#: a background compile younger than this is taken to be still running (no second one)
_LOCK_AGE_S = 15 * 60
#: the simulated log ``mponav compile`` runs each method on: every sensor, a few GPS fixes
_WARMUP_S = 20.0


def _imu_bytes(log: str) -> int:
    """The size of the log's IMU data: imu.csv of a native folder, else the file, else the
    folder's files together (a heuristic of the run's length; it only picks the faster way
    to the same numbers)."""
    p = Path(log)
    try:
        if p.is_file():
            return p.stat().st_size
        if (p / "imu.csv").is_file():
            return (p / "imu.csv").stat().st_size
        return sum(f.stat().st_size for f in p.iterdir() if f.is_file())
    except OSError:
        return sys.maxsize  # unreadable: the reader will say why; do not change the plan


def begin_uncompiled(method: str, log: str) -> bool:
    """Before anything imports numba: switch its JIT off for this process when ``method``'s
    kernels are not in the cache yet and the log is short; True if so."""
    if (method not in COMPILED_METHODS or "numba" in sys.modules
            or os.environ.get(ENV_FIRST_RUN, "").strip().lower() in ("0", "off", "no", "false")
            or os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
            or not _jit_cache.persistent or _jit_cache.ready(method)
            or _imu_bytes(log) > UNCOMPILED_MAX_BYTES):
        return False
    os.environ["NUMBA_DISABLE_JIT"] = "1"  # read by numba.core.config at its first import
    return True


def end_uncompiled(method: str, ui) -> None:
    """After an uncompiled run: start the background compile and say what happened."""
    pid = start_background(method)
    said = (f"they are being compiled in the background (pid {pid}, log {_log_path(method)}), "
            "about a minute, for the next run" if pid else
            "their compile in the background is already under way" if pid is None else
            "the background compile could not be started")
    ui.note(f"{method}'s compiled kernels are not built yet, so this short log ran the same "
            "code uncompiled (the same results, hundreds of times slower per sample); "
            f"{said}. 'mponav compile' builds them in the foreground; {ENV_FIRST_RUN}=0 "
            "compiles within the run")


def _lock_path(method: str) -> str:
    return os.path.join(_jit_cache.active_dir or "", f".compiling-{method}")


def _log_path(method: str) -> str:
    return os.path.join(_jit_cache.active_dir or "", f"compile-{method}.log")


def start_background(method: str) -> int | None:
    """Start ``mponav compile --methods METHOD`` detached, at low priority; its pid, None
    when one is already running (a lock younger than :data:`_LOCK_AGE_S`), 0 when it cannot
    start."""
    lock = _lock_path(method)
    try:
        if time.time() - os.stat(lock).st_mtime < _LOCK_AGE_S:
            return None
        os.unlink(lock)  # a compile that died: its lock is stale
    except OSError:
        pass
    try:
        os.close(os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
    except FileExistsError:
        return None  # another run took the lock just now
    except OSError:
        return 0
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    kw = {"start_new_session": True} if os.name == "posix" else {}
    try:
        with open(_log_path(method), "w", encoding="utf-8") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "mponav", "compile", "--methods", method, "--nice",
                 "--lock", lock],
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env,
                close_fds=True, **kw)
    except OSError:
        os.unlink(lock)
        return 0
    return proc.pid


# ---- the command ---------------------------------------------------------------------------

def add_arguments(p) -> None:
    p.add_argument("--methods", "-m", default=",".join(COMPILED_METHODS), metavar="M1[,M2,...]",
                   help="methods whose kernels to compile (default: all of "
                        + ", ".join(COMPILED_METHODS) + ")")
    # for the background compile a short run starts: low priority, the lock to remove
    p.add_argument("--nice", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--lock", default=None, help=argparse.SUPPRESS)


def handler(args, ui) -> int:
    from mponav.errors import ConfigError

    try:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in methods if m not in COMPILED_METHODS]
        if bad or not methods:
            raise ConfigError(f"--methods: {', '.join(bad) or 'none given'} not compiled by mponav; "
                              f"choose from {', '.join(COMPILED_METHODS)}")
        if args.nice and hasattr(os, "nice"):
            os.nice(10)
        return _compile(methods, ui)
    finally:
        if args.lock:
            try:
                os.unlink(args.lock)
            except OSError:
                pass


def _compile(methods: list[str], ui) -> int:
    import numba

    from mponav.estimators import make_estimator
    from mponav.sim import simulate

    if numba.config.DISABLE_JIT:
        from mponav.errors import ConfigError

        raise ConfigError("NUMBA_DISABLE_JIT is set: nothing can be compiled")
    where = _jit_cache.active_dir if _jit_cache.persistent else None
    ui.info(f"compiling into {where}" if where else
            "no persistent cache (MPONAV_NUMBA_CACHE=off): compiling for this process only")
    log = simulate("car", seed=0, duration_s=_WARMUP_S)
    for m in methods:
        t0 = time.perf_counter()
        make_estimator(m).run(log)
        _jit_cache.mark_ready(m)
        ui.info(f"{m}: ready ({time.perf_counter() - t0:.1f} s)")
    return 0
