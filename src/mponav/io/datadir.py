"""Where the real datasets live.

The data directory is found in this order:

1. the ``explicit`` argument (a path given by the user, e.g. a ``--data-dir`` option);
2. the environment variable ``MPONAV_DATA``;
3. ``../shared/data`` next to the project root (the layout this project's tests and CI use),
   if that folder exists;

otherwise :func:`data_dir` raises :class:`~mponav.errors.LogFormatError` saying how to set it.
The datasets are never copied into the package; their licences and credits are listed in
:data:`DATASETS` and copied into ``log.meta`` when a log is read from there.
"""

from __future__ import annotations

import os
from pathlib import Path

from mponav.errors import LogFormatError

__all__ = ["DATASETS", "ENV_VAR", "data_dir", "dataset_for_path", "dataset_path"]

ENV_VAR = "MPONAV_DATA"

#: name → folder in the data directory, the item a reader opens by default, licence, credit.
DATASETS: dict[str, dict[str, str]] = {
    "broad": {
        "folder": "broad",
        "default": "",
        "format": "broad",
        "licence": "CC BY 4.0",
        "credit": "BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, 'BROAD - A Benchmark for "
        "Robust Inertial Orientation Estimation', Data 6(7), 2021 (github dlaidig/broad)",
    },
    "ansfl": {
        "folder": "ansfl-quadrotor",
        "default": "",
        "format": "ansfl",
        "licence": "CC BY 4.0",
        "credit": "D. Hurwitz, I. Klein, 'Quadrotor Dead Reckoning with Multiple Inertial "
        "Sensors', 2023 (github ansfl/Quadrotor-Dead-Reckoning-with-Multiple-Inertial-Sensors)",
    },
    "comma2k19": {
        "folder": "comma2k19",
        "default": "Example_1/b0c9d2329ad1606b|2018-08-02--08-34-47/40",
        "format": "comma2k19",
        "licence": "MIT",
        "credit": "comma2k19, comma.ai: H. Schafer, E. Santana, A. Haden, R. Biasini, 'A Commute "
        "in Data: The comma2k19 Dataset', 2018 (github commaai/comma2k19)",
    },
    "px4-ulog": {
        "folder": "px4-ulog",
        "default": "sample.ulg",
        "format": "ulog",
        "licence": "BSD-3-Clause",
        "credit": "PX4 pyulog test log (github PX4/pyulog), (c) PX4 Pro Drone Autopilot",
    },
    "uob-arducopter": {
        "folder": "uob-arducopter",
        "default": "2023-07-06 10-12-18.bin",
        "format": "ardupilot",
        "licence": "MIT",
        "credit": "UoB Flight Lab mav_log_data_science (github UoBFlightLab/mav_log_data_science), "
        "ArduCopter logs flown at Llanbedr, 2023-07-06",
    },
    "husky-ros-bag": {
        "folder": "husky-ros-bag",
        "default": "test1.bag",
        "format": "rosbag",
        "licence": "BSD-3-Clause",
        "credit": "robot_localization test bag test1.bag (github cra-ros-pkg/robot_localization), "
        "(c) Charles River Analytics; Clearpath Husky, 2015-05-21",
    },
    "neu-car-circles": {
        "folder": "neu-car-circles",
        "default": "data_going_in_circles.csv",
        "format": "neu-csv",
        "licence": "MIT",
        "credit": "Aryaman Shardul, Sensor_Fusion_of_GPS_and_IMU_Data_for_Automotive_Dead_Reckoning "
        "(github Aryaman22102002), Northeastern University EECE 5554, 2024",
    },
    "xio-fusion": {
        "folder": "xio-fusion",
        "default": "sensor_data.csv",
        "format": "xio-csv",
        "licence": "MIT",
        "credit": "x-io Technologies Fusion example data (github xioTechnologies/Fusion)",
    },
}


def _project_root() -> Path:
    # src/mponav/io/datadir.py → the folder holding src/ (a source checkout or an editable install).
    return Path(__file__).resolve().parents[3]


def data_dir(explicit=None) -> Path:
    """The data directory (see the module docstring for the search order)."""
    if explicit is not None:
        p = Path(explicit).expanduser()
        if not p.is_dir():
            raise LogFormatError(p, "data directory not found (given explicitly)")
        return p
    env = os.environ.get(ENV_VAR)
    if env:
        p = Path(env).expanduser()
        if not p.is_dir():
            raise LogFormatError(p, f"data directory not found (from the environment variable {ENV_VAR})")
        return p
    root = _project_root()
    p = root.parent / "shared" / "data"
    if (root / "pyproject.toml").is_file() and p.is_dir():
        return p
    raise LogFormatError(
        None,
        f"no data directory: pass one explicitly, or set the environment variable {ENV_VAR} "
        f"to the folder holding {', '.join(sorted({d['folder'] + '/' for d in DATASETS.values()}))} "
        f"(looked for {p})",
    )


def dataset_path(name: str, *parts: str, base=None) -> Path:
    """Path of a dataset item: with no ``parts``, what its reader opens by default (BROAD and
    ANSFL: the folder; comma2k19: the example segment; px4-ulog: ``sample.ulg``; xio-fusion:
    ``sensor_data.csv``); with ``parts``, that path inside the dataset folder.

    Raises :class:`LogFormatError` naming the missing path (tests turn it into a skip).
    """
    if name not in DATASETS:
        raise LogFormatError(None, f"unknown dataset '{name}' (known: {', '.join(DATASETS)})")
    info = DATASETS[name]
    root = data_dir(base) / info["folder"]
    p = root.joinpath(*parts) if parts else (root / info["default"] if info["default"] else root)
    if not p.exists():
        raise LogFormatError(p, f"not found (dataset '{name}' in the data directory)")
    return p


def dataset_for_path(path) -> str | None:
    """Name of the dataset whose folder (in the data directory) holds ``path``, or None."""
    try:
        base = data_dir().resolve()
    except LogFormatError:
        return None
    try:
        rel = Path(path).resolve().relative_to(base)
    except (ValueError, OSError):
        return None
    if not rel.parts:
        return None
    for name, info in DATASETS.items():
        if rel.parts[0] == info["folder"]:
            return name
    return None
