"""Magnetometer calibration files (JSON) and applying a loaded calibration.

Layout (version 1)::

    {"format": "mponav-magcal", "version": 1,
     "method": "harmonic" | "ellipsoid" | "hard-iron",
     "units": {"mag": "uT", "angles": "rad"},
     "coefficients": {...},            # per method, below
     "data_span": {"t_start": s | null, "t_end": s | null, "samples": int},
     "quality": {...},                 # the fit's quality figures
     "created_by": "mponav <version>"}

coefficients: harmonic ``{"A", "B", "C", "D", "E"}`` (rad), and ``"hard_iron_offset": [3]``
(in ``units.mag``) when the readings are centred before their heading is taken (its quality
block holds ``n_terms``, 5 or 3 for the fallback fit of A, B, C with D = E = 0, and the
fit's ``notes``; files without them are 5-term fits); ellipsoid ``{"offset": [3],
"W": [[3]x3], "field_strength", "plane_normal": [3] | null}``; hard-iron ``{"offset": [3],
"radius", "plane_normal": [3] | null}``.  Offsets and field strengths are in ``units.mag``.
Every problem on reading raises :class:`CalibrationFileError` naming the file.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from mponav._version import __version__
from mponav.calibration._errors import CalibrationFileError
from mponav.calibration.ellipsoid import EllipsoidCalibration, HardIronCalibration, MagCalQuality
from mponav.calibration.harmonic import HarmonicCalibration

__all__ = [
    "FORMAT",
    "VERSION",
    "Calibration",
    "apply_to_mag",
    "load_calibration",
    "save_calibration",
]

FORMAT = "mponav-magcal"
VERSION = 1
Calibration = HarmonicCalibration | EllipsoidCalibration | HardIronCalibration

_HARMONIC_QUALITY = ("rms_residual", "n_samples", "coverage_rad", "condition")


def _finite_or_none(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _method_of(cal) -> str:
    if isinstance(cal, HarmonicCalibration):
        return "harmonic"
    if isinstance(cal, EllipsoidCalibration):
        return "ellipsoid"
    if isinstance(cal, HardIronCalibration):
        return "hard-iron"
    raise TypeError(f"not a calibration: {type(cal).__name__}")


def save_calibration(
    path,
    cal: Calibration,
    *,
    t_start: float | None = None,
    t_end: float | None = None,
    samples: int | None = None,
    mag_unit: str = "uT",
) -> None:
    """Write ``cal`` to ``path`` as JSON (see the module docstring).

    ``t_start``/``t_end`` (s) and ``samples`` describe the data the fit came from;
    ``samples`` defaults to the fit's own sample count.
    """
    method = _method_of(cal)
    if method == "harmonic":
        coefficients = {k: float(getattr(cal, k)) for k in "ABCDE"}
        if cal.hard_iron_offset is not None:
            coefficients["hard_iron_offset"] = list(cal.hard_iron_offset)
        quality = {k: _finite_or_none(getattr(cal, k)) for k in _HARMONIC_QUALITY}
        quality["n_samples"] = int(cal.n_samples)
        quality["n_terms"] = int(cal.n_terms)
        quality["notes"] = [str(n) for n in cal.notes]
        n = cal.n_samples
    else:
        coefficients = {"offset": cal.offset.tolist()}
        if method == "ellipsoid":
            coefficients["W"] = cal.W.tolist()
            coefficients["field_strength"] = float(cal.field_strength)
        else:
            coefficients["radius"] = float(cal.radius)
        coefficients["plane_normal"] = (
            None if cal.plane_normal is None else cal.plane_normal.tolist()
        )
        quality = cal.quality.to_dict()
        n = cal.quality.n_samples
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "method": method,
        "units": {"mag": mag_unit, "angles": "rad"},
        "coefficients": coefficients,
        "data_span": {
            "t_start": None if t_start is None else float(t_start),
            "t_end": None if t_end is None else float(t_end),
            "samples": int(n if samples is None else samples),
        },
        "quality": quality,
        "created_by": f"mponav {__version__}",
    }
    tmp = f"{os.fspath(path)}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=2, allow_nan=False)
        fh.write("\n")
    os.replace(tmp, path)


def _get(d, key, path, where, types=None):
    if not isinstance(d, dict) or key not in d:
        raise CalibrationFileError(path, f"missing key '{where}{key}'")
    v = d[key]
    if types is not None and not isinstance(v, types):
        raise CalibrationFileError(path, f"'{where}{key}' has the wrong type ({type(v).__name__})")
    return v


def _vector(v, shape, path, name):
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationFileError(path, f"'{name}' is not numeric") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise CalibrationFileError(path, f"'{name}' must be finite numbers of shape {shape}")
    return a


def _number(v, path, name):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CalibrationFileError(path, f"'{name}' must be a finite number")
    return float(v)


def load_calibration(path, *, mag_unit: str = "uT") -> Calibration:
    """Read a calibration file; returns a :class:`HarmonicCalibration`,
    :class:`EllipsoidCalibration` or :class:`HardIronCalibration`.

    ``mag_unit`` is the unit the caller's magnetometer data are in; a vector calibration
    stored in another unit is refused.
    """
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise CalibrationFileError(path, "calibration file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationFileError(path, f"cannot read JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise CalibrationFileError(path, "top level is not a JSON object")
    fmt = _get(doc, "format", path, "")
    if fmt != FORMAT:
        raise CalibrationFileError(path, f"format is {fmt!r}, expected {FORMAT!r}")
    version = _get(doc, "version", path, "")
    if version != VERSION or isinstance(version, bool):
        raise CalibrationFileError(
            path, f"version {version!r} is not supported (expected {VERSION})"
        )
    method = _get(doc, "method", path, "")
    if method not in ("harmonic", "ellipsoid", "hard-iron"):
        raise CalibrationFileError(path, f"unknown method {method!r}")
    units = _get(doc, "units", path, "", dict)
    angles = _get(units, "angles", path, "units.")
    if angles != "rad":
        raise CalibrationFileError(path, f"units.angles is {angles!r}, expected 'rad'")
    file_mag_unit = _get(units, "mag", path, "units.")
    coef = _get(doc, "coefficients", path, "", dict)
    in_mag_unit = method != "harmonic" or coef.get("hard_iron_offset") is not None
    if in_mag_unit and file_mag_unit != mag_unit:
        raise CalibrationFileError(
            path, f"units.mag is {file_mag_unit!r} but the data are in {mag_unit!r}"
        )
    span = _get(doc, "data_span", path, "", dict)
    for k in ("t_start", "t_end", "samples"):
        _get(span, k, path, "data_span.")
    quality = _get(doc, "quality", path, "", dict)
    _get(doc, "created_by", path, "", str)

    if method == "harmonic":
        x = [
            _number(_get(coef, k, path, "coefficients."), path, f"coefficients.{k}")
            for k in "ABCDE"
        ]
        q = {}
        for k in _HARMONIC_QUALITY:
            v = _get(quality, k, path, "quality.")
            q[k] = float("nan") if v is None else _number(v, path, f"quality.{k}")
        n_terms = quality.get("n_terms", 5)  # files written before the 3-term fallback: 5
        if isinstance(n_terms, bool) or n_terms not in (3, 5):
            raise CalibrationFileError(path, f"quality.n_terms must be 3 or 5, got {n_terms!r}")
        if n_terms == 3 and (x[3] != 0.0 or x[4] != 0.0):
            raise CalibrationFileError(
                path, "a 3-term harmonic calibration (quality.n_terms = 3) must have D = E = 0")
        offset = coef.get("hard_iron_offset")
        if offset is not None:
            offset = _vector(offset, (3,), path, "coefficients.hard_iron_offset")
        notes = quality.get("notes", [])
        if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
            raise CalibrationFileError(path, "quality.notes must be a list of strings")
        return HarmonicCalibration(
            *x,
            rms_residual=q["rms_residual"],
            n_samples=int(q["n_samples"]),
            coverage_rad=q["coverage_rad"],
            condition=q["condition"],
            n_terms=int(n_terms),
            notes=tuple(notes),
            hard_iron_offset=offset,
        )
    offset = _vector(_get(coef, "offset", path, "coefficients."), (3,), path, "coefficients.offset")
    normal = _get(coef, "plane_normal", path, "coefficients.")
    normal = None if normal is None else _vector(normal, (3,), path, "coefficients.plane_normal")
    try:
        qual = MagCalQuality.from_dict(quality)
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationFileError(path, f"bad 'quality' block: {exc!r}") from None
    if method == "ellipsoid":
        W = _vector(_get(coef, "W", path, "coefficients."), (3, 3), path, "coefficients.W")
        if not np.allclose(W, W.T, rtol=0, atol=1e-9 * np.abs(W).max()) or not np.all(
            np.linalg.eigvalsh(0.5 * (W + W.T)) > 0
        ):
            raise CalibrationFileError(path, "coefficients.W is not symmetric positive definite")
        F = _number(
            _get(coef, "field_strength", path, "coefficients."), path, "coefficients.field_strength"
        )
        return EllipsoidCalibration(offset, W, F, qual, plane_normal=normal)
    R = _number(_get(coef, "radius", path, "coefficients."), path, "coefficients.radius")
    return HardIronCalibration(offset, R, qual, plane_normal=normal)


def apply_to_mag(cal: Calibration, mag_b) -> np.ndarray:
    """Apply a vector calibration (ellipsoid or hard-iron) to readings ``mag_b`` (..., 3).

    A harmonic calibration corrects headings, not vectors: use ``cal.apply(psi)``.
    """
    if isinstance(cal, (EllipsoidCalibration, HardIronCalibration)):
        return cal.apply(mag_b)
    if isinstance(cal, HarmonicCalibration):
        from mponav.errors import ConfigError

        raise ConfigError(
            "a harmonic calibration corrects headings, not magnetometer vectors: "
            "use HarmonicCalibration.apply(psi)"
        )
    raise TypeError(f"not a calibration: {type(cal).__name__}")
