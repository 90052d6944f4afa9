"""Parameters in one home (mponav.profiles): the profiles are valid, every dataclass field is
listed with its default and unit, values parse to the field's type (degrees at the edge),
unknown keys name the closest ones, TOML files load, the precedence is profile < file <
--param, and the command line hands the values to the estimator."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from mponav import profiles
from mponav.cli import main as cli
from mponav.errors import ConfigError
from mponav.estimators import METHODS, available_methods, make_estimator
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.mpo import MpoParams

AVAILABLE = set(available_methods())


# ---- profiles ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(profiles.PROFILES))
def test_every_profile_override_is_a_parameter_the_estimator_takes(name):
    prof = profiles.PROFILES[name]
    assert prof.name == name and prof.description and prof.tuned_on
    for method, kv in prof.overrides.items():
        assert method in METHODS, method
        names = {p.name for p in profiles.parameter_table(method)}
        assert set(kv) <= names, (method, set(kv) - names)
        if method not in AVAILABLE:
            continue
        est = make_estimator(method, **kv)  # the dataclass checks run here
        flat = dict(_flat_params(est.params))
        for k, v in kv.items():
            assert flat[k] == v, (method, k)


def _flat_params(obj):
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _flat_params(v)
        else:
            yield f.name, v


def test_default_profile_sets_nothing_and_mpo_paper_inherits_mpo():
    assert not profiles.PROFILES["default"].overrides
    for name in ("broad", "multirotor", "car"):
        p = profiles.PROFILES[name]
        assert p.for_method("mpo-paper") == p.for_method("mpo") != {}
        assert p.for_method("mpo") is not p.overrides["mpo"]  # a copy: the profile stays put


def test_auto_resolves_to_default_with_the_reason():
    p, reason = profiles.resolve_profile("auto", None)
    assert p is profiles.PROFILES["default"]
    assert reason == "auto: the default parameter set (one set for all vehicles)"
    p, reason = profiles.resolve_profile("car")
    assert p.name == "car" and "comma2k19" in reason
    with pytest.raises(ConfigError, match="did you mean 'multirotor'"):
        profiles.resolve_profile("multirotr")


def test_bench_keeps_its_old_names():
    from mponav.evaluation import bench
    from mponav.evaluation.bench import (  # noqa: F401 - the import is the test
        BROAD_PARAMS,
        BROAD_TUNING,
        CAR_PARAMS,
        FLIGHT_PARAMS,
        PROFILES,
    )

    assert PROFILES["broad"] is BROAD_PARAMS and PROFILES["flight"] is FLIGHT_PARAMS
    assert PROFILES["car"] is CAR_PARAMS
    assert BROAD_PARAMS == profiles.PROFILES["broad"].overrides
    assert "held-out" in BROAD_TUNING
    est = bench.make_bench_estimators("flight", ["ekf"])["ekf"]
    assert est.params.acc_compensation == "gps-difference"


def test_bench_says_which_profile_and_whether_in_sample():
    from mponav.evaluation import bench

    def lines(dataset, profile, methods=("ekf", "madgwick")):
        sel = bench.bench_selection(dataset, list(methods), profile, ["acc_sigma_m_s2=0.25"])
        res = {"methods": list(methods), "profile": bench._profile_report(dataset, sel)}
        return "\n".join(bench.profile_lines(res)), sel

    text, sel = lines("broad", "broad")
    assert "profile broad for ekf: tuned on these trials (in-sample)" in text
    assert "madgwick at its own defaults" in text and "acc_sigma_m_s2=0.25" in text
    assert sel.params["ekf"]["acc_lowpass_s"] == 2.0 and sel.params["ekf"]["acc_sigma_m_s2"] == 0.25
    text, _ = lines("broad", "car")
    assert "not tuned on these trials (out-of-sample" in text
    text, sel = lines("car", "auto")
    assert "profile default (nothing tuned on this data)" in text
    text, sel = lines("car", bench.DATASET)  # the library's old default: the dataset's profile
    assert sel.profile.name == "car" and "in-sample" in text


# ---- the parameter tables ----------------------------------------------------------------

def test_parameter_table_reads_the_dataclasses():
    rows = profiles.parameter_table("ekf")
    assert [r.name for r in rows] == [f.name for f in dataclasses.fields(AhrsParams)]
    defaults = AhrsParams()
    for r in rows:
        got, want = r.default, getattr(defaults, r.name)
        assert got == want or (math.isnan(got) and math.isnan(want)), r.name
    by = {r.name: r for r in rows}
    mag = by["mag_heading_sigma_rad"]
    assert mag.unit == "rad" and "magnetic heading" in mag.doc
    assert by["gate_heading_chi2"].unit == "χ²" and "gates" in by["gate_heading_chi2"].doc
    assert by["acc_update_every"].type == "int" and by["use_mag"].type == "bool"
    # the MPO: its own fields, then the shared AHRS noise model
    mpo = [r.name for r in profiles.parameter_table("mpo")]
    own = [f.name for f in dataclasses.fields(MpoParams) if f.name != "ahrs"]
    assert mpo == own + [f.name for f in dataclasses.fields(AhrsParams)]
    paper = {r.name: r.default for r in profiles.parameter_table("mpo-paper")}
    assert paper["startup_margin"] == 0.0  # its fixed design, not MpoParams' default


@pytest.mark.parametrize("name, unit", [
    ("gyro_arw_rad_sqrt_s", "rad/√s"), ("gyro_bias_rw_rad_s_sqrt_s", "rad/s/√s"),
    ("acc_sigma_m_s2", "m/s²"), ("zero_rate_sigma_min_rad_s", "rad/s"), ("horizon_s", "s"),
    ("lever_arm_b_m", "m"), ("course_min_speed_m_s", "m/s"), ("gate_acc_chi2", "χ²"),
    ("P0_yaw_rad", "rad"), ("acc_bias_rw_m_s2_sqrt_s", "m/s²/√s"), ("n_terms", "—"),
    ("magnetic_rejection_deg", "°"),
])
def test_unit_from_the_name(name, unit):
    assert profiles.unit_of(name) == unit


# ---- values ------------------------------------------------------------------------------

@pytest.mark.parametrize("text, methods, want", [
    ("acc_sigma_m_s2=0.25", ["ekf"], ("acc_sigma_m_s2", 0.25)),
    ("acc_update_every=4", ["ekf"], ("acc_update_every", 4)),
    ("n_terms=8.0", ["mpo"], ("n_terms", 8)),
    ("use_mag=off", ["ekf"], ("use_mag", False)),
    ("use_mag=1", ["ekf"], ("use_mag", True)),
    ("course_realign=False", ["ekf"], ("course_realign", False)),
    ("acc_compensation=gps-difference", ["ekf"], ("acc_compensation", "gps-difference")),
    ("lever_arm_b_m=0.1,0,0.3", ["ins-ekf"], ("lever_arm_b_m", (0.1, 0.0, 0.3))),
    ("mag_heading_sigma_deg=10", ["ekf"], ("mag_heading_sigma_rad", math.radians(10))),
    ("zero_rate_sigma_min_deg_s=0.02", ["ekf"], ("zero_rate_sigma_min_rad_s", math.radians(0.02))),
    ("horizon_s=3", None, ("horizon_s", 3.0)),
])
def test_parse_param_types_and_degrees(text, methods, want):
    key, value = profiles.parse_param(text, methods)
    assert key == want[0]
    assert value == pytest.approx(want[1]) and type(value) is type(want[1])


@pytest.mark.parametrize("text, words", [
    ("acc_sigma_m_s2=abc", ["acc_sigma_m_s2", "abc", "a number"]),
    ("use_mag=maybe", ["use_mag", "maybe", "true/false"]),
    ("acc_update_every=2.5", ["acc_update_every", "2.5", "integer"]),
])
def test_bad_values_name_key_value_and_type(text, words):
    with pytest.raises(ConfigError) as exc:
        profiles.parse_param(text, ["ekf"])
    assert all(w in str(exc.value) for w in words), str(exc.value)


def test_unknown_keys_name_the_closest():
    with pytest.raises(ConfigError, match=r"unknown parameter 'acc_sigma' for method ekf; "
                                          r"did you mean 'acc_sigma_m_s2'\?"):
        profiles.parse_param("acc_sigma=0.3", ["ekf"])
    with pytest.raises(ConfigError, match="a parameter of mpo"):
        profiles.params_for("ekf", "default", {"horizon_s": 3})
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        profiles.parse_param("acc_sigma_m_s2", ["ekf"])


def test_params_for_profile_then_overrides():
    kw = profiles.params_for("ekf", "car", {"acc_lowpass_s": "1.5", "mag_dip_tol_deg": 4})
    assert kw == {"acc_lowpass_s": 1.5, "use_mag": False, "mag_dip_tol_rad": math.radians(4)}
    assert profiles.params_for("vqf", "car") == {}


def test_a_key_some_methods_lack_applies_where_it_exists():
    sel = profiles.select_params(["ekf", "mpo"], "auto", ["horizon_s=3"])
    assert sel.params == {"ekf": {}, "mpo": {"horizon_s": 3.0}}
    assert any("horizon_s set for mpo only" in n for n in sel.notes)
    assert "horizon_s=3 (mpo)" in sel.summary()
    with pytest.raises(ConfigError, match="unknown parameter 'horizon_s' for method ekf"):
        profiles.select_params(["ekf"], "auto", ["horizon_s=3"])


def test_a_value_the_estimator_rejects_names_the_key():
    with pytest.raises(ConfigError, match="acc_sigma_m_s2"):
        profiles.select_params(["ekf"], None, ["acc_sigma_m_s2=-1"])
    with pytest.raises(ConfigError, match="horizon_s"):
        profiles.select_params(["mpo"], None, ["horizon_s=0"])


@pytest.mark.parametrize("methods, text", [
    (["ekf"], "gate_acc_chi2=0"), (["mpo"], "gate_heading_chi2=0"), (["ekf"], "mag_ref_norm=0"),
    (["ekf"], "mag_ref_norm=-1"), (["ekf"], "mag_ref_dip_deg=100"), (["ins-ekf"], "gate_pos_chi2=0"),
    (["ins-mpo"], "gate_vel_chi2=0"), (["ins-ekf"], "mag_ref_norm=0"),
])
def test_a_zero_gate_or_reference_norm_is_refused_before_any_kernel_divides(methods, text):
    # the compiled kernels divide without a check (NumPy's rule), so these must never reach them
    with pytest.raises(ConfigError, match=text.split("=")[0].replace("_deg", "_rad")):
        profiles.select_params(methods, None, [text])


# ---- TOML files and precedence -----------------------------------------------------------

def test_toml_file_top_level_per_method_and_profile(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('profile = "car"\nacc_lowpass_s = 1.0\nmag_heading_sigma_deg = 12\n'
                 '[mpo]\nhorizon_s = 3\nacc_lowpass_s = 0.5\n')
    data = profiles.load_params_file(f)
    assert data["profile"] == "car" and data["common"]["acc_lowpass_s"] == 1.0
    assert data["methods"] == {"mpo": {"horizon_s": 3, "acc_lowpass_s": 0.5}}
    sel = profiles.select_params(["ekf", "mpo"], None, [], f)
    assert sel.profile.name == "car" and str(f) in sel.reason
    # profile (car: acc_lowpass_s 2, use_mag off) < file top level < its [mpo] table
    assert sel.params["ekf"] == {"acc_lowpass_s": 1.0, "use_mag": False,
                                 "mag_heading_sigma_rad": pytest.approx(math.radians(12))}
    assert sel.params["mpo"]["acc_lowpass_s"] == 0.5 and sel.params["mpo"]["horizon_s"] == 3.0
    # < --param; --profile beats the file's profile (and says so)
    sel = profiles.select_params(["ekf", "mpo"], "broad", ["acc_lowpass_s=0.25"], f)
    assert sel.profile.name == "broad"
    assert sel.params["ekf"]["acc_lowpass_s"] == sel.params["mpo"]["acc_lowpass_s"] == 0.25
    assert sel.params["ekf"]["acc_sigma_m_s2"] == 0.2  # from the broad profile
    assert any("replaces profile" in n for n in sel.notes)


@pytest.mark.parametrize("text, words", [
    ("acc_lowpas_s = 1\n", ["p.toml", "unknown parameter 'acc_lowpas_s'", "acc_lowpass_s"]),
    ("[ekff]\nacc_lowpass_s = 1\n", ["p.toml", "[ekff]", "did you mean 'ekf'"]),
    ("acc_lowpass_s = = 1\n", ["p.toml", "TOML"]),
    ("acc_lowpass_s = true\n", ["p.toml", "acc_lowpass_s", "a number"]),
    ('profile = "cars"\n', ["unknown profile 'cars'", "did you mean 'car'"]),
])
def test_toml_errors_name_the_file(tmp_path, text, words):
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        profiles.select_params(["ekf"], None, [], f)
    assert all(w in str(exc.value) for w in words), str(exc.value)
    with pytest.raises(ConfigError, match="no such parameter file"):
        profiles.load_params_file(tmp_path / "missing.toml")


# ---- the command line --------------------------------------------------------------------

@pytest.fixture(scope="module")
def car_log_dir(tmp_path_factory):
    from mponav.io import write_native
    from mponav.sim import simulate

    return write_native(simulate("car", seed=0, duration_s=20.0),
                        tmp_path_factory.mktemp("prof") / "log")


def _run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_run_hands_profile_and_params_to_the_estimator(car_log_dir, tmp_path, capsys,
                                                           monkeypatch):
    made = {}
    real = cli._make_estimators

    def spy(names, params=None):
        out = real(names, params)
        if params is not None:
            made.update(out)
        return out

    monkeypatch.setattr(cli, "_make_estimators", spy)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    code, _, err = _run(capsys, "run", car_log_dir, "--method", "ekf", "--profile", "multirotor",
                        "--param", "acc_lowpass_s=1.5", "--out", a)
    assert code == 0, err
    p = made["ekf"].params
    assert p.acc_lowpass_s == 1.5 and p.acc_compensation == "gps-difference"
    assert "profile multirotor" in err and "acc_lowpass_s=1.5" in err
    code, _, err = _run(capsys, "run", car_log_dir, "--method", "ekf", "--out", b)
    assert code == 0, err
    assert made["ekf"].params == AhrsParams()
    assert "profile default (auto: the default parameter set" in err
    ya, yb = (np.loadtxt(x, delimiter=",", skiprows=1)[:, 1:4] for x in (a, b))
    assert np.abs(ya - yb).max() > 1e-3  # the parameters changed the estimate


@pytest.mark.parametrize("args, words", [
    (["--param", "acc_sigma=0.3"], ["unknown parameter 'acc_sigma'", "acc_sigma_m_s2"]),
    (["--param", "horizon_s=3"], ["horizon_s", "mpo"]),
    (["--profile", "multirotr"], ["unknown profile 'multirotr'", "multirotor"]),
    (["--param", "acc_sigma_m_s2=abc"], ["acc_sigma_m_s2=abc", "a number"]),
    (["--param", "acc_sigma_m_s2=-1"], ["acc_sigma_m_s2", "-1"]),
    (["--location", "95,10"], ["latitude", "[-90, 90]"]),
    (["--location", "45,400"], ["longitude", "[-180, 360)"]),
    (["--date", "2020-13-01"], ["YYYY-MM-DD"]),
    (["--params", "missing.toml"], ["missing.toml"]),
])
def test_cli_bad_parameters_exit_2_in_one_line(car_log_dir, tmp_path, capsys, args, words):
    code, _, err = _run(capsys, "run", car_log_dir, "-m", "ekf", "-o", tmp_path / "x.csv", *args)
    lines = [l for l in err.splitlines() if l.startswith("mponav: error:")]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert all(w in lines[0] for w in words), lines[0]
    assert not (tmp_path / "x.csv").exists()


def test_cli_location_date_declination_go_onto_the_log():
    from mponav.log import ImuStream, SensorLog

    args = cli.build_parser().parse_args(
        ["compare", "LOG", "-m", "ekf", "--location", "48.1,11.5,520", "--date", "2021-06-30",
         "--declination", "3.5"])
    t = np.arange(10) * 0.01
    log = SensorLog(imu=ImuStream(t, np.zeros((10, 3)), np.zeros((10, 3))), meta={})
    cli._apply_where(args, log)
    assert log.meta["location"] == {"lat_deg": 48.1, "lon_deg": 11.5, "alt_m": 520.0}
    assert log.meta["date"] == "2021-06-30"
    assert log.meta["declination_rad"] == pytest.approx(math.radians(3.5))
    sel = cli._select_params(args, ["ekf", "madgwick"])
    assert sel.params["ekf"]["declination_rad"] == pytest.approx(math.radians(3.5))
    assert sel.params["madgwick"] == {}  # no such parameter: the peers read the log's
    assert not sel.notes


def test_cli_params_lists_profiles_and_every_field(capsys):
    code, out, err = _run(capsys, "params")
    assert code == 0, err
    for name in profiles.PROFILES:
        assert f"  {name} " in out
    for f in dataclasses.fields(AhrsParams):
        assert f"  {f.name} " in out, f.name
    assert "mag_heading_sigma_deg" in out  # the degree alias is documented
    code, out, _ = _run(capsys, "params", "--method", "ekf", "--profile", "car", "--json")
    assert code == 0
    rep = json.loads(out)
    assert list(rep["profiles"]) == ["car"] and list(rep["methods"]) == ["ekf"]
    rows = {r["name"]: r for r in rep["methods"]["ekf"]}
    assert rows["use_mag"]["value"] is False and "value" not in rows["acc_sigma_m_s2"]
    assert rows["acc_sigma_m_s2"]["unit"] == "m/s²"
    code, _, err = _run(capsys, "params", "--method", "ekff")
    assert code == 2 and "did you mean 'ekf'" in err


def test_sweep_passes_params_but_keeps_its_own_horizon(car_log_dir):
    from mponav.evaluation.sweep import run_sweep
    from mponav.io import read_log

    log = read_log(car_log_dir).slice_time(0, 5.0)
    rep = run_sweep(log, [2.0], [3], baseline="ekf",
                    params={"mpo": {"horizon_s": 9.0, "acc_lowpass_s": 2.0},
                            "ekf": {"acc_lowpass_s": 2.0}})
    assert rep["params"] == {"mpo": {"acc_lowpass_s": 2.0}, "ekf": {"acc_lowpass_s": 2.0}}
    assert rep["rows"][0]["horizon_s"] == 2.0
