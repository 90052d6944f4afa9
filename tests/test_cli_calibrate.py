"""``mponav calibrate`` and ``--mag-cal`` through the command line, in-process, with real
files (good and broken) and exit statuses."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from _datadir import in_data_dir  # the configured data directory

from mponav.calibration import (
    EllipsoidCalibration,
    HardIronCalibration,
    HarmonicCalibration,
    load_calibration,
)
from mponav.cli.main import main

BROAD = in_data_dir("broad")


@pytest.fixture(scope="module")
def car_dir(tmp_path_factory):
    """The 300 s simulated car (hard and soft iron) as a native log folder."""
    from mponav.io import write_native
    from mponav.sim import simulate

    root = tmp_path_factory.mktemp("cal")
    log = simulate("car", seed=0, duration_s=300.0)
    write_native(log, root / "car")
    write_native(log.slice_time(0.0, 100.0), root / "car100")  # covers < 180° of headings
    write_native(log.slice_time(0.0, 35.0), root / "car35")  # one heading (before any turn)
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
    # (the first 100 s now fit: their turns are used; 35 s of one heading cannot)
    rc, _, err = _run(capsys, "calibrate", root / "car35", "--method", "harmonic", "--out", f)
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


# ------------------------------------------ city drives: turns used, 3-term fallback (issue 13)


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """Simulated car drives (hard and soft iron) as native log folders."""
    from test_mag_calibration import (
        CAR_ONE_DIRECTION,
        CAR_THREE_LEGS,
        CAR_TWO_DIRECTIONS,
        sim_drive,
    )

    from mponav.io import write_native

    root = tmp_path_factory.mktemp("drives")
    logs = {"three": sim_drive(CAR_THREE_LEGS), "two": sim_drive(CAR_TWO_DIRECTIONS),
            "one": sim_drive(CAR_ONE_DIRECTION)}
    for name, log in logs.items():
        write_native(log, root / name)
    return root, logs


def test_city_drive_with_a_loop_calibrates_and_halves_the_heading_error(drives, capsys, tmp_path):
    from test_mag_calibration import true_heading_error

    from mponav.calibration.apply import measured_headings
    from mponav.sim import simulate

    root, logs = drives
    f = tmp_path / "city.json"
    rc, out, err = _run(capsys, "calibrate", root / "three", "--method", "harmonic",
                        "--reference", "gps-course", "--out", f)
    assert rc == 0, err
    cal = load_calibration(f)
    assert cal.n_terms == 5 and "3-term" not in out
    doc = json.loads(f.read_text())
    assert doc["fit"]["turns"] == "used" and doc["fit"]["gps_time_offset_s"] == 0.0
    assert doc["fit"]["declination_rad"] == pytest.approx(logs["three"].meta["declination_rad"],
                                                          abs=1e-9)
    # heading error against the simulator's true heading on samples the fit never saw:
    # another drive of the same car (same iron); and this drive's samples below the speed
    # threshold (parked and pulling away, not used for the fit)
    other = simulate("car", seed=1)
    psi, _ = measured_headings(other)
    before, after = (np.mean(true_heading_error(other, x)) for x in (psi, cal.apply(psi)))
    assert after * 2 <= before, (math.degrees(before), math.degrees(after))
    assert math.degrees(after) < 1.5  # measured 9.5° → 0.7°
    log = logs["three"]
    psi, _ = measured_headings(log)
    speed = np.interp(log.mag.t, log.gps.t, np.hypot(log.gps.v_n[:, 0], log.gps.v_n[:, 1]))
    slow = speed < 3.0
    before, after = (np.mean(true_heading_error(log, x)[slow]) for x in (psi, cal.apply(psi)))
    assert np.count_nonzero(slow) > 500 and after * 2 <= before


def test_two_directions_fall_back_to_three_terms_one_direction_refused(drives, capsys, tmp_path):
    root, _ = drives
    f = tmp_path / "two.json"
    rc, out, err = _run(capsys, "calibrate", root / "two", "--method", "harmonic", "--out", f)
    assert rc == 0, err
    assert "note: 3-term harmonic fit (A, B, C; D = E = 0)" in out
    assert "A + B sin ψ + C cos ψ (3 terms)" in out
    cal = load_calibration(f)
    assert cal.n_terms == 3 and cal.D == 0.0 and cal.E == 0.0 and "3-term" in cal.notes[0]
    doc = json.loads(f.read_text())
    assert doc["quality"]["n_terms"] == 3 and doc["fit"]["n_terms"] == 3
    g = tmp_path / "one.json"
    rc, out, err = _run(capsys, "calibrate", root / "one", "--method", "harmonic", "--out", g)
    assert rc == 2 and not g.exists()
    line = [ln for ln in err.splitlines() if "calibration refused" in ln]
    assert len(line) == 1 and "not even the 3-term fallback is determined" in line[0]
    # the GPS clock option belongs to the GPS-course harmonic fit only
    rc, _, err = _run(capsys, "calibrate", root / "two", "--method", "ellipsoid",
                      "--gps-time-offset", "1", "--out", g)
    assert rc == 2 and "--gps-time-offset" in err
    rc, _, err = _run(capsys, "calibrate", root / "two", "--method", "harmonic",
                      "--gps-time-offset", "soon", "--out", g)
    assert rc == 2 and not g.exists()


@pytest.mark.realdata
def test_neu_car_circles_harmonic_removes_the_hard_iron_first_and_runs(capsys, tmp_path):
    from test_mag_calibration import neu_path

    path = neu_path()
    f = tmp_path / "neu.json"
    rc, out, err = _run(capsys, "calibrate", path, "--method", "harmonic", "--out", f)
    assert "GPS times shifted by +4.9" in err  # its GPS stamps run ahead of the IMU's
    assert rc == 0, err
    assert "hard-iron offset removed before the heading fit" in err and "covered 76°" in err
    assert "hard-iron offset removed first" in out
    cal = load_calibration(f)
    assert cal.n_terms == 5 and cal.hard_iron_offset is not None
    assert json.loads(f.read_text())["fit"]["hard_iron_first"]["planar"]
    rc, out, err = _run(capsys, "run", path, "--method", "ekf", "--mag-cal", f,
                        "--out", tmp_path / "est.csv")
    assert rc == 0 and "removed before the harmonic heading correction" in err, err
    # the paper's fit on the raw heading alone is refused, with the reason
    g = tmp_path / "raw.json"
    rc, out, err = _run(capsys, "calibrate", path, "--method", "harmonic",
                        "--hard-iron-first", "no", "--out", g)
    assert rc == 2 and not g.exists()
    assert "measured heading does not go round" in err and "--method ellipsoid" in err
    rc, out, err = _run(capsys, "calibrate", path, "--method", "ellipsoid", "--hard-iron-first",
                        "yes", "--out", g)
    assert rc == 2 and "--hard-iron-first" in err and not g.exists()
    rc, out, err = _run(capsys, "calibrate", path, "--method", "ellipsoid", "--mode", "planar",
                        "--out", g)
    assert rc == 0 and load_calibration(g).quality.planar
