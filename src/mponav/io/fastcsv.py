"""Fast numeric CSV reading (polars) and writing (vectorised NumPy), exact to the slow ways.

:func:`read_rows` parses the data rows of a large numeric CSV file with polars and returns the
array ``np.loadtxt`` gives (polars parses floats with correct rounding: bit-identical), or None
at the least doubt (polars not installed, a null anywhere, a field that is not a number, a
line of another width, a lone carriage return, ...), so that the caller's NumPy path and then
its line-by-line path (which name the exact problem) run unchanged.  Small files are left to
NumPy: importing polars costs more than it saves on them.

:func:`format_fixed` formats an ``(n, k)`` array as ``np.savetxt(fh, data, delimiter=",",
fmt=["%.{N}f", ...])`` does, byte for byte, about ten times faster; :func:`write_fixed` uses it
where it applies and ``np.savetxt`` elsewhere.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["MIN_BYTES", "fixed_decimals", "format_fixed", "parse_block", "polars", "read_rows",
           "write_fixed"]

#: Files smaller than this are read by NumPy (no polars import: start-up matters on short logs)
MIN_BYTES = 1 << 20

_polars = None  # the module once imported, False when it cannot be


def polars():
    """The polars module, or None when it cannot be imported (then NumPy reads everything)."""
    global _polars
    if _polars is None:
        try:
            import polars as pl

            _polars = pl
        except Exception:  # not installed, or broken: the NumPy paths are exact too
            _polars = False
    return _polars or None


def _lone_cr(b) -> bool:
    """True when ``b`` holds a carriage return that is not part of a CRLF (a text-mode line
    end of its own, which polars does not take as one)."""
    if b"\r" not in b:
        return False
    return b.count(b"\r") != b.count(b"\r\n")


def parse_block(data, delimiter: str, n: int, n_trailing: int, skip_lines: int = 0):
    """The ``(rows, n)`` float64 array of CSV bytes ``data`` (after ``skip_lines`` raw lines)
    of ``n`` numeric columns and ``n_trailing`` empty ones, by polars; None when polars is not
    there, raises, or anything is unusual: a null (an empty field, a short line, a blank
    line), a non-empty trailing field, more fields than ``n + n_trailing``, no rows."""
    pl = polars()
    if pl is None or len(delimiter) != 1 or not delimiter.isascii() or delimiter in "\r\n\"#":
        return None
    width = n + n_trailing
    schema = {f"c{j}": pl.Float64 for j in range(width)}
    try:
        df = pl.read_csv(data, has_header=False, separator=delimiter, comment_prefix="#",
                         quote_char=None, skip_lines=skip_lines, schema=schema,
                         truncate_ragged_lines=False, raise_if_empty=False, ignore_errors=False)
    except Exception:
        return None
    if df.width != width or df.height == 0:
        return None
    nulls = df.null_count().row(0)
    if any(nulls[:n]) or any(k != df.height for k in nulls[n:]):
        return None
    out = df.select(df.columns[:n]).to_numpy(order="c") if n_trailing else df.to_numpy(order="c")
    out = np.asarray(out, dtype=np.float64)
    if out.ndim != 2 or out.shape != (df.height, n):
        return None
    return out


def read_rows(path, delimiter: str, n: int, n_trailing: int, skip_lines: int):
    """The data rows of the numeric CSV file ``path`` whose first ``skip_lines`` lines are
    comments, blank lines and the header (as ``np.loadtxt(path, skiprows=skip_lines, ...)``
    reads them), or None: a file under :data:`MIN_BYTES`, polars missing, or any doubt
    (:func:`parse_block`)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            if fh.tell() < MIN_BYTES or polars() is None:
                return None
            fh.seek(0)
            data = fh.read()
    except OSError:
        return None
    # the header's line counted as text mode does: no lone CR before it
    start = 0
    for _ in range(skip_lines):
        i = data.find(b"\n", start)
        if i < 0:
            return None
        start = i + 1
    if _lone_cr(data):
        return None
    end = len(data)
    while end > start and data[end - 1] in b"\r\n":  # blank lines at the end (skipped)
        end -= 1
    if data.count(b"\n", end) > 1:
        data = data[:end] + b"\n"
    return parse_block(data, delimiter, n, n_trailing, skip_lines=skip_lines)


# ---------------------------------------------------------------------------------------------
# Writing

_FIXED = re.compile(r"%\.(\d{1,2})f")
#: |x|·10^N at or above this is left to np.savetxt (k no longer fits the integer digits)
_LIMIT = 1e18
#: rows formatted at a time (the working arrays stay in cache, and under the 1 MiB mmap
#: threshold the chunked run sets)
_BATCH = 8192


def fixed_decimals(fmts) -> list[int] | None:
    """The N of each ``"%.Nf"`` format, or None when one is anything else."""
    out = []
    for f in fmts:
        m = _FIXED.fullmatch(str(f))
        if m is None or int(m.group(1)) > 17:
            return None
        out.append(int(m.group(1)))
    return out


def _column(x: np.ndarray, dec: int):
    """``(k, neg, bad)`` of one column: ``k`` the uint64 of round(|x|·10^dec) as printf rounds
    it, ``neg`` the sign bit of the finite values, ``bad`` the non-finite ones.  Raises
    ValueError when a value is too large."""
    bad = ~np.isfinite(x)
    a = np.abs(x)
    if bad.any():
        a[bad] = 0.0
    y = a * (10.0 ** dec)
    if not (y < _LIMIT).all():
        raise ValueError("a value too large for the fixed-point formatter")
    # fl(|x|·10^N) is within an ulp (<= y·2^-52) of the exact product: where a half-integer
    # lies within two ulps of it (or the product has no fraction bits left) printf may round
    # otherwise, so those few take the digits of Python's own "%.*f"
    frac = y - np.floor(y)
    frac -= 0.5
    near = np.abs(frac, out=frac) <= y * 2.0 ** -50
    near |= y >= 2.0 ** 52
    k = np.rint(y).astype(np.uint64)
    for i in np.flatnonzero(near):
        if not bad[i]:
            k[i] = int(("%.*f" % (dec, float(a[i]))).replace(".", ""))
    neg = np.signbit(x)
    neg &= ~bad
    return k, neg, bad


def _zero_padded(k: np.ndarray, digits: int) -> np.ndarray:
    """``(digits, rows)`` uint8 ASCII digits of ``k`` (< 10^digits), zero-padded, the most
    significant first (digit by digit: each row of the result is contiguous)."""
    buf = np.empty((digits, len(k)), dtype=np.uint8)
    v = k.astype(np.uint32) if digits <= 9 else k
    ten = v.dtype.type(10)
    for i in range(digits - 1, -1, -1):
        q = v // ten  # (a division by a constant is fast, "%" is not)
        np.subtract(v, q * ten, out=buf[i], casting="unsafe")
        v = q
    buf += 48
    return buf


def _digits(v: int) -> int:
    return len(str(int(v)))


def format_fixed(data, decimals) -> bytes:
    """``data`` (an ``(n, k)`` array) as ``np.savetxt(fh, data, delimiter=",",
    fmt=["%.{N}f" for N in decimals])`` writes it, byte for byte: rows ended by ``"\\n"``,
    ``nan``/``inf``/``-inf`` as printf prints them, ``-0.000`` for a negative that rounds to
    zero.  Raises ValueError when a value times 10^N reaches 1e18 (use np.savetxt)."""
    data = np.asarray(data, dtype=np.float64)
    if data.ndim == 1:
        data = data.reshape(-1, 1)
    decimals = [int(d) for d in decimals]
    if data.ndim != 2 or data.shape[1] != len(decimals):
        raise ValueError(f"data of shape {data.shape} for {len(decimals)} formats")
    if data.shape[0] == 0:
        return b""
    return b"".join(_format_batch(data[i : i + _BATCH], decimals)
                    for i in range(0, data.shape[0], _BATCH))


def _format_batch(data: np.ndarray, decimals: list[int]) -> bytes:
    rows = data.shape[0]
    fields = []
    row_w = 0
    for j, dec in enumerate(decimals):
        k, neg, bad = _column(data[:, j], dec)
        nd = max(1, _digits(int(k.max())) - dec)  # integer digits of the widest
        has_neg = bool(neg.any())
        w = has_neg + nd + (dec + 1 if dec else 0)  # sign, integer digits, ".", decimals
        if bad.any():
            w = max(w, 4)
        else:
            bad = None
        fields.append((k, neg if has_neg else None, bad, dec, nd, row_w, w))
        row_w += w + 1  # "," after each field, "\\n" after the last
    out = np.zeros((rows, row_w), dtype=np.uint8)
    for j, (k, neg, bad, dec, nd, off, w) in enumerate(fields):
        end = off + w
        s = end - (nd + dec + (1 if dec else 0))  # the first integer digit's column
        z = _zero_padded(k, nd + dec)
        out[:, s : s + nd] = z[:nd].T
        if dec:
            out[:, s + nd] = 46  # "."
            out[:, s + nd + 1 : end] = z[nd:].T
        lead = None
        if nd > 1:  # blank the leading zeros of the integer part
            ip = k // np.uint64(10 ** dec) if dec else k
            lead = np.zeros(rows, dtype=np.int64)
            for p in range(nd - 1, 0, -1):  # fewer than p + 1 integer digits: lead 0 at p
                small = ip < np.uint64(10 ** p)
                np.putmask(out[:, s + nd - 1 - p], small, 0)
                lead += small
        if neg is not None:
            r = np.flatnonzero(neg)
            out[r, s - 1 + (lead[r] if lead is not None else 0)] = 45  # "-"
        if bad is not None:
            for r in np.flatnonzero(bad):
                text = ("%.*f" % (dec, float(data[r, j]))).encode()
                out[r, off:end] = 0
                out[r, end - len(text) : end] = np.frombuffer(text, dtype=np.uint8)
        out[:, end] = 44  # ","
    out[:, -1] = 10  # "\\n"
    return out[out != 0].tobytes()


def write_fixed(fh, data, fmts) -> None:
    """Write the rows of ``data`` to the text file ``fh`` as ``np.savetxt(fh, data,
    delimiter=",", fmt=fmts)`` does: by :func:`format_fixed` when every format is ``"%.Nf"``
    and the values fit, else by np.savetxt itself."""
    dec = fixed_decimals(fmts)
    if dec is not None:
        try:
            text = format_fixed(data, dec)
        except ValueError:
            pass
        else:
            buf = getattr(fh, "buffer", None)
            if buf is not None and getattr(fh, "encoding", "").lower().replace("-", "") in (
                    "utf8", "ascii"):
                fh.flush()  # the text written before, then these bytes (ASCII) as they are
                buf.write(text)
            else:
                fh.write(text.decode("ascii"))
            return
    np.savetxt(fh, data, delimiter=",", fmt=fmts)
