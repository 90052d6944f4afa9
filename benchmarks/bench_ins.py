"""INS/GPS batch throughput: ``python3 benchmarks/bench_ins.py [--samples N]``.

Runs ``ins-ekf`` and ``ins-mpo`` on a simulated car log of N IMU samples (100 Hz, default
100 000 = 1000 s) after a warm-up run (numba compilation), timed with ``perf_counter``
around ``run``; prints samples per second and the ratio to VQF's ``updateBatch`` on the same samples.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mponav.estimators.ins_ekf import InsEkf
from mponav.estimators.ins_mpo import InsMpo
from mponav.sim import simulate

sys.path.insert(0, str(Path(__file__).parent))
from bench_ahrs import vqf_rate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    args = ap.parse_args(argv)
    log = simulate("car", seed=0, duration_s=args.samples / 100.0)
    warm = log.slice_time(0.0, 20.0)
    ref = vqf_rate(log)  # the same yardstick as bench_ahrs.py: VQF updateBatch, same samples
    if ref is not None:
        print(f"vqf      updateBatch on the same {len(log.imu)} samples: {ref:,.0f} samples/s")
    for cls in (InsEkf, InsMpo):
        cls().run(warm)  # compile
        t0 = time.perf_counter()
        est = cls().run(log)
        dt = time.perf_counter() - t0
        extra = ""
        if "gain_recomputations" in est.info:
            extra = (f", {est.info['gain_recomputations']} gain designs "
                     f"({est.info['gain_seconds']:.2f} s of it)")
        vs = f" ({len(log.imu) / dt / ref:.3f}x VQF)" if ref else ""
        print(f"{cls.name:8s} {len(log.imu)} samples in {dt:.3f} s: "
              f"{len(log.imu) / dt:,.0f} samples/s{vs}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
