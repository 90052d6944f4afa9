"""Established AHRS filters behind the same interface as the EKF, for the benchmark.

Each adapter has ``from_options(**settings)`` and ``run(log, *, progress=False,
mag_cal=None) -> Estimate`` with ``q_wxyz`` body (FRD) → NED, like
:class:`~mponav.estimators.ekf.EkfAhrs`.  Every library is run at its own documented
settings (listed in each class's ``DEFAULTS``), on the same samples:

* the IMU samples of the log, in the body FRD frame (SI units inside mponav, converted to
  what each library wants: Fusion takes deg/s and g);
* the magnetometer held (zero-order hold: the last sample at or before each IMU time; the
  first sample before it) onto the IMU times, after ``mag_cal`` if given;
* a log without a magnetometer runs each filter's 6-D (gyro + accelerometer) variant.

Frames.  Every library accepts any right-handed sensor frame whose accelerometer reads the
specific force (+g along "up" at rest: the same physical quantity as mponav's FRD reading
``[0, 0, -g]`` when level), so the FRD samples go in unchanged and the library's quaternion
is ``earth ← FRD`` in the library's own earth frame:

==================  ===============  ======================================================
method              earth frame      conversion to body→NED
==================  ===============  ======================================================
``vqf``             ENU (z up)       ``q_nb = q_NED←ENU ⊗ q``
``vqf-offline``     ENU (z up)       ``q_nb = q_NED←ENU ⊗ q``
``fusion``          NED (set)        ``q_nb = q`` (``AhrsSettings.convention`` set to NED)
``madgwick``        NWU (z up)       ``q_nb = q_NED←NWU ⊗ q``
==================  ===============  ======================================================

The earth frames were found by running each library on a static, tilted, yawed synthetic
sample, and the conversions are tested (``tests/test_peers.py``) on that and on a BROAD
trial.  Heading is magnetic in every library; when the log's declination is known
(:func:`~mponav.estimators.common.resolve_declination`, the same rule the EKF uses) the
estimate is rotated about the NED vertical by it, so every method is compared as true
heading (BROAD: no position or date, so the declination is 0 and the heading magnetic, like
its reference; the reference itself is never read).
"""

from __future__ import annotations

import math
import time

import numpy as np

from mponav.errors import ConfigError, MissingStreamError
from mponav.estimators.base import Estimate
from mponav.estimators.common import calibrated_log, resolve_declination
from mponav.rotation import (
    Q_NED_FROM_ENU,
    Q_NED_FROM_NWU,
    q_from_rotvec,
    q_multiply,
    q_normalize,
)

__all__ = [
    "EARTH_FRAMES",
    "Q_NED_FROM_ENU",
    "Q_NED_FROM_NWU",
    "FusionAhrs",
    "MadgwickAhrs",
    "OfflineVqfAhrs",
    "PeerInputs",
    "VqfAhrs",
    "peer_inputs",
    "q_nb_from_peer",
    "q_peer_from_nb",
]

#: earth frame name → quaternion NED ← that frame
EARTH_FRAMES = {"NED": np.array([1.0, 0.0, 0.0, 0.0]), "ENU": Q_NED_FROM_ENU, "NWU": Q_NED_FROM_NWU}

G_STANDARD = 9.80665  # m/s² per g (Fusion's accelerometer unit)


def _earth(frame: str) -> np.ndarray:
    if frame not in EARTH_FRAMES:
        raise ValueError(f"frame must be one of {sorted(EARTH_FRAMES)}, got {frame!r}")
    return EARTH_FRAMES[frame]


def q_nb_from_peer(q_earth_b, frame: str, declination_rad: float = 0.0) -> np.ndarray:
    """Body→NED quaternions from a library's ``earth ← body`` quaternions (``frame``:
    ``"ENU"``, ``"NWU"`` or ``"NED"``), rotated about the NED vertical by the declination
    (magnetic → true heading).  Shape (..., 4); NaN stays NaN."""
    q = q_multiply(_earth(frame), np.asarray(q_earth_b, dtype=float))
    if declination_rad:
        q = q_multiply(q_from_rotvec(np.array([0.0, 0.0, float(declination_rad)])), q)
    return q


def q_peer_from_nb(q_nb, frame: str, declination_rad: float = 0.0) -> np.ndarray:
    """Inverse of :func:`q_nb_from_peer` (a test feeds a reference through both)."""
    q = np.asarray(q_nb, dtype=float)
    if declination_rad:
        q = q_multiply(q_from_rotvec(np.array([0.0, 0.0, -float(declination_rad)])), q)
    e = _earth(frame)
    return q_multiply(e * np.array([1.0, -1.0, -1.0, -1.0]), q)


class PeerInputs:
    """The samples every peer runs on: IMU times, FRD gyro (rad/s) and accelerometer
    (m/s²), the magnetometer held onto the IMU times (log unit, or None), the nominal
    sample time, the declination used and the notes a user should see."""

    def __init__(self, t, gyr_b, acc_b, mag_b, dt_s, declination_rad, notes):
        self.t = t
        self.gyr_b = gyr_b
        self.acc_b = acc_b
        self.mag_b = mag_b
        self.dt_s = dt_s
        self.declination_rad = declination_rad
        self.notes = notes

    def __len__(self):
        return len(self.t)


def hold_onto(t_src, x_src, t_dst) -> np.ndarray:
    """Zero-order hold of ``x_src`` (at ``t_src``) onto ``t_dst``: the last sample at or
    before each time; the first sample before the first one."""
    i = np.searchsorted(np.asarray(t_src), np.asarray(t_dst), side="right") - 1
    return np.ascontiguousarray(np.asarray(x_src, dtype=float)[np.clip(i, 0, len(t_src) - 1)])


def peer_inputs(log, mag_cal=None, *, use_mag: bool = True) -> PeerInputs:
    """The common input of every peer (see the module docstring)."""
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("an AHRS needs an IMU stream with at least 2 samples")
    if mag_cal is not None:
        log = calibrated_log(log, mag_cal)
    t = np.asarray(log.imu.t, dtype=float)
    notes = []
    dts = np.diff(t)
    dt = float(np.median(dts))
    jitter = float(np.max(np.abs(dts - dt))) / dt if dt > 0 else math.inf
    if jitter > 0.05:
        notes.append(f"IMU sample interval varies (up to {100 * jitter:.0f}% off the median "
                     f"{1e3 * dt:.3f} ms)")
    mag = None
    if use_mag and log.mag is not None and len(log.mag):
        mag = hold_onto(log.mag.t, log.mag.mag_b, t)
        if len(log.mag) < 0.9 * len(t):
            notes.append(f"magnetometer ({len(log.mag)} samples) held onto the {len(t)} IMU "
                         "samples (zero-order hold)")
    else:
        notes.append("no magnetometer: 6-D variant, heading from the gyro only")
    decl = 0.0
    if mag is not None:
        decl, why = resolve_declination(log)
        notes.append(why)
    if mag_cal is not None:
        notes.append(f"magnetometer calibration applied: {type(mag_cal).__name__}")
    return PeerInputs(t, np.ascontiguousarray(log.imu.gyr_b, dtype=float),
                      np.ascontiguousarray(log.imu.acc_b, dtype=float), mag, dt, decl, notes)


def _bar(progress, n, desc):
    """(update(k), close()) driving ``progress`` (True: a tqdm bar; a callable(fraction))."""
    if not progress:
        return (lambda k: None), (lambda: None)
    if callable(progress):
        return (lambda k: progress(k / n)), (lambda: None)
    from tqdm import tqdm

    bar = tqdm(total=n, desc=desc, unit="sample", unit_scale=True, leave=False)
    return (lambda k: bar.update(k - bar.n)), bar.close


class _Peer:
    """Shared shape: settings validated against ``DEFAULTS``, ``run`` timing the library."""

    name = ""
    frame = "NED"
    DEFAULTS: dict = {}

    def __init__(self, **settings):
        # use_mag is mponav's, not the library's: False runs the 6-D variant, so a peer
        # gets the same sensors as an mponav method that leaves the magnetometer out
        self.use_mag = bool(settings.pop("use_mag", True))
        unknown = set(settings) - set(self.DEFAULTS)
        if unknown:
            raise ConfigError(
                f"{self.name}: unknown setting(s) {', '.join(sorted(unknown))} "
                f"(settings: use_mag, {', '.join(self.DEFAULTS) or 'none'})"
            )
        self.settings = {**self.DEFAULTS, **settings}

    @classmethod
    def from_options(cls, **kw):
        return cls(**kw)

    def _estimate(self, x: PeerInputs, progress) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, log, *, progress=False, mag_cal=None) -> Estimate:
        x = peer_inputs(log, mag_cal, use_mag=self.use_mag)
        t0 = time.perf_counter()
        q_lib = self._estimate(x, progress)
        runtime = time.perf_counter() - t0
        q = q_normalize(q_nb_from_peer(q_lib, self.frame, x.declination_rad))
        return Estimate(self.name, x.t, q, runtime,
                        info={"notes": x.notes,
                              "settings": {**self.settings, "use_mag": self.use_mag},
                              "library_frame": self.frame})


class VqfAhrs(_Peer):
    """VQF (Laidig & Seel 2023), online, package ``vqf``: ``VQF.updateBatch`` with the
    library's default parameters (9-D with the magnetometer, magnetic disturbance
    rejection on); ``settings`` are VQF keyword parameters (e.g. ``tauAcc``, ``tauMag``)."""

    name = "vqf"
    frame = "ENU"
    DEFAULTS = {k: None for k in (
        "tauAcc", "tauMag", "motionBiasEstEnabled", "restBiasEstEnabled",
        "magDistRejectionEnabled", "biasSigmaInit", "biasForgettingTime", "biasClip",
        "biasSigmaMotion", "biasVerticalForgettingFactor", "biasSigmaRest", "restMinT",
        "restFilterTau", "restThGyr", "restThAcc", "magCurrentTau", "magRefTau", "magNormTh",
        "magDipTh", "magNewTime", "magNewFirstTime", "magNewMinGyr", "magMinUndisturbedTime",
        "magMaxRejectionTime", "magRejectionFactor")}

    def __init__(self, **settings):
        import vqf  # noqa: F401 - an ImportError here marks the method 'not available'

        super().__init__(**settings)

    def _params(self) -> dict:
        return {k: v for k, v in self.settings.items() if v is not None}

    def _estimate(self, x, progress):
        from vqf import VQF

        f = VQF(x.dt_s, **self._params())
        n = len(x)
        update, close = _bar(progress, n, self.name)
        q = np.empty((n, 4))
        chunk = 50000
        try:
            for k0 in range(0, n, chunk):
                k1 = min(n, k0 + chunk)
                g, a = x.gyr_b[k0:k1], x.acc_b[k0:k1]
                if x.mag_b is None:
                    q[k0:k1] = f.updateBatch(g, a)["quat6D"]
                else:
                    q[k0:k1] = f.updateBatch(g, a, np.ascontiguousarray(x.mag_b[k0:k1]))["quat9D"]
                update(k1)
        finally:
            close()
        return q


class OfflineVqfAhrs(VqfAhrs):
    """Offline VQF (acausal: uses future samples), ``vqf.offlineVQF`` with the default
    parameters."""

    name = "vqf-offline"

    def _estimate(self, x, progress):
        from vqf import offlineVQF

        mag = None if x.mag_b is None else x.mag_b
        out = offlineVQF(x.gyr_b, x.acc_b, mag, x.dt_s, self._params())
        if progress and callable(progress):
            progress(1.0)
        return out["quat6D"] if mag is None else out["quat9D"]


class FusionAhrs(_Peer):
    """x-io Fusion (``imufusion``) at the settings its README calls appropriate for most
    applications: gain 0.5, acceleration and magnetic rejection 10°, rejection timeout 5 s,
    gyroscope range 0 (over-range recovery off: the sensors' ranges are not known here),
    with its gyroscope bias (offset) algorithm (``imufusion.Bias``, default settings), which
    the README says should be used with the AHRS.  The convention is set as an attribute of
    ``AhrsSettings`` (``settings.convention = CONVENTION_NED``) and the settings are handed
    over with ``Ahrs.set_settings``; Fusion starts with its own gain ramp (10 → 0.5 over 3 s)
    instead of an explicit first-sample initialisation.  Units in: deg/s, g, the log's
    magnetometer unit (Fusion normalises it)."""

    name = "fusion"
    frame = "NED"
    DEFAULTS = {"gain": 0.5, "acceleration_rejection_deg": 10.0, "magnetic_rejection_deg": 10.0,
                "rejection_timeout_s": 5.0, "gyroscope_range_dps": 0.0, "gyro_bias": True}

    def __init__(self, **settings):
        import imufusion  # noqa: F401

        super().__init__(**settings)

    def ahrs_settings(self, sample_rate_hz: float):
        """The ``imufusion.AhrsSettings`` used, every field set as an attribute."""
        import imufusion

        s = imufusion.AhrsSettings()
        s.sample_rate = float(sample_rate_hz)
        s.convention = imufusion.CONVENTION_NED
        s.gain = float(self.settings["gain"])
        s.gyroscope_range = float(self.settings["gyroscope_range_dps"])
        s.acceleration_rejection = float(self.settings["acceleration_rejection_deg"])
        s.magnetic_rejection = float(self.settings["magnetic_rejection_deg"])
        s.rejection_timeout = float(self.settings["rejection_timeout_s"])
        if s.convention != imufusion.CONVENTION_NED:  # pragma: no cover - a binding that ignores it
            raise ConfigError("imufusion did not accept the NED convention")
        return s

    def _estimate(self, x, progress):
        import imufusion

        rate = 1.0 / x.dt_s
        ahrs = imufusion.Ahrs()
        ahrs.set_settings(self.ahrs_settings(rate))
        bias = None
        if self.settings["gyro_bias"]:
            bias = imufusion.Bias()
            bs = imufusion.BiasSettings()
            bs.sample_rate = rate
            bias.set_settings(bs)
        gyr_dps = np.degrees(x.gyr_b)
        acc_g = x.acc_b / G_STANDARD
        dts = np.diff(x.t, prepend=x.t[0] - x.dt_s)
        n = len(x)
        q = np.empty((n, 4))
        update, close = _bar(progress, n, self.name)
        mag = x.mag_b
        try:
            for k in range(n):
                g = gyr_dps[k]
                if bias is not None:
                    g = bias.update(g)
                ahrs.set_sample_period(float(dts[k]))
                if mag is None:
                    ahrs.update_no_magnetometer(g, acc_g[k])
                else:
                    ahrs.update(g, acc_g[k], mag[k])
                q[k] = ahrs.get_quaternion()
                if k % 20000 == 0:
                    update(k)
        finally:
            close()
        return q


class MadgwickAhrs(_Peer):
    """Madgwick's gradient-descent filter (MARG), ``ahrs.filters.Madgwick.updateMARG`` of
    the ``ahrs`` package, at its documented MARG gain β = 0.041 (``gain``; BROAD's
    published figures use β = 0.12).  Initialised from the first accelerometer and
    magnetometer sample (tilt-compensated compass; the library's own MARG start uses
    ``ecompass`` in a frame other than the one its update uses).  The magnetometer is
    normalised by the library (its documented nT unit does not matter)."""

    name = "madgwick"
    frame = "NWU"
    DEFAULTS = {"gain": 0.041}

    def __init__(self, **settings):
        from ahrs.filters import Madgwick  # noqa: F401

        super().__init__(**settings)

    def _estimate(self, x, progress):
        from ahrs.filters import Madgwick

        gain = float(self.settings["gain"])
        f = Madgwick(gain=gain)  # no data: nothing is computed in the constructor
        n = len(x)
        q = np.empty((n, 4))
        q[0] = q_peer_from_nb(initial_q_nb(x.acc_b[0], None if x.mag_b is None else x.mag_b[0]),
                              self.frame)
        dts = np.diff(x.t)
        update, close = _bar(progress, n, self.name)
        try:
            if x.mag_b is None:
                for k in range(1, n):
                    q[k] = f.updateIMU(q[k - 1], x.gyr_b[k], x.acc_b[k], dt=float(dts[k - 1]))
                    if k % 20000 == 0:
                        update(k)
            else:
                for k in range(1, n):
                    q[k] = f.updateMARG(q[k - 1], x.gyr_b[k], x.acc_b[k], x.mag_b[k],
                                        dt=float(dts[k - 1]))
                    if k % 20000 == 0:
                        update(k)
        finally:
            close()
        return q


def initial_q_nb(acc_b, mag_b=None) -> np.ndarray:
    """Body→NED attitude from one accelerometer sample (roll, pitch) and one magnetometer
    sample (magnetic heading; 0 without it): the filters' own
    :func:`mponav.models.ahrs.initial_attitude`."""
    from mponav.models.ahrs import initial_attitude

    f = np.asarray(acc_b, dtype=float)
    m = np.zeros(3) if mag_b is None else np.asarray(mag_b, dtype=float)
    return initial_attitude(f, m, mag_b is not None, 0.0)
