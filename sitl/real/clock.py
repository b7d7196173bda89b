"""The flight controller's clock on the host's: a line fitted to TIMESYNC exchanges.

Each exchange gives the host's send and receive times (``time.monotonic()``, s) and the FC's
time when it answered (TIMESYNC tc1, ns → s). The FC read its clock somewhere inside the
round trip; the quickest round trips pin it best. ``fit_clock`` keeps the quickest quarter
of each eighth of the run and fits host_mid = offset + rate · fc by least squares (refitted
once without the points more than 3 median deviations + 1 ms off: PX4 answers late bursts
while it boots), so a lockstep clock (PX4 SITL ≈ 0.99 × wall time) or a drifting crystal is
followed, not only an offset. A lockstep clock also stalls when its simulator is late: with
``knot_s`` the map is piecewise linear through the quickest exchange of each ``knot_s``
stretch (the line beyond the first and last), and ``knot_dev_max_ms`` says how far those
knots stray from the line.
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
    knots_fc_s: np.ndarray | None = None  # piecewise-linear map (see fit_clock's knot_s)
    knots_host_s: np.ndarray | None = None
    knot_dev_max_ms: float = 0.0

    def _line(self, fc: np.ndarray) -> np.ndarray:
        return self.offset_s + self.rate * fc

    def to_host(self, fc_s: np.ndarray | float) -> np.ndarray:
        fc = np.asarray(fc_s, dtype=float)
        if self.knots_fc_s is None or self.knots_host_s is None or len(self.knots_fc_s) < 2:
            return self._line(fc)
        dev = self.knots_host_s - self._line(self.knots_fc_s)
        out: np.ndarray = self._line(fc) + np.interp(fc, self.knots_fc_s, dev)
        return out

    def to_fc(self, host_s: np.ndarray | float) -> np.ndarray:
        h = np.asarray(host_s, dtype=float)
        if self.knots_fc_s is None or self.knots_host_s is None or len(self.knots_fc_s) < 2:
            return (h - self.offset_s) / self.rate
        dev = self.knots_host_s - self._line(self.knots_fc_s)
        fc: np.ndarray = (h - self.offset_s - np.interp(h, self.knots_host_s, dev)) / self.rate
        return fc

    def to_dict(self) -> dict[str, float | int]:
        return {
            "rate": self.rate,
            "rate_error_ppm": (self.rate - 1.0) * 1e6,
            "samples": self.samples,
            "used": self.used,
            "rtt_median_ms": self.rtt_median_ms,
            "residual_max_ms": self.residual_max_ms,
            "knots": 0 if self.knots_fc_s is None else len(self.knots_fc_s),
            "knot_dev_max_ms": self.knot_dev_max_ms,
        }


def fit_clock(
    host_send_s: np.ndarray,
    host_recv_s: np.ndarray,
    fc_s: np.ndarray,
    *,
    keep: float = 0.25,
    knot_s: float | None = None,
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
    fs = tf[sel]
    c0, rate, resid = _line_fit(fs, mid)
    mad = float(np.median(np.abs(resid - np.median(resid))))
    good = np.abs(resid) <= 3.0 * mad + 1e-3
    if good.sum() >= 8 and not good.all():
        fs, mid = fs[good], mid[good]
        c0, rate, resid = _line_fit(fs, mid)
    offset = c0
    knots_f = knots_h = None
    dev_max = 0.0
    if knot_s is not None:
        mid_all = 0.5 * (ts + tr)
        kf: list[float] = []
        kh: list[float] = []
        bins = np.floor((tf - tf[0]) / knot_s).astype(int)
        for b in np.unique(bins):
            idx = np.flatnonzero(bins == b)
            i = idx[np.argmin(rtt[idx])]
            kf.append(float(tf[i]))
            kh.append(float(mid_all[i]))
        knots_f, knots_h = np.array(kf), np.array(kh)
        dev_max = float(np.abs(knots_h - (offset + rate * knots_f)).max() * 1e3)
    return ClockMap(
        offset_s=float(offset),
        rate=float(rate),
        samples=n,
        used=len(fs),
        rtt_median_ms=float(np.median(rtt) * 1e3),
        residual_max_ms=float(np.abs(resid).max() * 1e3),
        knots_fc_s=knots_f,
        knots_host_s=knots_h,
        knot_dev_max_ms=dev_max,
    )


def _line_fit(fc: np.ndarray, host: np.ndarray) -> tuple[float, float, np.ndarray]:
    """host = offset + rate · fc by least squares (centred); (offset, rate, residuals)."""
    f0 = float(fc.mean())
    a = np.column_stack([np.ones(len(fc)), fc - f0])
    (c0, rate), *_ = np.linalg.lstsq(a, host, rcond=None)
    resid = host - (c0 + rate * (fc - f0))
    return float(c0 - rate * f0), float(rate), resid
