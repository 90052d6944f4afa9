"""Parameters in one place: named profiles, every method's parameters with unit and default,
and the rules that turn ``--profile`` / ``--params FILE.toml`` / ``--param KEY=VALUE`` into
the keyword arguments of :func:`mponav.estimators.make_estimator`.

Profiles (:data:`PROFILES`) are per-method overrides of the documented defaults::

    default     no overrides: the parameter dataclasses' defaults, one set for every vehicle
    sim-vehicle the simulated car/aircraft noise model (the defaults before the one set)
    broad       hand-held IMU indoors, calibrated magnetometer (tuned on BROAD, in-sample)
    multirotor  the ANSFL quadrotor flight (in-sample)
    car         the comma2k19 car segment (in-sample)
    auto        the command line's default: resolves to ``default`` (:func:`resolve_profile`);
                no headline figure needs a profile

Parameters (:func:`parameter_table`) are read from the estimators' parameter dataclasses
(``AhrsParams``, ``MpoParams`` + ``AhrsParams``, ``InsParams``, ``InsMpoParams`` +
``InsParams``) and the peers' ``DEFAULTS``: the defaults from the fields, the docs from
the ``#:`` comments above them, the unit from the name's suffix (:data:`UNIT_SUFFIXES`).

Precedence, lowest first: the defaults < the profile < the TOML file's top-level keys <
its ``[method]`` table < ``--param``.  Degrees at the edge: every parameter whose name has
the unit token ``rad`` can be given with ``deg`` in its place (``mag_heading_sigma_deg=10``
sets ``mag_heading_sigma_rad`` to 10°; ``zero_rate_sigma_min_deg_s`` for a ``_rad_s``
field), converted here.  A key that some of the selected methods know and others do not
is applied where it exists (a note says where); it is an error only when none knows it.

The TOML file (:func:`load_params_file`)::

    profile = "car"            # optional; --profile on the command line wins
    acc_lowpass_s = 1.5        # top level: every selected method that has the parameter
    [mpo]
    horizon_s = 4.0            # a table per method: that method only
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import inspect
import io
import math
import re
import textwrap
import tokenize
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from mponav.errors import ConfigError

__all__ = [
    "AUTO",
    "BROAD_PARAMS",
    "BROAD_TUNING",
    "CAR_PARAMS",
    "DATASET_PROFILES",
    "FLIGHT_PARAMS",
    "PROFILES",
    "ParamInfo",
    "SIM_VEHICLE_PARAMS",
    "Profile",
    "Selection",
    "UNIT_SUFFIXES",
    "format_params",
    "format_value",
    "get_profile",
    "load_params_file",
    "parameter_table",
    "params_for",
    "params_report",
    "parse_param",
    "profile_names",
    "resolve_profile",
    "select_params",
    "unit_of",
]

AUTO = "auto"

# ---- the profiles' values (moved here from mponav.evaluation.bench) -------------------------

#: EKF/MPO parameters for every BROAD trial (no per-trial tuning); see :data:`BROAD_TUNING`.
#: BROAD is a hand-held IMU indoors with no GPS and a calibrated magnetometer: what matters
#: are the gravity and magnetometer noise and the magnetic disturbance checks.  The same
#: set for both methods (one noise model).  The one default set (issue 10) shares all of it
#: but the 2 s low-pass (the default is 1 s).
_BROAD_AHRS = {
    # no inflation of the gravity σ by the ‖f‖ mismatch: hand-held translation back and forth
    # averages out, and the inflation let the tilt drift for seconds at a time
    "acc_norm_adapt": 0.0,
    # the specific force low-passed in NED over 2 s before the gravity update (VQF's
    # approach): the hand's accelerations average out (step 6 of BROAD_TUNING)
    "acc_lowpass_s": 2.0,
    "acc_sigma_m_s2": 0.2,
    # a calibrated magnetometer indoors: a tighter heading σ than the uncalibrated vehicle's 20°
    "mag_heading_sigma_rad": math.radians(10.0),
    # disturbance checks tight enough to catch a magnet near the IMU (trials 28-35)
    "mag_norm_tol": 0.05,
    "mag_dip_tol_rad": math.radians(3.0),
    # a steadier gyro bias (a tenth of the vehicle default of the time, 0.0014 °/s/√s)
    "gyro_bias_rw_rad_s_sqrt_s": math.radians(0.007) / math.sqrt(100.0) * 2.0 * 0.1,
}
BROAD_PARAMS: dict[str, dict] = {"ekf": dict(_BROAD_AHRS), "mpo": dict(_BROAD_AHRS)}

#: How :data:`BROAD_PARAMS` was chosen (mean over the 14 shared trials of the total /
#: heading / inclination RMSE, degrees; the EKF unless marked MPO).
BROAD_TUNING = """
Search on the 14 shared BROAD trials (all of them: there is no held-out set, so these
figures are in-sample), mean total RMSE, BROAD protocol:
1. one parameter at a time from the defaults (EKF defaults: 7.35 / 6.51 / 3.35; MPO 7.76):
   mag σ 1/2/5/10° → 8.73/8.06/7.66/7.48; acc σ 0.1/1/3 m/s² → 7.34/7.57/7.83;
   acc_norm_adapt 0/10 → 5.52/7.39; bias RW ×0.1/×10 → 6.90/10.04;
   mag tolerances (norm, dip) 0.10/5°, 0.05/3°, 0.5/30° → 6.55/5.71/9.49.
2. grid over acc_norm_adapt {0, 1} × acc σ {0.3, 1, 3} × tolerances {0.05/3°, 0.03/2°}
   × bias RW {×1, ×0.1} (24 sets): best 4.43 / 3.33 / 2.61 at adapt 0, σ 0.3,
   0.05/3°, ×0.1 (next 4.60, 4.61).
3. around it: mag σ 5/7/10/14/40° → 4.31/4.19/4.17/4.24/5.48; bias RW ×0.01 4.42;
   acc σ 0.5 4.42; tolerances 0.07/4° 4.68; every accelerometer sample 4.45;
   gravity gate χ² 4/100 → 4.93/4.46.  Chosen: mag σ 10° → EKF 4.17 / 3.05 / 2.61.
4. no gain left in the other knobs (EKF, from the chosen set): gyro ARW ×0.1/×0.3/×3/×10
   → 6.13/5.44/5.33/10.48; tolerances 0.05/6°, 0.05/10°, 0.03/10°, 0.10/3° →
   4.37/4.68/4.22/4.66; heading gate χ² 9/off → 4.19/4.17; 500 samples to learn the field
   reference 4.165; g = 9.81 4.173.  The EKF loses to VQF on fast motion (trials 08, 15,
   21: half the gravity updates gated, the field often flagged disturbed) and on 28.
5. the MPO on the same sets: defaults 7.76, step-2 best 5.34, mag σ 5/10° → 5.29/5.18,
   gravity gate χ² 100 → 5.07 (not taken: one noise model for both methods).
6. after the navigation-frame low-pass of the specific force was added to the shared core
   (``acc_lowpass_s``), from the step-3 set (EKF 4.17 / 3.05 / 2.61, MPO 5.18 / 4.01 / 3.00):
   EKF τ 0.5/1/2/3 s → 3.02/2.58/2.53/2.62; at τ 1 s acc σ 0.1/1.0 → 2.78/3.09;
   τ 2 s acc σ 0.2 → 2.49 / 2.09 / 1.27, τ 3 s σ 0.2 → 2.53; τ 2 s acc_norm_adapt 1 → 2.72.
   MPO τ 1/2/3 s → 2.91/2.76/2.82; τ 2 s σ 0.2 → 2.71 / 2.29 / 1.29, τ 3 s σ 0.2 → 2.73.
   Chosen for both: τ 2 s, acc σ 0.2 m/s².
7. a held-out check of step 6 (2-fold: choose τ ∈ {1, 2, 3} s × σ ∈ {0.2, 0.3} on the odd
   trials, score the even ones, and the other way round): EKF held-out 2.55 / 2.56 (mean
   2.55; in-sample 2.49), MPO 2.50 / 3.02 (mean 2.76; in-sample 2.71).  The earlier steps
   (the magnetometer σ and disturbance tolerances) were chosen on all 14 trials.
"""

#: ANSFL quadrotor: a multirotor's accelerometer sees thrust, so the vehicle acceleration
#: comes from differences of the GPS velocity (the body-velocity model suits cars/aircraft).
#: The 2 s navigation-frame low-pass of the specific force (as for BROAD) takes the
#: quadrotor's braking and accelerating, which 1 Hz GPS differences resolve poorly, out of
#: the tilt: EKF pitch MAE 7.81° → 3.53° (roll 0.72° → 0.76°), MPO 5.77° → 3.66°.
FLIGHT_PARAMS: dict[str, dict] = {
    "ekf": {"acc_compensation": "gps-difference", "acc_lowpass_s": 2.0},
    "mpo": {"acc_compensation": "gps-difference", "acc_lowpass_s": 2.0},
    # a multirotor's velocity is not along its body x axis: no GPS course heading
    "ins-ekf": {"course_aid": False}, "ins-mpo": {"course_aid": False},
}

#: comma2k19: the simulated-car defaults plus
#: * the 2 s low-pass of the specific force (a phone on a windshield vibrates more than the
#:   simulated IMU): EKF roll MAE 0.38° → 0.24°, MPO roll 0.72° → 0.54°; on the simulated
#:   car it costs pitch (0.27° → 0.35°), so it is not a global default;
#: * no magnetometer: the car body disturbs it (a magnetometer-only heading is 60° off
#:   true heading here, see the peers), so the heading comes from the GPS course and the
#:   gyro, as the dataset's README says: EKF yaw MAE 2.52° → 1.05°, MPO 2.06° → 0.97°.
_CAR_AHRS = {"acc_lowpass_s": 2.0, "use_mag": False}
CAR_PARAMS: dict[str, dict] = {"ekf": dict(_CAR_AHRS), "mpo": dict(_CAR_AHRS),
                               # the INS filters: the same reason for leaving out the magnetometer
                               "ins-ekf": {"use_mag": False}, "ins-mpo": {"use_mag": False}}

#: the simulator's vehicles (car, fixed-wing): the defaults before the one set of
#: benchmarks/choose_default.py, tuned on the simulated car and flight (issues 2-3).  The
#: paper's tables are reproduced with it (tests/test_ekf.py, tests/test_mpo.py)
SIM_VEHICLE_PARAMS: dict = {
    "gyro_bias_rw_rad_s_sqrt_s": math.radians(0.007) / math.sqrt(100.0) * 2.0,
    "acc_sigma_m_s2": 0.3,
    "acc_norm_adapt": 3.0,
    "mag_heading_sigma_rad": math.radians(20.0),
    "mag_norm_tol": 0.25,
    "mag_dip_tol_rad": math.radians(10.0),
    "acc_compensation": "body-velocity",
    "acc_lowpass_s": 0.0,
    "gravity_heading": True,
    "course_check": False,
}

for _table in (BROAD_PARAMS, FLIGHT_PARAMS, CAR_PARAMS):
    # the paper's fixed-design MPO runs on the MPO's noise model
    if "mpo" in _table:
        _table["mpo-paper"] = dict(_table["mpo"])


@dataclass(frozen=True)
class Profile:
    """A named set of per-method overrides ``{method: {param: value}}``; ``datasets`` are
    the benchmark datasets (``mponav bench``) it was chosen on: in-sample there."""

    name: str
    description: str
    tuned_on: str
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    datasets: tuple[str, ...] = ()

    def for_method(self, method: str) -> dict:
        """A copy of this profile's overrides for ``method`` (empty when it sets none)."""
        return dict(self.overrides.get(method, {}))

    def in_sample(self, dataset: str) -> bool:
        return dataset in self.datasets


PROFILES: dict[str, Profile] = {
    "default": Profile("default", "the parameter dataclasses' defaults: one set for all vehicles",
                       "nothing: the one default parameter set"),
    "broad": Profile("broad", "hand-held IMU indoors, calibrated magnetometer",
                     "BROAD trials 01-35 (14), in-sample; 2-fold held-out check of the last step",
                     BROAD_PARAMS, ("broad",)),
    "multirotor": Profile("multirotor", "multirotor with 1 Hz GPS: acceleration from GPS velocity "
                          "differences, no GPS course heading for the INS",
                          "the ANSFL flight (in-sample)", FLIGHT_PARAMS, ("flight",)),
    "car": Profile("car", "car with a windshield phone IMU and 1 Hz GPS: no magnetometer "
                   "(the car body disturbs it)", "comma2k19 Example_1 (in-sample)",
                   CAR_PARAMS, ("car",)),
    # the simulator's own noise model: the defaults before the one set was chosen
    # (docs/studies.md §0), right for the simulated car and aircraft it was tuned on
    "sim-vehicle": Profile("sim-vehicle", "the simulated vehicles' noise model (ADIS16407-class "
                           "IMU, 1 Hz GPS, a car or an aircraft: every fast course is a heading)",
                           "the project's simulated car and flight (in-sample there)",
                           {m: dict(SIM_VEHICLE_PARAMS) for m in ("ekf", "mpo", "mpo-paper")},
                           ("sim",)),
}

#: the profile each benchmark dataset was tuned with (``mponav bench --profile`` picks it)
DATASET_PROFILES = {"broad": "broad", "flight": "multirotor", "car": "car"}

_AUTO_REASON = "auto: the default parameter set (one set for all vehicles)"


def profile_names() -> list[str]:
    """What ``--profile`` accepts: ``auto`` and the names of :data:`PROFILES`."""
    return [AUTO, *PROFILES]


def _did_you_mean(word: str, names: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(names), n=3, cutoff=0.6)
    if not close:
        return ""
    return "; did you mean " + " or ".join(f"'{c}'" for c in close) + "?"


def get_profile(name: str) -> Profile:
    """The profile called ``name`` (not ``auto``: see :func:`resolve_profile`)."""
    if name in PROFILES:
        return PROFILES[name]
    raise ConfigError(f"unknown profile '{name}'{_did_you_mean(name, profile_names())} "
                      f"(profiles: {', '.join(profile_names())})")


def resolve_profile(name: str | None, log=None) -> tuple[Profile, str]:
    """``(profile, reason)`` for a ``--profile`` value.  ``auto`` (and None) always gives
    ``default`` for now: no headline figure needs a profile.  The one place that could
    later choose from the log (e.g. ``log.meta.get("vehicle")``)."""
    if name is None or name == AUTO:
        return PROFILES["default"], _AUTO_REASON
    p = get_profile(name)
    return p, f"{p.description}; tuned on {p.tuned_on}"


# ---- the parameter tables ---------------------------------------------------------------

#: unit of a parameter from its name's suffix, the longest suffix first; no suffix: "—"
UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_rad_s_sqrt_s", "rad/s/√s"),
    ("_m_s2_sqrt_s", "m/s²/√s"),
    ("_m_s_sqrt_s", "m/s/√s"),
    ("_rad_sqrt_s", "rad/√s"),
    ("_rad_s", "rad/s"),
    ("_m_s2", "m/s²"),
    ("_m_s", "m/s"),
    ("_rad", "rad"),
    ("_dps", "°/s"),
    ("_deg", "°"),
    ("_chi2", "χ²"),
    ("_s", "s"),
    ("_m", "m"),
)

_NO_UNIT = "—"


def unit_of(name: str) -> str:
    for suffix, unit in UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return _NO_UNIT


@dataclass(frozen=True)
class ParamInfo:
    """One parameter of a method: its default, unit (from the name), doc (the ``#:``
    comment in the source), the type values are parsed to and the dataclass it lives in."""

    name: str
    default: Any
    unit: str
    doc: str
    type: str  # "float", "int", "bool", "str", "tuple" or "any" (a peer's library default)
    group: str


def _kind(value) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, tuple):
        return "tuple"
    return "any"


def _inline_comment(line: str) -> str:
    try:
        for tok in tokenize.generate_tokens(io.StringIO(line.strip() + "\n").readline):
            if tok.type == tokenize.COMMENT:
                return tok.string.lstrip("#").strip()
    except (tokenize.TokenError, IndentationError, SyntaxError):
        pass
    return ""


@lru_cache(maxsize=None)
def _field_docs(cls) -> dict[str, str]:
    """``{field: doc}`` from the ``#:`` comment lines above each field of a dataclass.

    A ``#:`` block documents the field below it; the fields right under that one (no blank
    line, no comment of their own) share it when it names them or when they share its first
    name token (``gate_acc_chi2`` → ``gate_heading_chi2``, ``P0_tilt_rad`` → ``P0_yaw_rad``),
    unless the documented field is a switch (a bool).  An inline ``# ...`` is appended."""
    import ast

    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    lines = src.splitlines()
    tree = ast.parse(src)
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    group = None  # (first field, doc, is a switch)
    prev_end = None
    for node in body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            group, prev_end = None, None
            continue
        name = node.target.id
        k = node.lineno - 2  # the line above, 0-based
        block = []
        while k >= 0 and lines[k].strip().startswith("#:"):
            block.insert(0, lines[k].strip()[2:].strip())
            k -= 1
        contiguous = prev_end is not None and node.lineno == prev_end + 1
        if block:
            doc = " ".join(block)
            is_switch = isinstance(node.value, ast.Constant) and isinstance(node.value.value, bool)
            group = (name, doc, is_switch)
        elif group is not None and contiguous and (
                re.search(rf"\b{re.escape(name)}\b", group[1])
                or (not group[2] and name.split("_")[0] == group[0].split("_")[0])):
            doc = group[1]
        else:
            doc, group = "", None
        inline = _inline_comment(lines[node.end_lineno - 1])
        if inline:
            doc = f"{doc} ({inline})" if doc else inline
        docs[name] = doc
        prev_end = node.end_lineno
    return docs


def _method_class(method: str):
    from mponav.estimators import METHODS, available_methods

    if method not in METHODS:
        raise ConfigError(f"unknown method '{method}'{_did_you_mean(method, METHODS)} "
                          f"(available: {', '.join(available_methods())})")
    module, cls, _ = METHODS[method]
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"method {method!r} is not available here: {exc}") from exc


def _dataclass_rows(obj) -> list[ParamInfo]:
    """Own fields first, then those of nested parameter dataclasses (``ahrs``, ``ins``)."""
    docs = _field_docs(type(obj))
    own, nested = [], []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            nested += _dataclass_rows(v)
            continue
        own.append(ParamInfo(f.name, v, unit_of(f.name), docs.get(f.name, ""), _kind(v),
                             type(obj).__name__))
    return own + nested


def parameter_table(method: str) -> list[ParamInfo]:
    """Every parameter ``method`` takes (``make_estimator(method, **params)``) with its
    default (that method's own: ``mpo-paper`` shows its fixed design), unit and doc.  A
    peer lists its library settings (default None: the library's own default)."""
    cls = _method_class(method)
    if isinstance(getattr(cls, "DEFAULTS", None), dict):  # a peer library's settings
        return [ParamInfo(k, v, unit_of(k), "library setting" + (" (None: the library's default)"
                                                                   if v is None else ""),
                          _kind(v), cls.__name__) for k, v in cls.DEFAULTS.items()]
    try:
        est = cls.from_options() if hasattr(cls, "from_options") else cls()
    except TypeError:
        return []
    params = getattr(est, "params", None)
    if params is None or not dataclasses.is_dataclass(params):
        return []
    return _dataclass_rows(params)


# ---- parsing values ---------------------------------------------------------------------

_TRUE = {"true", "1", "on", "yes"}
_FALSE = {"false", "0", "off", "no"}
_DEG_TOKEN = re.compile(r"_deg(?=_|$)")


def _lookup(table: Mapping[str, ParamInfo], key: str) -> tuple[ParamInfo, bool] | None:
    """``(info, given in degrees)`` for a key or its degree alias; None when unknown."""
    if key in table:
        return table[key], False
    if _DEG_TOKEN.search(key):
        rad = _DEG_TOKEN.sub("_rad", key)
        if rad in table and table[rad].type in ("float", "int"):
            return table[rad], True
    return None


def _aliases(table: Mapping[str, ParamInfo]) -> list[str]:
    out = list(table)
    out += [re.sub(r"_rad(?=_|$)", "_deg", n, count=1) for n, i in table.items()
            if re.search(r"_rad(?=_|$)", n) and i.type in ("float", "int")]
    return out


def _expect(info: ParamInfo) -> str:
    unit = "" if info.unit == _NO_UNIT else f", {info.unit}"
    if info.type == "tuple":
        return f"{len(info.default)} numbers like 0.1,0,0.3{unit}"
    return {"float": f"a number{unit}", "int": "an integer", "bool": "true/false (1/0, on/off)",
            "str": "text", "any": "a number, true/false or text"}[info.type]


def _coerce(info: ParamInfo, value, key: str, degrees: bool, label: str = "parameter"):
    """``value`` (text from ``--param`` or a TOML value) as the field's type; degrees
    converted to radians for an alias key."""
    def bad(why: str = ""):
        shown = value if isinstance(value, str) else repr(value)
        return ConfigError(f"{label} {key}={shown}: expected {_expect(info)}"
                           + (f" ({why})" if why else "") + f", got {value!r}")

    text = value.strip() if isinstance(value, str) else None
    kind = info.type
    if kind == "any":
        if text is None:
            return value
        low = text.lower()
        if low in ("true", "on", "yes"):
            return True
        if low in ("false", "off", "no"):
            return False
        for conv in (int, float):
            try:
                return conv(text)
            except ValueError:
                pass
        return text
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if text is not None and text.lower() in _TRUE | _FALSE:
            return text.lower() in _TRUE
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise bad()
    if kind == "str":
        if text is None:
            raise bad()
        return text
    if kind == "tuple":
        items = text.split(",") if text is not None else value
        if not isinstance(items, (list, tuple)) or len(items) != len(info.default):
            raise bad()
        try:
            out = tuple(float(x) for x in items)
        except (TypeError, ValueError):
            raise bad() from None
        return tuple(math.radians(x) for x in out) if degrees else out
    # a number
    if isinstance(value, bool):
        raise bad()
    if text is not None:
        try:
            x = float(text)
        except ValueError:
            raise bad() from None
    elif isinstance(value, (int, float)):
        x = float(value)
    else:
        raise bad()
    if degrees:
        x = math.radians(x)
    if kind == "int":
        if not (math.isfinite(x) and x == int(x)):
            raise bad("not a whole number")
        return int(x)
    return x


def _split(text: str) -> tuple[str, str]:
    key, sep, value = str(text).partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise ConfigError(f"--param: expected KEY=VALUE, got {text!r}")
    return key, value


def _tables(methods: Sequence[str]) -> dict[str, dict[str, ParamInfo]]:
    return {m: {p.name: p for p in parameter_table(m)} for m in methods}


def _unknown(key: str, methods: Sequence[str], tables, where: str = "") -> ConfigError:
    names = sorted({n for m in methods for n in _aliases(tables[m])})
    which = f"method {methods[0]}" if len(methods) == 1 else f"methods {', '.join(methods)}"
    hint = _did_you_mean(key, names)
    if not hint:
        hint = f" (see 'mponav params --method {methods[0]}')" if methods else ""
        from mponav.estimators import METHODS

        others = [m for m in METHODS if m not in methods]
        try:
            owners = [m for m in others if _lookup(_tables([m])[m], key) is not None]
        except ConfigError:  # a method that cannot be imported here
            owners = []
        if owners:
            hint = f" (it is a parameter of {', '.join(owners)})"
    return ConfigError(f"{where}unknown parameter '{key}' for {which}{hint}")


def parse_param(text: str, methods: Sequence[str] | None = None) -> tuple[str, Any]:
    """``"KEY=VALUE"`` → ``(field name, value)`` of the field's type (float, int, bool as
    true/false/1/0/on/off, text, a tuple as ``0.1,0,0.3``); ``KEY_deg`` for a ``KEY_rad``
    field is converted to radians.  ``methods``: where to look the key up (default: every
    method); the first that knows it gives the type."""
    from mponav.estimators import METHODS

    key, value = _split(text)
    methods = list(methods) if methods is not None else list(METHODS)
    tables = _tables(methods)
    for m in methods:
        hit = _lookup(tables[m], key)
        if hit is not None:
            return hit[0].name, _coerce(hit[0], value, key, hit[1])
    raise _unknown(key, methods, tables)


def params_for(method: str, profile: str | Profile = "default",
               overrides: Mapping[str, Any] | None = None) -> dict:
    """The keyword arguments of ``make_estimator(method, ...)``: the profile's overrides,
    then ``overrides`` (values or text; degree aliases allowed).  An unknown key is a
    :class:`ConfigError` naming the closest parameter names."""
    prof = profile if isinstance(profile, Profile) else resolve_profile(profile)[0]
    out = prof.for_method(method)
    if overrides:
        table = _tables([method])[method]
        for key, value in overrides.items():
            hit = _lookup(table, key)
            if hit is None:
                raise _unknown(key, [method], {method: table})
            out[hit[0].name] = _coerce(hit[0], value, key, hit[1])
    return out


# ---- the TOML file ----------------------------------------------------------------------

def _toml():
    try:
        import tomllib  # Python 3.11+
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    return tomllib


def load_params_file(path) -> dict:
    """A TOML parameter file → ``{"path", "profile": name or None, "common": {key: value},
    "methods": {method: {key: value}}}`` (keys checked against the methods later, by
    :func:`select_params`).  Errors name the file."""
    from mponav.estimators import METHODS

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such parameter file")
    try:
        with p.open("rb") as fh:
            data = _toml().load(fh)
    except _toml().TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not a valid TOML file: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a TOML text file ({exc.reason})") from None
    out = {"path": str(p), "profile": None, "common": {}, "methods": {}}
    for key, value in data.items():
        if key == "profile":
            if not isinstance(value, str):
                raise ConfigError(f"{p}: profile must be a name like \"car\", got {value!r}")
            if value != AUTO:
                get_profile(value)  # a clear error early
            out["profile"] = value
        elif isinstance(value, dict):
            if key not in METHODS:
                raise ConfigError(f"{p}: [{key}] is not a method{_did_you_mean(key, METHODS)} "
                                  f"(methods: {', '.join(METHODS)})")
            for k, v in value.items():
                if isinstance(v, dict):
                    raise ConfigError(f"{p}: [{key}.{k}]: nested tables are not parameters")
            out["methods"][key] = dict(value)
        else:
            out["common"][key] = value
    return out


# ---- the selection the command line makes -----------------------------------------------

def _fmt_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, tuple):
        return ",".join(_fmt_value(x) for x in v)
    return str(v)


@dataclass
class Selection:
    """What :func:`select_params` chose: the profile, the reason, each method's keyword
    arguments (``params``), the user's part of them (``user``: file and ``--param``) and
    notes (where a key applied to only some methods)."""

    methods: list[str]
    profile: Profile
    reason: str
    params: dict[str, dict]
    user: dict[str, dict]
    notes: list[str] = field(default_factory=list)

    def overrides_text(self) -> str:
        by_kv: dict[tuple[str, str], list[str]] = {}
        for m in self.methods:
            for k, v in self.user.get(m, {}).items():
                by_kv.setdefault((k, _shown(v, unit_of(k))), []).append(m)
        if not by_kv:
            return "no parameter overrides"
        parts = [f"{k}={v}" + ("" if ms == self.methods else f" ({', '.join(ms)})")
                 for (k, v), ms in by_kv.items()]
        return "overrides: " + ", ".join(parts)

    def summary(self) -> str:
        """The one line every command prints: the profile, why, and the overrides."""
        return f"parameters: profile {self.profile.name} ({self.reason}); {self.overrides_text()}"

    def as_dict(self) -> dict:
        return {"profile": self.profile.name, "reason": self.reason,
                "tuned_on": self.profile.tuned_on,
                "params": {m: dict(p) for m, p in self.params.items()},
                "overrides": {m: dict(p) for m, p in self.user.items() if p}}


def select_params(methods: Sequence[str], profile: str | None = None,
                  params: Iterable[str | tuple[str, Any]] = (), params_file=None, *,
                  log=None, optional: Iterable[tuple[str, Any, str]] = ()) -> Selection:
    """Each method's keyword arguments from a profile name (None: the file's ``profile``,
    else ``auto``), a TOML file and ``--param`` entries (``"KEY=VALUE"`` or ``(key,
    value)``), in that order of precedence.  ``optional``: ``(key, value, label)`` set
    where a method has the key and silently skipped elsewhere (``--declination``).

    Raises :class:`ConfigError` for an unknown profile, a key no selected method knows
    (with the closest names), a bad value, or a value the estimator rejects."""
    methods = list(dict.fromkeys(methods))
    pfile = load_params_file(params_file) if params_file is not None else None
    notes: list[str] = []
    name = profile
    if name is None:
        name = pfile["profile"] if pfile and pfile["profile"] else AUTO
    prof, reason = resolve_profile(name, log)
    if pfile and pfile["profile"]:
        if profile is None:
            reason += f"; profile from {pfile['path']}"
        elif profile != pfile["profile"]:
            notes.append(f"--profile {profile} replaces profile = \"{pfile['profile']}\" "
                         f"of {pfile['path']}")
    tables = _tables(methods)
    # (where, key, value, only this method, optional)
    entries: list[tuple[str, str, Any, str | None, bool]] = []
    if pfile:
        where = pfile["path"]
        entries += [(where, k, v, None, False) for k, v in pfile["common"].items()]
        for m, table in pfile["methods"].items():
            if m not in methods:
                notes.append(f"{where}: [{m}] not used ({m} is not among the methods run)")
                continue
            entries += [(where, k, v, m, False) for k, v in table.items()]
    for item in params:
        key, value = _split(item) if isinstance(item, str) else item
        entries.append(("--param", key, value, None, False))
    entries += [(label, k, v, None, True) for k, v, label in optional]
    user: dict[str, dict] = {m: {} for m in methods}
    for where, key, value, only, opt in entries:
        targets = [only] if only else methods
        took = []
        for m in targets:
            hit = _lookup(tables[m], key)
            if hit is None:
                continue
            label = where if where.startswith("--") else f"{where}: parameter"
            user[m][hit[0].name] = _coerce(hit[0], value, key, hit[1], label)
            took.append(m)
        if opt:
            continue
        if not took:
            prefix = f"{where}: " if where != "--param" else ""
            raise _unknown(key, targets, tables, prefix)
        if len(took) < len(targets):
            rest = [m for m in targets if m not in took]
            notes.append(f"{key} set for {', '.join(took)} only ({', '.join(rest)}: "
                         "no such parameter)")
    out = {}
    for m in methods:
        out[m] = {**prof.for_method(m), **user[m]}
        if out[m]:
            _check(m, out[m])
    return Selection(methods, prof, reason, out, {m: p for m, p in user.items()}, notes)


def _check(method: str, kw: dict) -> None:
    """Construct the estimator once: its own range checks (``__post_init__``) run here."""
    from mponav.estimators import make_estimator

    try:
        make_estimator(method, **kw)
    except ConfigError as exc:
        msg = str(exc)
        if "not available" in msg:  # an optional peer: reported where it is made
            return
        if not any(k in msg for k in kw):
            msg += " (parameters: " + ", ".join(f"{k}={_fmt_value(v)}" for k, v in kw.items()) + ")"
        raise ConfigError(f"{method}: {msg}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{method}: bad parameter value: {exc} (parameters: "
                          + ", ".join(f"{k}={_fmt_value(v)}" for k, v in kw.items()) + ")"
                          ) from None


# ---- the listing of `mponav params` -------------------------------------------------------

def _json_value(v):
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # "nan", "inf": JSON has no NaN
    if isinstance(v, tuple):
        return [_json_value(x) for x in v]
    return v


def _shown(v, unit: str) -> str:
    """A value as the listing shows it: radians also in degrees."""
    if v is None:
        return "library"
    text = _fmt_value(v)
    if unit.startswith("rad") and isinstance(v, float) and math.isfinite(v) and v != 0:
        text += f" ({math.degrees(v):.4g}{unit.replace('rad', '°', 1)})"
    return text


#: a parameter value as the listings show it (radians also in degrees)
format_value = _shown


def params_report(methods: Sequence[str] | None = None, profile: str | None = None) -> dict:
    """JSON-ready: the profiles (all, or the one named) and each method's parameters with
    default, unit and doc; with ``profile``, ``value`` where that profile sets one."""
    from mponav.estimators import METHODS

    methods = list(methods) if methods is not None else list(METHODS)
    if profile is not None:
        prof, reason = resolve_profile(profile)
        shown = {profile: (prof, reason)}
    else:
        shown = {AUTO: resolve_profile(AUTO), **{n: (p, f"{p.description}; tuned on {p.tuned_on}")
                                                 for n, p in PROFILES.items()}}
    out = {"profiles": {}, "methods": {},
           "note": ("--param KEY=VALUE (repeatable) or --params FILE.toml set a parameter; a "
                    "KEY_rad... parameter can be given in degrees as KEY_deg... "
                    "(e.g. mag_heading_sigma_deg=10)")}
    for name, (p, reason) in shown.items():
        out["profiles"][name] = {"resolves_to": p.name, "description": p.description,
                                 "tuned_on": p.tuned_on, "reason": reason,
                                 "sets": {m: {k: _json_value(v) for k, v in kv.items()}
                                          for m, kv in p.overrides.items()}}
    prof = shown[profile][0] if profile is not None else None
    for m in methods:
        sets = prof.for_method(m) if prof is not None else {}
        rows = []
        for i in parameter_table(m):
            row = {"name": i.name, "default": _json_value(i.default), "unit": i.unit,
                   "type": i.type, "group": i.group, "doc": i.doc}
            if i.name in sets:
                row["value"] = _json_value(sets[i.name])
            rows.append(row)
        out["methods"][m] = rows
    return out


def format_params(methods: Sequence[str] | None = None, profile: str | None = None) -> str:
    """The text listing of ``mponav params``: profiles, then each method's parameters."""
    from mponav.estimators import METHODS

    methods = list(methods) if methods is not None else list(METHODS)
    rep = params_report(methods, profile)
    lines = ["profiles (--profile NAME, default auto):"]
    for name, p in rep["profiles"].items():
        if name == AUTO:
            lines.append(f"  {name:<11} → {p['resolves_to']} ({p['reason']})")
            continue
        lines.append(f"  {name:<11} {p['description']}")
        lines.append(f"  {'':<11} tuned on: {p['tuned_on']}")
        for m, kv in p["sets"].items():
            if m in methods and kv:
                lines.append(f"  {'':<11} {m}: " + ", ".join(f"{k}={_shown(v, unit_of(k))}"
                                                            for k, v in kv.items()))
    prof = resolve_profile(profile)[0] if profile is not None else None
    for m in methods:
        table = parameter_table(m)
        groups = list(dict.fromkeys(i.group for i in table))
        lines += ["", f"{m}: {len(table)} parameters" + (f" ({', '.join(groups)})" if groups
                                                          else " (none settable)")]
        if not table:
            continue
        sets = prof.for_method(m) if prof is not None else {}
        cells = [(i.name, _shown(i.default, i.unit), i.unit,
                  _shown(sets[i.name], i.unit) if i.name in sets else "", i.doc) for i in table]
        w = [max(len(c[k]) for c in cells) for k in range(4)]
        w[0], w[1] = max(w[0], 4), max(w[1], 7)
        wp = max(w[3], 8 + len(prof.name)) if prof else 0
        col = f"  {'profile ' + prof.name:<{wp}}" if prof else ""
        lines.append(f"  {'name':<{w[0]}}  {'default':<{w[1]}}  {'unit':<{w[2]}}{col}  doc")
        for c in cells:
            mid = f"  {c[3]:<{wp}}" if prof else ""
            lines.append(f"  {c[0]:<{w[0]}}  {c[1]:<{w[1]}}  {c[2]:<{w[2]}}{mid}  {c[4]}".rstrip())
        if prof is not None and not sets:
            lines.append(f"  (profile {prof.name} sets nothing for {m}: "
                         "every value is the default)")
    lines += ["", rep["note"]]
    return "\n".join(lines)
