"""Cost of one MPO gain computation for the AHRS size (n = 6 states, m = 4 outputs).

    python3 benchmarks/bench_observer_gain.py [--calls 300] [--horizon 2.0]

Prints the median wall time (time.perf_counter) of one call, for N = 5 and N = 10 terms
per channel, along each path a caller can take:

* ``default``      observer_gain with the dual-LQR poles computed inside (one CARE);
* ``poles``        observer_gain with precomputed poles (no CARE, alpha = 0);
* ``poles+alpha``  observer_gain with poles and P_lqr given, alpha > 0 (no CARE);
* ``low-level``    predictive_control_gain with prebuilt bases (no validation);
* ``care``         dual_lqr alone, for reference.

BLAS threads: small matrices are slower (and very noisy on a shared machine) with several
BLAS threads, so this script pins OpenBLAS/MKL/OpenMP to one thread unless the variables are
already set; the value used is printed.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from mponav.mpo import (
    IllConditionedOmegaWarning,
    dual_lqr,
    observer_gain,
    orthonormal_basis,
    predictive_control_gain,
)
from mponav.rotation import skew


def attitude_model(seed: int = 0):
    """Attitude error + gyro bias, accelerometer (3) + heading (1): ADIS16407-class noise."""
    rng = np.random.default_rng(seed)
    C = Rotation.random(random_state=rng).as_matrix()
    F = np.zeros((6, 6))
    F[:3, 3:] = -C
    H = np.zeros((4, 6))
    H[:3, :3] = C.T @ skew([0.0, 0.0, -9.81])
    H[3, :3] = [0.0, 0.0, 1.0]
    arw = np.deg2rad(2.0) / 60.0  # 2 °/√h
    bias_rw = 1e-4
    Q = np.diag([arw**2] * 3 + [bias_rw**2] * 3)
    R = np.diag([0.05**2] * 3 + [np.deg2rad(1.0) ** 2])
    return F, H, Q, R


def median_us(fn, calls: int) -> float:
    for _ in range(min(20, calls)):  # warm-up
        fn()
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts) * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--horizon", type=float, default=2.0)
    args = ap.parse_args()
    F, H, Q, R = attitude_model()
    P, poles = dual_lqr(F, H, Q, R)
    Tp, alpha = args.horizon, 0.1
    print(
        f"n=6 m=4 Tp={Tp} s, median of {args.calls} calls, "
        f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}"
    )
    warnings.simplefilter("ignore", IllConditionedOmegaWarning)  # expected at short Tp
    print(f"{'path':<14}{'N=5 [us]':>12}{'N=10 [us]':>12}")
    rows = {
        "default": lambda N: lambda: observer_gain(F, H, Q, R, horizon=Tp, n_terms=N),
        "poles": lambda N: lambda: observer_gain(F, H, Q, R, horizon=Tp, n_terms=N, poles=poles),
        "poles+alpha": lambda N: (
            lambda: observer_gain(
                F, H, Q, R, horizon=Tp, n_terms=N, poles=poles, alpha=alpha, P_lqr=P
            )
        ),
    }

    def low_level(N):
        bases = [orthonormal_basis(poles, N)] * 4
        return lambda: predictive_control_gain(F.T, H.T, Q, R, bases, horizon=Tp)

    rows["low-level"] = low_level
    for name, make in rows.items():
        t5, t10 = (median_us(make(N), args.calls) for N in (5, 10))
        print(f"{name:<14}{t5:>12.0f}{t10:>12.0f}")
    t = median_us(lambda: dual_lqr(F, H, Q, R), args.calls)
    print(f"{'care':<14}{t:>12.0f}{t:>12.0f}")
    _, info = observer_gain(F, H, Q, R, horizon=Tp, n_terms=10, return_info=True)
    print(
        f"N=10: {info['n_doublings']} doublings, cond_Omega={info['cond_Omega']:.3g}, "
        f"regularized={info['regularized']}"
    )


if __name__ == "__main__":
    main()
