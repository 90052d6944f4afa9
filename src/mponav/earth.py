"""WGS-84 Earth model for navigation: radii, normal gravity, Earth and transport rates, frames.

Angles are radians, lengths metres, altitude ``alt`` is height above the WGS-84 ellipsoid.
Every function broadcasts over leading axes; vector results have a trailing axis of 3.

Frames follow the package conventions: ``n`` is local NED, ``e`` is ECEF.  ``C_en`` maps
NED vectors to ECEF (``v_e = C_en @ v_n``).

Sources: NIMA TR8350.2 (WGS-84 constants, Somigliana normal gravity and its height
series, eq. 4-1 and 4-3); Groves, *Principles of GNSS, Inertial and Multisensor Integrated
Navigation Systems*, 2nd ed. (radii of curvature eq. 2.105-2.106, transport rate eq. 5.44,
curvilinear position rates eq. 2.111).

``geodetic_to_ecef`` uses pymap3d.  ``ecef_to_geodetic`` is implemented here (Bowring's
iteration with the height formula that is well conditioned at the poles) because pymap3d's
inverse loses ~2e-7 m of height at the poles and millimetres of latitude at 1000 km, while
this one stays at the double-precision floor (~4e-9 m, a few ulps of an ECEF coordinate).
"""

from __future__ import annotations

import numpy as np
import pymap3d

__all__ = [
    "E2",
    "EP2",
    "GAMMA_E",
    "GAMMA_P",
    "GM",
    "OMEGA_IE",
    "A",
    "B",
    "C_en",
    "F",
    "ecef_to_geodetic",
    "ecef_to_ned",
    "geodetic_to_ecef",
    "geodetic_to_ned",
    "gravity",
    "gravity_n",
    "lla_rate",
    "ned_to_ecef",
    "ned_to_geodetic",
    "omega_en_n",
    "omega_ie_n",
    "radii",
]

#: Semi-major axis (m).
A = 6378137.0
#: Flattening.
F = 1.0 / 298.257223563
#: Semi-minor axis (m).
B = A * (1.0 - F)
#: First eccentricity squared.
E2 = F * (2.0 - F)
#: Second eccentricity squared.
EP2 = E2 / (1.0 - E2)
#: Earth rotation rate (rad/s).
OMEGA_IE = 7.292115e-5
#: Earth's gravitational constant including the atmosphere (m³/s²).
GM = 3.986004418e14
#: Normal gravity on the ellipsoid at the equator and at the poles (m/s², TR8350.2 table 3.4).
GAMMA_E = 9.7803253359
GAMMA_P = 9.8321849378
#: Somigliana constant k = (b γp − a γe) / (a γe).
K_SOMIGLIANA = (B * GAMMA_P - A * GAMMA_E) / (A * GAMMA_E)
#: m = ω² a² b / GM, the ratio in the height correction of normal gravity.
M_RATIO = OMEGA_IE**2 * A**2 * B / GM


def _f(x):
    return np.asarray(x, dtype=float)


def radii(lat):
    """Radii of curvature ``(R_N, R_E)`` (m): meridian (north-south) and transverse (prime
    vertical, east-west) at geodetic latitude ``lat``."""
    s2 = np.sin(_f(lat)) ** 2
    d = 1.0 - E2 * s2
    R_E = A / np.sqrt(d)
    R_N = A * (1.0 - E2) / d**1.5
    return R_N, R_E


def gravity(lat, alt):
    """Magnitude of WGS-84 normal gravity (m/s²), Somigliana's formula with the second-order
    height series (TR8350.2 eq. 4-1, 4-3).  Normal gravity includes the centrifugal term."""
    lat, alt = _f(lat), _f(alt)
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * alt + 3.0 / A**2 * alt**2)


def gravity_n(lat, alt):
    """Normal gravity vector in NED, ``(..., 3)`` = ``[0, 0, +g]`` (m/s²).

    The small north component of normal gravity above the ellipsoid (~1e-6 g at 1 km) and
    the deflection of the vertical are neglected, as in most strapdown mechanisations.
    """
    g = gravity(lat, alt)
    z = np.zeros_like(g)
    return np.stack([z, z, g], -1)


def omega_ie_n(lat):
    """Earth rotation rate resolved in NED, ``Ω [cos lat, 0, −sin lat]`` (rad/s)."""
    lat = _f(lat)
    return np.stack(
        [OMEGA_IE * np.cos(lat), np.zeros_like(lat), -OMEGA_IE * np.sin(lat)], -1
    )


def omega_en_n(lat, alt, v_n):
    """Transport rate ω_en^n (rad/s) of the NED frame moving with velocity ``v_n`` (m/s)."""
    lat, alt, v = _f(lat), _f(alt), _f(v_n)
    R_N, R_E = radii(lat)
    vn, ve = v[..., 0], v[..., 1]
    return np.stack(
        [ve / (R_E + alt), -vn / (R_N + alt), -ve * np.tan(lat) / (R_E + alt)], -1
    )


def lla_rate(lat, alt, v_n):
    """Time derivatives ``(lat_dot, lon_dot, alt_dot)`` (rad/s, rad/s, m/s) of the geodetic
    position for NED velocity ``v_n``.  ``lon_dot`` is singular at the poles."""
    lat, alt, v = _f(lat), _f(alt), _f(v_n)
    R_N, R_E = radii(lat)
    return (
        v[..., 0] / (R_N + alt),
        v[..., 1] / ((R_E + alt) * np.cos(lat)),
        -v[..., 2],
    )


def geodetic_to_ecef(lat, lon, alt):
    """ECEF position ``(..., 3)`` (m) of geodetic ``lat``, ``lon`` (rad), ``alt`` (m)."""
    lat, lon, alt = np.broadcast_arrays(_f(lat), _f(lon), _f(alt))
    x, y, z = pymap3d.geodetic2ecef(lat, lon, alt, deg=False)
    return np.stack([_f(x), _f(y), _f(z)], -1)


def ecef_to_geodetic(r_e, *, iterations: int = 3):
    """Geodetic ``(lat, lon, alt)`` (rad, rad, m) of ECEF positions ``r_e`` ``(..., 3)`` (m).

    Bowring's iteration on the parametric latitude (fast convergence: 2 iterations already
    reach the round-off floor, a few nanometres, from below the surface up to 1000 km),
    height from ``p cos φ + z sin φ − a √(1 − e² sin² φ)``, which has no singularity at the
    poles.  Points deep inside the Earth (near its centre) are outside its domain.
    """
    r = _f(r_e)
    if r.shape[-1:] != (3,):
        raise ValueError(f"r_e must have a trailing axis of 3, has shape {r.shape}")
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z, (1.0 - F) * p)
    for _ in range(iterations):
        sb, cb = np.sin(beta), np.cos(beta)
        lat = np.arctan2(z + EP2 * B * sb**3, p - E2 * A * cb**3)
        beta = np.arctan2((1.0 - F) * np.sin(lat), np.cos(lat))
    sl, cl = np.sin(lat), np.cos(lat)
    alt = p * cl + z * sl - A * np.sqrt(1.0 - E2 * sl * sl)
    return lat, lon, alt


def C_en(lat, lon):
    """DCM NED→ECEF ``(..., 3, 3)``; its columns are the north, east and down unit vectors."""
    lat, lon = np.broadcast_arrays(_f(lat), _f(lon))
    sL, cL = np.sin(lat), np.cos(lat)
    sl, cl = np.sin(lon), np.cos(lon)
    z = np.zeros_like(lat)
    return np.stack(
        [
            np.stack([-sL * cl, -sl, -cL * cl], -1),
            np.stack([-sL * sl, cl, -cL * sl], -1),
            np.stack([cL, z, -sL], -1),
        ],
        -2,
    )


def ecef_to_ned(r_e, lat0, lon0, alt0):
    """NED coordinates (m) of ECEF points ``r_e`` relative to the geodetic reference point
    ``(lat0, lon0, alt0)`` (a local tangent plane, not curvilinear)."""
    r0 = geodetic_to_ecef(lat0, lon0, alt0)
    d = _f(r_e) - r0
    return np.einsum("...ji,...j->...i", C_en(lat0, lon0), d)


def ned_to_ecef(p_n, lat0, lon0, alt0):
    """ECEF position (m) of local NED coordinates ``p_n`` about ``(lat0, lon0, alt0)``."""
    r0 = geodetic_to_ecef(lat0, lon0, alt0)
    return r0 + np.einsum("...ij,...j->...i", C_en(lat0, lon0), _f(p_n))


def geodetic_to_ned(lat, lon, alt, lat0, lon0, alt0):
    """Local tangent-plane NED coordinates (m) of geodetic points about a reference point."""
    return ecef_to_ned(geodetic_to_ecef(lat, lon, alt), lat0, lon0, alt0)


def ned_to_geodetic(p_n, lat0, lon0, alt0):
    """Geodetic ``(lat, lon, alt)`` of local tangent-plane NED coordinates ``p_n`` (m)."""
    return ecef_to_geodetic(ned_to_ecef(p_n, lat0, lon0, alt0))
