"""The compiled kernels against the same kernels run as plain Python and NumPy.

``tests/_nojit_kernels.py`` runs every estimator (``ekf``, ``mpo``, ``mpo-paper``,
``ins-ekf``, ``ins-mpo``) and the strapdown with ``NUMBA_DISABLE_JIT=1`` in a subprocess,
where no compiled code exists (the script checks that no numba dispatcher is left in any
mponav module); this test runs the same function compiled and compares every array.  It
catches what compilation changes (typing, integer or float semantics, a stale on-disk
cache holding an old callee or constant), which the dense references of the EKF
(``ekf_reference_run``) and the strapdown (``strapdown_reference``) do not.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _nojit_kernels import METHODS, kernel_outputs

#: Largest difference accepted (arrays in SI units; metres for ``alt`` and the strapdown's
#: altitude column): rounding only.  Measured on the first run: at most 4.4e-16, and 45 of
#: the 67 arrays bit-identical.
ATOL = {"alt": 1e-9, "strapdown": 1e-9}
ATOL_DEFAULT = 1e-12


@pytest.fixture(scope="module")
def nojit(tmp_path_factory):
    path = tmp_path_factory.mktemp("nojit") / "out.npz"
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    res = subprocess.run([sys.executable, str(HERE / "_nojit_kernels.py"), str(path)], env=env,
                         capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def compiled():
    return kernel_outputs()


def test_every_method_and_the_strapdown_are_covered(nojit, compiled):
    assert set(nojit) == set(compiled)
    for method in METHODS:
        assert f"car/{method}/q_wxyz" in nojit
    assert {"car/ins-ekf/lat", "car/ins-mpo/v_n", "car/ekf/gyro_bias_b", "car/strapdown"} <= set(nojit)


def test_compiled_kernels_equal_the_plain_python_run(nojit, compiled):
    worst = {}
    for key, ref in nojit.items():
        got = compiled[key]
        assert got.shape == ref.shape, key
        assert np.array_equal(np.isnan(got), np.isnan(ref)), key
        d = float(np.nanmax(np.abs(got - ref))) if ref.size else 0.0
        field = key.rsplit("/", 1)[-1]
        worst[key] = d
        assert d <= ATOL.get(field, ATOL_DEFAULT), (key, d)
    assert max(worst.values()) < 1e-9


def test_the_reference_script_refuses_to_run_compiled(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    res = subprocess.run([sys.executable, str(HERE / "_nojit_kernels.py"), str(tmp_path / "x.npz")],
                         env=env, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 2 and "NUMBA_DISABLE_JIT" in res.stderr
