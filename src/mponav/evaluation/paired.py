"""Paired comparison of two methods over the same seeds or trials, with a verdict in words.

``paired_stats(a, b)`` takes the per-seed (or per-trial) errors of a baseline ``a`` and a
candidate ``b`` on the same items and returns: the means, the ratio of the means with a
bootstrap 95 % percentile interval (resampling items, seeded), the paired difference
``b − a`` with its 95 % t-interval, the two-sided Wilcoxon signed-rank and paired t-test
p-values (scipy.stats), and how many items ``b`` won.  Items where either value is NaN are
dropped and counted.  ``verdict`` turns it into "better / worse / no significant
difference" at a stated level, read off the Wilcoxon test (no normality assumed).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats

__all__ = ["ALPHA", "paired_stats", "verdict"]

#: significance level of the verdicts
ALPHA = 0.05

_KEYS = ("mean_a", "mean_b", "ratio", "ratio_lo", "ratio_hi", "diff", "diff_lo", "diff_hi",
         "p_wilcoxon", "p_t")


def paired_stats(a, b, *, boot: int = 10000, boot_seed: int = 0) -> dict:
    """Statistics of the pairs (``a`` baseline, ``b`` candidate); lower is better."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.shape != y.shape:
        raise ValueError(f"paired values need the same length, got {x.shape} and {y.shape}")
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = len(x)
    out = {"n": n, "dropped": int((~ok).sum()), **dict.fromkeys(_KEYS, math.nan), "b_better": 0}
    if n == 0:
        return out
    d = y - x
    out.update(mean_a=float(x.mean()), mean_b=float(y.mean()), diff=float(d.mean()),
               b_better=int((y < x).sum()))
    out["ratio"] = float(y.mean() / x.mean()) if x.mean() != 0 else math.nan
    if n >= 2:
        rng = np.random.default_rng(boot_seed)
        idx = rng.integers(0, n, size=(boot, n))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = y[idx].mean(axis=1) / x[idx].mean(axis=1)
        ratios = ratios[np.isfinite(ratios)]
        if len(ratios):
            out["ratio_lo"], out["ratio_hi"] = (float(v) for v in np.percentile(ratios, [2.5, 97.5]))
        half = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n)
        out["diff_lo"], out["diff_hi"] = out["diff"] - half, out["diff"] + half
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ties and n < 6 warn; the p-value is still given
            if np.any(d != 0):
                out["p_wilcoxon"] = float(stats.wilcoxon(y, x).pvalue)
                out["p_t"] = float(stats.ttest_rel(y, x).pvalue)
            else:  # every difference zero: no evidence either way
                out["p_wilcoxon"] = out["p_t"] = 1.0
    return out


def verdict(s: dict, a: str = "EKF", b: str = "MPO", *, alpha: float = ALPHA) -> str:
    """``"MPO better"``, ``"MPO worse"`` or ``"no significant difference"`` (Wilcoxon at
    ``alpha``); ``"too few pairs"`` below 6 pairs, where the test cannot reach 0.05."""
    if s.get("n", 0) < 6 or not np.isfinite(s.get("p_wilcoxon", math.nan)):
        return "too few pairs"
    if s["p_wilcoxon"] >= alpha:
        return "no significant difference"
    return f"{b} better" if s["diff"] < 0 else f"{b} worse"
