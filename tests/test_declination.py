"""Declination / field from the WMM (pygeomag) against the models' published test values."""

import datetime as dt
import warnings

import numpy as np
import pytest

from mponav.calibration import apply_declination
from mponav.calibration.declination import (
    GeomagModelWarning,
    decimal_year,
    declination,
    magnetic_field,
    select_model,
)
from mponav.errors import ConfigError

# WMM2025 test values (NOAA/BGS, "WMM2025 testvalues" table of the WMM2025 report):
# year, height km, lat °, lon °, X, Y, Z, H, F (nT), I, D (°).  Printed to 0.1 nT, 0.01°.
WMM2025_TEST_VALUES = [
    (2025.0, 0, 80, 0, 6521.6, 145.9, 54791.5, 6523.2, 55178.5, 83.21, 1.28),
    (2025.0, 0, 0, 120, 39677.8, -109.6, -10580.2, 39677.9, 41064.3, -14.93, -0.16),
    (2025.0, 0, -80, 240, 6117.5, 15751.9, -52022.5, 16898.1, 54698.2, -72.00, 68.78),
    (2025.0, 100, 80, 0, 6216.0, 92.4, 52598.8, 6216.7, 52964.9, 83.26, 0.85),
    (2025.0, 100, 0, 120, 37688.6, -96.2, -10152.1, 37688.7, 39032.1, -15.08, -0.15),
    (2025.0, 100, -80, 240, 5907.6, 14780.3, -49540.7, 15917.1, 52035.0, -72.19, 68.21),
    (2027.5, 0, 80, 0, 6500.8, 294.5, 54869.4, 6507.5, 55253.9, 83.24, 2.59),
    (2027.5, 0, 0, 120, 39701.6, -167.4, -10381.8, 39702.0, 41036.9, -14.65, -0.24),
    (2027.5, 0, -80, 240, 6200.7, 15730.3, -51783.7, 16908.3, 54474.2, -71.92, 68.49),
    (2027.5, 100, 80, 0, 6196.7, 233.8, 52670.5, 6201.1, 53034.3, 83.29, 2.16),
    (2027.5, 100, 0, 120, 37711.5, -148.7, -9969.8, 37711.8, 39007.4, -14.81, -0.23),
    (2027.5, 100, -80, 240, 5984.0, 14760.1, -49317.7, 15927.0, 51825.7, -72.10, 67.93),
]

# WMM2020 test values (NOAA "WMM2020testvalues.pdf"), same columns.
WMM2020_TEST_VALUES = [
    (2020.0, 0, 80, 0, 6570.4, -146.3, 54606.0, 6572.0, 55000.1, 83.14, -1.28),
    (2020.0, 0, 0, 120, 39624.3, 109.9, -10932.5, 39624.4, 41104.9, -15.42, 0.16),
    (2020.0, 0, -80, 240, 5940.6, 15772.1, -52480.8, 16853.8, 55120.6, -72.20, 69.36),
    (2020.0, 100, 80, 0, 6261.8, -185.5, 52429.1, 6264.5, 52802.0, 83.19, -1.70),
    (2020.0, 100, 0, 120, 37636.7, 104.9, -10474.8, 37636.9, 39067.3, -15.55, 0.16),
    (2020.0, 100, -80, 240, 5744.9, 14799.5, -49969.4, 15875.4, 52430.6, -72.37, 68.78),
    (2022.5, 0, 80, 0, 6529.9, 1.1, 54713.4, 6529.9, 55101.7, 83.19, 0.01),
    (2022.5, 0, 0, 120, 39684.7, -42.2, -10809.5, 39684.7, 41130.5, -15.24, -0.06),
    (2022.5, 0, -80, 240, 6016.5, 15776.7, -52251.6, 16885.0, 54912.1, -72.09, 69.13),
    (2022.5, 100, 80, 0, 6224.0, -44.5, 52527.0, 6224.2, 52894.5, 83.24, -0.41),
    (2022.5, 100, 0, 120, 37694.0, -35.3, -10362.0, 37694.1, 39092.4, -15.37, -0.05),
    (2022.5, 100, -80, 240, 5815.0, 14803.0, -49755.3, 15904.1, 52235.4, -72.27, 68.55),
]

# Half a unit of the last printed digit: a correct model rounds to the printed value.
NT_TOL = 0.05
DEG_TOL = 0.005


def _check_row(row, model):
    year, h_km, lat, lon, X, Y, Z, H, F, I, D = row
    f = magnetic_field(year, np.radians(lat), np.radians(lon), h_km * 1000.0)
    assert f.model == model and f.within_validity
    np.testing.assert_allclose(f.B_n_nT, [X, Y, Z], rtol=0, atol=NT_TOL)
    assert abs(f.horizontal_nT - H) <= NT_TOL
    assert abs(f.total_nT - F) <= NT_TOL
    assert abs(np.degrees(f.inclination) - I) <= DEG_TOL
    assert abs(np.degrees(f.declination) - D) <= DEG_TOL
    assert declination(year, np.radians(lat), np.radians(lon), h_km * 1000.0) == f.declination


@pytest.mark.parametrize("row", WMM2025_TEST_VALUES)
def test_wmm2025_published_values(row):
    _check_row(row, "WMM2025")


@pytest.mark.parametrize("row", WMM2020_TEST_VALUES)
def test_wmm2020_published_values(row):
    _check_row(row, "WMM2020")


def test_field_components_consistent():
    f = magnetic_field(dt.date(2022, 7, 7), np.radians(32.8), np.radians(35.0), 50.0)
    x, y, z = f.B_n_nT
    assert np.arctan2(y, x) == pytest.approx(f.declination, abs=1e-12)
    assert np.arctan2(z, np.hypot(x, y)) == pytest.approx(f.inclination, abs=1e-12)
    np.testing.assert_allclose(f.B_n_uT, f.B_n_nT / 1000.0, rtol=1e-15)
    assert f.model == "WMM2020"


def test_decimal_year():
    assert decimal_year(dt.datetime(2020, 7, 2)) == 2020.5  # 183 of 366 days
    assert decimal_year(dt.date(2025, 1, 1)) == 2025.0
    assert decimal_year(2027.25) == 2027.25
    noon = dt.datetime(2023, 1, 1, 12, tzinfo=dt.timezone.utc)
    assert decimal_year(noon) == pytest.approx(2023 + 0.5 / 365, abs=1e-12)
    east = dt.datetime(2023, 1, 1, 14, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    assert decimal_year(east) == decimal_year(noon)
    assert decimal_year(np.datetime64("2020-07-02T00:00")) == 2020.5
    with pytest.raises(TypeError):
        decimal_year("2020-07-02")


def test_model_selection_and_validity():
    assert select_model(2024.99) == ("WMM2020", True)
    assert select_model(2025.0) == ("WMM2025", True)
    assert select_model(2018.3) == ("WMM2015v2", True)
    assert select_model(2012.0) == ("WMM2010", True)
    with pytest.warns(GeomagModelWarning, match="life span"):
        f = magnetic_field(2031.0, 0.5, 0.5, 0.0)
    assert f.model == "WMM2025" and not f.within_validity
    with pytest.raises(ConfigError, match="outside every"):
        magnetic_field(2040.0, 0.5, 0.5, 0.0)
    with pytest.warns(GeomagModelWarning, match="altitude"):
        magnetic_field(2026.0, 0.5, 0.5, 1.0e6)
    # Inside validity and away from the poles: no warning at all.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        magnetic_field(2026.0, 0.5, 0.5, 0.0)


def test_requires_position_and_rejects_degrees():
    with pytest.raises(TypeError):
        declination(2026.0)  # no silent default location
    with pytest.raises(ValueError, match="lat"):
        declination(2026.0, 47.6, -2.1, 0.0)  # degrees passed as radians
    with pytest.raises(ValueError, match="alt"):
        declination(2026.0, 0.8, -2.1, float("nan"))
    with pytest.raises(ValueError, match="model"):
        declination(2026.0, 0.8, -2.1, 0.0, model="IGRF")


def test_true_heading_from_magnetic():
    d = declination(2025.0, np.radians(-80.0), np.radians(240.0), 0.0)  # 68.78° east
    assert np.degrees(apply_declination(np.radians(150.0), d)) == pytest.approx(
        150.0 + 68.78 - 360.0, abs=DEG_TOL
    )
