"""Inertial navigation: the NED strapdown mechanisation (:mod:`mponav.ins.strapdown`)."""

from mponav.ins.strapdown import (
    NAV_SIZE,
    make_nav,
    nav_rates,
    strapdown_reference,
    strapdown_run,
    strapdown_step,
)

__all__ = [
    "NAV_SIZE",
    "make_nav",
    "nav_rates",
    "strapdown_reference",
    "strapdown_run",
    "strapdown_step",
]
