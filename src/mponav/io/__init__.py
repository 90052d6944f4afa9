"""Reading and writing sensor logs.

:func:`read_log` reads any supported format into a :class:`mponav.log.SensorLog` (NED/FRD, SI,
passed through :func:`mponav.log.sanitize`); :func:`write_native` writes the native folder
format; :func:`convert` does both.  Formats (:data:`FORMATS`), by name:

==============  ===============================================================================
``native``      folder with ``imu.csv`` [``mag.csv``, ``gps.csv``, ``reference.csv``, ``meta.json``]
``broad``       BROAD trial ``.mat`` / ``.hdf5``
``ansfl``       ANSFL quadrotor session: Xsens DOT CSV + DJI AirData CSV (option ``dot=1``)
``comma2k19``   comma2k19 segment folder
``ulog``        PX4 ULog ``.ulg``
``ardupilot``   ArduPilot DataFlash ``.bin`` (read with pymavlink)
``rosbag``      ROS 1 bag ``.bag`` (sensor_msgs/Imu + NavSatFix; needs the ``ros`` extra)
``neu-csv``     NEU EECE 5554 car CSV (interleaved VN-100 IMU rows and GPS rows)
``xio-csv``     x-io Technologies CSV (``Time (s)``, ``Gyroscope X (deg/s)``, ...)
``generic-csv`` any CSV, with ``columns=``, ``units=`` and ``frame=`` (never detected)
==============  ===============================================================================

Every reader sets ``log.meta``: ``source``, ``format``, ``name``, ``path``, ``units`` (with the
magnetometer unit), ``frames`` (and how the sensor axes were converted), ``position_known``,
where it applies ``heading_reference`` (``"magnetic"``/``"true"``), ``reference_kind``,
``gps_decimation``, ``licence``/``credit``, ``notes`` (facts a user must know) and
``skipped_samples`` (non-finite rows dropped, per stream).
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from pathlib import Path

from mponav.errors import ConfigError, LogFormatError
from mponav.io.native import write_native
from mponav.log import SensorLog

__all__ = ["FORMATS", "FormatInfo", "convert", "detect_format", "read_log", "write_native"]


@dataclass(frozen=True)
class FormatInfo:
    """A log format: where its reader and detector live, and what it reads."""

    name: str
    module: str
    reader: str
    detector: str | None
    description: str
    #: True when the format is a folder (its readers take a file inside it too); else one file
    folder: bool = False

    def read_function(self):
        return getattr(importlib.import_module(f"mponav.io.{self.module}"), self.reader)

    def detect(self, path) -> bool:
        if self.detector is None:
            return False
        return bool(getattr(importlib.import_module(f"mponav.io.{self.module}"), self.detector)(path))


FORMATS: dict[str, FormatInfo] = {
    f.name: f
    for f in (
        FormatInfo("native", "native", "read_native", "looks_native",
                   "folder with imu.csv [mag.csv, gps.csv, reference.csv, meta.json]", folder=True),
        FormatInfo("comma2k19", "comma2k19", "read_comma2k19", "looks_comma2k19",
                   "comma2k19 segment folder", folder=True),
        FormatInfo("broad", "broad", "read_broad", "looks_broad", "BROAD trial (.mat or .hdf5)"),
        FormatInfo("ulog", "ulog", "read_ulog", "looks_ulog", "PX4 ULog (.ulg)"),
        FormatInfo("ardupilot", "ardupilot", "read_ardupilot", "looks_ardupilot",
                   "ArduPilot DataFlash log (.bin)"),
        FormatInfo("rosbag", "rosbag", "read_rosbag", "looks_rosbag",
                   "ROS 1 bag (.bag) with sensor_msgs/Imu and NavSatFix topics"),
        FormatInfo("neu-csv", "neu_csv", "read_neu_csv", "looks_neu_csv",
                   "NEU EECE 5554 car CSV (VN-100 IMU rows + GPS rows)"),
        FormatInfo("xio-csv", "xio_csv", "read_xio_csv", "looks_xio_csv", "x-io Technologies CSV"),
        FormatInfo("ansfl", "ansfl", "read_ansfl", "looks_ansfl",
                   "ANSFL quadrotor session folder (Xsens DOT CSV + DJI AirData CSV)", folder=True),
        FormatInfo("generic-csv", "generic_csv", "read_generic_csv", None,
                   "any CSV with columns=..., units=..., frame=..."),
    )
}


def detect_format(path) -> str:
    """Name of the format of ``path`` (a file or folder); raises :class:`LogFormatError` if unknown."""
    p = Path(path)
    if not p.exists():
        raise LogFormatError(p, "not found")
    for name, f in FORMATS.items():
        if f.detect(p):
            return name
    held = ""
    if p.is_dir():
        names = sorted(q.name for q in p.iterdir())
        held = f"; the folder holds {', '.join(names[:6])}{', ...' if len(names) > 6 else ''}"
        native = {"mag.csv", "gps.csv", "reference.csv", "meta.json"}
        if native & set(names) and "imu.csv" not in names:
            held += " but no imu.csv (a native log needs one)"
    raise LogFormatError(
        p,
        "unknown log format; pass format= one of " + ", ".join(FORMATS)
        + " (for a CSV with your own columns: format='generic-csv', columns=..., units=...)" + held,
    )


def read_log(path, format: str | None = None, *, reference: bool = True, **opts) -> SensorLog:
    """Read a log in any supported format (detected when ``format`` is None).

    ``opts`` are the reader's options (e.g. ``dot=1`` for ANSFL, ``gps_rate_hz=1.0``,
    ``columns=``/``units=``/``frame=`` for generic CSV); an unknown option raises
    :class:`ConfigError` listing the accepted ones.  ``reference=False``: the reference is
    not needed (an estimate only), so a reader that keeps it in a file of its own (the
    native ``reference.csv``) does not read it; the other readers ignore it.
    """
    name = detect_format(path) if format is None else str(format).lower()
    if name not in FORMATS:
        raise ConfigError(f"unknown log format '{format}' (known: {', '.join(FORMATS)})")
    if not Path(path).exists():
        raise LogFormatError(path, "not found")
    info = FORMATS[name]
    if Path(path).is_dir() and not info.folder and name != "generic-csv":
        raise LogFormatError(path, f"is a folder; format '{name}' reads one file ({info.description})")
    fn = info.read_function()
    params = inspect.signature(fn).parameters
    accepted = [k for k, v in params.items()
                if v.kind is inspect.Parameter.KEYWORD_ONLY and k != "reference"]
    unknown = [k for k in opts if k not in accepted]
    if not isinstance(reference, bool):  # an option of that name given by a user: not one
        unknown.insert(0, "reference")
    if unknown:
        raise ConfigError(
            f"format '{name}' has no option '{unknown[0]}' (options: {', '.join(accepted) or 'none'})"
        )
    if not reference and "reference" in params:
        opts = {**opts, "reference": False}
    log = fn(path, **opts)
    _add_dataset_credit(log, path)
    return log


def _add_dataset_credit(log: SensorLog, path) -> None:
    from mponav.io.datadir import DATASETS, dataset_for_path

    ds = dataset_for_path(path)
    if ds is not None and "licence" not in log.meta:
        log.meta["licence"] = DATASETS[ds]["licence"]
        log.meta["credit"] = DATASETS[ds]["credit"]


def convert(in_path, out_dir, format: str | None = None, *, overwrite: bool = False, **opts) -> Path:
    """Read ``in_path`` (any format) and write it to ``out_dir`` in the native format."""
    log = read_log(in_path, format=format, **opts)
    return write_native(log, out_dir, overwrite=overwrite)
