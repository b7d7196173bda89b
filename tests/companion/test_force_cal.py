"""`servos calibrate-force`'s procedure against a simulated chain on a real pty, stepped in
lockstep (``sitl.bench.force_cal``: the arm's load, each servo's motor, friction and torque
law drawn from the seed; the calibrator sees only what the bus returns), and the fit's
refusals on reads made to be poorly conditioned.

The drawn truth (``CurrentSense.kt_nm_a``, the slope at zero load) is read by the test
only. The fit measures the slope over the torques it saw (≤ 0.25 N·m with the 0.2 kg mass),
where the drawn bend (β ≤ 0.15 at 3 N·m) lowers the torque per ampere by ≤ 2.5 %: hence the
3 % tolerance with the mass.
"""

from __future__ import annotations

import math
import random

import pytest

from companion.offline.force_cal import fit_torque_constant
from sitl.bench.force_cal import calibrate_lockstep
from sitl.servos.model import draw_motor_params

SEED = 4  # its drawn K_t: −10 %, −8 %, +8 % of the datasheet's


@pytest.fixture(scope="module")
def with_mass() -> tuple[dict, dict]:
    return calibrate_lockstep(
        SEED,
        motors=draw_motor_params(SEED, 3),
        mass_kg=0.2,
        spokes=4,
        period_s=0.02,
        speed_m_s=0.04,
    )


def test_with_a_known_mass_each_servos_kt_is_within_3_percent_of_the_drawn(
    with_mass: tuple[dict, dict],
) -> None:
    report, truth = with_mass
    assert report["accepted"], [s["problem"] for s in report["servos"]]
    for s in report["servos"]:
        drawn = truth[s["id"]]["kt_nm_a"]
        assert abs(s["kt_nm_a"] - drawn) <= 0.03 * drawn, (s["id"], s["kt_nm_a"], drawn)
        assert s["kt_std_nm_a"] < 0.01 * s["kt_nm_a"]
    # the datasheet's would have been further off on at least one servo
    ds = report["datasheet_kt_nm_a"]
    assert max(abs(ds - truth[i]["kt_nm_a"]) / truth[i]["kt_nm_a"] for i in (1, 2, 3)) > 0.05


def _reads(span_nm: float, n: int, kt: float = 1.2, noise_a: float = 0.005) -> tuple:
    rng = random.Random(1)
    tau, cur, om = [], [], []
    for k in range(n):
        t = -0.07 + span_nm * (rng.random() - 0.5)
        w = 0.2 if k % 2 else -0.2
        tau.append(t)
        om.append(w)
        cur.append(t / kt + 0.02 * math.copysign(1.0, w) + rng.gauss(0.0, noise_a))
    return tau, cur, om


def test_fit_recovers_kt_and_cancels_coulomb_friction() -> None:
    f = fit_torque_constant(*_reads(0.2, 2000))
    assert not f.problem
    assert abs(f.kt_nm_a - 1.2) < 3 * f.kt_std_nm_a + 1e-9
    assert abs(f.coulomb_a - 0.02) < 0.002


@pytest.mark.parametrize(
    ("span", "n", "noise", "why"),
    [
        (0.2, 20, 0.005, "usable reads"),
        (0.005, 2000, 0.0001, "span only"),
        (0.03, 500, 0.02, "relative error"),
    ],
)
def test_a_poorly_conditioned_fit_is_refused_with_the_reason(
    span: float, n: int, noise: float, why: str
) -> None:
    f = fit_torque_constant(*_reads(span, n, noise_a=noise))
    assert why in f.problem
