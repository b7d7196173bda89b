"""Wind at the drone: mean wind + Dryden turbulence + discrete (1 − cos) gusts, seeded.

Frames and units
    The wind vector is the air's velocity in NED (m/s), i.e. a wind *from* the north is
    (−V, 0, 0). ``direction_deg`` is where the wind comes *from* (meteorological), 0 = north,
    90 = east, as ArduPilot's SIM_WIND_DIR.

Turbulence (Dryden, MIL-F-8785C / MIL-HDBK-1797 low-altitude form, first-order shaping)
    The drone hovers, so the turbulence field is carried past it by the mean wind
    (Taylor's frozen-field hypothesis): the time scale of each component is
    T = L / V_ref with V_ref = max(mean speed, 1 m/s). Length scales at height h (m):
    L_w = h, L_u = L_v = h / (0.177 + 0.002 70 h)^1.2 (the ft formula converted to metres),
    h clamped to ≥ 3 m. Each component is a first-order Gauss–Markov process
    x ← a x + σ √(1 − a²) n, a = exp(−dt / T), which has Dryden's longitudinal spectrum
    Φ(ω) = σ² 2L/(πV) / (1 + (Lω/V)²). The lateral/vertical Dryden forms are second order;
    first order for all three is a documented simplification.

    Intensity scale (the ``turbulence_m_s`` parameter): σ_u = σ_v = turbulence_m_s in the
    horizontal wind axes, σ_w = 0.6 · turbulence_m_s (the low-altitude ratio
    σ_w/σ_u ≈ (0.177 + 0.000823 h_ft)^0.4 ≈ 0.55–0.65 below 30 m). For orientation:
    MIL-HDBK-1797 "light" turbulence at 6 m has W20 = 15 kt, σ_w = 0.1·W20 ≈ 0.8 m/s.

Direction meander
    The mean wind's direction wanders by a Gauss–Markov angle (``direction_sigma_deg``,
    ``direction_tau_s``, default τ 3 s): the cross-wind forcing that a hovering drone feels
    from shifting gust fronts, which the along-wind turbulence alone under-represents
    (drag responds to along-wind turbulence with twice the gain: F ≈ ρC_dA V (2u, v)).

Discrete gusts
    Gust onsets arrive as a Poisson process (``gust_rate_hz``); each gust is a 1 − cos
    pulse of peak ``gust_m_s`` (times a factor uniform in [0.5, 1]) and length
    ``gust_duration_s`` (times a factor uniform in [0.7, 1.3]) along the mean wind
    direction ± 60°, as MIL-F-8785C's discrete gust shape.

Everything random comes from the ``numpy.random.Generator`` handed in: same seed, same wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["WindSettings", "WIND_PRESETS", "WindModel", "WindError"]


class WindError(ValueError):
    """A wind setting out of its allowed range (the message names the field)."""


@dataclass(frozen=True, slots=True)
class WindSettings:
    """Wind parameters: mean speed (m/s) and direction it comes from (deg), turbulence σ (m/s),
    discrete gusts (peak m/s, mean rate 1/s, duration s)."""

    speed_m_s: float = 0.0
    direction_deg: float = 0.0
    turbulence_m_s: float = 0.0
    gust_m_s: float = 0.0
    gust_rate_hz: float = 0.0
    gust_duration_s: float = 2.0
    direction_sigma_deg: float = 0.0
    direction_tau_s: float = 3.0

    def __post_init__(self) -> None:
        limits = {
            "speed_m_s": (0.0, 30.0),
            "direction_deg": (-360.0, 360.0),
            "turbulence_m_s": (0.0, 10.0),
            "gust_m_s": (0.0, 20.0),
            "gust_rate_hz": (0.0, 5.0),
            "gust_duration_s": (0.1, 30.0),
            "direction_sigma_deg": (0.0, 90.0),
            "direction_tau_s": (0.1, 600.0),
        }
        for name, (lo, hi) in limits.items():
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise WindError(f"wind {name} must be a finite number, got {value!r}")
            if not lo <= value <= hi:
                raise WindError(f"wind {name} must be in [{lo}, {hi}], got {value!r}")
            object.__setattr__(self, name, float(value))


# Presets. "moderate" is calibrated against ArduPilot SITL's copter hovering in 5 m/s wind with
# turbulence (about 1–2 cm RMS horizontal, 2 cm vertical, ~3° mean tilt): see
# docs/sitl.md for the measured statistics of this model.
WIND_PRESETS: dict[str, WindSettings] = {
    "calm": WindSettings(),
    "light": WindSettings(
        speed_m_s=2.0, direction_deg=270.0, turbulence_m_s=0.25, direction_sigma_deg=5.0
    ),
    "moderate": WindSettings(
        speed_m_s=5.0,
        direction_deg=270.0,
        turbulence_m_s=0.42,
        gust_m_s=1.0,
        gust_rate_hz=0.08,
        gust_duration_s=2.0,
        direction_sigma_deg=8.0,
    ),
    "gusty": WindSettings(
        speed_m_s=7.0,
        direction_deg=270.0,
        turbulence_m_s=1.0,
        gust_m_s=2.0,
        gust_rate_hz=0.1,
        gust_duration_s=1.5,
        direction_sigma_deg=15.0,
    ),
    # about 10 m/s with gusts: moderate's turbulence intensity per m/s of mean wind (σ ≈
    # 0.085 V), gusts of up to 4 m/s every ~8 s
    "strong": WindSettings(
        speed_m_s=10.0,
        direction_deg=270.0,
        turbulence_m_s=0.85,
        gust_m_s=4.0,
        gust_rate_hz=0.12,
        gust_duration_s=2.0,
        direction_sigma_deg=12.0,
    ),
}


class WindModel:
    """Stateful wind generator; ``step(dt_s)`` returns the air velocity in NED (m/s)."""

    def __init__(
        self, settings: WindSettings, rng: np.random.Generator, *, height_m: float = 10.0
    ) -> None:
        self._rng = rng
        self._settings = settings
        self._height_m = max(3.0, float(height_m))
        self._turb = np.zeros(4)  # (along u, cross v, vertical w, direction), unit-variance
        self._gusts: list[list[float]] = []  # [t_left_s, duration_s, peak_m_s, dir_rad]
        self._noise = np.empty((0, 4))
        self._noise_i = 0
        self.wind_ned_m_s = np.zeros(3)

    @property
    def settings(self) -> WindSettings:
        return self._settings

    def set_settings(self, settings: WindSettings) -> None:
        """Change the weather (e.g. from a PARAM_SET) without resetting the turbulence state."""
        self._settings = settings

    def set_height(self, height_m: float) -> None:
        self._height_m = max(3.0, float(height_m))

    def _normal3(self) -> np.ndarray:
        if self._noise_i >= len(self._noise):
            self._noise = self._rng.standard_normal((1024, 4))
            self._noise_i = 0
        row = self._noise[self._noise_i]
        self._noise_i += 1
        return row

    def step(self, dt_s: float) -> np.ndarray:
        s = self._settings
        h = self._height_m
        v_ref = max(s.speed_m_s, 1.0)
        l_uv = h / (0.177 + 0.00270 * h) ** 1.2
        l_w = h
        a_uv = math.exp(-dt_s * v_ref / l_uv)
        a_w = math.exp(-dt_s * v_ref / l_w)
        n0, n1, n2, n3 = self._normal3().tolist()  # plain floats: the same values
        t = self._turb
        t0, t1, t2, t3 = t.tolist()
        t0 = a_uv * t0 + math.sqrt(1.0 - a_uv * a_uv) * n0
        t1 = a_uv * t1 + math.sqrt(1.0 - a_uv * a_uv) * n1
        t2 = a_w * t2 + math.sqrt(1.0 - a_w * a_w) * n2
        a_d = math.exp(-dt_s / s.direction_tau_s)
        t3 = a_d * t3 + math.sqrt(1.0 - a_d * a_d) * n3
        t[:] = (t0, t1, t2, t3)
        # Air moves toward direction + 180°; the mean direction meanders (σ, τ).
        to_rad = math.radians(s.direction_deg + 180.0 + s.direction_sigma_deg * t3)
        c, sn = math.cos(to_rad), math.sin(to_rad)
        su = s.turbulence_m_s
        u = s.speed_m_s + su * t0
        v = su * t1
        north = c * u - sn * v
        east = sn * u + c * v
        down = 0.6 * su * t2
        # Discrete gusts.
        if s.gust_rate_hz > 0.0 and s.gust_m_s > 0.0:
            if self._rng.random() < s.gust_rate_hz * dt_s:
                dur = s.gust_duration_s * self._rng.uniform(0.7, 1.3)
                peak = s.gust_m_s * self._rng.uniform(0.5, 1.0)
                gdir = to_rad + math.radians(self._rng.uniform(-60.0, 60.0))
                self._gusts.append([dur, dur, peak, gdir])
        if self._gusts:
            alive = []
            for g in self._gusts:
                g[0] -= dt_s
                if g[0] > 0.0:
                    phase = 1.0 - g[0] / g[1]
                    mag = 0.5 * g[2] * (1.0 - math.cos(2.0 * math.pi * phase))
                    north += mag * math.cos(g[3])
                    east += mag * math.sin(g[3])
                    alive.append(g)
            self._gusts = alive
        w = self.wind_ned_m_s
        w[:] = (north, east, down)
        return w
