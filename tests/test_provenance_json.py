"""The provenance block and the per-method notes of ``compare --json``, ``sweep --json`` and
``bench --json``; ``sweep`` and ``bench`` on Dask (``--scheduler local``) give the numbers of
the serial run."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import re

import numpy as np
import pytest

from mponav._version import __version__
from mponav.cli.main import main

HEX64 = re.compile(r"[0-9a-f]{64}")


def _strict(path):
    """The JSON file, refusing NaN / Infinity (strict JSON)."""
    def bad(x):
        raise ValueError(f"not strict JSON: {x}")

    return json.loads(path.read_text(), parse_constant=bad)


@pytest.fixture(scope="module")
def car_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("prov") / "car"
    assert main(["-q", "simulate", "car", "--out", str(out), "--duration", "20"]) == 0
    return out


def _check_provenance(p: dict, methods, files=None):
    assert p["mponav_version"] == __version__
    assert isinstance(p["command_line"], list) and p["command_line"]
    assert dt.datetime.fromisoformat(p["date_utc"]).tzinfo is not None
    assert p["versions"]["numpy"] == np.__version__ and p["versions"]["python"]
    assert set(p["parameters"]["methods"]) == set(methods)
    assert p["data_files"], "no data file checksums"
    for f in p["data_files"]:
        assert HEX64.fullmatch(f["sha256"]) and f["bytes"] > 0
    if files is not None:
        assert [f["path"] for f in p["data_files"]] == files


def test_compare_json_has_provenance_and_notes_per_method(car_dir, tmp_path, capsys):
    out = tmp_path / "cmp.json"
    rc = main(["compare", str(car_dir), "--methods", "ekf,mpo", "--json", str(out),
               "--param", "acc_lowpass_s=1.5"])
    err = capsys.readouterr().err
    assert rc == 0, err
    rep = _strict(out)
    p = rep["provenance"]
    _check_provenance(p, ["ekf", "mpo"])
    ekf, mpo = p["parameters"]["methods"]["ekf"], p["parameters"]["methods"]["mpo"]
    # every parameter as it ran: the override, the defaults, the MPO's nested AHRS part
    assert ekf["acc_lowpass_s"] == 1.5 and "gyro_arw_rad_sqrt_s" in ekf
    assert {"horizon_s", "n_terms"} <= set(mpo) and mpo["ahrs"]["acc_lowpass_s"] == 1.5
    assert ekf["declination_rad"] == "nan"  # from the log at run time, as `mponav params`
    assert p["parameters"]["selection"]["overrides"]["ekf"] == {"acc_lowpass_s": 1.5}
    # the log folder's files, each with its checksum
    imu = next(f for f in p["data_files"] if f["path"].endswith("imu.csv"))
    assert imu["sha256"] == hashlib.sha256((car_dir / "imu.csv").read_bytes()).hexdigest()
    # notes: the old top-level list, and each method's own
    assert isinstance(rep["notes"], list) and rep["notes"]
    for m in ("ekf", "mpo"):
        own = rep["methods"][m]["notes"]
        assert isinstance(own, list) and own and all(isinstance(n, str) for n in own)
    assert any("declination" in n for n in rep["methods"]["mpo"]["notes"])


SWEEP = ["--horizons", "2", "--terms", "3,6"]


def _accuracy(row: dict) -> dict:
    """A sweep row without its run times."""
    return {k: v for k, v in row.items() if k not in ("runtime_s", "us_per_sample", "gain_seconds")}


def test_sweep_on_dask_gives_the_serial_numbers_and_provenance(car_dir, tmp_path, capsys):
    pytest.importorskip("distributed")
    reps = {}
    for sched in ("none", "local"):
        out = tmp_path / f"sweep-{sched}.json"
        rc = main(["-q", "sweep", str(car_dir), *SWEEP, "--scheduler", sched,
                   "--json", str(out)])
        assert rc == 0, capsys.readouterr().err
        reps[sched] = _strict(out)
    serial, dask = reps["none"], reps["local"]
    assert len(serial["rows"]) == 2
    assert [_accuracy(r) for r in serial["rows"]] == [_accuracy(r) for r in dask["rows"]]
    assert _accuracy(serial["baseline_row"]) == _accuracy(dask["baseline_row"])
    assert serial["warnings"] == dask["warnings"]
    for rep in (serial, dask):
        p = rep["provenance"]
        _check_provenance(p, ["mpo", "ekf"])
        assert p["parameters"]["swept"] == {"method": "mpo", "horizon_s": [2.0],
                                            "n_terms": [3, 6]}
        assert "selection" in p["parameters"]
    assert serial["provenance"]["execution"].startswith("serial")
    assert "Dask" in dask["provenance"]["execution"]


def test_bench_json_has_provenance_and_notes_per_method(tmp_path, capsys):
    from mponav.errors import ConfigError, LogFormatError
    from mponav.evaluation.bench import bench_items

    try:
        ((trial, path, _),) = bench_items("broad", trials=[1])
    except (LogFormatError, ConfigError) as exc:  # no data directory, or no trial 1 in it
        pytest.skip(f"BROAD trial 1 is not available: {exc}")
    out = tmp_path / "bench.json"
    rc = main(["-q", "bench", "broad", "--trials", "1", "--methods", "ekf", "--json", str(out)])
    assert rc == 0, capsys.readouterr().err
    res = _strict(out)
    p = res["provenance"]
    _check_provenance(p, ["ekf"], files=[f"broad/{path.name}"])
    assert p["data_files"][0]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert "gyro_arw_rad_sqrt_s" in p["parameters"]["methods"]["ekf"]
    assert p["execution"].startswith("serial")
    own = res["method_notes"]["ekf"]
    assert isinstance(own, list) and own
    assert res["trials"][trial]["ekf"]["notes"] == own  # one trial
    assert isinstance(res["notes"], list)


def test_bench_on_dask_gives_the_serial_numbers():
    pytest.importorskip("distributed")
    from mponav.errors import ConfigError, LogFormatError
    from mponav.evaluation.bench import bench_items, run_bench
    from mponav.evaluation.executor import make_executor

    try:
        bench_items("broad", trials=[1])
    except (LogFormatError, ConfigError) as exc:
        pytest.skip(f"BROAD trial 1 not in the data directory: {exc}")
    kw = {"methods": ["ekf", "mpo"], "trials": [1], "profile": "auto"}
    serial = run_bench("broad", **kw)
    with make_executor("local", n_workers=2, progress=False) as ex:
        dask = run_bench("broad", executor=ex, **kw)

    def numbers(res):
        return {t: {m: {k: v for k, v in r.items() if k != "runtime_s"} for m, r in row.items()}
                for t, row in res["trials"].items()}

    assert numbers(serial) == numbers(dask)
    assert serial["mean"] == dask["mean"] and serial["samples"] == dask["samples"]
    assert serial["notes"] == dask["notes"] and serial["method_notes"] == dask["method_notes"]
