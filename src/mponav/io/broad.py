"""BROAD trials (``.mat`` via scipy, or the ``.hdf5`` variant via h5py; the same fields).

Frames.  The IMU's own axes ``s`` have z pointing up at rest (the accelerometer reads
+9.81 m/s² along z when level).  The body frame is taken as ``b = FRD = (x_s, -y_s, -z_s)``,
a fixed 180° rotation about x_s, so ``v_b = diag(1, -1, -1) v_s`` for the gyroscope,
accelerometer and magnetometer.  ``opt_quat`` rotates IMU vectors into an ENU frame whose
north is *magnetic* north; the body→NED reference is

    q_nb = q_NED←ENU ⊗ q_opt ⊗ q_s←b,

with ``q_NED←ENU = [0, √½, √½, 0]`` and ``q_s←b = [0, 1, 0, 0]``.  Heading is therefore
magnetic (``meta["heading_reference"] = "magnetic"``).  Checked on the 14 shared trials: at
rest the measured FRD specific force lies within 0.3-0.5° (median) of ``C_nbᵀ [0, 0, -g]``,
and a tilt-compensated magnetometer heading matches the reference yaw to a few degrees.

Time is ``t = k / sampling_rate``.  Reference samples where the optical tracking was lost stay
NaN; ``reference.valid`` is the ``movement`` mask (1 = the sample counts in an evaluation).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mponav.errors import LogFormatError
from mponav.io import _util
from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import Q_NED_FROM_ENU, q_multiply

__all__ = ["BROAD_FIELDS", "looks_broad", "q_nb_from_opt_quat", "read_broad"]

BROAD_FIELDS = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement", "sampling_rate")
_HDF5_SUFFIXES = (".hdf5", ".h5", ".hdf")
#: ``sampling_rate`` (Hz) outside this range is not an IMU's (BROAD: 285.714 Hz).
SAMPLING_RATE_RANGE_HZ = (10.0, 1e5)
LICENCE = "CC BY 4.0"
CREDIT = (
    "BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, 'BROAD - A Benchmark for Robust Inertial "
    "Orientation Estimation', Data 6(7), 2021"
)


def looks_broad(path) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    suffix = p.suffix.lower()
    try:
        if suffix == ".mat":
            import scipy.io

            names = {v[0] for v in scipy.io.whosmat(str(p))}
        elif suffix in _HDF5_SUFFIXES:
            import h5py

            with h5py.File(p, "r") as f:
                names = set(f.keys())
        else:
            return False
    except Exception:
        return False
    return {"imu_gyr", "imu_acc", "opt_quat"} <= names


def q_nb_from_opt_quat(opt_quat) -> np.ndarray:
    """Body(FRD)→NED quaternions from BROAD ``opt_quat`` (IMU→ENU, magnetic north)."""
    q = np.asarray(opt_quat, dtype=float)
    return q_multiply(q_multiply(Q_NED_FROM_ENU, q), _util.Q_ZUP_FROM_FRD)


def _load_fields(path: Path) -> dict:
    suffix = path.suffix.lower()
    if suffix in _HDF5_SUFFIXES:
        try:
            import h5py

            out = {}
            with h5py.File(path, "r") as f:
                for k in f:
                    if isinstance(f[k], h5py.Dataset):
                        out[k] = f[k][()]
                for k, v in f.attrs.items():
                    out.setdefault(k, v)
            return out
        except OSError as e:
            raise LogFormatError(path, f"cannot read HDF5 file: {e}") from None
        except Exception as e:  # h5py raises KeyError, ValueError, RuntimeError on corrupted bytes
            raise LogFormatError(
                path, f"cannot read HDF5 file ({type(e).__name__}: {_one_line(e)}); truncated or corrupted?"
            ) from None
    try:
        import scipy.io

        return scipy.io.loadmat(str(path))
    except Exception as e:
        raise LogFormatError(path, f"cannot read MATLAB file ({type(e).__name__}: {_one_line(e)}); "
                             "truncated or not a .mat?") from None


def _one_line(e) -> str:
    return " ".join(str(e).split())[:200]


def _numeric(a, name, path) -> np.ndarray:
    """``a`` as a float array; a field of text, objects or complex numbers is an error."""
    a = np.asarray(a)
    if a.dtype.kind == "c":
        raise LogFormatError(path, f"field '{name}' holds complex numbers (expected real numbers)")
    if a.dtype.kind not in "fiub":
        what = "text" if a.dtype.kind in "SU" else f"{a.dtype} values"
        raise LogFormatError(path, f"field '{name}' holds {what}, not numbers")
    return a.astype(float)


def _as_rows(a, ncol, name, path, n=None) -> np.ndarray:
    if name != "movement" and np.asarray(a).dtype.kind == "b":
        raise LogFormatError(path, f"field '{name}' holds booleans, not measurements")
    a = _numeric(a, name, path)
    if a.ndim == 1 and ncol == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise LogFormatError(path, f"field '{name}' must be a 2-D array, has shape {a.shape}")
    if a.shape[1] != ncol and a.shape[0] == ncol:
        a = a.T  # stored column-major (MATLAB-style) as (ncol, N)
    if a.shape[1] != ncol:
        raise LogFormatError(path, f"field '{name}' must have {ncol} columns, has shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise LogFormatError(path, f"field '{name}' has {a.shape[0]} rows but imu_gyr has {n}")
    return np.ascontiguousarray(a)


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    a = np.asarray(v)
    if a.dtype.kind in "SUO" and a.size:
        x = a.ravel()[0]
        return x.decode("utf-8", errors="replace") if isinstance(x, bytes) else str(x)
    return ""


def _trial_info(path: Path) -> dict | None:
    tj = path.parent / "trials.json"
    if not tj.is_file():
        return None
    try:
        info = json.loads(tj.read_text(encoding="utf-8"))
        return info.get("trials", {}).get(path.stem)
    except (OSError, ValueError, AttributeError):
        return None


def read_broad(path) -> SensorLog:
    """Read one BROAD trial (``.mat`` or ``.hdf5``) into a sanitized :class:`SensorLog`."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    if path.stat().st_size == 0:
        raise LogFormatError(path, "empty file")
    f = _load_fields(path)
    missing = [k for k in BROAD_FIELDS if k not in f]
    if missing:
        # a damaged file can hold field names that are bytes, not text
        names = [k.decode("utf-8", "replace") if isinstance(k, bytes) else str(k) for k in f]
        names = [k for k in names if not k.startswith("__")]
        raise LogFormatError(
            path, f"missing field '{missing[0]}' of a BROAD trial (found: {', '.join(names)})"
            + _util.closest_name(missing[0], names)
        )
    gyr = _as_rows(f["imu_gyr"], 3, "imu_gyr", path)
    n = len(gyr)
    acc = _as_rows(f["imu_acc"], 3, "imu_acc", path, n)
    mag = _as_rows(f["imu_mag"], 3, "imu_mag", path, n)
    opt_quat = _as_rows(f["opt_quat"], 4, "opt_quat", path, n)
    movement = _as_rows(f["movement"], 1, "movement", path, n)[:, 0]
    if np.asarray(f["sampling_rate"]).dtype.kind == "b":
        raise LogFormatError(path, "field 'sampling_rate' holds a boolean, not a number of Hz")
    fs = _numeric(f["sampling_rate"], "sampling_rate", path)
    if fs.size != 1:
        raise LogFormatError(path, f"field 'sampling_rate' must be one number (Hz), has shape {fs.shape}")
    fs = float(fs.ravel()[0])
    lo, hi = SAMPLING_RATE_RANGE_HZ
    if not (np.isfinite(fs) and lo <= fs <= hi):
        raise LogFormatError(path, f"field 'sampling_rate' must be a number of Hz within [{lo:g}, {hi:g}], is {fs:g}")
    t = np.arange(n) / fs

    flip = _util.FRD_FROM_ZUP
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.linalg.norm(opt_quat, axis=1)
    off = ~np.isnan(norm) & ~(np.abs(norm - 1.0) <= 1e-3)  # NaN: tracking lost (kept)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise LogFormatError(path, f"field 'opt_quat': row {i + 1} is not a unit quaternion "
                             f"(norm {norm[i]:.6g}; NaN marks lost tracking)")
    q_nb = q_nb_from_opt_quat(opt_quat)
    valid = np.isfinite(movement) & (movement != 0)
    meta = {
        "source": "broad",
        "format": "broad",
        "path": str(path),
        "name": path.stem,
        "dataset": "BROAD",
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": "uT"},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_to_body": "FRD = (x, -y, -z) of the IMU axes (the IMU's z points up at rest)",
            "reference": "q_nb = q_NED<-ENU * opt_quat * q_imu<-FRD; opt_quat: IMU -> ENU (magnetic north)",
        },
        "heading_reference": "magnetic",
        "position_known": False,
        "sampling_rate_hz": fs,
        "sensor": "myon aktos-t IMU; reference: OptiTrack optical motion capture",
        "licence": LICENCE,
        "credit": CREDIT,
        "reference_kind": "optical ground truth (NaN where tracking was lost)",
        "n_reference_nan": int((~np.isfinite(q_nb).all(axis=1)).sum()),
    }
    info = _text(f.get("info", ""))
    if info:
        meta["info"] = info
    trial = _trial_info(path)
    if trial:
        meta["trial"] = trial
    log = SensorLog(
        imu=ImuStream(t, gyr * flip, acc * flip),
        mag=MagStream(t, mag * flip, "uT"),
        reference=ReferenceStream(t, q_nb, valid=valid),
        meta=meta,
    )
    return sanitize(log, path)
