"""Model Predictive Observer mathematics: orthonormal bases and the dual predictive gain.

See ``docs/mpo_equations.md`` for the map from the paper's equations to these functions.
"""

from mponav.mpo.gain import (
    DEFAULT_COND_MAX,
    IllConditionedOmegaError,
    IllConditionedOmegaWarning,
    discrete_gain,
    dual_lqr,
    kalman_bucy_gain,
    observer_gain,
    predictive_control_gain,
    predictive_gramian,
)
from mponav.mpo.kautz import (
    OrthonormalBasis,
    balanced_basis,
    kautz_basis,
    laguerre_basis,
    orthonormal_basis,
)

__all__ = [
    "DEFAULT_COND_MAX",
    "IllConditionedOmegaError",
    "IllConditionedOmegaWarning",
    "OrthonormalBasis",
    "balanced_basis",
    "discrete_gain",
    "dual_lqr",
    "kalman_bucy_gain",
    "kautz_basis",
    "laguerre_basis",
    "observer_gain",
    "orthonormal_basis",
    "predictive_control_gain",
    "predictive_gramian",
]
