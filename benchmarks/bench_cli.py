"""End-to-end speed of ``mponav run LOG --method ekf --out OUT.csv`` on long native logs
(issue 14: read the CSV files, estimate, write the CSV output).

A one-hour simulated car log (100 Hz IMU, 50 Hz magnetometer, 1 Hz GPS, and its
``reference.csv``, which ``run`` does not read) is simulated once; a longer log is that hour
repeated back to back with the times shifted (as ``benchmarks/bench_memory.py`` makes them).
The kernels are compiled first (``mponav compile --methods ekf``), then each log is run by
``mponav run`` in a child process (warm: wall time includes Python's start-up and imports).
A separate in-process timing splits the work into reading, estimating and writing (the
command's own functions; a log longer than ``--chunk-rows`` is read, estimated and written
slice by slice, as the command does).  ``--numpy`` adds that split with polars and the
vectorised writer turned off (np.loadtxt / np.savetxt, as before issue 14).

    python3 benchmarks/bench_cli.py [--hours 1,6] [--method ekf] [--keep DIR] [--numpy]

Prints per log: IMU rows, wall time, IMU samples/s end to end, and the read / estimate /
write seconds.  No assertion on time.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_memory import _repeat_csv  # noqa: E402

from mponav.io import write_native  # noqa: E402
from mponav.sim import simulate  # noqa: E402


def _make_logs(tmp: Path, hours: list[int]) -> dict[int, Path]:
    base = tmp / "h1"
    if not (base / "imu.csv").is_file():
        write_native(simulate("car", seed=0, duration_s=3600.0), base, overwrite=True)
    logs = {}
    for h in hours:
        d = base if h == 1 else tmp / f"h{h}"
        if h != 1 and not (d / "imu.csv").is_file():
            d.mkdir(parents=True, exist_ok=True)
            for name in ("imu.csv", "mag.csv", "gps.csv", "reference.csv"):
                if (base / name).is_file():
                    _repeat_csv(base / name, d / name, h, 3600.0)
            shutil.copy(base / "meta.json", d / "meta.json")
        logs[h] = d
    return logs


def _wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr.decode(errors='replace')[-400:]}")
    return wall


def _split(log_dir: Path, method: str, out: Path) -> tuple[float, float, float]:
    """(read, estimate, write) seconds of the run, in this process."""
    from mponav.cli.main import CHUNK_ROWS, _csv_rows, _estimate_rows, _heading_north, _write_estimate_csv
    from mponav.estimators import make_estimator
    from mponav.io import read_log
    from mponav.io.fastcsv import write_fixed

    estimator = make_estimator(method)
    rows = _csv_rows(log_dir / "imu.csv", CHUNK_ROWS)
    if rows <= CHUNK_ROWS:
        t0 = time.perf_counter()
        log = read_log(log_dir, reference=False)
        t1 = time.perf_counter()
        est = estimator.run(log, progress=False)
        t2 = time.perf_counter()
        _write_estimate_csv(est, out, log=log, estimator=estimator)
        t3 = time.perf_counter()
        return t1 - t0, t2 - t1, t3 - t2
    from mponav.estimators.chunked import ChunkedRun
    from mponav.io.native import NativeSlices

    read = write = 0.0
    t_start = time.perf_counter()
    slices = NativeSlices(log_dir, CHUNK_ROWS)
    read += time.perf_counter() - t_start

    def timed(it):
        nonlocal read
        it = iter(it)
        while True:
            t0 = time.perf_counter()
            try:
                s = next(it)
            except StopIteration:
                return
            read += time.perf_counter() - t0
            yield s

    run = ChunkedRun(estimator, timed(slices), total_rows=rows - 1,
                     tail_gps=lambda: (slices.leftover.get("gps") or (None,))[0])
    north = None
    with open(out, "w", encoding="utf-8") as fh:
        for est, log in run:
            t0 = time.perf_counter()
            if north is None:
                north = _heading_north(est, estimator, log)
            names, data, fmts, _ = _estimate_rows(est, log=log, estimator=estimator, north=north)
            if fh.tell() == 0:
                fh.write(",".join(names) + "\n")
            write_fixed(fh, data, fmts)
            write += time.perf_counter() - t0
    total = time.perf_counter() - t_start
    return read, total - read - write, write


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", default="1,6", help="log lengths in whole hours (default 1,6)")
    ap.add_argument("--method", default="ekf")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep (and reuse) the logs in DIR")
    ap.add_argument("--numpy", action="store_true",
                    help="also split the time with polars and the fast writer turned off")
    a = ap.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    hours = sorted({int(h) for h in a.hours.split(",")})
    tmp = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="mponav-cli-"))
    tmp.mkdir(parents=True, exist_ok=True)
    mponav = [sys.executable, "-m", "mponav", "-q"]
    try:
        logs = _make_logs(tmp, hours)
        _wall([*mponav, "compile", "--methods", a.method])
        print(f"mponav run LOG --method {a.method} --out OUT.csv (kernels compiled beforehand; "
              "simulated car hour, repeated)")
        print(f"{'log':>5} {'IMU rows':>10} {'wall s':>8} {'samples/s':>11} "
              f"{'read s':>8} {'estimate s':>11} {'write s':>8}")
        for h, d in logs.items():
            rows = sum(1 for _ in (d / "imu.csv").open("rb")) - 1
            out = tmp / f"est{h}.csv"
            wall = _wall([*mponav, "run", str(d), "--method", a.method, "--out", str(out)])
            r, e, w = _split(d, a.method, tmp / f"split{h}.csv")
            print(f"{h:>4}h {rows:>10} {wall:>8.2f} {rows / wall:>11,.0f} "
                  f"{r:>8.2f} {e:>11.2f} {w:>8.2f}", flush=True)
            if a.numpy:
                from mponav.io import fastcsv

                saved = fastcsv._polars, fastcsv.fixed_decimals
                fastcsv._polars, fastcsv.fixed_decimals = False, lambda fmts: None
                try:
                    r, e, w = _split(d, a.method, tmp / f"split{h}.csv")
                finally:
                    fastcsv._polars, fastcsv.fixed_decimals = saved
                print(f"{'':>5} {'(numpy)':>10} {'':>8} {'':>11} {r:>8.2f} {e:>11.2f} {w:>8.2f}",
                      flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
