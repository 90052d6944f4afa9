"""ins-ekf without a magnetometer: the yaw is unknown until the GPS course is found to be a
heading, and while the vehicle moves meanwhile the GPS updates must not tilt the filter.

Found by ``mponav report`` (INS section, ``no-mag`` variant): on varied simulated car
drives the filter's pitch went 20° off before its first course and the position 2.5 km off
after a 30 s GPS outage (seed 13), on a third of the seeds.  Now, while the yaw is unknown
and the vehicle moves, the GPS updates correct position and velocity only
(``ins_ekf.FREEZE_MOVING_M_S``), and the yaw found from the course restarts position,
velocity and the tilt variance from that fix.
"""

import numpy as np
import pytest

from mponav.estimators import make_estimator
from mponav.estimators.ins_ekf import FREEZE_MOVING_M_S
from mponav.evaluation.metrics import attitude_metrics
from mponav.evaluation.nav_metrics import errors_at
from mponav.evaluation.report_tasks import sensors_only
from mponav.sim import simulate

OUTAGE = (150.0, 180.0)


@pytest.mark.parametrize("seed", [13, 21])
def test_no_magnetometer_car_keeps_its_tilt_and_its_position(seed):
    """Before the fix, seed 13: roll / pitch MAE 13.1° / 16.1°, 2505 m at the outage's end;
    seed 21: 0.27° / 0.54°, 19 m (and 4.9° / 5.4°, 514 m with the freeze alone, before
    the restart from the fix).  After: about 0.13° and 24 m (the EKF with a magnetometer:
    0.14° and 18 m on average over 30 seeds)."""
    log = simulate("car", seed=seed, duration_s=300.0, gps_outages=[OUTAGE], vary_trajectory=True)
    est = make_estimator("ins-ekf", use_mag=False).run(sensors_only(log))
    m = attitude_metrics(est, log.reference)
    assert m["roll"]["mae_deg"] < 0.4 and m["pitch"]["mae_deg"] < 0.4, (m["roll"], m["pitch"])
    end = errors_at(est, log.reference, [OUTAGE[1]])[0]
    assert end["horizontal_m"] < 60.0, end
    c = est.info["counts"]
    assert c["yaw_resets_from_course"] == 1
    # the heading came from the course, and after it the filter kept taking the GPS
    assert c["position_updates"] > 0.8 * (log.duration - (OUTAGE[1] - OUTAGE[0]) - 30.0)


def test_at_rest_the_gps_still_levels_the_filter():
    """The freeze is for a moving vehicle only: a stationary start with no magnetometer
    still takes its tilt from the GPS updates (zero velocity), as before."""
    log = simulate("car", seed=13, duration_s=10.0, vary_trajectory=True)  # parked, yaw unknown
    speed = np.hypot(log.gps.v_n[:, 0], log.gps.v_n[:, 1])  # GPS noise only (σ 0.1 m/s)
    assert np.median(speed) < FREEZE_MOVING_M_S
    est = make_estimator("ins-ekf", use_mag=False).run(sensors_only(log))
    m = attitude_metrics(est, log.reference)
    assert m["roll"]["mae_deg"] < 0.5 and m["pitch"]["mae_deg"] < 0.5
    assert est.info["counts"]["position_updates"] >= 7
