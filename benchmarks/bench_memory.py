"""Peak memory and wall time of ``mponav run`` on long native logs (1 h against longer).

A one-hour simulated car log (100 Hz IMU, 50 Hz magnetometer, 1 Hz GPS) is simulated
once; a longer log is that hour repeated back to back with the times shifted (written row
block by row block, so making it needs no more memory than the hour; the joins are
attitude jumps the filter rides through, which does not matter for memory).  Each log is
run by ``mponav run LOG --method M --out est.csv`` in a child process, whose peak resident
memory comes from ``os.wait4`` (the kernel's ``ru_maxrss``), after a short run that
compiles the kernels.  A log of more than ``--chunk-rows`` (500 000) IMU rows is read,
estimated and written slice by slice; the hour (360 000 rows) is read whole.

    python3 benchmarks/bench_memory.py [--hours 1,24] [--method ekf]

Prints per log: IMU rows, file size, peak RSS (MiB), wall time, and the ratio of the
longest log's peak to the hour's (the issue asks for less than 2x between 1 h and 24 h).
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

from mponav.io import write_native
from mponav.sim import simulate


def _repeat_csv(src: Path, dst: Path, times: int, period_s: float) -> int:
    """``src`` (a native CSV with ``t`` first) written ``times`` times with ``t`` shifted by
    ``period_s`` each time; returns the data rows."""
    lines = src.read_text().splitlines()
    head, rows = lines[0], lines[1:]
    parsed = [r.split(",", 1) for r in rows]
    with dst.open("w") as f:
        f.write(head + "\n")
        for k in range(times):
            off = k * period_s
            f.writelines(f"{float(t) + off:.6f},{rest}\n" for t, rest in parsed)
    return len(rows) * times


def _run(cmd: list[str]) -> tuple[float, float]:
    """(peak RSS MiB, wall s) of a child process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace") if p.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {err.strip()[-400:]}")
    return usage.ru_maxrss / 1024.0, wall  # ru_maxrss is in KiB on Linux


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", default="1,24", help="log lengths in whole hours")
    ap.add_argument("--method", default="ekf")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep the logs in DIR")
    a = ap.parse_args(argv)
    hours = sorted({int(h) for h in a.hours.split(",")})
    tmp = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="mponav-mem-"))
    try:
        base = tmp / "h1"
        if not (base / "imu.csv").is_file():
            write_native(simulate("car", seed=0, duration_s=3600.0), base, overwrite=True)
        # compile (or load) the kernels first: a compile inside a measured run adds LLVM's
        # few hundred MiB to its peak, which says nothing about the log's length
        warm = tmp / "warm"
        write_native(simulate("car", seed=0, duration_s=20.0), warm, overwrite=True)
        _run([sys.executable, "-m", "mponav", "-q", "run", str(warm), "--method", a.method,
              "--out", str(tmp / "warm.csv")])
        print(f"method {a.method}; simulated car hour repeated; peak RSS of `mponav run` "
              "(kernels compiled beforehand)")
        print(f"{'log':>6} {'IMU rows':>10} {'imu.csv MiB':>12} {'peak RSS MiB':>13} {'wall s':>8}")
        peaks = {}
        for h in hours:
            d = base if h == 1 else tmp / f"h{h}"
            if h != 1 and not (d / "imu.csv").is_file():
                d.mkdir(parents=True, exist_ok=True)
                for name in ("imu.csv", "mag.csv", "gps.csv"):
                    if (base / name).is_file():
                        _repeat_csv(base / name, d / name, h, 3600.0)
                if (base / "meta.json").is_file():
                    shutil.copy(base / "meta.json", d / "meta.json")
            rows = sum(1 for _ in (d / "imu.csv").open()) - 1
            size = (d / "imu.csv").stat().st_size / 2**20
            peak, wall = _run([sys.executable, "-m", "mponav", "-q", "run", str(d), "--method",
                               a.method, "--out", str(tmp / f"est{h}.csv")])
            peaks[h] = peak
            print(f"{h:>5}h {rows:>10} {size:>12.0f} {peak:>13.0f} {wall:>8.1f}", flush=True)
        if len(hours) > 1:
            lo, hi = hours[0], hours[-1]
            print(f"peak RSS {hi} h / {lo} h: {peaks[hi] / peaks[lo]:.2f}x (target < 2x)")
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
