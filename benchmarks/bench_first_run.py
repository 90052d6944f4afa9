"""First run and warm run of ``mponav run`` on a 60 s log, per method (wall clock).

The first run starts from an empty compile cache: every command runs with
``XDG_CACHE_HOME`` pointing at a fresh temporary folder, so mponav's numba cache
(``~/.cache/mponav/numba/<key>/``, :mod:`mponav._jit_cache`) is empty.  By default such a
short log runs uncompiled and starts the method's compile in the background
(:mod:`mponav.cli.compile`); this script waits for that compile to end (its time is the
"background" column), then times the warm runs: the median of ``--warm`` runs.  The
"compile in run" column is the first run with ``MPONAV_UNCOMPILED_FIRST_RUN=0`` (the
kernels compiled within the run, as for a long log), from another empty cache.
VQF's command-line equivalent does not exist, so beside them is the cost of
``python -c "import vqf"`` and one ``updateBatch`` on the same samples, in a fresh process,
as the peer's "first run".

    python3 benchmarks/bench_first_run.py [--methods ekf,mpo,ins-ekf,ins-mpo] [--warm 3]

Prints one table: method, first run (s), background compile (s), warm run (s), compile in
run (s), and what the issue asks (first run < 10 s, warm run < 0.5 s).  Compare ratios
within one run: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mponav.io import write_native
from mponav.sim import simulate


def _timed(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    return dt


FIRST_RUN = "MPONAV_UNCOMPILED_FIRST_RUN"


def _fresh_env(cache: Path) -> dict:
    """The environment of a run with an empty compile cache in ``cache``."""
    cache.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "_MPONAV_NUMBA_CACHE_DIR", "_MPONAV_NUMBA_CACHE_USER",
                        "MPONAV_NUMBA_CACHE", "NUMBA_DISABLE_JIT", FIRST_RUN)}
    env.update(XDG_CACHE_HOME=str(cache), OPENBLAS_NUM_THREADS="1")
    return env


def _wait_compiled(cache: Path, method: str, timeout_s: float = 900.0) -> float:
    """Wait for the background compile the first run started; its own time ("ready (X s)"
    in its log), NaN if it did not start."""
    (folder,) = (cache / "mponav" / "numba").iterdir()
    lock, log = folder / f".compiling-{method}", folder / f"compile-{method}.log"
    t0 = time.perf_counter()
    while lock.exists():
        if time.perf_counter() - t0 > timeout_s:
            raise SystemExit(f"the background compile of {method} did not end in {timeout_s:g} s")
        time.sleep(0.5)
    text = log.read_text(encoding="utf-8") if log.exists() else ""
    if f"{method}: ready (" not in text:
        return float("nan")
    return float(text.split(f"{method}: ready (")[1].split(" s)")[0])


def _vqf_cmd(log_dir: Path) -> list[str]:
    code = ("import numpy as np, vqf; d=np.loadtxt(r'%s', delimiter=',', skiprows=1); "
            "f=vqf.VQF(0.01); f.updateBatch(np.ascontiguousarray(d[:,1:4]), "
            "np.ascontiguousarray(d[:,4:7]))" % (log_dir / "imu.csv"))
    return [sys.executable, "-c", code]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", default="ekf,mpo,ins-ekf,ins-mpo")
    ap.add_argument("--warm", type=int, default=3, help="warm runs (median)")
    ap.add_argument("--duration", type=float, default=60.0, help="log length, s")
    a = ap.parse_args(argv)
    methods = a.methods.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        log_dir = tmp / "log"
        write_native(simulate("car", seed=0, duration_s=a.duration), log_dir)
        print(f"log: simulated car, {a.duration:g} s at 100 Hz ({int(a.duration * 100)} IMU "
              "samples), mag 50 Hz, GPS 1 Hz; wall clock of the whole command")
        print(f"{'method':<10} {'first run s':>12} {'background s':>13} {'warm run s':>11} "
              f"{'compile in run s':>17}   targets: first < 10 s, warm < 0.5 s")
        for m in methods:
            env = _fresh_env(tmp / f"cache-{m}")
            cmd = [sys.executable, "-m", "mponav", "-q", "run", str(log_dir), "--method", m,
                   "--out", str(tmp / f"{m}.csv")]
            first = _timed(cmd, env)
            background = _wait_compiled(tmp / f"cache-{m}", m)
            warm = statistics.median(_timed(cmd, env) for _ in range(a.warm))
            in_run = _timed(cmd, {**_fresh_env(tmp / f"cache-{m}-in-run"), FIRST_RUN: "0"})
            print(f"{m:<10} {first:>12.2f} {background:>13.1f} {warm:>11.2f} {in_run:>17.2f}",
                  flush=True)
        try:
            import vqf  # noqa: F401

            env = dict(os.environ)
            t = statistics.median(_timed(_vqf_cmd(log_dir), env) for _ in range(a.warm))
            print(f"{'vqf':<10} {t:>12.2f} {'':>13} {t:>11.2f}   (import + read + updateBatch, a fresh "
                  "process; nothing to compile)")
        except ImportError:
            print("vqf: not installed (pip install -e '.[peers]')")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
