import os

# one BLAS thread, as the command line uses (see mponav/cli/__init__.py): small matrices
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# a command-line test compiles the kernels in the run, as before: the short log's uncompiled
# first run and its background compile are tested on their own (tests/test_first_run.py)
os.environ.setdefault("MPONAV_UNCOMPILED_FIRST_RUN", "0")

import warnings

import pytest


@pytest.fixture(scope="session")
def short_car():
    """A 40 s simulated car log (fixed seed), shared by the estimator tests."""
    from mponav.sim import simulate

    return simulate("car", seed=1, duration_s=40.0)


@pytest.fixture(scope="session")
def sim_logs():
    """The full simulated car and flight logs the acceptance figures are quoted on."""
    from mponav.sim import simulate

    return {"car": simulate("car", seed=0), "flight": simulate("flight", seed=0)}


@pytest.fixture(autouse=True)
def _no_numba_perf_warnings():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is faster on contiguous arrays.*")
        yield
