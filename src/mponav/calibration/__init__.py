"""Magnetometer heading and calibration (paper eq. 5-15, 56), as pure functions.

* :mod:`~mponav.calibration.heading`: tilt-compensated magnetic heading and its Jacobians,
  declination applied to headings.
* :mod:`~mponav.calibration.harmonic`: the paper's harmonic ("swinging") heading
  calibration, offline fit, GPS-course reference pairs and a sliding-window online version.
* :mod:`~mponav.calibration.ellipsoid`: attitude-independent hard-iron (sphere) and
  hard + soft-iron (ellipsoid) fits, with a planar mode for ground vehicles.
* :mod:`~mponav.calibration.declination`: declination, inclination and the NED field from
  the World Magnetic Model (pygeomag).
* :mod:`~mponav.calibration.calfile`: calibration files (JSON) and applying them.

Fits that the data cannot support raise :class:`CalibrationError` (a
:class:`~mponav.errors.ConfigError`); bad calibration files raise
:class:`CalibrationFileError`.
"""

from mponav.calibration._errors import CalibrationError, CalibrationFileError
from mponav.calibration.calfile import apply_to_mag, load_calibration, save_calibration
from mponav.calibration.declination import (
    GeomagModelWarning,
    MagneticField,
    decimal_year,
    declination,
    magnetic_field,
)
from mponav.calibration.ellipsoid import (
    EllipsoidCalibration,
    HardIronCalibration,
    MagCalQuality,
    fit_ellipsoid,
    fit_hard_iron,
)
from mponav.calibration.harmonic import (
    PAPER_EQ56,
    HarmonicCalibration,
    OnlineHarmonicCalibrator,
    OnlineStatus,
    ReferencePairs,
    course_from_v_n,
    harmonic_regressor,
    heading_coverage,
    measured_heading_stalls,
    reference_pairs_from_gps,
)
from mponav.calibration.heading import (
    apply_declination,
    heading_jacobian,
    heading_jacobian_mag,
    magnetic_heading,
    magnetic_heading_2pi,
    remove_declination,
    tilt_compensate,
    wrap_2pi,
)

__all__ = [
    "PAPER_EQ56",
    "CalibrationError",
    "CalibrationFileError",
    "EllipsoidCalibration",
    "GeomagModelWarning",
    "HardIronCalibration",
    "HarmonicCalibration",
    "MagCalQuality",
    "MagneticField",
    "OnlineHarmonicCalibrator",
    "OnlineStatus",
    "ReferencePairs",
    "apply_declination",
    "apply_to_mag",
    "course_from_v_n",
    "decimal_year",
    "declination",
    "fit_ellipsoid",
    "fit_hard_iron",
    "harmonic_regressor",
    "heading_coverage",
    "heading_jacobian",
    "heading_jacobian_mag",
    "load_calibration",
    "magnetic_field",
    "magnetic_heading",
    "magnetic_heading_2pi",
    "measured_heading_stalls",
    "reference_pairs_from_gps",
    "remove_declination",
    "save_calibration",
    "tilt_compensate",
    "wrap_2pi",
]
