"""The z-function of a joint-angle time series (Jenkins 2003, section 4.2.2).

``z(t) = sum_i theta_dot_i(t)^2`` is the squared speed of the posture; low values mark
pauses, which is where z-function segmentation places boundaries.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

from .errors import DeriveError


def z_function(angles: np.ndarray, frame_rate: float, lowpass_hz: float | None = 3.0) -> np.ndarray:
    """Sum of squared joint-angle velocities per frame, optionally low-pass filtered.

    Parameters
    ----------
    angles : ndarray, shape (F, D)
        Joint angles (radians) over frames.
    frame_rate : float
        Frames per second (velocities are per second).
    lowpass_hz : float or None
        Cut-off of a zero-phase 2nd-order Butterworth filter applied to ``z``; None for no
        filtering. Ignored when the clip is too short to filter.

    Returns
    -------
    ndarray, shape (F,): ``z`` in rad^2/s^2.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 2:
        raise DeriveError(f"angles must be (frames, dof), got shape {angles.shape}")
    if len(angles) < 2:
        return np.zeros(len(angles))
    velocity = np.gradient(angles, 1.0 / frame_rate, axis=0)
    z = np.sum(velocity**2, axis=1)
    if lowpass_hz is not None:
        nyquist = 0.5 * frame_rate
        if not 0 < lowpass_hz < nyquist:
            raise DeriveError(f"lowpass_hz must be in (0, {nyquist}) for {frame_rate} fps, got {lowpass_hz}")
        b, a = butter(2, lowpass_hz / nyquist)
        if len(z) > 3 * max(len(a), len(b)):
            z = np.maximum(filtfilt(b, a, z), 0.0)
    return z
