"""Helpers shared by the log readers: CSV parsing with precise errors, units, frames, decimation."""

from __future__ import annotations

import difflib
import warnings
from pathlib import Path

import numpy as np

from mponav.errors import LogFormatError

#: Body FRD from a sensor frame whose z axis points up at rest (x forward, y left, z up):
#: ``v_frd = FRD_FROM_ZUP * v_sensor`` (a 180° rotation about x).
FRD_FROM_ZUP = np.array([1.0, -1.0, -1.0])
#: The same rotation as a quaternion (sensor ← FRD and FRD ← sensor are equal: it is its own inverse).
Q_ZUP_FROM_FRD = np.array([0.0, 1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------------------------
# CSV


def closest_name(name: str, found) -> str:
    """``"; did you mean 'x'?"`` or ``""``."""
    m = difflib.get_close_matches(name, list(found), n=1, cutoff=0.5)
    if not m:
        m = [f for f in found if f.lower() == name.lower()]
    return f"; did you mean '{m[0]}'?" if m else ""


def _header_line(path: Path) -> tuple[int, str]:
    """(0-based line index, text) of the first line that is neither blank nor a # comment."""
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        for i, line in enumerate(fh):
            s = line.strip()
            if s and not s.startswith("#"):
                return i, line.rstrip("\r\n")
    raise LogFormatError(path, "empty file (expected a header line naming the columns)")


def _unterminated_last_line(path: Path) -> bool:
    """True when the file's last line holds data (not blank, not a ``#`` comment) and has no
    line end: a file cut short may end inside a number there ("1.2345" read as "1.2")."""
    with open(path, "rb") as fh:
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(0, size - 65536))
        tail = fh.read()
    if not tail or tail.endswith((b"\n", b"\r")):
        return False
    last = tail.rsplit(b"\n", 1)[-1].decode("utf-8", errors="replace").strip()
    return bool(last) and not last.startswith("#")


def _cut_last_row(path: Path, lineno: int, notes: list | None) -> None:
    """The unterminated last data row (line ``lineno``) is not used: said in ``notes``, or an
    error when the caller keeps no notes."""
    what = (f"line {lineno} (the last) has no line end: the file may be cut short inside it "
            "(a cut number reads as a wrong value)")
    if notes is None:
        raise LogFormatError(path, what + "; end the file with a line end")
    text = f"{path.name}: {what}, so that row is not used"
    if text not in notes:
        notes.append(text)


def _csv_header(path: Path, delimiter: str) -> tuple[int, list[str], int]:
    """``(header line index, column names, trailing delimiters)`` of a numeric CSV file,
    checked: a file that exists and is not empty, named columns, no name twice."""
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    if path.stat().st_size == 0:
        raise LogFormatError(path, "empty file (expected a header line naming the columns)")
    h_index, header = _header_line(path)
    names = [n.strip() for n in header.split(delimiter)]
    n_trailing = 0
    while names and names[-1] == "":
        names.pop()  # trailing delimiter
        n_trailing += 1
    if not names:
        raise LogFormatError(path, f"line {h_index + 1}: header names no columns")
    empty = [i for i, n in enumerate(names) if not n]
    if empty:
        raise LogFormatError(path, f"line {h_index + 1}: column {empty[0] + 1} of the header has no name")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise LogFormatError(path, f"line {h_index + 1}: column name '{dup[0]}' appears twice in the header")
    return h_index, names, n_trailing


def _fast_rows(source, delimiter: str, n: int, n_trailing: int, **kw) -> np.ndarray | None:
    """The rows of ``source`` (a path or a list of lines) by ``np.loadtxt``, or None when
    they need the slow path (a bad field, a line of another width, an empty field).  A large
    file is parsed by polars when it can be (:func:`mponav.io.fastcsv.read_rows`: the same
    array, or None at the least doubt and then ``np.loadtxt`` as ever)."""
    if isinstance(source, Path) and set(kw) <= {"skiprows", "encoding"}:
        from mponav.io import fastcsv

        data = fastcsv.read_rows(source, delimiter, n, n_trailing, int(kw.get("skiprows", 0)))
        if data is not None:
            return data
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": reported below
            # Every column is read, so a line with one field too many is not silently cut to
            # the header's width (the slow path names it); the empty fields of a trailing
            # delimiter read as 0 and are checked to be empty.
            converters = {j: (lambda s: 0.0 if not s.strip() else np.nan)
                          for j in range(n, n + n_trailing)}
            data = np.loadtxt(source, delimiter=delimiter, ndmin=2, comments="#", dtype=float,
                              converters=converters or None, **kw)
    except ValueError:
        return None
    if data.shape[1] != n + n_trailing or (data[:, n:] != 0).any():
        return None
    return data[:, :n]


def _slow_rows(path: Path, numbered_lines, names: list[str], n_trailing: int, delimiter: str):
    """``(rows, lines with empty fields past the last column, line number of an unterminated
    last row or 0)`` of data lines ``(lineno, line)``, naming the exact problem of a bad one
    (a line of fewer or more fields than the header, a field that is not a number) and
    reading an empty field as NaN."""
    n = len(names)
    rows = []
    last_cut = 0
    extra_empty: list[int] = []
    for lineno, line in numbered_lines:
        fields = line.rstrip("\r\n").split(delimiter)
        cut = not line.endswith("\n")  # the last line, without its newline
        if len(fields) < n:
            last = " (the last line is cut short: truncated file?)" if cut else ""
            raise LogFormatError(
                path, f"line {lineno} has {len(fields)} fields but the header has {n}{last}"
            )
        if cut and any(not f.strip() for f in fields[:n]):
            raise LogFormatError(
                path, f"line {lineno} (the last) has empty fields and no line end: truncated file?"
            )
        if any(f.strip() for f in fields[n:]):
            raise LogFormatError(path, f"line {lineno} has {len(fields)} fields but the header has {n}")
        if len(fields) > n + n_trailing:  # empty fields past the header's: nothing shifts
            extra_empty.append(lineno)
        row = []
        for j in range(n):
            f = fields[j].strip()
            if f == "":
                row.append(np.nan)
                continue
            try:
                row.append(float(f))
            except ValueError:
                raise LogFormatError(
                    path, f"line {lineno}, column '{names[j]}': cannot read '{f[:40]}' as a number"
                ) from None
        rows.append(row)
        last_cut = lineno if cut else 0
    return rows, extra_empty, last_cut


def _extra_empty_note(path: Path, extra_empty: list[int], notes: list | None) -> None:
    if extra_empty and notes is not None:
        k = len(extra_empty)
        notes.append(f"{path.name}: {k} line{'s' if k > 1 else ''} with empty fields after the "
                     f"last column (first: line {extra_empty[0]}), ignored")


def _data_lines(fh, h_index: int):
    """``(lineno, line)`` of the data lines after the header: not blank, not ``#`` comments."""
    for lineno, line in enumerate(fh, start=1):
        if lineno <= h_index + 1:
            continue
        s = line.strip()
        if s and not s.startswith("#"):
            yield lineno, line


def read_numeric_csv(path, delimiter: str = ",", *, notes: list | None = None) -> tuple[list[str], np.ndarray]:
    """Header names (stripped) and an ``(n_rows, n_columns)`` float array of a numeric CSV file.

    Blank lines and lines starting with ``#`` are skipped; a trailing delimiter on every line
    (an empty last header name) is tolerated; an empty field reads as NaN.  Errors name the file
    line (1-based, as an editor shows it) and the column: an empty file, a header without rows,
    a field that is not a number, a line with fewer or more fields than the header (a
    truncated line; an extra field would shift the values after it).  A last data line without
    a line end may be cut inside its last number: it is not used, and ``notes`` (a list the
    reader puts into ``meta["notes"]``) says so; without ``notes`` it is an error.
    """
    path = Path(path)
    h_index, names, n_trailing = _csv_header(path, delimiter)
    n = len(names)
    cut = _unterminated_last_line(path)
    data = _fast_rows(path, delimiter, n, n_trailing, skiprows=h_index + 1, encoding="utf-8-sig")
    if data is not None and data.shape[0] > 0:
        if cut:
            _cut_last_row(path, data_line_numbers(path)[-1], notes)
            data = data[:-1]
            if data.shape[0] == 0:
                raise LogFormatError(path, "header only, no data rows (the one row has no line end: cut short?)")
        return names, data
    # Slow path: find the exact problem (or parse empty fields as NaN).
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        rows, extra_empty, last_cut = _slow_rows(path, _data_lines(fh, h_index), names,
                                                 n_trailing, delimiter)
    _extra_empty_note(path, extra_empty, notes)
    if last_cut:
        _cut_last_row(path, last_cut, notes)
        rows.pop()
        if not rows:
            raise LogFormatError(path, "header only, no data rows (the one row has no line end: cut short?)")
    if not rows:
        raise LogFormatError(path, "header only, no data rows")
    return names, np.array(rows, dtype=float)


#: :func:`iter_numeric_csv` turns text lines into numbers this many at a time
_PARSE_PIECE = 50_000


def iter_numeric_csv(path, rows: int, delimiter: str = ",", *, notes: list | None = None):
    """:func:`read_numeric_csv` one block of at most ``rows`` data rows at a time, for files
    too long to hold: yields ``(names, data, line numbers)`` with the same checks, the same
    errors (naming the file line) and the same notes (said once the file is read through).
    Memory is one block, whatever the file's length."""
    path = Path(path)
    h_index, names, n_trailing = _csv_header(path, delimiter)
    n = len(names)
    extra_empty: list[int] = []
    seen = 0

    def block(lines, numbers):
        data = _fast_rows(lines, delimiter, n, n_trailing)
        cut = not lines[-1].endswith("\n")
        if data is None or data.shape[0] != len(lines):
            found, empty, last_cut = _slow_rows(path, zip(numbers, lines), names, n_trailing,
                                                delimiter)
            extra_empty.extend(empty)
            data = np.array(found, dtype=float).reshape(-1, n)
            cut = bool(last_cut)
        nums = np.asarray(numbers, dtype=np.int64)
        if cut:  # only the file's last line can lack its line end
            _cut_last_row(path, int(nums[-1]), notes)
            data, nums = data[:-1], nums[:-1]
        return data, nums

    def parts():
        """Blocks of at most ``rows`` rows, each parsed in pieces: a piece's text lines are
        freed as soon as they are numbers (a line of text takes ~3× its float64 row)."""
        piece = min(rows, _PARSE_PIECE)
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            lines: list[str] = []
            numbers: list[int] = []
            done: list = []
            n_done = 0
            for lineno, line in _data_lines(fh, h_index):
                lines.append(line)
                numbers.append(lineno)
                if len(lines) == piece or n_done + len(lines) == rows:
                    done.append(block(lines, numbers))
                    n_done += len(lines)
                    lines, numbers = [], []
                    if n_done == rows:
                        yield done
                        done, n_done = [], 0
            if lines:
                done.append(block(lines, numbers))
            if done:
                yield done

    def groups():
        for done in parts():
            data = np.concatenate([d for d, _ in done]) if len(done) > 1 else done[0][0]
            nums = np.concatenate([k for _, k in done]) if len(done) > 1 else done[0][1]
            yield data, nums

    start = _polars_start(path, h_index)
    if start is not None:  # a large file: blocks of its bytes parsed by polars
        found = _polars_groups(path, start, h_index + 2, rows, delimiter, n, n_trailing, block)
    else:
        found = groups()
    for data, nums in found:
        seen += len(data)
        if len(data):
            yield names, data, nums
    _extra_empty_note(path, extra_empty, notes)
    if not seen:
        raise LogFormatError(path, "header only, no data rows")


#: bytes of a large file that :func:`iter_numeric_csv` parses at a time with polars
_BLOCK_BYTES = 4 << 20


def _polars_start(path: Path, h_index: int) -> int | None:
    """The byte offset of the line after the header when :func:`iter_numeric_csv` may parse
    the file with polars (at least :data:`mponav.io.fastcsv.MIN_BYTES`, polars importable,
    the lines up to the header ended as text mode ends them), else None."""
    from mponav.io import fastcsv

    if path.stat().st_size < fastcsv.MIN_BYTES or fastcsv.polars() is None:
        return None
    pos = 0
    with open(path, "rb") as fh:
        for _ in range(h_index + 1):
            line = fh.readline()
            if not line.endswith(b"\n") or fastcsv._lone_cr(line):
                return None
            pos += len(line)
    return pos


def _polars_groups(path: Path, start: int, first_line: int, rows: int, delimiter: str, n: int,
                   n_trailing: int, text_block):
    """``(data, line numbers)`` of :func:`iter_numeric_csv` (blocks of ``rows`` data rows, the
    last one shorter) from the bytes of ``path`` after ``start`` (line ``first_line``): each
    block of about :data:`_BLOCK_BYTES` whose lines are all plain data rows is parsed by
    polars (:func:`mponav.io.fastcsv.parse_block`); one it refuses (a null: an empty field,
    a blank line), one with a comment or a lone carriage return, and the last line without a
    line end go line by line
    through ``text_block`` (``(lines, numbers) -> (data, numbers)``: the checks and errors
    of the text path)."""
    import io

    from mponav.io import fastcsv

    lineno = first_line

    def as_text(buf: bytes):
        nonlocal lineno
        lines: list[str] = []
        numbers: list[int] = []
        for line in io.StringIO(buf.decode("utf-8", errors="replace"), newline=None):
            s = line.strip()
            if s and not s.startswith("#"):
                lines.append(line)
                numbers.append(lineno)
                if len(lines) == _PARSE_PIECE:
                    yield text_block(lines, numbers)
                    lines, numbers = [], []
            lineno += 1
        if lines:
            yield text_block(lines, numbers)

    def pieces():
        nonlocal lineno
        size = _BLOCK_BYTES
        with open(path, "rb") as fh:
            fh.seek(start)
            while True:
                buf = fh.read(size)
                if not buf:
                    return
                cut = buf.rfind(b"\n") + 1
                if cut == 0:
                    if len(buf) < size:  # the last line, without its line end
                        yield from as_text(buf)
                        return
                    fh.seek(-len(buf), 1)  # a line longer than the block: a larger one
                    size *= 2
                    continue
                if cut < len(buf):  # the partial line is read again with the next block
                    fh.seek(cut - len(buf), 1)
                    body = buf[:cut]
                else:
                    body = buf
                data = None
                # a comment line (polars would skip it, the text path counts it): as text;
                # blank lines and odd whitespace come out of polars as a null or an error
                if b"#" not in body and not fastcsv._lone_cr(body):
                    data = fastcsv.parse_block(body, delimiter, n, n_trailing)
                k = body.count(b"\n")
                if data is not None and data.shape[0] == k:
                    yield data, np.arange(lineno, lineno + k, dtype=np.int64)
                    lineno += k
                else:
                    yield from as_text(body)

    held_d: list[np.ndarray] = []
    held_n: list[np.ndarray] = []
    have = 0
    for d, nums in pieces():
        if not len(d):
            continue
        held_d.append(d)
        held_n.append(nums)
        have += len(d)
        while have >= rows:
            data = np.concatenate(held_d) if len(held_d) > 1 else held_d[0]
            lines = np.concatenate(held_n) if len(held_n) > 1 else held_n[0]
            yield data[:rows], lines[:rows]
            held_d, held_n = ([data[rows:]], [lines[rows:]]) if have > rows else ([], [])
            have -= rows
    if have:
        yield (np.concatenate(held_d) if len(held_d) > 1 else held_d[0],
               np.concatenate(held_n) if len(held_n) > 1 else held_n[0])


def data_line_numbers(path) -> list[int]:
    """1-based file line of each data row of a CSV that :func:`read_numeric_csv` reads (the
    rows after the header that are neither blank nor ``#`` comments), to name a row in a message."""
    path = Path(path)
    h_index, _ = _header_line(path)
    out = []
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            if lineno > h_index + 1:
                s = line.strip()
                if s and not s.startswith("#"):
                    out.append(lineno)
    return out


def require_columns(path, names: list[str], wanted, what: str = "") -> list[int]:
    """Indices of ``wanted`` in ``names``; a missing one raises naming it, what was found and the closest."""
    idx = []
    for w in wanted:
        if w not in names:
            hint = closest_name(w, [n for n in names if n not in wanted])
            raise LogFormatError(
                path, f"missing column '{w}'{what} (found: {', '.join(names)}){hint}"
            )
        idx.append(names.index(w))
    return idx


def all_or_none(path, names, group) -> bool:
    """True if every column of ``group`` is present, False if none is; a partial group raises."""
    have = [g for g in group if g in names]
    if have and len(have) != len(group):
        missing = [g for g in group if g not in names]
        raise LogFormatError(
            path, f"has column(s) {', '.join(have)} but not {', '.join(missing)} (give all of {', '.join(group)} or none)"
        )
    return bool(have)


# ---------------------------------------------------------------------------------------------
# Units

_MAG_UNITS = {
    # canonical unit, factor to that unit
    "ut": ("uT", 1.0), "µt": ("uT", 1.0), "μt": ("uT", 1.0), "microtesla": ("uT", 1.0),
    "nt": ("uT", 1e-3), "nanotesla": ("uT", 1e-3),
    "mt": ("uT", 1e3), "millitesla": ("uT", 1e3),
    "t": ("uT", 1e6), "tesla": ("uT", 1e6),
    "g": ("uT", 100.0), "gauss": ("uT", 100.0), "gs": ("uT", 100.0), "ga": ("uT", 100.0),
    "mg": ("uT", 0.1), "milligauss": ("uT", 0.1), "mga": ("uT", 0.1),
    "a.u.": ("a.u.", 1.0), "au": ("a.u.", 1.0), "arbitrary": ("a.u.", 1.0),
    "arb": ("a.u.", 1.0), "counts": ("a.u.", 1.0),
}
MAG_UNITS_ACCEPTED = "uT (µT), nT, mT, T, G (gauss), mG, a.u. (arbitrary)"


def mag_unit(unit, path=None) -> tuple[str, float]:
    """(canonical unit, factor): readings × factor are in the canonical unit (µT or a.u.)."""
    k = str(unit).strip().lower()
    if k not in _MAG_UNITS:
        raise LogFormatError(path, f"unknown magnetometer unit '{unit}' (accepted: {MAG_UNITS_ACCEPTED})")
    return _MAG_UNITS[k]


GYR_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0, "dps": np.pi / 180.0, "°/s": np.pi / 180.0}
STANDARD_GRAVITY = 9.80665
ACC_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": STANDARD_GRAVITY, "mg": STANDARD_GRAVITY * 1e-3}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6, "ns": 1e-9}


def unit_factor(table: dict, unit, what: str, path=None) -> float:
    """Factor to SI for ``unit`` in ``table`` (case-insensitive); unknown raises naming ``what``."""
    k = str(unit).strip().lower()
    for name, v in table.items():
        if k == name.lower():
            return v
    raise LogFormatError(path, f"unknown {what} unit '{unit}' (accepted: {', '.join(table)})")


# ---------------------------------------------------------------------------------------------
# Time and geometry


def decimate_indices(t: np.ndarray, rate_hz: float | None) -> np.ndarray:
    """Indices of the first sample in each ``1/rate_hz`` interval counted from ``t[0]`` (all if None)."""
    t = np.asarray(t, dtype=float)
    if rate_hz is None or len(t) == 0:
        return np.arange(len(t))
    if not rate_hz > 0:
        raise ValueError(f"gps_rate_hz must be positive or None, got {rate_hz!r}")
    # A small tolerance so that samples exactly on a multiple of the period start a new interval.
    bins = np.floor((t - t[0]) * rate_hz + 1e-6)
    return np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])


def repair_time_order(t: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(index array sorting ``t`` and dropping repeated timestamps, n_reordered, n_duplicates).

    Stable: among equal timestamps the first in file order is kept.
    """
    t = np.asarray(t, dtype=float)
    order = np.argsort(t, kind="stable")
    n_reordered = int((np.diff(t) < 0).sum()) if len(t) > 1 else 0
    ts = t[order]
    keep = np.r_[True, ts[1:] != ts[:-1]] if len(ts) else np.zeros(0, bool)
    return order[keep], n_reordered, int((~keep).sum())


def zero_rows(*arrays) -> np.ndarray:
    """Rows where every value of every array is exactly 0 (an uninitialised first record)."""
    out = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        out &= (np.asarray(a).reshape(len(a), -1) == 0).all(axis=1)
    return out


def count_skip(meta: dict, stream: str, n: int) -> None:
    """Add ``n`` to ``meta['skipped_samples'][stream]`` (sanitize adds its own counts later)."""
    if n:
        sk = meta.setdefault("skipped_samples", {})
        sk[stream] = sk.get(stream, 0) + int(n)


def json_safe(obj):
    """A copy of ``obj`` that ``json.dump`` accepts (numpy scalars/arrays → Python numbers/lists)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def add_note(meta: dict, note: str) -> None:
    """Append ``note`` to ``meta['notes']`` once (a single-string ``notes`` becomes a list)."""
    notes = meta.get("notes")
    if not isinstance(notes, list):
        from mponav.log import _as_note_list

        notes = meta["notes"] = _as_note_list(notes)
    if note not in notes:
        notes.append(note)


#: Named sensor frames → matrix M with ``v_frd = M @ v_sensor`` (each right-handed).
BODY_FRAMES = {
    "FRD": np.eye(3),
    "NED": np.eye(3),
    "FLU": np.diag([1.0, -1.0, -1.0]),
    "NWU": np.diag([1.0, -1.0, -1.0]),
    "RFU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "ENU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
}


def body_frame_matrix(frame, path=None) -> np.ndarray:
    """M with ``v_frd = M @ v_sensor`` from a frame name (BODY_FRAMES) or a 3×3 rotation matrix."""
    if isinstance(frame, str):
        key = frame.strip().upper()
        if key not in BODY_FRAMES:
            raise LogFormatError(
                path, f"unknown sensor frame '{frame}' (accepted: {', '.join(BODY_FRAMES)}, or a 3x3 rotation matrix)"
            )
        return BODY_FRAMES[key].copy()
    M = np.asarray(frame, dtype=float)
    if M.shape != (3, 3) or not np.allclose(M @ M.T, np.eye(3), atol=1e-9) or np.linalg.det(M) < 0:
        raise LogFormatError(path, "frame matrix must be a 3x3 rotation (orthonormal, det +1) mapping sensor to FRD")
    return M
