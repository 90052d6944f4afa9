"""Estimates written for other tools: TUM trajectories (evo), KML (Google Earth) and GPX tracks.

=======  ===========================================================================================
format   content
=======  ===========================================================================================
``tum``  ``timestamp tx ty tz qx qy qz qw``, one pose per line, single spaces, ``#`` comment
         header (the format of the TUM RGB-D benchmark, read by evo's
         ``file_interface.read_tum_trajectory_file``).  Time in s (the log's clock); the
         quaternion is body (FRD) → NED, Hamilton, unit, ``qw >= 0``; the position is the
         INS's, in metres in a local NED frame whose origin is its first estimated position.
         An AHRS estimates no position: its positions are written as 0 (an orientation-only
         trajectory; compare it with evo's ``--pose_relation angle_deg``) and a note says so.
``kml``  the INS track (lat, lon, alt) as one KML 2.2 ``LineString`` (altitude mode absolute)
``gpx``  the INS track as one GPX 1.1 ``trk``/``trkseg`` of ``trkpt`` (``ele``; ``time`` only
         when the log's clock is Unix time, i.e. UTC seconds since 1970)
=======  ===========================================================================================

Samples without an estimate (NaN: an INS still aligning) are left out, with a note.  KML and
GPX need a position: an AHRS estimate raises :class:`~mponav.errors.ConfigError`.  The
altitude is the estimator's (the GPS's datum: WGS-84 ellipsoid for the simulator); KML and
GPX viewers take it as above mean sea level, so a track may float or sink by the geoid
height (tens of metres).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from mponav.errors import ConfigError

__all__ = ["EXPORT_FORMATS", "has_position", "write", "write_gpx", "write_kml", "write_tum"]

#: The formats :func:`write` knows, with a one-line description.
EXPORT_FORMATS = {
    "tum": "TUM trajectory: timestamp tx ty tz qx qy qz qw (evo)",
    "kml": "KML track of the INS position (Google Earth)",
    "gpx": "GPX track of the INS position",
}

#: A time between these (s since 1970) is taken as Unix time (2000-01-01 .. 2100-01-01):
#: no device uptime is that long.
UNIX_TIME_RANGE = (946684800.0, 4102444800.0)


def has_position(est) -> bool:
    """True when the estimate holds a position (an INS: ``extra`` lat, lon, alt)."""
    x = est.extra or {}
    return all(k in x for k in ("lat", "lon", "alt"))


def _out_path(path) -> Path:
    path = Path(path)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _skipped_note(n_skip: int, n: int, what: str) -> list[str]:
    if not n_skip:
        return []
    return [f"{n_skip} of {n} samples without an estimate (NaN) left out of the {what}"]


def _track(est, what: str):
    """``(t, lat deg, lon deg, alt m, notes)`` of the finite positions of an INS estimate."""
    if not has_position(est):
        raise ConfigError(f"a {what} needs a position: method {est.method!r} estimates the attitude "
                          "only (use an INS method, ins-ekf or ins-mpo, on a log with GPS)")
    x = est.extra
    lat, lon, alt = (np.asarray(x[k], dtype=float) for k in ("lat", "lon", "alt"))
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & np.isfinite(est.t)
    if not ok.any():
        raise ConfigError(f"method {est.method!r} has no position estimate to write (never aligned?)")
    notes = _skipped_note(int((~ok).sum()), len(ok), what)
    return est.t[ok], np.degrees(lat[ok]), np.degrees(lon[ok]), alt[ok], notes


def write_tum(est, path) -> tuple[Path, list[str]]:
    """The estimate as a TUM trajectory file (see the module doc); returns ``(path, notes)``."""
    from mponav.rotation import q_canonical

    t = np.asarray(est.t, dtype=float)
    q = np.asarray(est.q_wxyz, dtype=float)
    ok = np.isfinite(t) & np.isfinite(q).all(axis=1)
    notes: list[str] = []
    if has_position(est):
        import pymap3d

        lat, lon, alt = (np.asarray(est.extra[k], dtype=float) for k in ("lat", "lon", "alt"))
        ok &= np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
        if not ok.any():
            raise ConfigError(f"method {est.method!r} has no pose to write (never aligned?)")
        i0 = int(np.flatnonzero(ok)[0])
        n, e, d = pymap3d.geodetic2ned(lat[ok], lon[ok], alt[ok], lat[i0], lon[i0], alt[i0], deg=False)
        xyz = np.column_stack([n, e, d])
        origin = (f"position: local NED (m) from the first estimated position, lat "
                  f"{np.degrees(lat[i0]):.8f} deg, lon {np.degrees(lon[i0]):.8f} deg, alt {alt[i0]:.3f} m")
    else:
        if not ok.any():
            raise ConfigError(f"method {est.method!r} has no attitude to write")
        xyz = np.zeros((int(ok.sum()), 3))
        origin = "position: none (an AHRS): written as 0"
        notes.append(f"{est.method} estimates no position: the TUM positions are 0 (an orientation-only "
                     "trajectory; compare it with evo's --pose_relation angle_deg)")
    notes += _skipped_note(int((~ok).sum()), len(ok), "TUM file")
    qc = q_canonical(q[ok])
    path = _out_path(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(f"# timestamp tx ty tz qx qy qz qw | mponav {est.method}; time s; {origin}; "
                 "q: body (FRD) -> NED, Hamilton\n")
        for ti, (x, y, z), (w, qx, qy, qz) in zip(t[ok], xyz, qc):
            fh.write(f"{ti:.9f} {x:.6f} {y:.6f} {z:.6f} {qx:.9f} {qy:.9f} {qz:.9f} {w:.9f}\n")
    return path, notes


def write_kml(est, path, *, name: str | None = None) -> tuple[Path, list[str]]:
    """The INS track as KML 2.2 (one LineString); returns ``(path, notes)``."""
    t, lat, lon, alt, notes = _track(est, "KML track")
    title = name or f"mponav {est.method}"
    path = _out_path(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write('<?xml version="1.0" encoding="UTF-8"?>\n'
                 '<kml xmlns="http://www.opengis.net/kml/2.2">\n<Document>\n'
                 f"<name>{escape(title)}</name>\n<Placemark>\n<name>{escape(est.method)}</name>\n"
                 f"<description>{len(t)} positions, t = {t[0]:.3f} .. {t[-1]:.3f} s</description>\n"
                 "<LineString>\n<tessellate>1</tessellate>\n<altitudeMode>absolute</altitudeMode>\n"
                 "<coordinates>\n")
        for a, b, c in zip(lon, lat, alt):
            fh.write(f"{a:.9f},{b:.9f},{c:.3f}\n")
        fh.write("</coordinates>\n</LineString>\n</Placemark>\n</Document>\n</kml>\n")
    return path, notes


def _utc(t: float) -> str:
    d = _dt.datetime.fromtimestamp(float(t), tz=_dt.timezone.utc)
    return d.strftime("%Y-%m-%dT%H:%M:%S.") + f"{d.microsecond // 1000:03d}Z"


def write_gpx(est, path, *, name: str | None = None) -> tuple[Path, list[str]]:
    """The INS track as GPX 1.1 (one trk, one trkseg); returns ``(path, notes)``."""
    t, lat, lon, alt, notes = _track(est, "GPX track")
    lo, hi = UNIX_TIME_RANGE
    unix = bool(lo <= t[0] and t[-1] < hi)
    if not unix:
        notes.append("GPX points have no <time>: the log's clock is not Unix time (UTC)")
    title = name or f"mponav {est.method}"
    path = _out_path(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write('<?xml version="1.0" encoding="UTF-8"?>\n'
                 '<gpx version="1.1" creator="mponav" xmlns="http://www.topografix.com/GPX/1/1">\n'
                 f"<metadata><name>{escape(title)}</name></metadata>\n"
                 f"<trk><name>{escape(est.method)}</name><trkseg>\n")
        for ti, a, b, c in zip(t, lat, lon, alt):
            when = f"<time>{_utc(ti)}</time>" if unix else ""
            fh.write(f"<trkpt lat={quoteattr(f'{a:.9f}')} lon={quoteattr(f'{b:.9f}')}>"
                     f"<ele>{c:.3f}</ele>{when}</trkpt>\n")
        fh.write("</trkseg></trk>\n</gpx>\n")
    return path, notes


def write(est, path, fmt: str, *, name: str | None = None) -> tuple[Path, list[str]]:
    """Write ``est`` in ``fmt`` (:data:`EXPORT_FORMATS`); returns ``(path, notes)``."""
    if fmt == "tum":
        return write_tum(est, path)
    if fmt == "kml":
        return write_kml(est, path, name=name)
    if fmt == "gpx":
        return write_gpx(est, path, name=name)
    raise ConfigError(f"unknown export format {fmt!r} (known: {', '.join(EXPORT_FORMATS)})")
