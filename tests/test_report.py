"""``mponav report --quick``: the JSON it writes, serial against Dask, and its HTML."""

from __future__ import annotations

import base64
import json
import math
import re

import numpy as np
import pytest

from mponav.cli.main import main
from mponav.evaluation.executor import make_executor
from mponav.evaluation.paired import paired_stats, verdict

SEEDS = 3

#: result keys that measure the machine, not the estimate (they differ between any two runs)
_MACHINE = {"provenance", "timing_s", "executor", "executor_note", "speed", "runtime_s",
            "us_per_sample", "gain_seconds", "settings"}


def _numbers(x, path=""):
    """Every leaf of the results, by path, leaving out what measures the machine."""
    if isinstance(x, dict):
        for k, v in x.items():
            if k not in _MACHINE:
                yield from _numbers(v, f"{path}/{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _numbers(v, f"{path}[{i}]")
    else:
        yield path, x


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """One quick report run serially, one on a local Dask cluster of two workers."""
    pytest.importorskip("distributed", reason="Dask (mponav[cluster]) is not installed")
    out = {}
    for sched in ("none", "local"):
        d = tmp_path_factory.mktemp(f"report-{sched}")
        argv = ["-q", "report", "--quick", "--seeds", str(SEEDS), "--out", str(d),
                "--scheduler", sched]
        if sched == "local":
            argv += ["--workers", "2"]
        assert main(argv) == 0
        out[sched] = (d, json.loads((d / "results.json").read_text()))
    return out


def test_report_json_has_the_seeds_the_p_values_and_the_provenance(reports):
    _d, r = reports["local"]
    sp = r["spread"]
    assert sp["seeds"] == list(range(SEEDS))
    for sc in ("car", "flight"):
        assert len(sp["per_seed"][sc]) >= SEEDS
        block = sp["paired"][sc]["mpo-ekf"]
        for a in ("roll", "pitch", "yaw"):
            s = block[a]
            assert s["n"] == SEEDS
            assert 0.0 <= s["p_wilcoxon"] <= 1.0 and 0.0 <= s["p_t"] <= 1.0
            assert s["verdict"] in ("MPO better", "MPO worse", "no significant difference",
                                    "too few pairs")
            # the summary and the per-seed numbers agree
            mpo = [x["methods"]["mpo"][a] for x in sp["per_seed"][sc]]
            assert s["mean_b"] == pytest.approx(np.mean(mpo), rel=1e-12)
    p = r["provenance"]
    assert p["mponav_version"] and p["date_utc"].startswith("20")
    assert p["command_line"][:2] == ["mponav", "-q"] and "report" in p["command_line"]
    assert p["versions"]["numpy"] and p["versions"]["numba"]
    assert "ekf" in p["parameters"]["methods"] and "mpo" in p["parameters"]["methods"]
    for f in p["data_files"]:
        assert re.fullmatch(r"[0-9a-f]{64}", f["sha256"]) and f["bytes"] > 0
    # every section is there, and the paper's tables carry mean and std per angle
    for sec in ("paper", "table4", "magcal", "real", "ins", "speed"):
        assert sec in r
    car = r["paper"]["tables"]["car"]["methods"]
    assert set(car) >= {"ekf", "mpo", "mpo-paper"}
    assert all(car[m][a]["std_deg"] >= 0 for m in car for a in ("roll", "pitch", "yaw"))
    assert r["ins"]["paired"] and r["speed"]["rates"]["ekf"]["samples_per_s"] > 0


def test_dask_and_serial_reports_give_the_same_numbers(reports):
    a = dict(_numbers(reports["none"][1]))
    b = dict(_numbers(reports["local"][1]))
    assert a.keys() == b.keys()
    diff = [k for k in a if a[k] != b[k]]
    assert not diff, f"{len(diff)} numbers differ, e.g. {diff[:5]}"
    assert len(a) > 500  # the comparison covered the results, not an empty shell
    assert reports["local"][1]["executor"].startswith("local Dask cluster, 2 worker")
    assert reports["none"][1]["executor"].startswith("serial")


def test_report_html_is_self_contained_with_every_figure(reports):
    d, _r = reports["local"]
    page = (d / "report.html").read_text()
    figures = sorted(p.name for p in (d / "figures").glob("*.png"))
    assert len(figures) >= 10
    imgs = re.findall(r"<img src='([^']*)'", page)
    assert len(imgs) == len(figures)
    for src in imgs:  # every image inline, and a real PNG
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing to fetch: no script, no external stylesheet, no http(s) reference
    assert "<script" not in page and "<link" not in page
    assert not re.search(r"(src|href)=['\"]https?:", page)
    md = (d / "report.md").read_text()
    for name in figures:
        assert f"](figures/{name})" in md
    assert "MPO" in md and "p Wilcoxon" in md


def _power(x, y):
    return x ** y


def _root(x):
    return math.sqrt(x)


def test_executor_map_keeps_order_and_raises_a_task_error():
    ex = make_executor("none", progress=False)
    assert ex.map(_power, [{"x": 2, "y": k} for k in range(5)]) == [1, 2, 4, 8, 16]
    with pytest.raises(ValueError):
        ex.map(_root, [{"x": 4}, {"x": -1}])


def test_paired_stats_closed_forms():
    a = np.arange(1.0, 11.0)
    s = paired_stats(a, a + 1.0, boot=200)
    assert s["n"] == 10 and s["diff"] == pytest.approx(1.0) and s["b_better"] == 0
    assert s["diff_lo"] == pytest.approx(1.0) and s["diff_hi"] == pytest.approx(1.0)
    assert s["ratio"] == pytest.approx(6.5 / 5.5)
    assert s["p_wilcoxon"] < 0.01 and verdict(s) == "MPO worse"
    s = paired_stats(a, a - 0.5, boot=200)
    assert verdict(s) == "MPO better"
    rng = np.random.default_rng(0)
    x = rng.normal(5, 1, 40)
    s = paired_stats(x, x + np.abs(rng.normal(0, 1e-3, 40)) * np.tile([1.0, -1.0], 20), boot=200)
    assert verdict(s) == "no significant difference"
    s = paired_stats([1.0, np.nan, 3.0], [2.0, 5.0, np.nan])
    assert s["n"] == 1 and s["dropped"] == 2 and verdict(s) == "too few pairs"
    assert paired_stats(a, a)["p_wilcoxon"] == 1.0  # no difference at all


def test_report_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["report", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "--seeds must be >= 1" in capsys.readouterr().err
    (tmp_path / "a-file").write_text("x")
    assert main(["report", "--quick", "--out", str(tmp_path / "a-file")]) == 2  # before any run
    assert "exists and is not a folder" in capsys.readouterr().err
    pytest.importorskip("distributed")
    code = main(["report", "--quick", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "cannot reach the Dask scheduler" in err and "Traceback" not in err


def test_report_without_a_data_directory_says_so(monkeypatch, tmp_path):
    """A fresh checkout (CI) has no data directory: the real-data section says so and the
    rest of the report is written; a --data that does not exist is an error."""
    from mponav.evaluation.report_build import ReportSettings, build_report, write_report
    from mponav.io import datadir

    monkeypatch.delenv(datadir.ENV_VAR, raising=False)
    monkeypatch.setattr(datadir, "_project_root", lambda: tmp_path / "checkout")
    tiny = ReportSettings(seeds=2, paper_duration_s=20.0, seed_duration_s=20.0,
                          spread_scenarios=("car",), sweep_horizons=(2.0,), sweep_terms=(3,),
                          sweep_duration_s=10.0, ins_scenarios=("car",), ins_duration_s=30.0,
                          ins_outage=(15.0, 20.0), ins_variants=("default",),
                          speed_samples=2000, real_quick=True, peers=(), speed_methods=("ekf",),
                          quick=True)
    ex = make_executor("none", progress=False)
    results, series = build_report(tiny, ex, log=lambda *_: None)
    assert results["real"]["data_dir"] is None and "no data directory" in results["real"]["no_data"]
    assert results["real"]["logs"] == [] and results["provenance"]["data_files"] == []
    write_report(results, series, tmp_path / "out")
    md = (tmp_path / "out" / "report.md").read_text()
    assert "No real data: no data directory" in md
    json.loads((tmp_path / "out" / "results.json").read_text())  # strict JSON
    assert main(["report", "--quick", "--data", str(tmp_path / "nowhere"), "--out",
                 str(tmp_path / "o2")]) == 2
