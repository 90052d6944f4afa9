"""The report figures: valid, small PNGs from plain arrays, robust to NaN and empty input."""

import base64
import io
import os
import warnings

import numpy as np
import pytest

from mponav.evaluation import report_figures as rf

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MAX_BYTES = 400_000
N = 6000  # above MAX_POINTS, so the decimation is exercised


def _check_png(png: bytes) -> tuple[int, int]:
    import matplotlib.image as mpimg

    assert isinstance(png, bytes)
    assert png.startswith(PNG_SIGNATURE)
    assert len(png) < MAX_BYTES, len(png)
    img = mpimg.imread(io.BytesIO(png), format="png")
    height, width = img.shape[:2]
    assert width > 300 and height > 150
    dump = os.environ.get("MPONAV_FIG_DUMP")  # to look at the figures by eye
    if dump:
        import inspect

        os.makedirs(dump, exist_ok=True)
        name = inspect.stack()[1].function
        k = len([f for f in os.listdir(dump) if f.startswith(name)])
        with open(os.path.join(dump, f"{name}_{k}.png"), "wb") as f:
            f.write(png)
    return width, height


@pytest.fixture(autouse=True)
def _no_open_figures():
    yield
    import matplotlib.pyplot as plt

    assert plt.get_fignums() == []


@pytest.fixture
def att():
    rng = np.random.default_rng(1)
    t = np.arange(N) * 0.1
    ref = np.column_stack([5 * np.sin(t / 20), 3 * np.cos(t / 15),
                           (t * 2.0 + 180.0) % 360.0 - 180.0])
    est = {m: ref + rng.normal(0.0, s, ref.shape) for m, s in
           (("ekf", 0.5), ("mpo", 0.3), ("custom", 0.8))}
    for e in est.values():
        e[:, 2] = (e[:, 2] + 180.0) % 360.0 - 180.0
    return t, ref, est


def test_method_colours_fixed_and_deterministic():
    c = rf.method_colours(["zeta", "ekf", "alpha", "reference"])
    assert c["ekf"] == "tab:blue" and c["reference"] == "black"
    assert c == rf.method_colours(["alpha", "reference", "zeta", "ekf"])
    assert c["alpha"] != c["zeta"]
    assert c["alpha"] not in rf.METHOD_COLOURS.values()


def test_robust_limit_closed_form():
    x = np.linspace(-10.0, 10.0, 1001)  # |x| uniform on [0, 10]: 99th percentile = 9.9
    assert rf.robust_limit([x]) == pytest.approx(9.9 * 1.2)
    assert rf.robust_limit([x], q=50.0, factor=1.0) == pytest.approx(5.0)
    assert rf.robust_limit([np.zeros(10)]) == 0.5  # the floor
    assert rf.robust_limit([]) == 0.5
    assert rf.robust_limit([np.full(5, np.nan)], floor=2.0) == 2.0
    # pooled over the methods, NaNs ignored
    assert rf.robust_limit([x[:501], np.append(x[501:], np.nan)]) == pytest.approx(9.9 * 1.2)


def test_robust_limit_ignores_a_spike():
    rng = np.random.default_rng(2)
    e = rng.normal(0.0, 1.0, (2000, 3))
    base = rf.robust_limit([e[:, 2]])
    e[0, 2] = 180.0
    assert rf.robust_limit([e[:, 2]]) == pytest.approx(base, rel=0.02)
    assert base < 5.0


def test_decimate_keeps_extremes_and_gaps():
    t = np.arange(100_000, dtype=float)
    y = np.zeros_like(t)
    y[12_345] = 7.0
    y[54_321] = -3.0
    y[80_000:81_000] = np.nan
    td, yd = rf.decimate(t, y)
    assert len(td) <= rf.MAX_POINTS
    assert np.all(np.diff(td) > 0)
    assert np.nanmax(yd) == 7.0 and np.nanmin(yd) == -3.0
    assert np.isnan(yd).any()
    short = np.arange(10.0)
    assert np.array_equal(rf.decimate(short, short)[1], short)


def test_break_wraps():
    t, y = rf.break_wraps([0, 1, 2, 3], [170.0, 179.0, -179.0, -170.0])
    assert np.isnan(y[2]) and len(y) == 5


def test_attitude_figure(att):
    t, ref, est = att
    _check_png(rf.attitude_figure(t, ref, est, title="attitude"))
    _check_png(rf.attitude_figure(t, None, {"ekf": est["ekf"]}, title="single, no ref"))


def test_error_figure(att):
    t, ref, est = att
    err = {m: e - ref for m, e in est.items()}
    for e in err.values():
        e[:, 2] = (e[:, 2] + 180.0) % 360.0 - 180.0
        e[:50, 2] = np.linspace(180.0, 0.0, 50)  # a start-up heading transient
    _check_png(rf.error_figure(t, err, title="errors", outages=[(100, 160), (400, 430)]))


def test_nav_error_figure():
    rng = np.random.default_rng(3)
    t = np.arange(N) * 0.1
    pos = {"ins-ekf": np.abs(rng.normal(2, 1, N)), "ins-mpo": rng.normal(0, 2, (N, 3))}
    vel = {"ins-ekf": rng.normal(0, 0.2, (N, 3)), "ins-mpo": np.abs(rng.normal(0.3, 0.1, N))}
    _check_png(rf.nav_error_figure(t, pos, vel, title="nav", outages=[(200, 260)]))


def test_trajectory_figure():
    rng = np.random.default_rng(4)
    s = np.linspace(0, 2 * np.pi, N)
    ref = np.column_stack([300 * np.sin(s), 500 * np.sin(s) * np.cos(s)])
    est = {"ins-ekf": ref + rng.normal(0, 3, ref.shape),
           "ins-mpo": ref + np.cumsum(rng.normal(0, 0.05, ref.shape), axis=0)}
    mask = np.zeros(N, dtype=bool)
    mask[2000:2600] = True
    _check_png(rf.trajectory_figure(ref, est, title="track",
                                    outage_masks={"reference": mask}))
    _check_png(rf.trajectory_figure(None, {"x": ref}, title="no reference"))


def test_trial_bars():
    rng = np.random.default_rng(5)
    trials = [f"trial-{k:02d}" for k in range(8)]
    vals = {m: list(rng.uniform(0.5, 3, 8)) for m in ("ekf", "mpo", "vqf")}
    vals["mpo"][3] = np.nan
    _check_png(rf.trial_bars(trials, vals, ylabel="yaw MAE [deg]", title="per trial"))


def test_spread_figure():
    rng = np.random.default_rng(6)
    vals = {a: {"ekf": list(rng.normal(1, 0.2, 10)), "mpo": list(rng.normal(0.8, 0.2, 10))}
            for a in ("roll", "pitch", "yaw")}
    _check_png(rf.spread_figure(vals, title="seeds", ylabel="MAE [deg]"))
    vals3 = {"yaw": {"ekf": [1.0, 2.0], "mpo": [1.5], "fusion": [0.7, 0.9, 1.1]}}
    _check_png(rf.spread_figure(vals3, title="unpaired", ylabel="MAE [deg]"))


def test_sweep_figure():
    rows = [{"horizon_s": h, "n_terms": n, "roll": 1 / n + h / 10, "pitch": 0.5 / n,
             "yaw": 2 / n + 0.1 * h, "runtime_s": 0.1 * n * h}
            for h in (1.0, 2.0, 4.0) for n in (2, 4, 6, 8)]
    _check_png(rf.sweep_figure(rows, title="sweep",
                               ekf={"roll": 0.4, "pitch": 0.3, "yaw": 1.0, "runtime_s": 0.5}))
    _check_png(rf.sweep_figure(rows[:4], title="one horizon"))


def test_magcal_figure():
    rng = np.random.default_rng(7)
    h = rng.uniform(0, 360, 3000)
    before = 8 * np.sin(np.radians(h) + 0.4) + 3 + rng.normal(0, 1, h.size)
    after = rng.normal(0, 1, h.size)
    fh = np.linspace(0, 360, 181)
    _check_png(rf.magcal_figure(h, before, after, title="mag cal", fit_heading_deg=fh,
                                fit_err_deg=8 * np.sin(np.radians(fh) + 0.4) + 3))
    _check_png(rf.magcal_figure(h, before, after, title="no fit"))


def test_speed_figure():
    rates = {"ekf": 166_000.0, "mpo": 23_400.0, "vqf": 1.2e6, "madgwick": 850.0,
             "broken": float("nan")}
    _check_png(rf.speed_figure(rates, title="speed"))
    assert rf._rate_text(166_000.0) == "166 k/s"
    assert rf._rate_text(1.2e6) == "1.2 M/s"


def test_empty_inputs_do_not_raise():
    t = np.arange(10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from empty means either
        pngs = [
            rf.attitude_figure(t, None, {}, title="empty"),
            rf.error_figure(t, {}, title="empty"),
            rf.nav_error_figure(t, {}, {}, title="empty"),
            rf.trajectory_figure(None, {}, title="empty"),
            rf.trial_bars([], {}, ylabel="x", title="empty"),
            rf.spread_figure({}, title="empty", ylabel="x"),
            rf.sweep_figure([], title="empty"),
            rf.magcal_figure([], [], [], title="empty"),
            rf.speed_figure({}, title="empty"),
        ]
    for png in pngs:
        _check_png(png)


def test_nan_inputs_do_not_raise():
    t = np.arange(200) * 0.1
    nan3 = np.full((200, 3), np.nan)
    part = np.random.default_rng(8).normal(0, 1, (200, 3))
    part[50:120] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pngs = [
            rf.attitude_figure(t, nan3, {"ekf": part, "mpo": nan3}, title="nan"),
            rf.error_figure(t, {"ekf": nan3}, title="nan", outages=[(1, 2)]),
            rf.error_figure(t, {"ekf": part}, title="partly nan"),
            rf.nav_error_figure(t, {"ins-ekf": nan3}, {"ins-ekf": part}, title="nan"),
            rf.trajectory_figure(nan3[:, :2], {"ins-ekf": part[:, :2]}, title="nan",
                                 outage_masks={"reference": np.ones(200, bool)}),
            rf.trial_bars(["a", "b"], {"ekf": [np.nan, np.nan], "mpo": [1.0]},
                          ylabel="x", title="nan"),
            rf.spread_figure({"roll": {"ekf": [np.nan], "mpo": [1.0]}}, title="nan",
                             ylabel="x"),
            rf.sweep_figure([{"horizon_s": np.nan, "n_terms": 2, "roll": np.nan,
                              "pitch": np.nan, "yaw": np.nan, "runtime_s": np.nan}],
                            title="nan", ekf={"roll": np.nan}),
            rf.magcal_figure(t, nan3[:, 0], part[:, 0], title="nan"),
            rf.speed_figure({"ekf": np.nan, "mpo": 0.0}, title="nan"),
        ]
    for png in pngs:
        _check_png(png)


def test_png_data_uri_round_trip():
    png = rf.speed_figure({"ekf": 1e5}, title="uri")
    uri = rf.png_data_uri(png)
    prefix = "data:image/png;base64,"
    assert uri.startswith(prefix)
    assert base64.b64decode(uri[len(prefix):]) == png
