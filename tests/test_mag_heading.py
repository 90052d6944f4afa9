"""Tilt-compensated magnetic heading (paper eq. 5-7): closed forms, conventions, Jacobians."""

import numpy as np
import pytest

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
from mponav.rotation import C_nb_from_euler, wrap_pi

B_H, B_Z = 21.3, 43.7  # µT, a northern-hemisphere field


def test_level_cardinal_headings_exact():
    assert magnetic_heading([B_H, 0.0, B_Z]) == 0.0
    assert magnetic_heading([0.0, -B_H, B_Z]) == np.pi / 2  # facing east
    assert magnetic_heading([0.0, B_H, B_Z]) == -np.pi / 2  # facing west
    assert magnetic_heading([-B_H, 0.0, B_Z]) == np.pi  # south: +π, never −π
    assert magnetic_heading_2pi([0.0, B_H, B_Z]) == 1.5 * np.pi
    assert magnetic_heading_2pi([B_H, 0.0, B_Z]) == 0.0


def test_roll_closed_form_facing_north():
    # Roll φ only: mag_b = C_nbᵀ [B_h, 0, B_z] = [B_h, B_z sin φ, B_z cos φ].
    for phi in np.radians([-60.0, -25.0, 25.0, 60.0]):
        m = [B_H, B_Z * np.sin(phi), B_Z * np.cos(phi)]
        assert abs(magnetic_heading(m, phi, 0.0)) < 1e-12
        # Without compensation the roll leaks B_z into the heading.
        assert abs(magnetic_heading(m)) > 0.3


def test_pitch_closed_form_facing_north():
    # Pitch θ only: mag_b = [B_h cos θ − B_z sin θ, 0, B_h sin θ + B_z cos θ].
    for th in np.radians([-45.0, -10.0, 10.0, 45.0]):
        m = [B_H * np.cos(th) - B_Z * np.sin(th), 0.0, B_H * np.sin(th) + B_Z * np.cos(th)]
        np.testing.assert_allclose(tilt_compensate(m, 0.0, th), [B_H, 0.0], atol=1e-12)
        assert abs(magnetic_heading(m, 0.0, th)) < 1e-12


def test_roll_facing_east_closed_form():
    # Yaw 90°, roll φ: mag_b = Rx(φ)ᵀ [0, −B_h, B_z] = [0, −B_h cos φ + B_z sin φ, B_h sin φ + B_z cos φ].
    for phi in np.radians([-30.0, 30.0]):
        m = [0.0, -B_H * np.cos(phi) + B_Z * np.sin(phi), B_H * np.sin(phi) + B_Z * np.cos(phi)]
        assert abs(magnetic_heading(m, phi, 0.0) - np.pi / 2) < 1e-12


@pytest.mark.parametrize("b_z", [B_Z, -B_Z])  # both hemispheres
def test_heading_equals_yaw_on_attitude_grid(b_z):
    roll, pitch, yaw = np.meshgrid(
        np.radians([-70, -20, 0, 20, 70]),
        np.radians([-80, -30, 0, 30, 80]),
        np.radians(np.arange(-179, 181, 17)),
        indexing="ij",
    )
    euler = np.stack([roll, pitch, yaw], -1)
    B_n = np.array([B_H, 0.0, b_z])
    mag_b = np.einsum("...ji,j->...i", C_nb_from_euler(euler), B_n)
    psi = magnetic_heading(mag_b, roll, pitch)
    assert psi.shape == roll.shape
    assert np.max(np.abs(wrap_pi(psi - yaw))) < 1e-12
    psi2 = magnetic_heading_2pi(mag_b, roll, pitch)
    assert np.all((psi2 >= 0) & (psi2 < 2 * np.pi))
    assert np.max(np.abs(wrap_pi(psi2 - yaw))) < 1e-12


def test_undefined_heading_is_nan():
    assert np.isnan(magnetic_heading([0.0, 0.0, B_Z]))
    assert np.isnan(magnetic_heading([0.0, 0.0, 0.0]))


def test_wrap_2pi():
    a = wrap_2pi(np.array([-1e-18, -np.pi, 2 * np.pi, 7.0]))
    np.testing.assert_allclose(a, [0.0, np.pi, 0.0, 7.0 - 2 * np.pi], rtol=1e-15)
    assert np.all(a < 2 * np.pi)


def test_jacobian_roll_pitch_finite_differences():
    rng = np.random.default_rng(7)
    mag = rng.normal(size=(50, 3)) * 30
    roll = rng.uniform(-1.2, 1.2, 50)
    pitch = rng.uniform(-1.2, 1.2, 50)
    J = heading_jacobian(mag, roll, pitch)
    h = 1e-6
    # Central differences of the heading, wrapped in case a pair straddles ±π.
    d_roll = wrap_pi(
        magnetic_heading(mag, roll + h, pitch) - magnetic_heading(mag, roll - h, pitch)
    )
    d_pitch = wrap_pi(
        magnetic_heading(mag, roll, pitch + h) - magnetic_heading(mag, roll, pitch - h)
    )
    np.testing.assert_allclose(J[:, 0], d_roll / (2 * h), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(J[:, 1], d_pitch / (2 * h), rtol=1e-6, atol=1e-7)


def test_jacobian_mag_finite_differences():
    rng = np.random.default_rng(8)
    mag = rng.normal(size=(20, 3)) * 30
    roll = rng.uniform(-1.0, 1.0, 20)
    pitch = rng.uniform(-1.0, 1.0, 20)
    J = heading_jacobian_mag(mag, roll, pitch)
    h = 1e-5
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = wrap_pi(
            magnetic_heading(mag + e, roll, pitch) - magnetic_heading(mag - e, roll, pitch)
        )
        np.testing.assert_allclose(J[:, k], fd / (2 * h), rtol=1e-6, atol=1e-8)


def test_declination_wraps():
    assert apply_declination(np.radians(170.0), np.radians(20.0)) == pytest.approx(
        np.radians(-170.0), abs=1e-15
    )
    psi = np.linspace(-3, 3, 7)
    np.testing.assert_allclose(
        remove_declination(apply_declination(psi, 0.4), 0.4), psi, atol=1e-15
    )


def test_bad_shapes():
    with pytest.raises(ValueError, match="mag_b"):
        magnetic_heading([1.0, 2.0])
    with pytest.raises(ValueError, match="roll"):
        magnetic_heading(np.ones((4, 3)), np.zeros(5), 0.0)
