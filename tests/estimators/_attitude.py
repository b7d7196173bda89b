"""The attitude EKF run over a recorded flight, as the estimator tests judge it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from drivers.samples import ImuSample
from estimators.attitude_ekf import AttitudeEkf
from sitl.bench.scenario import tilt_error_rad


def ekf_tilt_error_deg(
    samples: Sequence[ImuSample], q_true: NDArray[np.float64]
) -> NDArray[np.float64]:
    """A fresh :class:`AttitudeEkf` updated with each sample in turn: its tilt error (deg)
    after each against the true attitude ``q_true`` (N, 4; q_ned_from_frd, w, x, y, z)."""
    ekf = AttitudeEkf()
    qs = np.zeros((len(samples), 4))
    for i, s in enumerate(samples):
        ekf.update(s)
        qs[i] = ekf.q
    return np.degrees(tilt_error_rad(qs, q_true))
