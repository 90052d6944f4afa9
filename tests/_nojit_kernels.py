"""Every kernel run as plain Python and NumPy, with no compiled code: the reference of
``tests/test_nojit_reference.py``.

Run as a script with ``NUMBA_DISABLE_JIT=1`` in the environment: numba then hands back the
decorated functions themselves, so every ``@njit`` kernel (AHRS EKF, MPO, INS EKF, INS MPO,
the strapdown, the gain design) runs in the interpreter on NumPy arrays.  The script checks
that no compiled dispatcher is left in any loaded ``mponav`` module, then writes
:func:`kernel_outputs` to the ``.npz`` given.  The test imports the same function and runs
it compiled.

    NUMBA_DISABLE_JIT=1 python tests/_nojit_kernels.py OUT.npz
"""

from __future__ import annotations

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np

#: (scenario, seed, duration s): short varied drives with every stream
LOGS = (("car", 3, 15.0), ("multirotor", 1, 12.0), ("flight", 2, 12.0))
METHODS = ("ekf", "mpo", "mpo-paper", "ins-ekf", "ins-mpo")


def kernel_outputs() -> dict:
    """Every method's estimate (attitude, biases, covariance diagonal, position, velocity)
    on :data:`LOGS`, and a strapdown run over the car's IMU, as named arrays."""
    from mponav.estimators import make_estimator
    from mponav.models.strapdown import make_nav, strapdown_run
    from mponav.sim import simulate

    out = {}
    for scenario, seed, duration in LOGS:
        log = simulate(scenario, seed=seed, duration_s=duration, vary_trajectory=True)
        for method in METHODS:
            est = make_estimator(method).run(log)
            key = f"{scenario}/{method}"
            out[f"{key}/q_wxyz"] = est.q_wxyz
            for name, v in est.extra.items():
                a = np.asarray(v)
                if a.dtype.kind == "f" and a.shape[:1] == (len(est.t),):
                    out[f"{key}/{name}"] = a
        if scenario == "car":
            r = log.reference
            nav0 = make_nav(r.lat[0], r.lon[0], r.alt[0], r.v_n[0], r.q_wxyz[0])
            out["car/strapdown"] = strapdown_run(nav0, log.imu.t, log.imu.gyr_b, log.imu.acc_b)
    return out


def compiled_dispatchers() -> list[str]:
    """Names of the compiled numba dispatchers in the loaded ``mponav`` modules."""
    from numba.core.dispatcher import Dispatcher

    found = []
    for name, mod in list(sys.modules.items()):
        if name == "mponav" or name.startswith("mponav."):
            found += [f"{name}.{k}" for k, v in vars(mod).items() if isinstance(v, Dispatcher)]
    return found


def main(path: str) -> int:
    import numba

    if not numba.config.DISABLE_JIT:
        print("set NUMBA_DISABLE_JIT=1: this script is the no-compiled-code reference",
              file=sys.stderr)
        return 2
    out = kernel_outputs()
    left = compiled_dispatchers()
    if left:
        print(f"compiled dispatchers left: {left[:5]}", file=sys.stderr)
        return 3
    np.savez(path, **out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
