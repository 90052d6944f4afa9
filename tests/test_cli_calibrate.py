"""``mponav calibrate`` and ``--mag-cal`` through the command line, in-process, with real
files (good and broken) and exit statuses."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from mponav.calibration import (
    EllipsoidCalibration,
    HardIronCalibration,
    HarmonicCalibration,
    load_calibration,
)
from mponav.cli.main import main

BROAD = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"


@pytest.fixture(scope="module")
def car_dir(tmp_path_factory):
    """The 300 s simulated car (hard and soft iron) as a native log folder."""
    from mponav.io import write_native
    from mponav.sim import simulate

    root = tmp_path_factory.mktemp("cal")
    log = simulate("car", seed=0, duration_s=300.0)
    write_native(log, root / "car")
    write_native(log.slice_time(0.0, 100.0), root / "car100")  # covers < 180° of headings
    return root, log


def _run(capsys, *argv):
    rc = main([*map(str, argv)])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


@pytest.mark.parametrize("reference", ["gps-course", "reference"])
def test_harmonic_from_gps_course_and_reference(car_dir, capsys, tmp_path, reference):
    root, log = car_dir
    out_file = tmp_path / "h.json"
    rc, out, err = _run(capsys, "calibrate", root / "car", "--method", "harmonic",
                        "--reference", reference, "--out", out_file)
    assert rc == 0, err
    assert "fit residual RMS" in out and "coverage" in out and f"wrote {out_file}" in err
    cal = load_calibration(out_file)
    assert isinstance(cal, HarmonicCalibration) and cal.n_samples > 1000
    doc = json.loads(out_file.read_text())
    assert doc["method"] == "harmonic" and doc["units"]["angles"] == "rad"
    assert doc["fit"]["reference"] == reference
    assert doc["fit"]["declination_rad"] == pytest.approx(log.meta["declination_rad"], abs=1e-12)
    assert doc["data_span"]["t_start"] >= 0 and doc["data_span"]["t_end"] <= 300.0
    assert doc["quality"]["rms_residual"] < math.radians(2.0)


def test_vector_methods_write_files_with_quality(car_dir, capsys, tmp_path):
    root, _ = car_dir
    for method, cls in (("ellipsoid", EllipsoidCalibration), ("hard-iron", HardIronCalibration)):
        f = tmp_path / f"{method}.json"
        rc, out, err = _run(capsys, "calibrate", root / "car", "--method", method, "--out", f)
        assert rc == 0, err
        assert "planar data" in out and "norm residual RMS" in out  # a car barely tilts
        assert isinstance(load_calibration(f), cls)
        doc = json.loads(f.read_text())
        assert doc["quality"]["planar"] is True and doc["fit"]["mode"] == "auto"


def test_refusals_exit_2_with_the_reason_and_write_nothing(car_dir, capsys, tmp_path):
    root, _ = car_dir
    f = tmp_path / "never.json"
    rc, _, err = _run(capsys, "calibrate", root / "car100", "--method", "harmonic", "--out", f)
    assert rc == 2 and "calibration refused" in err and "cover" in err
    assert not f.exists()
    # a full ellipsoid fit of planar data is refused, not invented
    rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "ellipsoid", "--mode", "full",
                      "--out", f)
    assert rc == 2 and "planar" in err and not f.exists()
    # options that do not belong together
    rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "ellipsoid",
                      "--reference", "gps-course", "--out", f)
    assert rc == 2 and "--reference" in err
    rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "harmonic",
                      "--reference", "known-headings", "--out", f)
    assert rc == 2 and "--headings" in err
    rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "magic", "--out", f)
    assert rc == 2
    rc, _, err = _run(capsys, "calibrate", tmp_path / "absent", "--method", "harmonic", "--out", f)
    assert rc == 2 and "no such file" in err


def test_log_without_magnetometer_or_with_nan_magnetometer(car_dir, capsys, tmp_path):
    root, _ = car_dir
    no_mag = tmp_path / "nomag"
    shutil.copytree(root / "car100", no_mag)
    (no_mag / "mag.csv").unlink()
    f = tmp_path / "c.json"
    rc, _, err = _run(capsys, "calibrate", no_mag, "--method", "hard-iron", "--out", f)
    assert rc == 2 and "magnetometer" in err
    # every magnetometer value NaN: refused (by the reader or the fit), never a file
    nan_mag = tmp_path / "nanmag"
    shutil.copytree(root / "car100", nan_mag)
    lines = (nan_mag / "mag.csv").read_text().splitlines()
    rows = [f"{ln.split(',')[0]},nan,nan,nan" for ln in lines[1:]]
    (nan_mag / "mag.csv").write_text("\n".join([lines[0], *rows]) + "\n")
    rc, _, err = _run(capsys, "calibrate", nan_mag, "--method", "ellipsoid", "--out", f)
    assert rc == 2 and not f.exists()


def _headings_file(path, log, times, magnetic=False):
    yaw = log.reference.euler()[:, 2]
    psi = np.interp(times, log.reference.t, np.unwrap(yaw))
    col = "t,magnetic_heading_deg" if magnetic else "t,heading_deg"
    if magnetic:
        psi = psi - log.meta["declination_rad"]
    rows = [f"{t:.3f},{math.degrees(p):.6f}" for t, p in zip(times, psi)]
    path.write_text("\n".join(["# known swing headings", col, *rows]) + "\n")
    return path


def test_known_headings_file(car_dir, capsys, tmp_path):
    root, log = car_dir
    times = np.arange(20.0, 290.0, 2.0)
    results = []
    for magnetic in (False, True):
        hf = _headings_file(tmp_path / f"h{magnetic}.csv", log, times, magnetic)
        f = tmp_path / f"k{magnetic}.json"
        rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "harmonic",
                            "--reference", "known-headings", "--headings", hf, "--out", f)
        assert rc == 0, err
        doc = json.loads(f.read_text())
        assert doc["fit"]["headings"] == ("magnetic" if magnetic else "true")
        results.append(load_calibration(f).coefficients)
    # true headings minus the declination and magnetic headings give the same fit
    np.testing.assert_allclose(results[0], results[1], atol=1e-6)
    bad = {
        "header.csv": "time,deg\n1,2\n",
        "number.csv": "t,heading_deg\n1,north\n",
        "empty.csv": "# nothing\n",
        "rows.csv": "t,heading_deg\n",
    }
    for name, text in bad.items():
        hf = tmp_path / name
        hf.write_text(text)
        rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "harmonic", "--reference",
                          "known-headings", "--headings", hf, "--out", tmp_path / "x.json")
        assert rc == 2 and name in err, (name, err)
    rc, _, err = _run(capsys, "calibrate", root / "car", "--method", "harmonic", "--reference",
                      "known-headings", "--headings", tmp_path / "absent.csv", "--out", tmp_path / "x.json")
    assert rc == 2 and "absent.csv" in err


def _yaw_mae(json_file, method="ekf"):
    return json.loads(Path(json_file).read_text())["methods"][method]["yaw"]["mae_deg"]


def test_compare_with_calibration_file_and_online(car_dir, capsys, tmp_path):
    root, _ = car_dir
    f = tmp_path / "h.json"
    assert _run(capsys, "calibrate", root / "car", "--method", "harmonic", "--out", f)[0] == 0
    runs = {"none": [], "file": ["--mag-cal", f], "online": ["--mag-cal", "online-harmonic"]}
    mae = {}
    for name, extra in runs.items():
        j = tmp_path / f"{name}.json"
        rc, _, err = _run(capsys, "compare", root / "car", "--methods", "ekf", "--json", j, *extra)
        assert rc == 0, err
        mae[name] = _yaw_mae(j)
        if name == "online":
            assert "online harmonic calibration" in err
        if name == "file":
            assert "harmonic heading calibration applied" in err
    assert mae["file"] * 3 <= mae["none"], mae
    rc, _, err = _run(capsys, "run", root / "car100", "--method", "ekf", "--out", tmp_path / "o.csv",
                      "--mag-cal", "online-harmonic")
    assert rc == 0 and "never fitted" in err  # 100 s: the guard refuses, says why


def test_broken_calibration_files_exit_2(car_dir, capsys, tmp_path):
    root, _ = car_dir
    good = tmp_path / "good.json"
    assert _run(capsys, "calibrate", root / "car", "--method", "ellipsoid", "--out", good)[0] == 0
    doc = json.loads(good.read_text())
    cases = {"version.json": {**doc, "version": 7}, "units.json": {**doc, "units": {"mag": "nT", "angles": "rad"}}}
    for name, bad in cases.items():
        p = tmp_path / name
        p.write_text(json.dumps(bad))
        rc, _, err = _run(capsys, "compare", root / "car100", "--methods", "ekf", "--mag-cal", p)
        assert rc == 2 and name in err, err
    (tmp_path / "trunc.json").write_text(good.read_text()[:40])
    rc, _, err = _run(capsys, "run", root / "car100", "--method", "ekf", "--out", tmp_path / "o.csv",
                      "--mag-cal", tmp_path / "trunc.json")
    assert rc == 2 and "trunc.json" in err


@pytest.mark.slow  # about 10 s: two 47 000-sample robust ellipsoid fits
@pytest.mark.skipif(not BROAD.is_dir(), reason=f"BROAD trials not found in {BROAD}")
def test_broad_attached_magnet_trials(capsys, tmp_path):
    t32 = BROAD / "32_disturbed_attached_magnet_1cm.mat"
    t35 = BROAD / "35_disturbed_attached_magnet_4cm.mat"
    if not (t32.exists() and t35.exists()):
        pytest.skip(f"BROAD trials 32/35 not in {BROAD}")
    rc, out, err = _run(capsys, "calibrate", t32, "--method", "ellipsoid", "--out", tmp_path / "32.json")
    assert rc == 0, err
    assert isinstance(load_calibration(tmp_path / "32.json"), EllipsoidCalibration)
    # trial 35's samples do not determine a plausible ellipsoid: refused with the reason
    rc, _, err = _run(capsys, "calibrate", t35, "--method", "ellipsoid", "--out", tmp_path / "35.json")
    assert rc == 2 and "axis ratio" in err and not (tmp_path / "35.json").exists()
    assert "trimmed as outliers" in out  # the magnet is on for 70 s of 167 s
    # BROAD has no GPS: the GPS-course reference is refused
    rc, _, err = _run(capsys, "calibrate", t32, "--method", "harmonic", "--out", tmp_path / "h.json")
    assert rc == 2 and "GPS" in err
    # the optical reference gives pairs, but a hand-held sensor with a magnet on part of the
    # time has no heading-only error: the residual guard refuses
    rc, _, err = _run(capsys, "calibrate", t32, "--method", "harmonic", "--reference", "reference",
                      "--out", tmp_path / "h.json")
    assert rc == 2 and "residual RMS" in err and not (tmp_path / "h.json").exists()
