"""The fast CSV paths (issue 14): polars reading large numeric CSV files gives exactly the
array (and the errors, and the notes) of the NumPy/line-by-line reader; the vectorised
fixed-point formatter writes exactly what ``np.savetxt`` writes; ``mponav run`` does not read
``reference.csv``."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from mponav.cli.main import main
from mponav.errors import LogFormatError
from mponav.io import _util, fastcsv, write_native
from mponav.sim import simulate

pytestmark = pytest.mark.skipif(fastcsv.polars() is None, reason="polars is not installed")

NAMES = ["t", "a", "b", "c", "d", "e", "f"]


def _values(rng, n: int) -> np.ndarray:
    """Random doubles of many magnitudes and signs, with exact zeros, -0.0 and non-finite."""
    x = rng.standard_normal((n, len(NAMES))) * 10.0 ** rng.integers(-12, 12, (n, len(NAMES)))
    x[:, 0] = np.arange(n) * 0.01
    x[rng.random(x.shape) < 0.01] = 0.0
    x[rng.random(x.shape) < 0.005] = -0.0
    x[rng.random(x.shape) < 0.002] = np.nan
    x[rng.random(x.shape) < 0.001] = np.inf
    x[rng.random(x.shape) < 0.001] = -np.inf
    x[rng.random(x.shape) < 0.002] = 1e-310 * rng.standard_normal()  # subnormal
    x[rng.random(x.shape) < 0.002] = 1.7e308 * rng.random()
    return x


_NONFINITE = {"nan": ["nan", "NaN", "NAN", "-nan"], "inf": ["inf", "Inf", "infinity", "+inf"],
              "-inf": ["-inf", "-Infinity", "-INF"]}


def _field(v: float, style: str, rng) -> str:
    if not math.isfinite(v):
        key = "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return _NONFINITE[key][int(rng.integers(len(_NONFINITE[key])))]
    if style == "repr":
        return repr(float(v))
    if style == "g9":
        return "%.9g" % v
    if style == "e":
        return "%.17e" % v
    return "%.25f" % v if abs(v) < 1e6 else "%.20e" % v  # long digit strings


def _write(path, rows, *, style="repr", seed=0, header=None, newline="\n", bom=False,
           trailing="", comments=False, blanks=False, before=""):
    rng = np.random.default_rng(seed)
    lines = [",".join(_field(v, style, rng) for v in row) + trailing for row in rows]
    if comments:
        for i in sorted(rng.choice(len(lines), 20, replace=False), reverse=True):
            lines.insert(int(i), "# a comment, with a comma")
    if blanks:
        for i in sorted(rng.choice(len(lines), 5, replace=False), reverse=True):
            lines.insert(int(i), "")
    text = before + (header or ",".join(NAMES) + trailing) + newline
    text += newline.join(lines) + newline
    data = text.encode()
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + data)
    assert path.stat().st_size >= fastcsv.MIN_BYTES
    return path


def _numpy_only(monkeypatch):
    """The reader as it was: polars not importable."""
    monkeypatch.setattr(fastcsv, "_polars", False)


def _read(path, fast: bool, monkeypatch, **kw):
    with monkeypatch.context() as m:
        if not fast:
            _numpy_only(m)
        notes: list = []
        try:
            names, data = _util.read_numeric_csv(path, notes=notes, **kw)
        except LogFormatError as e:
            return ("error", str(e))
        return names, data, notes


def _same(a, b):
    assert type(a) is type(b)
    if a[0] == "error" or b[0] == "error":
        assert a == b
        return
    assert a[0] == b[0] and a[2] == b[2]
    assert a[1].shape == b[1].shape and a[1].dtype == b[1].dtype
    assert np.array_equal(a[1].view(np.uint64), b[1].view(np.uint64))  # bit for bit, NaN too


CASES = {
    "repr": {},
    "g9": {"style": "g9"},
    "e": {"style": "e"},
    "long": {"style": "long"},
    "bom": {"bom": True},
    "crlf": {"newline": "\r\n"},
    "bom-crlf-comments": {"bom": True, "newline": "\r\n", "comments": True},
    "comments": {"comments": True, "before": "# made by hand\n\n# t in s\n"},
    "trailing": {"trailing": ","},
    "trailing2": {"trailing": ",,", "newline": "\r\n"},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_polars_reads_as_loadtxt(tmp_path, monkeypatch, case):
    rng = np.random.default_rng(14)
    x = _values(rng, 20_000)
    kw = CASES[case]
    p = _write(tmp_path / "x.csv", x, seed=1, **kw)
    h_index, names, n_trailing = _util._csv_header(p, ",")
    fast = fastcsv.read_rows(p, ",", len(names), n_trailing, h_index + 1)
    assert fast is not None  # polars did read it
    ref = np.loadtxt(p, delimiter=",", skiprows=h_index + 1, comments="#", ndmin=2,
                     encoding="utf-8-sig", usecols=range(len(names)))
    assert np.array_equal(fast.view(np.uint64), ref.view(np.uint64))
    if kw.get("style", "repr") in ("repr", "e"):  # round-trip text: the values themselves
        want = np.where(np.isnan(x), np.nan, x)
        ok = ~np.isnan(x)
        assert np.array_equal(fast[ok], want[ok]) and np.isnan(fast[~ok]).all()
        assert np.array_equal(np.signbit(fast[ok]), np.signbit(x[ok]))
    _same(_read(p, True, monkeypatch), _read(p, False, monkeypatch))


def test_small_file_stays_numpy(tmp_path):
    p = tmp_path / "small.csv"
    p.write_text("t,a\n0,1\n1,2\n")
    assert fastcsv.read_rows(p, ",", 2, 0, 1) is None
    assert _util._polars_start(p, 0) is None


def _defective(tmp_path, kind: str, at: int = 12_345):
    rng = np.random.default_rng(7)
    x = rng.standard_normal((20_000, len(NAMES)))
    lines = [",".join(map(repr, r)) for r in x.tolist()]
    good = lines[at].split(",")
    lines[at] = {
        "short": ",".join(good[:-1]),
        "extra": ",".join(good + ["1.5"]),
        "extra-empty": ",".join(good + [""]),
        "text": ",".join(good[:3] + ["abc"] + good[4:]),
        "empty": ",".join(good[:2] + [""] + good[3:]),
        "blank": "",
        "spaces": "   ",
        "inline-comment": ",".join(good) + " # note",
        "lone-cr": ",".join(good) + "\r" + ",".join(good),
        "quoted": ",".join(good[:2] + ['"1.5"'] + good[3:]),
        "space-after": ",".join(good[:2] + [good[2] + " "] + good[3:]),
        "tab-before": ",".join(good[:2] + ["\t" + good[2]] + good[3:]),
        "hex": ",".join(good[:2] + ["0x10"] + good[3:]),
        "formfeed": "\x0c",
        "nbsp": "\u00a0" + ",".join(good),
    }[kind]
    p = tmp_path / f"{kind}.csv"
    p.write_text(",".join(NAMES) + "\n" + "\n".join(lines) + "\n", encoding="utf-8")
    return p


DEFECTS = ["short", "extra", "extra-empty", "text", "empty", "blank", "spaces", "inline-comment",
           "lone-cr", "quoted", "space-after", "tab-before", "hex", "formfeed", "nbsp"]


@pytest.mark.parametrize("kind", DEFECTS)
def test_defects_read_as_before(tmp_path, monkeypatch, kind):
    p = _defective(tmp_path, kind)
    fast, slow = _read(p, True, monkeypatch), _read(p, False, monkeypatch)
    _same(fast, slow)
    if kind in ("short", "extra", "text"):  # today's messages, naming the line
        assert fast[0] == "error" and "line 12347" in fast[1]
    if kind == "empty":  # an empty field reads as NaN, as the slow path reads it
        assert np.isnan(fast[1][12_345, 2]) and np.isfinite(fast[1][12_344]).all()
    with monkeypatch.context() as m:
        m.setattr(fastcsv, "MIN_BYTES", 0)
        h_index, names, n_trailing = _util._csv_header(p, ",")
        got = fastcsv.read_rows(p, ",", len(names), n_trailing, h_index + 1)
        if kind not in ("tab-before",):  # polars reads "\t1.5" as loadtxt does; else refused
            assert got is None


def _iter(path, rows, fast: bool, monkeypatch, block=None):
    with monkeypatch.context() as m:
        if not fast:
            _numpy_only(m)
        if block:
            m.setattr(_util, "_BLOCK_BYTES", block)
        notes: list = []
        try:
            out = [(n, d, k) for n, d, k in _util.iter_numeric_csv(path, rows, notes=notes)]
        except LogFormatError as e:
            return ("error", str(e))
        return out, notes


def _same_iter(a, b):
    if a[0] == "error" or b[0] == "error":
        assert a == b
        return
    assert a[1] == b[1]
    assert [len(d) for _, d, _ in a[0]] == [len(d) for _, d, _ in b[0]]
    for (na, da, ka), (nb, db, kb) in zip(a[0], b[0]):
        assert na == nb and da.dtype == db.dtype and ka.dtype == kb.dtype
        assert np.array_equal(da.view(np.uint64), db.view(np.uint64))
        assert np.array_equal(ka, kb)


@pytest.mark.parametrize("kind", ["clean", "short", "text", "empty", "blank", "extra-empty",
                                  "lone-cr", "comments", "crlf", "cut"])
def test_blocks_read_as_before(tmp_path, monkeypatch, kind):
    """iter_numeric_csv (``mponav run`` on a long log): the same blocks, line numbers, notes
    and errors with polars, its byte blocks small so that they fall anywhere."""
    if kind in ("clean", "comments", "crlf", "cut"):
        rng = np.random.default_rng(3)
        p = _write(tmp_path / "x.csv", _values(rng, 20_000), seed=2,
                   comments=kind == "comments", blanks=kind == "comments",
                   newline="\r\n" if kind == "crlf" else "\n", bom=kind == "crlf")
        if kind == "cut":  # the last line without its line end, cut inside a number
            p.write_bytes(p.read_bytes()[:-4])
    else:
        p = _defective(tmp_path, kind, at=15_001)
    for rows, block in [(997, 65_536), (5_000, 300_000), (50_000, None)]:
        _same_iter(_iter(p, rows, True, monkeypatch, block), _iter(p, rows, False, monkeypatch))
    if kind == "clean":  # polars did read the blocks
        assert _util._polars_start(p, 0) is not None


# ---------------------------------------------------------------------------------------------
# Writing


def _savetxt(data, decimals) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt=[f"%.{n}f" for n in decimals])
    return buf.getvalue().encode()


@pytest.mark.parametrize("scale", [1e-9, 1e-4, 1.0, 37.0, 1e4, 1e8])
def test_format_fixed_random(scale):
    rng = np.random.default_rng(int(scale * 1e9) % 2**32)
    decimals = [0, 3, 4, 6, 9, 6, 9]
    x = rng.standard_normal((5_000, len(decimals))) * scale
    x[rng.random(x.shape) < 0.01] = np.nan
    x[rng.random(x.shape) < 0.005] = np.inf
    x[rng.random(x.shape) < 0.005] = -np.inf
    x[rng.random(x.shape) < 0.01] = -0.0
    x[rng.random(x.shape) < 0.01] = 0.0
    x[rng.random(x.shape) < 0.01] *= 1e-12  # tiny: "0.000" or "-0.000"
    x[:, 0] = np.round(x[:, 0])  # whole numbers, "%.0f"
    assert fastcsv.format_fixed(x, decimals) == _savetxt(x, decimals)


def test_format_fixed_ties():
    # exact binary ties round half to even in printf; x.xxxxxx5 written in decimal is not a
    # tie in binary, and rounds by its true value
    ties = [0.5, 1.5, 2.5, 3.5, -0.5, -2.5, 0.125, 0.375, 0.625, -0.125, 2.675, 1.005, 1.0000005,
            2.0000005, 0.0000005, 1e-7, 5e-7, -5e-7, 123.4567895, 0.1234565, 1.2345e-9]
    x = np.array(ties)[:, None]
    for n in (0, 1, 2, 3, 6, 9):
        assert fastcsv.format_fixed(x, [n]) == _savetxt(x, [n]), n
    # half-integers times 10^-N, the ties a 6-decimal column meets
    k = np.arange(-20_000, 20_000) + 0.5
    for n in (2, 3, 6):
        y = (k / 10.0 ** n)[:, None]
        assert fastcsv.format_fixed(y, [n]) == _savetxt(y, [n]), n


def test_format_fixed_signs_and_specials():
    x = np.array([[0.0, -0.0, -1e-300, 1e-300, -0.0004, -0.0005, -0.0006, np.nan, -np.nan,
                   np.inf, -np.inf, 9.9995, -9.9995, 99.9999999]]).T
    for n in (0, 3, 6, 9):
        got = fastcsv.format_fixed(x, [n])
        assert got == _savetxt(x, [n]), n
    assert fastcsv.format_fixed(np.array([[-0.0]]), [6]) == b"-0.000000\n"
    assert fastcsv.format_fixed(np.array([[np.nan, -np.inf]]), [3, 0]) == b"nan,-inf\n"


def test_format_fixed_large_and_other_formats(tmp_path):
    with pytest.raises(ValueError):
        fastcsv.format_fixed(np.array([[1e13]]), [6])  # 1e19 >= 1e18
    x = np.array([[1e11 + 0.123456789], [2.0 ** 52 / 1e6]])
    assert fastcsv.format_fixed(x, [6]) == _savetxt(x, [6])  # near the limit: exact too
    assert fastcsv.fixed_decimals(["%.6f", "%.0f"]) == [6, 0]
    assert fastcsv.fixed_decimals(["%.6f", "%.6g"]) is None
    for fmts, data in ((["%.6f", "%.6g"], [[1.5, 2e-9]]), (["%.3f", "%.3f"], [[1e16, 2.0]])):
        buf = io.StringIO()
        fastcsv.write_fixed(buf, np.array(data), fmts)  # np.savetxt's text
        ref = io.StringIO()
        np.savetxt(ref, np.array(data), delimiter=",", fmt=fmts)
        assert buf.getvalue() == ref.getvalue()
    p = tmp_path / "o.csv"
    with open(p, "w", encoding="utf-8") as fh:  # text then bytes through the buffer, in order
        fh.write("h\n")
        fastcsv.write_fixed(fh, np.array([[1.25, -3.0]]), ["%.2f", "%.1f"])
        fh.write("end\n")
    assert p.read_text() == "h\n1.25,-3.0\nend\n"


# ---------------------------------------------------------------------------------------------
# mponav run


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    d = tmp_path_factory.mktemp("fastcsv") / "car"
    write_native(simulate("car", seed=5, duration_s=30.0), d)
    return d


def _copy(src, dst, reference: bytes | None):
    dst.mkdir()
    for f in src.iterdir():
        if f.name != "reference.csv":
            (dst / f.name).write_bytes(f.read_bytes())
    if reference is not None:
        (dst / "reference.csv").write_bytes(reference)
    return dst


def test_run_never_reads_the_reference(tmp_path, car, capsys):
    good = (car / "reference.csv").read_bytes()
    logs = {"good": _copy(car, tmp_path / "good", good),
            "garbage": _copy(car, tmp_path / "garbage", b"t,qw,\x00\xff\nnot,a,number\n,,\n"),
            "none": _copy(car, tmp_path / "none", None)}
    outs = {}
    for name, d in logs.items():
        out = tmp_path / f"{name}.csv"
        assert main(["run", str(d), "-m", "ekf", "-o", str(out)]) == 0
        outs[name] = out.read_bytes()
    capsys.readouterr()
    assert outs["good"] == outs["garbage"] == outs["none"]
    # compare still reads (and checks) the reference
    assert main(["compare", str(logs["garbage"]), "-m", "ekf"]) != 0
    assert "reference.csv" in capsys.readouterr().err


def test_run_output_same_as_savetxt(tmp_path, car, monkeypatch):
    """The output file byte for byte as np.savetxt wrote it, whole and slice by slice."""
    fast, slow = tmp_path / "fast.csv", tmp_path / "slow.csv"
    assert main(["run", str(car), "-m", "ekf", "-o", str(fast), "--extra", "bias"]) == 0
    with monkeypatch.context() as m:
        m.setattr(fastcsv, "fixed_decimals", lambda fmts: None)  # always np.savetxt
        assert main(["run", str(car), "-m", "ekf", "-o", str(slow), "--extra", "bias"]) == 0
        assert main(["run", str(car), "-m", "ekf", "-o", str(tmp_path / "slow_c.csv"),
                     "--chunk-rows", "997"]) == 0
    assert fast.read_bytes() == slow.read_bytes()
    assert main(["run", str(car), "-m", "ekf", "-o", str(tmp_path / "fast_c.csv"),
                 "--chunk-rows", "997"]) == 0
    assert (tmp_path / "fast_c.csv").read_bytes() == (tmp_path / "slow_c.csv").read_bytes()


def test_chunked_run_with_polars_blocks(tmp_path, car, monkeypatch):
    """A chunked run whose files go through the polars block reader (small blocks) writes
    the file the NumPy reader gives."""
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    with monkeypatch.context() as m:
        m.setattr(fastcsv, "MIN_BYTES", 0)
        m.setattr(_util, "_BLOCK_BYTES", 40_000)
        assert main(["run", str(car), "-m", "ekf", "-o", str(a), "--chunk-rows", "997"]) == 0
        assert _util._polars_start(car / "imu.csv", 0) is not None
    with monkeypatch.context() as m:
        _numpy_only(m)
        assert main(["run", str(car), "-m", "ekf", "-o", str(b), "--chunk-rows", "997"]) == 0
    assert a.read_bytes() == b.read_bytes()


def test_last_line_without_line_end(tmp_path, monkeypatch):
    """A large file cut inside its last row: that row is left out and said, as before."""
    rng = np.random.default_rng(11)
    p = _write(tmp_path / "cut.csv", _values(rng, 20_000), seed=4)
    p.write_bytes(p.read_bytes()[:-3])
    fast, slow = _read(p, True, monkeypatch), _read(p, False, monkeypatch)
    _same(fast, slow)
    assert fast[1].shape[0] == 19_999 and "no line end" in fast[2][0]
    with pytest.raises(LogFormatError, match="no line end"):  # without notes: an error
        _util.read_numeric_csv(p)


def test_read_log_reference_keyword(tmp_path, car):
    from mponav.errors import ConfigError
    from mponav.io import read_log

    assert read_log(car).reference is not None
    assert read_log(car, reference=False).reference is None
    with pytest.raises(ConfigError, match="no option 'reference'"):
        read_log(car, reference="0")  # (a user's --opt reference=0)
    p = tmp_path / "g.csv"
    p.write_text("time,gx,gy,gz,ax,ay,az\n" + "".join(
        f"{i * 0.01},0,0,0,0,0,-9.81\n" for i in range(200)))
    opts = dict(columns={"t": "time", "gyr_x": "gx", "gyr_y": "gy", "gyr_z": "gz",
                         "acc_x": "ax", "acc_y": "ay", "acc_z": "az"},
                units={"t": "s", "gyr": "rad/s", "acc": "m/s^2"})
    a = read_log(p, format="generic-csv", reference=False, **opts)  # ignored by the others
    b = read_log(p, format="generic-csv", **opts)
    assert np.array_equal(a.imu.acc_b, b.imu.acc_b)


def test_format_fixed_batches(monkeypatch):
    """Rows formatted batch by batch, each of its own widths: the same text as one batch."""
    rng = np.random.default_rng(21)
    x = rng.standard_normal((25_000, 4)) * np.logspace(-3, 7, 25_000)[:, None]
    x[17_000:17_010] = np.nan
    decimals = [6, 9, 3, 0]
    ref = _savetxt(x, decimals)
    assert fastcsv.format_fixed(x, decimals) == ref
    monkeypatch.setattr(fastcsv, "_BATCH", 1000)
    assert fastcsv.format_fixed(x, decimals) == ref
