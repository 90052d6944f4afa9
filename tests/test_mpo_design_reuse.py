"""The MPO keeps its designs and reuses one that the recompute test accepts (issue 14):
fewer designs, the same accuracy, and a reused design is one a new design's test keeps."""

from __future__ import annotations

import numpy as np
import pytest

import mponav.estimators.mpo as mpo_mod
from mponav.estimators.mpo import MpoAhrs, mpo_needs_gain
from mponav.evaluation.metrics import attitude_metrics
from mponav.sim import simulate


def _mae(log, est):
    m = attitude_metrics(est, log.reference)
    return np.array([m[k]["mae_deg"] for k in ("roll", "pitch", "yaw")])


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_reuse_saves_designs_and_costs_no_accuracy(monkeypatch, scenario):
    log = simulate(scenario, seed=1)
    kept = MpoAhrs().run(log)
    monkeypatch.setattr(mpo_mod, "DESIGN_CACHE_SIZE", 0)
    fresh = MpoAhrs().run(log)
    assert fresh.info["gains_reused"] == 0
    assert kept.info["gains_reused"] > 0
    assert kept.info["gain_recomputations"] < fresh.info["gain_recomputations"]
    # measured: within 0.11 % on every angle (car: 52 -> 44 designs, flight: 69 -> 65)
    np.testing.assert_allclose(_mae(log, kept), _mae(log, fresh), rtol=0.02)


def test_a_reused_design_passes_the_full_recompute_test(monkeypatch):
    """Each reuse: the design put in use is one that ``mpo_needs_gain`` keeps with the
    thresholds of a new design (the reuse asks for a quarter of them)."""
    checked = []
    real = MpoAhrs._reuse_design

    def spy(self):
        ok = real(self)
        if ok:
            checked.append(not mpo_needs_gain(self.state, self.gain_state.copy(), self._mp))
        return ok

    monkeypatch.setattr(MpoAhrs, "_reuse_design", spy)
    # (a design can be reused once every schedule has ended: the vertical-bias one drops to
    # its floor after 270 s)
    MpoAhrs().run(simulate("flight", seed=2, duration_s=400.0))
    assert checked and all(checked)


def test_the_kept_designs_are_bounded():
    est = MpoAhrs()
    est.run(simulate("flight", seed=1))
    assert 0 < len(est.designs) <= mpo_mod.DESIGN_CACHE_SIZE
