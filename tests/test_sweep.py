"""``mponav sweep``: the paper's Table 4 (MPO per horizon and number of Kautz terms beside
the EKF) on a simulated log, and its refusals."""

import json

import numpy as np
import pytest

from mponav.cli import main as cli
from mponav.evaluation.sweep import run_sweep
from mponav.io import write_native


@pytest.fixture(scope="module")
def car_dir(tmp_path_factory, short_car):
    return write_native(short_car.slice_time(0, 12.0), tmp_path_factory.mktemp("sw") / "log")


def test_sweep_rows_match_single_runs(short_car):
    """Each row is exactly the MPO run with that (Tp, N): the sweep adds no noise of its own."""
    from mponav.estimators import make_estimator
    from mponav.evaluation.metrics import attitude_metrics

    log = short_car.slice_time(0, 12.0)
    rep = run_sweep(log, [2.0, 4.0], [3, 6])
    assert [(r["horizon_s"], r["n_terms"]) for r in rep["rows"]] == [(2, 3), (2, 6), (4, 3), (4, 6)]
    one = attitude_metrics(make_estimator("mpo", horizon_s=4.0, n_terms=3).run(log), log.reference)
    assert rep["rows"][2]["yaw"]["mae_deg"] == pytest.approx(one["yaw"]["mae_deg"], rel=1e-12)
    assert rep["baseline_row"] is not None and rep["baseline"] == "ekf"
    assert all(r["us_per_sample"] > 0 and r["gain_recomputations"] >= 1 for r in rep["rows"])


def test_sweep_cli_table_and_json(capsys, tmp_path, car_dir):
    out_json = tmp_path / "sweep.json"
    code = cli.main(["sweep", str(car_dir), "--horizons", "2", "--terms", "4,8",
                     "--json", str(out_json)])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "µs/sample" in out and "ekf" in out and out.count("\n") >= 6
    rep = json.loads(out_json.read_text())
    assert len(rep["rows"]) == 2 and np.isfinite(rep["rows"][0]["roll"]["mae_deg"])


@pytest.mark.parametrize("args, words", [
    (["--horizons", "0,2"], "horizons"),
    (["--horizons", "two"], "horizons"),
    (["--terms", "0"], "terms"),
    (["--method", "ekf"], "method"),
])
def test_sweep_rejects_bad_options(capsys, car_dir, args, words):
    code = cli.main(["sweep", str(car_dir), *args])
    _, err = capsys.readouterr()
    assert code == 2 and words in err and "Traceback" not in err


def test_sweep_needs_a_reference(capsys, tmp_path, short_car):
    import copy

    log = copy.copy(short_car.slice_time(0, 5.0))
    log.reference = None
    d = write_native(log, tmp_path / "noref")
    code = cli.main(["sweep", str(d)])
    _, err = capsys.readouterr()
    assert code == 2 and "no reference" in err and "Traceback" not in err
