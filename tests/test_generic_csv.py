"""The generic CSV reader with a column map: a simulated log written as one mixed CSV (IMU rows,
GPS rows, reference columns) reads back as the native log and gives the same estimate; units,
frames, mounting and sign flips; the NEU car file through a map; bad maps exit 2 naming the file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_cli import one_line_error, run_cli  # the suite's CLI helpers

from mponav.errors import ConfigError
from mponav.io import read_log, write_native
from mponav.rotation import C_nb_from_euler, q_wxyz_from_euler

# ---- helpers ------------------------------------------------------------------------------------




def _fmt(x: float) -> str:
    return "" if not np.isfinite(x) else repr(float(x))


MIXED_HEADER = ["t", "gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz",
                "lat", "lon", "alt", "vn", "ve", "vd",
                "qw", "qx", "qy", "qz", "ref_lat", "ref_lon", "ref_alt", "ref_vn", "ref_ve", "ref_vd",
                "valid"]

#: The column map of :func:`write_mixed_csv` (SI, lat/lon in rad: the values read back bit for bit).
MIXED_MAP = """\
# a mixed CSV: IMU rows (with the magnetometer and the reference) and GPS rows, one time column
t = "t"
t_unit = "s"
date = "2025-06-01"

[gyr]
columns = ["gx", "gy", "gz"]
unit = "rad/s"

[acc]
columns = ["ax", "ay", "az"]
unit = "m/s^2"

[mag]
columns = ["mx", "my", "mz"]
unit = "uT"

[gps]
lat = "lat"
lon = "lon"
alt = "alt"
latlon_unit = "rad"
alt_unit = "m"
vn = "vn"
ve = "ve"
vd = "vd"
vel_unit = "m/s"

[reference]
q = ["qw", "qx", "qy", "qz"]
lat = "ref_lat"
lon = "ref_lon"
alt = "ref_alt"
latlon_unit = "rad"
alt_unit = "m"
vn = "ref_vn"
ve = "ref_ve"
vd = "ref_vd"
vel_unit = "m/s"
valid = "valid"
heading = "true"
"""


def write_mixed_csv(log, path: Path) -> Path:
    """One CSV: a row per IMU sample holding the magnetometer and reference samples of the same
    time (or rows of their own), and a row of its own per GPS fix (empty fields elsewhere)."""
    col = {n: i for i, n in enumerate(MIXED_HEADER)}
    rows: list[list[float]] = []
    at: dict[float, int] = {}

    def row_for(t, fields, own=False):
        if not own and t in at and all(np.isnan(rows[at[t]][col[f]]) for f in fields):
            return rows[at[t]]
        r = [np.nan] * len(MIXED_HEADER)
        r[0] = t
        rows.append(r)
        if not own:
            at.setdefault(t, len(rows) - 1)
        return r

    imu = log.imu
    for k in range(len(imu)):
        r = row_for(float(imu.t[k]), ["gx"])
        r[1:4], r[4:7] = imu.gyr_b[k].tolist(), imu.acc_b[k].tolist()
    for k in range(len(log.mag)):
        r = row_for(float(log.mag.t[k]), ["mx"])
        r[7:10] = log.mag.mag_b[k].tolist()
    ref = log.reference
    for k in range(len(ref)):
        r = row_for(float(ref.t[k]), ["qw"])
        r[16:20] = ref.q_wxyz[k].tolist()
        r[20:23] = [ref.lat[k], ref.lon[k], ref.alt[k]]
        r[23:26] = ref.v_n[k].tolist()
        r[26] = 1.0 if ref.valid[k] else 0.0
    g = log.gps
    for k in range(len(g)):
        r = row_for(float(g.t[k]), ["lat"], own=True)
        r[10:13] = [g.lat[k], g.lon[k], g.alt[k]]
        r[13:16] = g.v_n[k].tolist()
    order = sorted(range(len(rows)), key=lambda i: (rows[i][0], i))
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(MIXED_HEADER) + "\n")
        for i in order:
            fh.write(",".join(_fmt(v) for v in rows[i]) + "\n")
    return path


@pytest.fixture(scope="module")
def sim_pair(tmp_path_factory):
    """A simulated car (40 s) as a native log and as one mixed CSV with its column map."""
    from mponav.sim import simulate

    d = tmp_path_factory.mktemp("mixed")
    write_native(simulate("car", seed=3, duration_s=40.0), d / "native")
    native = read_log(d / "native")
    csv = write_mixed_csv(native, d / "mixed.csv")
    (d / "mixed.toml").write_text(MIXED_MAP, encoding="utf-8")
    return {"dir": d, "native": native, "native_path": d / "native", "csv": csv, "map": d / "mixed.toml"}


def _numbers(obj, prefix=""):
    """The numeric leaves of a report, by path, without the run times."""
    out = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            if "runtime" in k or "per_s" in k:
                continue
            out.update(_numbers(v, f"{prefix}/{k}"))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out[prefix] = float(obj)
    return out


# ---- the round trip --------------------------------------------------------------------------------

def test_mixed_csv_reads_back_as_the_native_log(sim_pair):
    a, b = sim_pair["native"], read_log(sim_pair["csv"], format="generic-csv", columns=str(sim_pair["map"]))
    # the file really is mixed: more rows than IMU samples, GPS rows without IMU values
    lines = sim_pair["csv"].read_text().splitlines()
    assert len(lines) - 1 == len(a.imu) + len(a.gps)
    for s, fields in (("imu", ("t", "gyr_b", "acc_b")), ("mag", ("t", "mag_b")),
                      ("gps", ("t", "lat", "lon", "alt", "v_n")),
                      ("reference", ("t", "q_wxyz", "lat", "lon", "alt", "v_n", "valid"))):
        for f in fields:
            np.testing.assert_array_equal(getattr(getattr(b, s), f), getattr(getattr(a, s), f), err_msg=f"{s}.{f}")
    assert b.mag.unit == "uT" and b.meta["date"] == "2025-06-01" and b.meta["heading_reference"] == "true"
    assert b.meta["position_known"] is True and "imu_dropped_t" not in b.meta


def test_mixed_csv_compare_and_run_give_the_native_estimate(sim_pair, capsys):
    d = sim_pair["dir"]
    decl = ["--declination", "%.12f" % math.degrees(sim_pair["native"].meta["declination_rad"])]
    reports = {}
    for name, src in (("native", [sim_pair["native_path"]]),
                      ("csv", [sim_pair["csv"], "--columns", sim_pair["map"]])):
        js = d / f"{name}.json"
        code, out, err = run_cli(capsys, "compare", *src, "--methods", "ekf,ins-ekf", "--json", js, *decl)
        assert code == 0, err
        assert "ekf" in out and "ins-ekf" in out
        reports[name] = json.loads(js.read_text())
    a, b = _numbers(reports["native"]["methods"]), _numbers(reports["csv"]["methods"])
    assert a.keys() == b.keys() and len(a) > 20
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), k
    assert _numbers(reports["csv"]["navigation"]).keys() == _numbers(reports["native"]["navigation"]).keys()
    # the estimate itself, sample by sample (estimators never read the reference: exactly equal)
    outs = {}
    for name, src in (("native", [sim_pair["native_path"]]),
                      ("csv", [sim_pair["csv"], "--columns", sim_pair["map"]])):
        o = d / f"{name}-ins.csv"
        code, _, err = run_cli(capsys, "run", *src, "-m", "ins-ekf", "-o", o, *decl)
        assert code == 0, err
        outs[name] = np.loadtxt(o, delimiter=",", skiprows=1)
    assert outs["csv"].shape == (len(sim_pair["native"].imu), outs["csv"].shape[1])
    np.testing.assert_array_equal(outs["csv"], outs["native"])
    assert np.isfinite(outs["csv"][-1, 8:11]).all()  # the INS position is there


# ---- units, frames, mounting, signs -----------------------------------------------------------------

def test_units_frame_mounting_and_signs(tmp_path):
    rng = np.random.default_rng(11)
    n = 30
    t_ms = 1000.0 + 10.0 * np.arange(n)
    gyr = rng.normal(0, 20, (n, 3))  # deg/s, sensor axes
    acc = rng.normal(0, 0.1, (n, 3)) + [0.0, 0.0, 1.0]  # g, z up
    mag = rng.normal(0, 0.3, (n, 3))  # gauss
    gps_rows = [(1005.0, 35.5, 51.25, 3937.0, 36.0, -18.0, 1.8), (1205.0, 35.5001, 51.2501, 3940.0, 36.0, -18.0, -3.6)]
    eul = rng.normal(0, 10, (n, 3))  # deg
    lines = ["time_ms,gx,gy,gz,ax,ay,az,mx,my,mz,gps_ms,lat,lon,alt_ft,vn_kmh,ve_kmh,vu_kmh,roll,pitch,yaw,note"]
    for k in range(n):
        lines.append(",".join([_fmt(t_ms[k]), *map(_fmt, gyr[k]), *map(_fmt, acc[k]), *map(_fmt, mag[k]),
                               "", "", "", "", "", "", "", *map(_fmt, eul[k]), "imu row"]))
    for g in gps_rows:
        lines.append(",".join(["", *[""] * 9, *map(_fmt, g), "", "", "", "gps row"]))
    p = tmp_path / "units.csv"
    p.write_text("\n".join(lines) + "\n")
    m = tmp_path / "units.toml"
    m.write_text("""
t = "time_ms"
t_unit = "ms"
frame = "FLU"
mounting = [0, 0, 90]
[gyr]
columns = ["gx", "gy", "gz"]
unit = "deg/s"
[acc]
columns = ["ax", "ay", "az"]
unit = "g"
[mag]
columns = ["mx", "my", "mz"]
unit = "gauss"
sign = [-1, 1, 1]
[gps]
t = "gps_ms"
t_unit = "ms"
lat = "lat"
lon = "lon"
alt = "alt_ft"
latlon_unit = "deg"
alt_unit = "ft"
vn = "vn_kmh"
ve = "ve_kmh"
vu = "vu_kmh"
vel_unit = "km/h"
[reference]
roll = "roll"
pitch = "pitch"
yaw = "yaw"
angle_unit = "deg"
""")
    log = read_log(p, format="generic-csv", columns=str(m))
    # v_body = C_mount(yaw +90°) · FLU→FRD · (sign ∘ v): sensor x → body y, sensor y → body x
    # (y left → right, then turned), sensor z (up) → body z down
    C_mount = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # yaw +90°: x → y
    np.testing.assert_allclose(C_nb_from_euler(np.radians([0.0, 0.0, 90.0])), C_mount, atol=1e-15)
    R = C_mount @ np.diag([1.0, -1.0, -1.0])  # after FLU → FRD
    np.testing.assert_allclose(log.imu.t, t_ms * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(log.imu.gyr_b, np.radians(gyr) @ R.T, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(log.imu.acc_b, acc * 9.80665 @ R.T, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(log.mag.mag_b, (mag * [-1.0, 1.0, 1.0] * 100.0) @ R.T, rtol=1e-12, atol=1e-12)
    # a level sensor at rest (z up, +1 g) reads -g on body z: no frame warning
    assert np.median(log.imu.acc_b[:, 2]) < -9.0 and "warnings" not in log.meta
    g = log.gps
    assert len(g) == 2 and len(log.imu) == n and len(log.reference) == n
    np.testing.assert_allclose(g.t, [1.005, 1.205])
    np.testing.assert_allclose(np.degrees(g.lat), [35.5, 35.5001], rtol=1e-14)
    np.testing.assert_allclose(g.alt, [3937.0 * 0.3048, 3940.0 * 0.3048])
    np.testing.assert_allclose(g.v_n[0], [10.0, -5.0, -0.5], rtol=1e-14)  # km/h, up → down
    np.testing.assert_allclose(log.reference.q_wxyz, q_wxyz_from_euler(np.radians(eul)), atol=1e-15)
    assert log.meta["frames"]["mounting_deg"] == [0.0, 0.0, 90.0]


def test_separate_time_columns_and_json_map(tmp_path):
    """IMU and GPS rows timed by their own (seconds + nanoseconds) columns; the same map as JSON
    via --opt; text columns the map does not name are not read."""
    lines = ["gps_s,gps_ns,imu_s,imu_ns,lat,lon,alt,zone,gx,gy,gz,ax,ay,az"]
    for k in range(200):
        s, ns = 1700000000 + k // 100, (k % 100) * 10_000_000
        lines.append(f",,{s},{ns},,,,,0.01,0.0,0.0,0.0,0.0,-9.81")
        if k % 100 == 50:
            lines.append(f"{s},{ns + 1000},,,42.0,-71.0,10.0,19T,,,,,,")
    p = tmp_path / "sep.csv"
    p.write_text("\n".join(lines) + "\n")
    cmap = {"t": ["imu_s", "imu_ns"], "t_unit": ["s", "ns"],
            "gyr": {"columns": ["gx", "gy", "gz"], "unit": "rad/s"},
            "acc": {"columns": ["ax", "ay", "az"], "unit": "m/s^2"},
            "gps": {"t": ["gps_s", "gps_ns"], "t_unit": ["s", "ns"], "lat": "lat", "lon": "lon", "alt": "alt",
                    "latlon_unit": "deg", "alt_unit": "m"}}
    (tmp_path / "sep.json").write_text(json.dumps(cmap))
    log = read_log(p, format="generic-csv", columns=str(tmp_path / "sep.json"))
    assert len(log.imu) == 200 and len(log.gps) == 2
    np.testing.assert_allclose(log.gps.t - log.imu.t[[50, 150]], 1e-6, atol=1e-6)
    assert np.isnan(log.gps.v_n).all()
    assert any("no course or acceleration aid" in n for n in log.meta["notes"])
    same = read_log(p, format="generic-csv", columns=cmap)
    np.testing.assert_array_equal(same.imu.t, log.imu.t)


def test_nan_imu_rows_are_dropped_and_written_back_as_nan_rows(tmp_path, capsys):
    from mponav.sim import simulate

    log = simulate("car", seed=5, duration_s=15.0)
    t, gyr, acc = log.imu.t, log.imu.gyr_b, log.imu.acc_b
    bad = {100: "gyr", 101: "all", 700: "acc"}
    lines = ["t,gx,gy,gz,ax,ay,az,mx,my,mz"]
    mag = {float(x): v for x, v in zip(log.mag.t, log.mag.mag_b)}
    for k in range(len(t)):
        g, a = list(map(_fmt, gyr[k])), list(map(_fmt, acc[k]))
        m = list(map(_fmt, mag[float(t[k])])) if float(t[k]) in mag else ["", "", ""]
        if bad.get(k) == "gyr":
            g[1] = "nan"
        elif bad.get(k) == "acc":
            a[2] = ""
        elif bad.get(k) == "all":
            g, a, m = [""] * 3, [""] * 3, [""] * 3
        lines.append(",".join([_fmt(t[k]), *g, *a, *m]))
    p = tmp_path / "holes.csv"
    p.write_text("\n".join(lines) + "\n")
    cmap = {"t": "t", "t_unit": "s", "declination_deg": 5.0,
            "gyr": {"columns": ["gx", "gy", "gz"], "unit": "rad/s"},
            "acc": {"columns": ["ax", "ay", "az"], "unit": "m/s^2"},
            "mag": {"columns": ["mx", "my", "mz"], "unit": "uT"}}
    (tmp_path / "holes.toml").write_text(
        't = "t"\nt_unit = "s"\ndeclination_deg = 5.0\n[gyr]\ncolumns = ["gx", "gy", "gz"]\nunit = "rad/s"\n'
        '[acc]\ncolumns = ["ax", "ay", "az"]\nunit = "m/s^2"\n[mag]\ncolumns = ["mx", "my", "mz"]\nunit = "uT"\n')
    r = read_log(p, format="generic-csv", columns=cmap)
    assert len(r.imu) == len(t) - 3 and r.meta["skipped_samples"]["imu"] == 3
    np.testing.assert_array_equal(r.meta["imu_dropped_t"], t[sorted(bad)])
    out = tmp_path / "est.csv"
    code, _, err = run_cli(capsys, "run", p, "--columns", tmp_path / "holes.toml", "-m", "ekf", "-o", out)
    assert code == 0, err
    assert "3 rows are NaN" in err and "3 non-finite imu samples" in err
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape[0] == len(t)  # one output row per input IMU row
    np.testing.assert_allclose(data[:, 0], t, atol=1e-6)
    holes = np.zeros(len(t), dtype=bool)
    holes[sorted(bad)] = True
    assert np.isnan(data[holes, 1:8]).all() and np.isfinite(data[~holes, 1:8]).all()
    assert (data[:, 8] == 1).all()  # heading_true: the map's declination was applied


# ---- the NEU car file through a column map ------------------------------------------------------------

NEU_MAP = """\
t = ["timestamp_sec_imu", "timestamp_nanosec_imu"]
t_unit = ["s", "ns"]
date = "2024-10-21"

[gyr]
columns = ["angular_velocity_x", "angular_velocity_y", "angular_velocity_z"]
unit = "rad/s"

[acc]
columns = ["linear_acceleration_x", "linear_acceleration_y", "linear_acceleration_z"]
unit = "m/s^2"

[mag]
columns = ["magnetic_field_x", "magnetic_field_y", "magnetic_field_z"]
unit = "T"

[gps]
t = ["timestamp_sec_gps", "timestamp_nanosec_gps"]
t_unit = ["s", "ns"]
lat = "latitude"
lon = "longitude"
alt = "altitude"
latlon_unit = "deg"
alt_unit = "m"
velocity = "from-positions"

[reference]
q = ["orientation_w", "orientation_x", "orientation_y", "orientation_z"]
heading = "magnetic"
"""


@pytest.fixture(scope="module")
def neu_file():
    from test_mag_calibration import neu_path

    return neu_path()


def test_neu_file_through_a_column_map(neu_file, tmp_path, capsys):
    m = tmp_path / "neu.toml"
    m.write_text(NEU_MAP)
    a = read_log(neu_file, format="generic-csv", columns=str(m))
    b = read_log(neu_file)  # the dedicated reader
    assert b.meta["format"] == "neu-csv"
    assert (len(a.imu), len(a.mag), len(a.gps), len(a.reference)) == (3987, 3987, 98, 3987)
    for s, fields in (("imu", ("t", "gyr_b", "acc_b")), ("mag", ("t", "mag_b")),
                      ("gps", ("t", "lat", "lon", "alt"))):
        for f in fields:
            np.testing.assert_allclose(getattr(getattr(a, s), f), getattr(getattr(b, s), f),
                                       rtol=1e-15, atol=0, err_msg=f"{s}.{f}")
    np.testing.assert_allclose(a.gps.v_n, b.gps.v_n, rtol=1e-12, atol=1e-12)
    assert np.isfinite(a.gps.v_n[1:-1]).all()
    np.testing.assert_allclose(a.reference.q_wxyz, b.reference.q_wxyz, rtol=0, atol=1e-12)
    assert a.meta["date"] == b.meta["date"] == "2024-10-21"
    # and through the command line, with the map given by --opt
    code, out, err = run_cli(capsys, "compare", neu_file, "--opt", f"columns={m}", "-m", "ekf")
    assert code == 0, err
    assert "ekf" in out and "GPS velocity derived from position differences" in err


# ---- bad maps: exit 2, one line naming the file and the key ----------------------------------------------

_TABLES = ('[gyr]\ncolumns = ["gx", "gy", "gz"]\nunit = "rad/s"\n'
           '[acc]\ncolumns = ["ax", "ay", "az"]\nunit = "m/s^2"\n')


@pytest.mark.parametrize("text, words", [
    ('t = "t"\nt_unit = "s"\nrate = 100\n' + _TABLES, ["unknown key 'rate'", "rate_hz"]),
    ('t = "t"\n' + _TABLES, ["t_unit", "no silent default"]),
    ('t = "t"\nt_unit = "s"\n' + _TABLES.replace('unit = "rad/s"', 'unit = "rpm"'), ["[gyr] unit", "rpm"]),
    ('t = "t"\nt_unit = "s"\n' + _TABLES + '[gps]\nlat = "lat"\nlon = "lon"\nalt = "alt"\nalt_unit = "m"\n',
     ["[gps] latlon_unit", "missing"]),
    ('t = "t"\nt_unit = "s"\nmounting = [0, 90]\n' + _TABLES, ["mounting"]),
    ('t = "t"\nt_unit = "s"\n' + _TABLES.replace('unit = "m/s^2"', 'unit = "m/s^2"\nsign = [1, 2, 1]'),
     ["[acc] sign", "1 or -1"]),
    ('t = "t"\nt_unit = "s"\n' + _TABLES.replace('["gx", "gy", "gz"]', '["gx", "gy"]'),
     ["[gyr] columns", "3 column names"]),
    ('t = "t"\nt_unit = = "s"\n' + _TABLES, ["not valid TOML"]),
    ('t = "t"\nt_unit = "s"\n[gyr]\ncolumns = ["gx", "gy", "gz"]\nunit = "rad/s"\n', ["acc", "missing"]),
])
def test_bad_map_exits_2_naming_the_map_and_key(tmp_path, capsys, text, words):
    p = tmp_path / "log.csv"
    p.write_text("t,gx,gy,gz,ax,ay,az,lat,lon,alt\n0,0,0,0,0,0,-9.81,,,\n0.01,0,0,0,0,0,-9.81,,,\n")
    m = tmp_path / "bad_map.toml"
    m.write_text(text)
    code, _, err = run_cli(capsys, "run", p, "--columns", m, "-m", "ekf", "-o", tmp_path / "o.csv")
    assert code == 2
    line = one_line_error(err)
    assert str(m) in line, line
    for w in words:
        assert w in line, line
    assert not (tmp_path / "o.csv").exists()
    with pytest.raises(ConfigError):  # the same error from Python
        read_log(p, format="generic-csv", columns=str(m))


def test_bad_data_and_missing_map_name_the_file(tmp_path, capsys):
    p = tmp_path / "log.csv"
    p.write_text("t,gx,gy,gz,ax,ay,acc_z\n0,0,0,0,0,0,-9.81\n0.01,0,x,0,0,0,-9.81\n")
    m = tmp_path / "map.toml"
    m.write_text('t = "t"\nt_unit = "s"\n' + _TABLES)
    code, _, err = run_cli(capsys, "convert", p, tmp_path / "out", "--columns", m)
    assert code == 2
    line = one_line_error(err)
    assert str(p) in line and "missing column 'az'" in line and "[acc] columns" in line and "acc_z" in line
    p.write_text("t,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.81\n0.01,0,x,0,0,0,-9.81\n")
    code, _, err = run_cli(capsys, "convert", p, tmp_path / "out", "--columns", m)
    assert code == 2 and "line 3, column 'gy': cannot read 'x'" in one_line_error(err)
    code, _, err = run_cli(capsys, "convert", p, tmp_path / "out", "--columns", tmp_path / "nope.toml")
    assert code == 2
    line = one_line_error(err)
    assert str(tmp_path / "nope.toml") in line and "no such column map file" in line
    code, _, err = run_cli(capsys, "convert", p, tmp_path / "out", "--columns", m, "--opt", f"columns={m}")
    assert code == 2 and "column map once" in one_line_error(err)
