"""AHRS throughput: samples per second of the EKF and the MPO, batch and streaming.

Prints figures; it is not a test.  The log is the simulated flight stretched to
100 000 IMU samples (100 Hz, 1000 s).  Kernels are compiled (and cached) by a warm-up run
first, so the figures are the steady-state cost.  VQF's ``updateBatch`` runs on the same
samples in the same process, first, as the yardstick (the ratios are printed).  Compare ratios within one run: shared
machines are noisy.

    python3 benchmarks/bench_ahrs.py [--samples N] [--stream-samples N]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as the command line does: the matrices are tiny

import argparse
import time
import warnings

import numpy as np

from mponav.estimators import make_estimator
from mponav.sim import simulate


def streaming_rate(name, log, n):
    est = make_estimator(name)
    if name == "mpo":
        est.reset(imu_dt_s=0.01, mag_dt_s=0.02, gps_dt_s=1.0)
    t, gyr, acc = log.imu.t[:n], log.imu.gyr_b, log.imu.acc_b
    mag_hi = np.searchsorted(log.mag.t, t, side="right")
    gps_hi = np.searchsorted(log.gps.t, t, side="right")
    gps = np.column_stack([log.gps.t, log.gps.v_n])
    t0 = time.perf_counter()
    for k in range(n):
        lo = mag_hi[k - 1] if k else 0
        glo = gps_hi[k - 1] if k else 0
        est.step(t[k], gyr[k], acc[k],
                 log.mag.mag_b[lo:mag_hi[k]] if mag_hi[k] > lo else None,
                 gps[glo:gps_hi[k]] if gps_hi[k] > glo else None)
    return n / (time.perf_counter() - t0)


def vqf_rate(log, repeats=3):
    """VQF's ``updateBatch`` (6D, gyro and accelerometer) on the same IMU samples, median
    of ``repeats``; None when vqf is not installed."""
    try:
        import vqf
    except ImportError:
        return None
    gyr = np.ascontiguousarray(log.imu.gyr_b, dtype=float)
    acc = np.ascontiguousarray(log.imu.acc_b, dtype=float)
    dt = float(np.median(np.diff(log.imu.t)))
    times = []
    for _ in range(repeats):
        f = vqf.VQF(dt)
        t0 = time.perf_counter()
        f.updateBatch(gyr, acc)
        times.append(time.perf_counter() - t0)
    return len(gyr) / float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--stream-samples", type=int, default=20_000)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    log = simulate("flight", seed=0, duration_s=args.samples / 100.0)
    n = len(log.imu)
    print(f"log: simulated flight, {n} IMU samples at 100 Hz, mag 50 Hz, GPS 1 Hz")
    ref = vqf_rate(log)
    if ref is not None:
        print(f"vqf  updateBatch {ref:12,.0f} samples/s (6D, median of 3; the yardstick)")
    for name in ("ekf", "mpo"):
        make_estimator(name).run(log.slice_time(0, 20.0))  # compile / load the cache
        times = []
        for _ in range(3):
            est = make_estimator(name).run(log)
            times.append(est.runtime_s)
        extra = ""
        if name == "mpo":
            extra = (f"  gain recomputations {est.info['gain_recomputations']}, "
                     f"{est.info['gain_seconds']:.2f} s in observer_gain")
        rate = n / np.median(times)
        vs = f", {rate / ref:.3f}x VQF" if ref else ""
        print(f"{name:4s} batch     {rate:12,.0f} samples/s (median of 3{vs}){extra}")
        print(f"{name:4s} streaming {streaming_rate(name, log, args.stream_samples):12,.0f} samples/s "
              f"(first {args.stream_samples} samples, one step() call each)")


if __name__ == "__main__":
    main()
