"""The flight controller's clock on the host's: a line fitted to TIMESYNC exchanges.

Each exchange gives the host's send and receive times (``time.monotonic()``, s) and the FC's
time when it answered (TIMESYNC tc1, ns → s). The FC read its clock somewhere inside the
round trip; the quickest round trips pin it best. ``fit_clock`` keeps the quickest quarter
(at least 8) and fits host_mid = offset + rate · fc by least squares, so a lockstep clock
(PX4 SITL ≈ 0.99 × wall time) or a drifting crystal is followed, not only an offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ClockMap", "ClockFitError", "fit_clock"]


class ClockFitError(ValueError):
    """Too few TIMESYNC exchanges to fit the clock."""


@dataclass(frozen=True, slots=True)
class ClockMap:
    """host_s = offset_s + rate · fc_s (both in seconds)."""

    offset_s: float
    rate: float
    samples: int
    used: int
    rtt_median_ms: float
    residual_max_ms: float  # of the samples used, |mid − fit|

    def to_host(self, fc_s: np.ndarray | float) -> np.ndarray:
        return self.offset_s + self.rate * np.asarray(fc_s, dtype=float)

    def to_fc(self, host_s: np.ndarray | float) -> np.ndarray:
        return (np.asarray(host_s, dtype=float) - self.offset_s) / self.rate

    def to_dict(self) -> dict[str, float | int]:
        return {
            "rate": self.rate,
            "rate_error_ppm": (self.rate - 1.0) * 1e6,
            "samples": self.samples,
            "used": self.used,
            "rtt_median_ms": self.rtt_median_ms,
            "residual_max_ms": self.residual_max_ms,
        }


def fit_clock(
    host_send_s: np.ndarray, host_recv_s: np.ndarray, fc_s: np.ndarray, *, keep: float = 0.25
) -> ClockMap:
    """Fit host time as a line in FC time from TIMESYNC round trips (arrays of equal length)."""
    ts = np.asarray(host_send_s, dtype=float)
    tr = np.asarray(host_recv_s, dtype=float)
    tf = np.asarray(fc_s, dtype=float)
    ok = np.isfinite(ts) & np.isfinite(tr) & np.isfinite(tf) & (tr >= ts)
    ts, tr, tf = ts[ok], tr[ok], tf[ok]
    n = len(ts)
    if n < 8:
        raise ClockFitError(f"need at least 8 TIMESYNC answers to fit the clock, got {n}")
    rtt = tr - ts
    # the quickest round trips, spread over the whole run: the quickest `keep` share of each
    # of 8 consecutive slices, so that a slow stretch does not leave a gap in the fit
    order = np.argsort(tf)
    ts, tr, tf, rtt = ts[order], tr[order], tf[order], rtt[order]
    chosen: list[np.ndarray] = []
    for idx in np.array_split(np.arange(n), 8):
        k = max(1, int(round(len(idx) * keep)))
        chosen.append(idx[np.argsort(rtt[idx])[:k]])
    sel = np.concatenate(chosen)
    mid = 0.5 * (ts[sel] + tr[sel])
    f0 = float(tf[sel].mean())
    a = np.column_stack([np.ones(len(sel)), tf[sel] - f0])
    (c0, rate), *_ = np.linalg.lstsq(a, mid, rcond=None)
    resid = mid - (c0 + rate * (tf[sel] - f0))
    return ClockMap(
        offset_s=float(c0 - rate * f0),
        rate=float(rate),
        samples=n,
        used=len(sel),
        rtt_median_ms=float(np.median(rtt) * 1e3),
        residual_max_ms=float(np.abs(resid).max() * 1e3),
    )
