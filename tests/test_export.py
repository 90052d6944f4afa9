"""Export of estimates: TUM trajectories in evo's documented format, KML and GPX tracks that parse
and hold one point per estimated position; the command line's --out-format."""

from __future__ import annotations

import importlib.util
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mponav.cli import main as cli
from mponav.errors import ConfigError
from mponav.estimators.base import Estimate
from mponav.io import write_native
from mponav.io.export import write_gpx, write_kml, write_tum
from mponav.rotation import q_canonical

KML_NS = {"k": "http://www.opengis.net/kml/2.2"}
GPX_NS = {"g": "http://www.topografix.com/GPX/1/1"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from mponav.estimators.ekf import EkfAhrs
    from mponav.estimators.ins_ekf import InsEkf
    from mponav.sim import simulate

    log = simulate("car", seed=4, duration_s=30.0)
    d = tmp_path_factory.mktemp("export")
    write_native(log, d / "log")
    return {"log": log, "dir": d, "ins": InsEkf().run(log), "ekf": EkfAhrs().run(log)}


def read_tum_like_evo(path):
    """The rules of evo's ``file_interface.read_tum_trajectory_file``: lines starting with '#'
    are comments, fields are separated by one space, 8 per row, all numbers."""
    rows = []
    with open(path) as fh:
        for line in fh:
            if line.startswith("#"):
                continue
            fields = line.rstrip("\n").split(" ")
            assert len(fields) == 8, line
            rows.append([float(f) for f in fields])
    return np.array(rows)


def test_tum_of_an_ins_is_evo_format_with_ned_positions(runs, tmp_path):
    import pymap3d

    est = runs["ins"]
    path, notes = write_tum(est, tmp_path / "ins.tum")
    m = read_tum_like_evo(path)
    lat, lon, alt = est.extra["lat"], est.extra["lon"], est.extra["alt"]
    ok = np.isfinite(lat) & np.isfinite(est.q_wxyz).all(axis=1)
    assert 0 < ok.sum() < len(ok)  # the INS aligns first: those samples are left out, and said
    assert m.shape == (ok.sum(), 8) and any("left out" in n for n in notes)
    t = m[:, 0]
    assert (np.diff(t) > 0).all()
    np.testing.assert_allclose(t, est.t[ok], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(m[:, 4:], axis=1), 1.0, atol=1e-8)
    q = q_canonical(est.q_wxyz[ok])
    np.testing.assert_allclose(m[:, 4:], q[:, [1, 2, 3, 0]], atol=1e-9)  # qx qy qz qw
    i0 = int(np.flatnonzero(ok)[0])
    n, e, d = pymap3d.geodetic2ned(lat[ok], lon[ok], alt[ok], lat[i0], lon[i0], alt[i0], deg=False)
    np.testing.assert_allclose(m[:, 1:4], np.column_stack([n, e, d]), atol=1e-6)
    np.testing.assert_allclose(m[0, 1:4], 0.0, atol=1e-9)
    assert np.ptp(m[:, 1]) + np.ptp(m[:, 2]) > 50.0  # the car moved
    if importlib.util.find_spec("evo") is not None:  # the real reader, when installed
        from evo.tools.file_interface import read_tum_trajectory_file

        traj = read_tum_trajectory_file(str(path))
        assert traj.num_poses == ok.sum()
        np.testing.assert_allclose(traj.positions_xyz, m[:, 1:4])
        np.testing.assert_allclose(traj.orientations_quat_wxyz, q, atol=1e-9)
        np.testing.assert_allclose(traj.timestamps, t)


def test_tum_of_an_ahrs_has_zero_positions_and_says_so(runs, tmp_path):
    est = runs["ekf"]
    path, notes = write_tum(est, tmp_path / "ekf.tum")
    m = read_tum_like_evo(path)
    assert m.shape == (len(est.t), 8)
    assert (m[:, 1:4] == 0).all()
    assert any("no position" in n and "0" in n for n in notes)
    np.testing.assert_allclose(m[:, [7, 4, 5, 6]], q_canonical(est.q_wxyz), atol=1e-9)


def test_kml_and_gpx_parse_and_hold_the_track(runs, tmp_path):
    est = runs["ins"]
    lat, lon, alt = (np.asarray(est.extra[k]) for k in ("lat", "lon", "alt"))
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
    path, _ = write_kml(est, tmp_path / "t.kml", name="car & <test>")
    root = ET.parse(path).getroot()
    assert root.find("k:Document/k:name", KML_NS).text == "car & <test>"
    coords = root.find("k:Document/k:Placemark/k:LineString/k:coordinates", KML_NS).text.split()
    assert len(coords) == ok.sum()
    xyz = np.array([[float(v) for v in c.split(",")] for c in coords])
    np.testing.assert_allclose(xyz[:, 0], np.degrees(lon[ok]), atol=1e-8)
    np.testing.assert_allclose(xyz[:, 1], np.degrees(lat[ok]), atol=1e-8)
    np.testing.assert_allclose(xyz[:, 2], alt[ok], atol=1e-3)

    path, notes = write_gpx(est, tmp_path / "t.gpx")
    root = ET.parse(path).getroot()
    pts = root.findall("g:trk/g:trkseg/g:trkpt", GPX_NS)
    assert len(pts) == ok.sum()
    np.testing.assert_allclose([float(p.get("lat")) for p in pts], np.degrees(lat[ok]), atol=1e-8)
    np.testing.assert_allclose([float(p.find("g:ele", GPX_NS).text) for p in pts], alt[ok], atol=1e-3)
    assert all(p.find("g:time", GPX_NS) is None for p in pts)  # the simulator's clock is not UTC
    assert any("no <time>" in n for n in notes)
    # on a Unix-time clock every point has its UTC time
    unix = Estimate(est.method, est.t + 1.7e9, est.q_wxyz, extra=est.extra)
    path, _ = write_gpx(unix, tmp_path / "u.gpx")
    times = [p.find("g:time", GPX_NS).text for p in ET.parse(path).getroot().findall("g:trk/g:trkseg/g:trkpt", GPX_NS)]
    assert len(times) == ok.sum() and times[0].startswith("2023-11-14T22:13:") and times[0].endswith("Z")


def test_kml_gpx_need_a_position(runs, tmp_path):
    for writer in (write_kml, write_gpx):
        with pytest.raises(ConfigError, match="'ekf' estimates the attitude only"):
            writer(runs["ekf"], tmp_path / "x")


def test_cli_out_format(runs, capsys, tmp_path):
    log = runs["dir"] / "log"

    def run(*argv):
        code = cli.main([str(a) for a in argv])
        return (code, *capsys.readouterr())

    code, _, err = run("run", log, "-m", "ins-ekf", "-o", tmp_path / "track.kml")  # from the extension
    assert code == 0, err
    assert len(ET.parse(tmp_path / "track.kml").getroot().find(
        "k:Document/k:Placemark/k:LineString/k:coordinates", KML_NS).text.split()) > 1000
    code, _, err = run("run", log, "-m", "ins-ekf", "--out-format", "gpx", "-o", tmp_path / "track.xml")
    assert code == 0, err
    assert ET.parse(tmp_path / "track.xml").getroot().tag == "{http://www.topografix.com/GPX/1/1}gpx"
    code, _, err = run("run", log, "-m", "ekf", "--out-format", "tum", "-o", tmp_path / "ekf.txt")
    assert code == 0, err
    assert "TUM positions are 0" in err
    assert read_tum_like_evo(tmp_path / "ekf.txt").shape == (len(runs["log"].imu), 8)
    code, _, err = run("run", log, "-m", "ekf", "-o", tmp_path / "ekf.kml")
    assert code == 2
    lines = [l for l in err.splitlines() if l.startswith("mponav: error:")]
    assert len(lines) == 1 and "'ekf' estimates the attitude only" in lines[0] and "Traceback" not in err
    code, _, err = run("run", log, "-m", "ekf", "--out-format", "tum", "--extra", "bias", "-o", tmp_path / "e.tum")
    assert code == 2 and "--extra is for the CSV output" in err
    code, _, err = run("run", log, "-m", "ekf", "--out-format", "png", "-o", tmp_path / "e.png")
    assert code == 2 and "--out-format" in err
