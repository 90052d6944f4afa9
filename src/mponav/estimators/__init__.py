"""Estimators and the registry the CLI uses.

Every estimator class takes ``params`` (a frozen dataclass, defaults documented) and has
``run(log, *, progress=False, mag_cal=None) -> Estimate``; the streaming API is
``reset(...)`` then ``step(...)`` per IMU sample.  Names are the CLI's ``--method`` values.
"""

from __future__ import annotations

import importlib

from mponav.errors import ConfigError
from mponav.estimators.base import Estimate

__all__ = ["METHODS", "Estimate", "available_methods", "describe_methods", "make_estimator"]

#: method name -> ("module", "ClassName", one-line description)
METHODS: dict[str, tuple[str, str, str]] = {
    "ekf": ("mponav.estimators.ekf", "EkfAhrs", "Extended Kalman filter AHRS (paper's baseline)"),
    "mpo": ("mponav.estimators.mpo", "MpoAhrs",
            "Model Predictive Observer AHRS (the paper's method, with a start-up schedule)"),
    "mpo-paper": ("mponav.estimators.mpo", "MpoPaperAhrs",
                  "Model Predictive Observer AHRS, the paper's fixed design (no start-up schedule)"),
    "vqf": ("mponav.estimators.peers", "VqfAhrs", "VQF, online (package vqf, defaults)"),
    "vqf-offline": ("mponav.estimators.peers", "OfflineVqfAhrs", "VQF, offline (acausal; vqf)"),
    "fusion": ("mponav.estimators.peers", "FusionAhrs", "x-io Fusion (imufusion, README settings)"),
    "madgwick": ("mponav.estimators.peers", "MadgwickAhrs", "Madgwick MARG (package ahrs, β 0.041)"),
    "ins-ekf": ("mponav.estimators.ins_ekf", "InsEkf", "INS/GPS extended Kalman filter (15-state error state)"),
    "ins-mpo": ("mponav.estimators.ins_mpo", "InsMpo", "INS/GPS Model Predictive Observer (gain from observer_gain)"),
}


#: The optional package each peer method needs (the ``peers`` extra): the adapters import
#: it only when an instance is made, so :func:`_load` checks it up front.
PEER_PACKAGES = {"vqf": "vqf", "vqf-offline": "vqf", "fusion": "imufusion", "madgwick": "ahrs"}


def _load(name: str):
    if name not in METHODS:
        raise ConfigError(
            f"unknown method {name!r}; available: {', '.join(available_methods())}"
        )
    module, cls, _ = METHODS[name]
    pkg = PEER_PACKAGES.get(name)
    if pkg is not None:
        try:
            importlib.import_module(pkg)
        except ImportError as exc:
            raise ConfigError(
                f"method {name!r} needs the package {pkg}, which cannot be imported here ({exc}); "
                f"install it with: pip install {pkg} (or all peers: pip install -e \".[peers]\")"
            ) from exc
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:  # an optional peer that is not installed
        raise ConfigError(f"method {name!r} is not available here: {exc}") from exc


def available_methods() -> list[str]:
    """Names of the methods whose implementation can be imported here."""
    out = []
    for name in METHODS:
        try:
            _load(name)
        except ConfigError:
            continue
        out.append(name)
    return out


def describe_methods() -> dict[str, str]:
    return {k: v[2] for k, v in METHODS.items()}


def make_estimator(name: str, **params):
    """An estimator instance by CLI name; ``params`` override the documented defaults."""
    cls = _load(name)
    return cls.from_options(**params) if params else cls()
