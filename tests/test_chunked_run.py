"""A long native log run slice by slice (``mponav run --chunk-rows N``, issue 14) gives the
whole-log run's output to the last byte, says the same, and fails the same way."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mponav.cli.main import main
from mponav.io import write_native
from mponav.io._util import data_line_numbers, iter_numeric_csv, read_numeric_csv
from mponav.io.native import NativeSlices
from mponav.sim import simulate

ROWS = 997  # a slice: not a divisor of anything in the log, so joins fall anywhere


@pytest.fixture(scope="module")
def car_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("chunked") / "car"
    write_native(simulate("car", seed=3, duration_s=60.0), d)
    return d


@pytest.fixture(scope="module")
def bad_log(tmp_path_factory, car_log):
    """The car log with defects in several slices and at joins: a NaN IMU row, a repeated
    IMU timestamp as the first row of a slice and as the last, a comment and a blank line,
    a zero and a NaN magnetometer row, the magnetometer ending early and a GPS fix after
    the IMU's end."""
    d = tmp_path_factory.mktemp("chunked") / "bad"
    d.mkdir()
    for f in car_log.iterdir():
        (d / f.name).write_bytes(f.read_bytes())
    lines = (d / "imu.csv").read_text().splitlines(True)
    t_of = lambda i: lines[i + 1].split(",", 1)  # data row i is line i + 2 (lines[i + 1])
    lines[1501] = t_of(1500)[0] + ",nan,0,0,0,0,9.8\n"
    lines[2 * ROWS + 1] = t_of(2 * ROWS - 1)[0] + "," + t_of(2 * ROWS)[1]  # first of slice 3
    lines[3 * ROWS] = t_of(3 * ROWS - 2)[0] + "," + t_of(3 * ROWS - 1)[1]  # last of slice 3
    lines.insert(4000, "# a comment\n")
    lines.insert(5000, "\n")
    (d / "imu.csv").write_text("".join(lines))
    mag = (d / "mag.csv").read_text().splitlines(True)
    mag[100] = mag[100].split(",")[0] + ",0,0,0\n"
    mag[1200] = mag[1200].split(",")[0] + ",nan,1,2\n"
    (d / "mag.csv").write_text("".join(mag[:2500]))
    gps = (d / "gps.csv").read_text().splitlines(True)
    last = gps[-1].split(",")
    gps.append(f"{float(last[0]) + 5.0}," + ",".join(last[1:]))
    (d / "gps.csv").write_text("".join(gps))
    return d


def _run(log, method, out, rows, capsys, *extra):
    rc = main(["run", str(log), "-m", method, "-o", str(out), "--chunk-rows", str(rows), *extra])
    return rc, capsys.readouterr().err


def _notes(err: str) -> list[str]:
    # the whole-log run says how many samples a stream kept; slice by slice that is not known
    return sorted(re.sub(r" \(kept \d+\)", "", ln) for ln in err.splitlines()
                  if ln.startswith("note:"))


@pytest.mark.parametrize("method", ["ekf", "mpo", "ins-ekf", "ins-mpo"])
def test_slices_give_the_whole_log_output(car_log, tmp_path, capsys, method):
    rc0, err0 = _run(car_log, method, tmp_path / "whole.csv", 0, capsys, "--extra", "bias")
    rc1, err1 = _run(car_log, method, tmp_path / "sliced.csv", ROWS, capsys, "--extra", "bias")
    assert rc0 == rc1 == 0, err1
    assert f"{ROWS} rows at a time" in err1 and "rows at a time" not in err0
    assert (tmp_path / "whole.csv").read_bytes() == (tmp_path / "sliced.csv").read_bytes()
    assert _notes(err0) == _notes(err1)


@pytest.mark.parametrize("method", ["ekf", "ins-ekf"])
def test_slices_of_a_damaged_log(bad_log, tmp_path, capsys, method):
    rc0, err0 = _run(bad_log, method, tmp_path / "whole.csv", 0, capsys)
    rc1, err1 = _run(bad_log, method, tmp_path / "sliced.csv", ROWS, capsys)
    assert rc0 == rc1 == 0, err1
    whole = (tmp_path / "whole.csv").read_bytes()
    assert whole == (tmp_path / "sliced.csv").read_bytes()
    assert whole.count(b"nan") > 0  # the NaN row stands where the dropped input was
    assert _notes(err0) == _notes(err1)
    assert "duplicated imu timestamps" in err1 and "non-finite mag" in err1
    if method == "ins-ekf":
        assert "outside the IMU time span" in err1  # the fix after the IMU's end


def test_a_time_step_back_across_a_join(car_log, tmp_path, capsys):
    d = tmp_path / "back"
    d.mkdir()
    for f in car_log.iterdir():
        (d / f.name).write_bytes(f.read_bytes())
    lines = (d / "imu.csv").read_text().splitlines(True)
    row = lines[ROWS + 1].split(",", 1)  # the first row of the second slice goes back 1 s
    lines[ROWS + 1] = f"{float(row[0]) - 1.0:.6f},{row[1]}"
    (d / "imu.csv").write_text("".join(lines))
    rc0, err0 = _run(d, "ekf", tmp_path / "w.csv", 0, capsys)
    rc1, err1 = _run(d, "ekf", tmp_path / "s.csv", ROWS, capsys)
    assert rc0 == rc1 == 2
    msg = lambda e: next(ln for ln in e.splitlines() if "not increasing" in ln)
    assert msg(err0) == msg(err1)
    assert f"line {ROWS + 2}" in msg(err1) and "imu.csv" in msg(err1)
    assert not (tmp_path / "s.csv").exists()  # nothing half-written left


def test_an_ins_without_gps_at_the_start_writes_nothing(car_log, tmp_path, capsys):
    d = tmp_path / "late"
    d.mkdir()
    for f in car_log.iterdir():
        (d / f.name).write_bytes(f.read_bytes())
    gps = (d / "gps.csv").read_text().splitlines(True)
    gps[1:] = [f"{float(g.split(',', 1)[0]) + 1000.0},{g.split(',', 1)[1]}" for g in gps[1:]]
    (d / "gps.csv").write_text("".join(gps))
    rc0, err0 = _run(d, "ins-ekf", tmp_path / "w.csv", 0, capsys)
    rc1, err1 = _run(d, "ins-ekf", tmp_path / "s.csv", ROWS, capsys)
    assert rc0 == rc1 == 2
    assert "GPS" in err0 and not (tmp_path / "w.csv").exists()
    # slice by slice, the INS starts on the first slice: it says that it has no GPS fix
    assert "first slice" in err1 and "--chunk-rows" in err1 and "Traceback" not in err1
    assert not (tmp_path / "s.csv").exists()


def test_what_is_not_run_slice_by_slice(car_log, tmp_path, capsys):
    rc, err = _run(car_log, "ekf", tmp_path / "out.tum", ROWS, capsys)  # not a CSV output
    assert rc == 0 and "rows at a time" not in err
    rc, err = _run(car_log, "ekf", tmp_path / "out.csv", ROWS, capsys, "--mag-cal",
                   "online-harmonic")
    assert rc == 2 and "--chunk-rows 0" in err and "Traceback" not in err
    rc, err = _run(car_log, "ekf", tmp_path / "out.csv", -1, capsys)
    assert rc == 2 and "--chunk-rows" in err


def test_csv_blocks_equal_the_whole_file(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("# made by hand\n\nt,a,b,\n0,1,2,\n# mid\n1,,3,\n\n2,4,5,\n3,6,7,\n4,8,9,\n5,1,1")
    notes0, notes1 = [], []
    names, whole = read_numeric_csv(p, notes=notes0)
    blocks = list(iter_numeric_csv(p, 2, notes=notes1))
    assert [b[0] for b in blocks] == [names] * len(blocks)
    np.testing.assert_array_equal(np.vstack([b[1] for b in blocks]), whole)
    assert np.concatenate([b[2] for b in blocks]).tolist() == data_line_numbers(p)[: len(whole)]
    assert notes0 == notes1 and "no line end" in notes1[0]
    assert [len(b[1]) for b in blocks] == [2, 2, 1]


def test_slices_cover_every_row_once(car_log):
    s = NativeSlices(car_log, ROWS)
    logs = list(s)
    t = np.concatenate([lg.imu.t[(1 if i else 0):] for i, lg in enumerate(logs)])
    mag_t = np.concatenate([lg.mag.t for lg in logs if lg.mag is not None])
    whole = read_numeric_csv(car_log / "imu.csv")[1][:, 0]
    np.testing.assert_array_equal(t, whole)
    np.testing.assert_array_equal(mag_t, read_numeric_csv(car_log / "mag.csv")[1][:, 0])
    for i, lg in enumerate(logs[1:]):  # each slice led by the last sample of the one before
        assert lg.imu.t[0] == logs[i].imu.t[-1]
    assert s.rows_read == len(whole) and not s.counts
