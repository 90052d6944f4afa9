"""mponav: attitude, heading and INS/GPS navigation from a MEMS IMU, a magnetometer and GPS.

The Model Predictive Observer (MPO) of the source paper, an observer gain computed by
continuous-time model predictive control of the dual system with Kautz orthonormal
functions, beside an Extended Kalman Filter that shares the same model module.

Conventions (fixed once for the whole package)
----------------------------------------------
Frames
    ``n``  navigation frame, local NED (x north, y east, z down).
    ``b``  body frame, FRD (x forward, y right, z down).
    ``e``  Earth-centred Earth-fixed (ECEF); ``i`` inertial.
Names carry their frames
    ``v_n`` a vector resolved in frame n; ``C_nb`` the direction-cosine matrix that maps
    body vectors to the navigation frame (``v_n = C_nb @ v_b``, the paper's C_b^n);
    ``omega_ib_b`` the angular rate of b with respect to i, resolved in b.
Euler angles
    Aerospace z-y-x sequence: yaw ψ about z, then pitch θ about the new y, then roll φ
    about the new x.  Arrays of Euler angles are ordered ``(roll, pitch, yaw)``.
    Roll and yaw lie in (-π, π], pitch in [-π/2, π/2].
Quaternions
    Hamilton, scalar first, named ``q_wxyz``; ``q_wxyz`` (body→NED) rotates body vectors
    into NED, the same rotation as ``C_nb``.
Units
    SI inside: rad, rad/s, m/s², m, s.  Degrees appear only at the command line, in CSV
    output and in reports (names then end in ``_deg``).  Magnetometer readings may be in any
    unit (µT by default, stated in the log metadata); only directions and ratios are used.
Accelerometer
    Specific force ``f_b = C_nb.T @ (a_n - g_n)`` with ``g_n = [0, 0, +g]`` (gravity points
    down in NED), so a level sensor at rest reads ``[0, 0, -g]``.
"""

# First of all: key numba's on-disk cache on every source file of the package, so a kernel
# never runs a stale inlined copy of another file's function or constant (see _jit_cache).
from mponav import _jit_cache

_jit_cache.configure()

from mponav._version import __version__  # noqa: E402
from mponav.errors import ConfigError, LogFormatError, MissingStreamError, MponavError  # noqa: E402

__all__ = [
    "ConfigError",
    "LogFormatError",
    "MissingStreamError",
    "MponavError",
    "__version__",
]
