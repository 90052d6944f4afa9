"""WGS-84 Earth model: closed-form values, finite-difference identities, pymap3d agreement."""

import numpy as np
import pymap3d
import pytest

from mponav import earth
from mponav.rotation import skew

#: ulp of an ECEF coordinate at the Earth's radius (9.3e-10 m): the floor of any round trip.
ULP_R = np.spacing(earth.A)


def _random_lla(rng, n, alt_lo=-1000.0, alt_hi=20000.0):
    lat = rng.uniform(-np.pi / 2, np.pi / 2, n)
    lon = rng.uniform(-np.pi, np.pi, n)
    alt = rng.uniform(alt_lo, alt_hi, n)
    return lat, lon, alt


def test_constants():
    assert earth.E2 == pytest.approx(0.00669437999014, rel=1e-12)
    assert earth.B == pytest.approx(6356752.3142, abs=1e-4)
    # TR8350.2 table 3.4; k differs from the published value by the rounding of γp.
    assert earth.K_SOMIGLIANA == pytest.approx(0.00193185265241, abs=1e-11)
    assert earth.M_RATIO == pytest.approx(0.00344978650684, rel=1e-11)


def test_radii_equator_and_pole():
    R_N, R_E = earth.radii(0.0)
    assert R_E == pytest.approx(earth.A, rel=1e-15)
    assert R_N == pytest.approx(earth.A * (1 - earth.E2), rel=1e-15)
    R_N, R_E = earth.radii(np.pi / 2)
    # At the pole both radii are the polar radius of curvature a²/b.
    assert R_N == pytest.approx(earth.A**2 / earth.B, rel=1e-14)
    assert R_E == pytest.approx(earth.A**2 / earth.B, rel=1e-14)


def test_gravity_equator_pole_and_height():
    assert earth.gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-12)
    assert earth.gravity(np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-12)
    assert earth.gravity(-np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-12)
    lat = np.linspace(0, np.pi / 2, 50)
    assert (np.diff(earth.gravity(lat, 0.0)) > 0).all()
    # Free-air gradient: 0.3086 mGal/m is the textbook mid-latitude value.
    grad = (earth.gravity(np.pi / 4, 10.0) - earth.gravity(np.pi / 4, -10.0)) / 20.0
    assert grad == pytest.approx(-3.086e-6, rel=1e-3)
    g_n = earth.gravity_n(np.full((2, 3), 0.6), np.full((2, 3), 1200.0))
    assert g_n.shape == (2, 3, 3)
    np.testing.assert_array_equal(g_n[..., :2], 0.0)
    np.testing.assert_allclose(g_n[..., 2], earth.gravity(0.6, 1200.0), rtol=1e-15)


def test_omega_ie_n_matches_ecef_earth_rate():
    rng = np.random.default_rng(1)
    lat, lon, _ = _random_lla(rng, 20)
    w_e = np.einsum("nij,nj->ni", earth.C_en(lat, lon), earth.omega_ie_n(lat))
    np.testing.assert_allclose(w_e, np.tile([0.0, 0.0, earth.OMEGA_IE], (20, 1)), atol=1e-20)
    np.testing.assert_allclose(earth.omega_ie_n(0.0), [earth.OMEGA_IE, 0, 0], atol=1e-20)
    np.testing.assert_allclose(earth.omega_ie_n(np.pi / 2), [0, 0, -earth.OMEGA_IE], atol=1e-20)


def test_C_en_orthonormal_and_columns_are_position_derivatives():
    rng = np.random.default_rng(2)
    lat, lon, alt = _random_lla(rng, 30)
    lat = np.clip(lat, -1.5, 1.5)
    C = earth.C_en(lat, lon)
    np.testing.assert_allclose(C @ C.swapaxes(-1, -2), np.broadcast_to(np.eye(3), C.shape), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(C), 1.0, rtol=1e-14)
    R_N, R_E = earth.radii(lat)
    h = 1e-6
    north = (earth.geodetic_to_ecef(lat + h, lon, alt) - earth.geodetic_to_ecef(lat - h, lon, alt)) / (2 * h)
    east = (earth.geodetic_to_ecef(lat, lon + h, alt) - earth.geodetic_to_ecef(lat, lon - h, alt)) / (2 * h)
    up = (earth.geodetic_to_ecef(lat, lon, alt + 1.0) - earth.geodetic_to_ecef(lat, lon, alt - 1.0)) / 2.0
    np.testing.assert_allclose(north / (R_N + alt)[:, None], C[..., 0], atol=1e-7)
    np.testing.assert_allclose(east / ((R_E + alt) * np.cos(lat))[:, None], C[..., 1], atol=1e-7)
    np.testing.assert_allclose(-up, C[..., 2], atol=1e-7)


def test_lla_rate_is_the_ecef_velocity():
    """d/dt r_e(lat, lon, alt) with the rates from lla_rate must equal C_en v_n."""
    rng = np.random.default_rng(3)
    lat, lon, alt = _random_lla(rng, 30)
    lat = np.clip(lat, -1.4, 1.4)
    v_n = rng.normal(0, 50, (30, 3))
    dlat, dlon, dalt = earth.lla_rate(lat, alt, v_n)
    h = 1e-3
    r_p = earth.geodetic_to_ecef(lat + h * dlat, lon + h * dlon, alt + h * dalt)
    r_m = earth.geodetic_to_ecef(lat - h * dlat, lon - h * dlon, alt - h * dalt)
    v_e = np.einsum("nij,nj->ni", earth.C_en(lat, lon), v_n)
    np.testing.assert_allclose((r_p - r_m) / (2 * h), v_e, atol=1e-5)


def test_transport_rate_is_the_rotation_rate_of_ned():
    """Ċ_en = C_en [ω_en^n ×] along a path moving with v_n."""
    rng = np.random.default_rng(4)
    lat, lon, alt = _random_lla(rng, 30)
    lat = np.clip(lat, -1.4, 1.4)
    v_n = rng.normal(0, 100, (30, 3))
    dlat, dlon, _ = earth.lla_rate(lat, alt, v_n)
    h = 1e-2
    C_dot = (earth.C_en(lat + h * dlat, lon + h * dlon) - earth.C_en(lat - h * dlat, lon - h * dlon)) / (2 * h)
    W = np.einsum("nji,njk->nik", earth.C_en(lat, lon), C_dot)
    np.testing.assert_allclose(W, skew(earth.omega_en_n(lat, alt, v_n)), atol=1e-12)
    # Closed form at the equator, eastward motion: rotation about north of v / (a + h).
    np.testing.assert_allclose(
        earth.omega_en_n(0.0, 100.0, [0.0, 30.0, 0.0]), [30.0 / (earth.A + 100.0), 0, 0], rtol=1e-15
    )


def test_geodetic_ecef_closed_form_points():
    np.testing.assert_allclose(earth.geodetic_to_ecef(0.0, 0.0, 10.0), [earth.A + 10, 0, 0], atol=1e-9)
    np.testing.assert_allclose(
        earth.geodetic_to_ecef(0.0, np.pi / 2, 0.0), [0, earth.A, 0], atol=1e-9
    )
    np.testing.assert_allclose(earth.geodetic_to_ecef(np.pi / 2, 0.3, 5.0), [0, 0, earth.B + 5], atol=1e-9)
    lat, _, alt = earth.ecef_to_geodetic(np.array([0.0, 0.0, earth.B + 10.0]))
    assert lat == pytest.approx(np.pi / 2, abs=1e-15)
    assert alt == pytest.approx(10.0, abs=2 * ULP_R)
    lat, _, alt = earth.ecef_to_geodetic(np.array([0.0, 0.0, -earth.B - 3.0]))
    assert lat == pytest.approx(-np.pi / 2, abs=1e-15)
    assert alt == pytest.approx(3.0, abs=2 * ULP_R)


def test_geodetic_ecef_round_trips_at_round_off():
    """Round trips at the double-precision floor: a few ulps of an Earth-radius coordinate."""
    rng = np.random.default_rng(5)
    lat, lon, alt = _random_lla(rng, 20000)
    r = earth.geodetic_to_ecef(lat, lon, alt)
    lat2, lon2, alt2 = earth.ecef_to_geodetic(r)
    R_N, R_E = earth.radii(lat)
    tol = 6 * ULP_R  # 5.6e-9 m
    assert np.abs((lat2 - lat) * (R_N + alt)).max() < tol
    dlon = np.angle(np.exp(1j * (lon2 - lon)))
    assert np.abs(dlon * (R_E + alt) * np.cos(lat)).max() < tol
    assert np.abs(alt2 - alt).max() < tol
    assert np.linalg.norm(earth.geodetic_to_ecef(lat2, lon2, alt2) - r, axis=-1).max() < tol
    # High altitudes too (pymap3d loses millimetres there).
    lat, lon, alt = _random_lla(rng, 2000, 1e5, 1e6)
    lat2, lon2, alt2 = earth.ecef_to_geodetic(earth.geodetic_to_ecef(lat, lon, alt))
    assert np.abs(lat2 - lat).max() * 7.4e6 < 8 * ULP_R
    assert np.abs(alt2 - alt).max() < 8 * ULP_R


def test_agrees_with_pymap3d():
    rng = np.random.default_rng(6)
    lat, lon, alt = _random_lla(rng, 500)
    r = earth.geodetic_to_ecef(lat, lon, alt)
    lat_p, lon_p, alt_p = pymap3d.ecef2geodetic(r[:, 0], r[:, 1], r[:, 2], deg=False)
    lat2, lon2, alt2 = earth.ecef_to_geodetic(r)
    np.testing.assert_allclose(lat2 * earth.A, lat_p * earth.A, atol=1e-6)
    np.testing.assert_allclose(np.cos(lat) * (lon2 - lon_p) * earth.A, 0.0, atol=1e-6)
    np.testing.assert_allclose(alt2, alt_p, atol=1e-6)
    lat0, lon0, alt0 = 0.62, 0.9, 1200.0
    ned = earth.geodetic_to_ned(lat, lon, alt, lat0, lon0, alt0)
    ned_p = np.stack(pymap3d.geodetic2ned(lat, lon, alt, lat0, lon0, alt0, deg=False), -1)
    np.testing.assert_allclose(ned, ned_p, atol=1e-6)


def test_local_ned_conversions():
    rng = np.random.default_rng(7)
    lat0, lon0, alt0 = 0.623, 0.897, 1200.0
    p_n = rng.normal(0, 5000, (200, 3))
    lat, lon, alt = earth.ned_to_geodetic(p_n, lat0, lon0, alt0)
    np.testing.assert_allclose(earth.geodetic_to_ned(lat, lon, alt, lat0, lon0, alt0), p_n, atol=1e-8)
    lat_p, lon_p, alt_p = pymap3d.ned2geodetic(p_n[:, 0], p_n[:, 1], p_n[:, 2], lat0, lon0, alt0, deg=False)
    np.testing.assert_allclose(lat * earth.A, lat_p * earth.A, atol=1e-6)
    np.testing.assert_allclose(np.cos(lat) * (lon - lon_p) * earth.A, 0.0, atol=1e-6)
    np.testing.assert_allclose(alt, alt_p, atol=1e-6)
    # A point straight above the reference is "up" = -down.
    np.testing.assert_allclose(
        earth.geodetic_to_ned(lat0, lon0, alt0 + 100.0, lat0, lon0, alt0), [0, 0, -100.0], atol=1e-9
    )
    r = earth.ned_to_ecef(p_n, lat0, lon0, alt0)
    np.testing.assert_allclose(earth.ecef_to_ned(r, lat0, lon0, alt0), p_n, atol=1e-8)


def test_vectorised_shapes_and_validation():
    lat = np.full((4, 5), 0.5)
    alt = np.zeros((4, 5))
    assert earth.radii(lat)[0].shape == (4, 5)
    assert earth.omega_ie_n(lat).shape == (4, 5, 3)
    assert earth.omega_en_n(lat, alt, np.ones((4, 5, 3))).shape == (4, 5, 3)
    assert earth.C_en(lat, lat).shape == (4, 5, 3, 3)
    r = earth.geodetic_to_ecef(lat, lat, alt)
    assert r.shape == (4, 5, 3)
    assert earth.ecef_to_geodetic(r)[2].shape == (4, 5)
    assert all(np.ndim(x) == 0 for x in earth.lla_rate(0.5, 0.0, [1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="r_e"):
        earth.ecef_to_geodetic(np.zeros((3, 2)))
