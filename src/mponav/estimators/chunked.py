"""One estimator over a long log, one time slice at a time, in memory that does not grow
with the log (issue 14): ``mponav run`` on a 24 h, 100 Hz log.

The estimators' ``run(log)`` is three calls, ``begin`` (parameters settled for the log,
a fresh state), ``advance`` (the kernel over the samples, from the state it finds) and
``end_notes``; here they are called on the slices of :class:`mponav.io.native.NativeSlices`:
``begin`` on the first slice, then ``advance`` on every slice from the state the previous
one left.  A slice after the first starts with the previous slice's last IMU sample, already
estimated (``advance(first=1)``), whose measurement indices say where the new measurements
start, so that each magnetometer and GPS sample is used at the same IMU sample as in a
whole-log run, by the same kernel on the same state.

What is decided once for the whole log is decided on the first slice: the declination (from
its first GPS fix, or the log's metadata), the nominal sampling intervals of the MPO's
design, the notes on the streams (an INS needs a GPS fix in the first slice).  What is found in the data is found per slice: the
saturated IMU samples (:func:`mponav.estimators.common.prepare_segment`).  On a log whose
slices agree on these (a steady rate, no saturation across a join), the estimate equals the
whole-log run's to the last bit (``tests/test_chunked_run.py``).
"""

from __future__ import annotations

import types

import numpy as np

from mponav.errors import ConfigError, MissingStreamError
from mponav.estimators.common import prepare_segment

__all__ = ["CHUNKED_METHODS", "ChunkedRun"]

#: the estimators that can run slice by slice (the peers need the whole log)
CHUNKED_METHODS = ("ekf", "mpo", "mpo-paper", "ins-ekf", "ins-mpo")


def _sample_params(params):
    """The parameters that :func:`prepare_segment` needs: an MPO's AHRS or INS part."""
    for part in ("ahrs", "ins"):
        if hasattr(params, part):
            return getattr(params, part)
    return params


class ChunkedRun:
    """Iterate to get ``(Estimate, slice)`` per slice of ``slices`` (an iterable of
    sanitized :class:`~mponav.log.SensorLog` slices, each after the first led by the
    previous one's last IMU sample); afterwards :attr:`notes` holds every note of the run
    once (the first slice's, the saturation notes of any slice, the end notes), and
    :attr:`runtime_s` the kernels' time.  ``progress(fraction)`` is called per slice with the
    fraction of the IMU rows done when ``total_rows`` is known.  ``tail_gps()``, called at
    the end, gives the GPS fixes after the last IMU sample (an INS counts them as refused,
    as a whole-log run does), or None."""

    def __init__(self, estimator, slices, *, mag_cal=None, progress=None, total_rows=None,
                 tail_gps=None):
        if not hasattr(estimator, "advance"):
            raise ConfigError(f"{getattr(estimator, 'name', estimator)} cannot run a log slice "
                              f"by slice (those that can: {', '.join(CHUNKED_METHODS)})")
        self.estimator = estimator
        self.slices = slices
        self.mag_cal = mag_cal
        self.progress = progress
        self.total_rows = total_rows
        self.tail_gps = tail_gps
        self.notes: list[str] = []
        self.runtime_s = 0.0
        self.n_slices = 0

    def _note(self, notes) -> None:
        for n in notes:
            if n not in self.notes:
                self.notes.append(n)

    def __iter__(self):
        est_ = self.estimator
        ins = hasattr(est_, "rejected")
        screened: dict[str, int] = {}
        t_first = t_last = None
        lead, lead_s, aligned = 0, 0.0, False
        gps_seen = mag_seen = None
        rows = 0
        for i, log in enumerate(self.slices):
            if i == 0:
                if ins and (log.gps is None or not len(log.gps)):
                    raise MissingStreamError(
                        f"the first slice of the log (t={log.imu.t[0]:.3f}..{log.imu.t[-1]:.3f} "
                        "s) has no GPS fix, and an INS settles its start on the first slice: "
                        "give a larger --chunk-rows (0: the whole log at once)")
                notes, plog = est_.begin(log, self.mag_cal)
                self._note(notes)
                est = est_.advance(plog, first=0)
                t_first = float(log.imu.t[0])
            else:
                plog, notes = prepare_segment(_sample_params(est_.params_used), log, self.mag_cal)
                self._note(notes)
                est = est_.advance(plog, first=1)
            self.n_slices += 1
            self.runtime_s += est.runtime_s
            t_last = float(log.imu.t[-1])
            gps_seen = log.gps if log.gps is not None and len(log.gps) else gps_seen
            mag_seen = log.mag if log.mag is not None and len(log.mag) else mag_seen
            if ins:
                for k, v in est.info.pop("screened").items():
                    screened[k] = screened.get(k, 0) + int(v)
            if not aligned:
                ok = np.isfinite(est.q_wxyz[:, 0])
                if ok.any():
                    aligned = True
                    j = int(np.argmax(ok))
                    if lead or j:
                        lead, lead_s = lead + j, float(est.t[j]) - t_first
                else:
                    lead += len(ok)
            rows += len(est.t)
            yield est, log
            if self.progress is not None and self.total_rows:
                self.progress(min(1.0, rows / self.total_rows))
        if t_first is None:
            return
        whole = types.SimpleNamespace(gps=gps_seen, mag=mag_seen, duration=t_last - t_first)
        if ins:
            if not aligned:
                lead, lead_s = 0, 0.0  # "never aligned" says it
            tail = self.tail_gps() if self.tail_gps is not None else None
            if tail is not None and len(tail):
                from mponav.estimators.ins_core import screen_gps

                for k, v in screen_gps(tail, np.array([t_first, t_last]))[1].items():
                    screened[k] = screened.get(k, 0) + int(v)
            self.rejected = est_.rejected(screened)
            self._note(est_.end_notes(whole, self.rejected, lead, lead_s))
        else:
            self._note(est_.end_notes(whole))
        self.aligned = aligned or not ins
