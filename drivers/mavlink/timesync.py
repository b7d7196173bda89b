"""Autopilot clock → local monotonic clock (MAVLink TIMESYNC): offset and rate (skew).

The protocol: we send TIMESYNC(tc1=0, ts1=t0) with t0 our monotonic time in ns; the
autopilot answers TIMESYNC(tc1=its boot time in ns, ts1=t0); we receive it at t3. Assuming
the reply was stamped half-way through the round trip, one exchange gives

    offset_ns(t_mid) = tc1 − t_mid,   t_mid = (t0 + t3) / 2   (autopilot clock − local clock)
    uncertainty = ± (t3 − t0) / 2

The autopilot's clock does not run at our rate: a crystal is tens of ppm off, ArduPilot SITL
drifts ~−130 ppm against the host, PX4 SITL in lockstep runs at ~0.99 × wall clock. So the
offset is a line in local time, ``offset(t) = offset_ns + skew · (t − ref_local_ns)``, fitted
by weighted least squares (weight 1 / rtt²) to the exchanges of a window (the last
``window``): in each quarter of the window's time span, those whose round trip is within
``2 × that quarter's shortest + select_margin_ns``. Queueing only ever adds delay, so the
short round trips carry the tight bounds and slow ones (a busy loop, a queue) are left out;
per quarter, so that the slope rests on the whole window and not on a burst of short trips
long ago. The line is referred to the selection's weighted centroid, where it is tightest;
``uncertainty_ns`` is half the longest selected round trip (the fitted offset there is a
weighted mean of offsets each within half its round trip). With fewer than 3 selected
exchanges, or a span shorter than ``min_span_ns``, the offset is the shortest round trip's
and the skew the previous one.

Mapping: ``local_ns = remote_ns · k + b_ns`` with ``k = 1 / (1 + skew)`` and
``b_ns = (skew · ref_local_ns − offset_ns) · k`` (held in the estimate; one multiply-add).

Exchanges with a round trip above ``max_rtt_ns`` are dropped. A jump of the autopilot clock
(reboot: a new exchange far from the fitted line) resets the window. Pure: no I/O, no clock
reads; the caller passes times.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["TimesyncEstimator", "TimesyncEstimate"]


@dataclass(frozen=True, slots=True)
class TimesyncEstimate:
    """offset_ns: remote − local (ns) at local time ref_local_ns; skew: remote clock rate − 1
    (dimensionless; −0.01 for a clock at 0.99 ×); uncertainty_ns: half the best round trip;
    k, b_ns: local_ns = remote_ns · k + b_ns."""

    offset_ns: float
    uncertainty_ns: float
    rtt_ns: int
    n_samples: int
    skew: float = 0.0
    ref_local_ns: float = 0.0
    k: float = 1.0
    b_ns: float = 0.0

    def offset_at_ns(self, local_ns: float) -> float:
        """remote − local (ns) at a local time."""
        return self.offset_ns + self.skew * (local_ns - self.ref_local_ns)


def _estimate(
    sel: list[tuple[int, float, float]],
    best: tuple[int, float, float],
    n_total: int,
    prev_skew: float,
    min_span_ns: float,
    max_skew: float,
) -> TimesyncEstimate:
    """Weighted least-squares line offset(t_mid) through the selected (rtt, t_mid, offset)
    exchanges (weight 1 / rtt²: an exchange's error is bounded by half its round trip),
    referred to their weighted centroid (where the line is tightest). Too few exchanges,
    or too short a span for a slope: the shortest round trip's offset, the previous skew."""
    rtt0, t_best, off_best = best
    skew, t_ref, off = prev_skew, t_best, off_best
    half = rtt0 / 2.0
    if len(sel) >= 3:
        ts = [t - t_best for _, t, _ in sel]
        if max(ts) - min(ts) >= min_span_ns:
            os_ = [o - off_best for _, _, o in sel]
            ws = [1.0 / max(r, 50_000) ** 2 for r, _, _ in sel]
            sw = sum(ws)
            mt = sum(w * t for w, t in zip(ws, ts, strict=True)) / sw
            mo = sum(w * o for w, o in zip(ws, os_, strict=True)) / sw
            stt = sum(w * (t - mt) ** 2 for w, t in zip(ws, ts, strict=True))
            sto = sum(w * (t - mt) * (o - mo) for w, t, o in zip(ws, ts, os_, strict=True))
            b = sto / stt if stt > 0.0 else math.inf
            if abs(b) <= max_skew:
                skew, t_ref, off = b, t_best + mt, off_best + mo
                half = max(r for r, _, _ in sel) / 2.0
    k = 1.0 / (1.0 + skew)
    return TimesyncEstimate(
        offset_ns=off,
        uncertainty_ns=half,
        rtt_ns=rtt0,
        n_samples=n_total,
        skew=skew,
        ref_local_ns=t_ref,
        k=k,
        b_ns=(skew * t_ref - off) * k,
    )


def _select(window: Sequence[tuple[int, float, float]], margin_ns: int, bins: int) -> list:
    """The low-round-trip exchanges of each of ``bins`` equal spans of the window's time:
    within 2 × that span's shortest round trip + margin_ns. Per span, so that the slope
    always rests on the whole window, not on a burst of short trips long ago."""
    t_first, t_last = window[0][1], window[-1][1]
    width = (t_last - t_first) / bins or 1.0
    groups: dict[int, list[tuple[int, float, float]]] = {}
    for e in window:
        groups.setdefault(min(bins - 1, int((e[1] - t_first) / width)), []).append(e)
    sel = []
    for g in groups.values():
        limit = 2 * min(g)[0] + margin_ns
        sel += [e for e in g if e[0] <= limit]
    return sel


class TimesyncEstimator:
    """Offset and skew from TIMESYNC round trips (a line fitted to the low-RTT exchanges)."""

    def __init__(
        self,
        *,
        window: int = 64,
        max_rtt_ns: int = 100_000_000,
        reset_jump_ns: int = 500_000_000,
        select_margin_ns: int = 1_000_000,
        min_span_ns: int = 300_000_000,
        max_skew: float = 0.05,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self._window: deque[tuple[int, float, float]] = deque(maxlen=window)
        self.max_rtt_ns = max_rtt_ns
        self.reset_jump_ns = reset_jump_ns
        self.select_margin_ns = select_margin_ns
        self.min_span_ns = min_span_ns
        self.max_skew = max_skew
        self._best: TimesyncEstimate | None = None

    @property
    def estimate(self) -> TimesyncEstimate | None:
        return self._best

    def add_exchange(self, t0_local_ns: int, tc1_remote_ns: int, t3_local_ns: int) -> bool:
        """Record one round trip; False if it was rejected (negative / too long RTT)."""
        rtt = t3_local_ns - t0_local_ns
        if rtt < 0 or rtt > self.max_rtt_ns or tc1_remote_ns <= 0:
            return False
        t_mid = (t0_local_ns + t3_local_ns) / 2.0
        offset = tc1_remote_ns - t_mid
        est = self._best
        prev_skew = 0.0 if est is None else est.skew
        if est is not None and abs(offset - est.offset_at_ns(t_mid)) > self.reset_jump_ns:
            self._window.clear()  # the remote clock jumped (reboot): start again
            prev_skew = 0.0
        self._window.append((rtt, t_mid, offset))
        sel = _select(self._window, self.select_margin_ns, 4)
        self._best = _estimate(
            sel, min(self._window), len(self._window), prev_skew, self.min_span_ns, self.max_skew
        )
        return True

    def remote_to_local_ns(self, remote_ns: int | float) -> float | None:
        """Local monotonic ns for a remote timestamp, or None before the first exchange."""
        est = self._best
        if est is None:
            return None
        return remote_ns * est.k + est.b_ns

    def reset(self) -> None:
        self._window.clear()
        self._best = None
