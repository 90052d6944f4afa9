"""What every estimator returns, and the shape every estimator has.

An estimator is a small class: frozen ``params`` (a dataclass), a ``state`` that can be
saved and restored, ``step(...)`` for one sample, and a batch ``run(log)`` that goes over a
whole :class:`~mponav.log.SensorLog` with the same code and returns an :class:`Estimate`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Estimate", "KalmanState"]


@dataclass
class Estimate:
    """Estimated attitude (and optionally position/velocity) at the IMU sample times.

    ``q_wxyz`` rotates body (FRD) vectors into NED.  ``extra`` holds per-sample arrays that
    some estimators have (``gyro_bias_b`` (N,3) rad/s, ``P_diag`` (N,n), ``lat``/``lon`` rad,
    ``alt`` m, ``v_n`` m/s); ``info`` holds run facts (counts of rejected updates, notes on
    what the missing streams cost, the gain recomputation count, ...).
    """

    method: str
    t: np.ndarray
    q_wxyz: np.ndarray
    runtime_s: float = float("nan")
    extra: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def euler(self) -> np.ndarray:
        """``(roll, pitch, yaw)`` in rad, shape (N, 3)."""
        from mponav.rotation import euler_from_q_wxyz

        return euler_from_q_wxyz(self.q_wxyz)

    def __len__(self):
        return len(self.t)


class KalmanState:
    """``get_state`` / ``set_state`` of a Kalman filter whose whole state is its flat state
    array ``state`` and its covariance ``P`` (the AHRS and INS EKFs)."""

    state: np.ndarray
    P: np.ndarray

    def get_state(self):
        return self.state.copy(), self.P.copy()

    def set_state(self, saved) -> None:
        self.state, self.P = saved[0].copy(), saved[1].copy()


class SlicedRun:
    """``run(log)`` as three calls the estimator defines, so that a long log can also run
    one time slice at a time (:class:`mponav.estimators.chunked.ChunkedRun`): ``begin(log,
    mag_cal)`` (parameters settled for the log, a fresh state; ``(notes, prepared log)``),
    ``advance(log, first=0, progress=...)`` (the kernel over the samples from the state it
    finds; an :class:`Estimate`) and ``end_notes`` (what the whole run says at its end)."""

    def run(self, log, *, progress=False, mag_cal=None) -> Estimate:
        notes, log = self.begin(log, mag_cal)
        est = self.advance(log, progress=progress)
        est.info["notes"] = notes + self._final_notes(est, log)
        return est

    def _final_notes(self, est: Estimate, log) -> list[str]:
        return self.end_notes(log)
