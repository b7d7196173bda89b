"""`delta-companion demo`: the thesis's three field tests (ch. 6) in the simulated world,
each with three controllers side by side, scored against ground truth.

Nothing runs in-process: for every run the demo starts ``delta-companion sitl world`` (a
flying drone in wind, its autopilot on UDP, the servo chain on a pty, a truth log), writes a
companion config with the endpoints the world printed, starts ``delta-companion run
--config …`` as on the drone, and drives the arm as a ground station would — MAVLink
COMMAND_LONGs (``companion.control.arm_api``) sent to the world's GCS port, routed by the simulated
autopilot to the arm's component. The tick logs and truth logs are then scored.

Controllers (same seed, wind, pose source, rates and servo settings):
- ``off``: no compensation: the base-frame goal of the world point is frozen when
  HOLD_WORLD is entered;
- ``thesis``: the thesis's way (ch. 5): the latest pose of the configured source as
  received, the quaternion transform and IK, straight to the servos every tick (200 Hz): no
  filtering, no prediction, no feed-forward, no speed/acceleration limiter (only the
  workspace clamp and the joint limits);
- ``ours``: the pose filter predicted at now + lead, goal velocity and servo-lag
  feed-forward, the motion limiter for jumps.

Scenarios:
1. ``tracking`` (Table 6.1): the thesis sinusoid; commanded vs FK of measured joints.
2. ``fk_vs_truth`` (Table 6.2): the same run with calibration errors injected into the
   companion's config (homing offsets, link lengths): FK of the reported angles vs the true
   plate; then a least-squares calibration on (joint angles, mocap plate position) pairs of
   the first half, scored on the second half.
3. ``hold_world`` (Table 6.3): hold a world point on the hovering drone, mocap-grade pose;
   ``hold_world_autopilot`` with the autopilot's estimate; ``hold_world_imu_only`` from the
   IMU alone; ``hold_world_gust_step`` (on request): mocap, the mean wind steps up by
   ``GUST_STEP_M_S`` (PARAM_SET SIM_WIND_SPD) a third into the hold, "after_step" scored
   from then on (its own off run).
4. ``touch`` (on request: ``--scenarios touch``, not in ``--all``): the plate pressed on a
   wall at 2 N, then one press per fault (pose stale, link lost, pushed out of reach, servo
   alarm); ``thesis`` is position control to a point behind the wall, ``off`` the same in the
   base frame; scored against the truth's contact force (:mod:`.touch`,
   :func:`.score.score_touch`).
Every hold also reports, per controller, the motion limiter's share of ticks
(``rate_limited_fraction``) and the error it added (``limited_minus_wanted_rms_m``), the
error split into frequency bands (``band_rmse_m``: < 0.5, 0.5–5, > 5 Hz, from the truth
log), its tilt-induced part (``tilt_part_rmse_m``, ``companion.offline.analyze.tilt_part``) and
short holds (``window_5s_rmse_m``: 5 s windows each scored against its own start).
Each reports ``disturbance_rms_m``: the RMS (per axis, NED) of the base's true motion.

The runs of the plan go ``parallel`` at a time (one per two cores, at most 3;
``DELTA_DEMO_PARALLEL`` overrides): every run is its own world with the same seed and wind.
"off" uses no pose, so one run of it serves the three hold tables; every run waits the same
settling time after the arm is up, so all are scored over the same stretch of the wind.

Where each part lives: :mod:`.runs` (one run: world, companion, GCS script; the touch's
script in :mod:`.touch`), :mod:`.score`
(a run's logs scored), :mod:`.plan` (the plan and the summary), :mod:`.report` (tables and
plots), :mod:`.cli` (``delta-companion demo``).
"""

from .cli import run_demo_cli
from .plan import run_demo
from .report import disturbance_below_goal, print_tables
from .runs import DemoError, RunResult, RunSpec, run_config, run_one

__all__ = [
    "DemoError",
    "RunResult",
    "RunSpec",
    "disturbance_below_goal",
    "print_tables",
    "run_config",
    "run_demo",
    "run_demo_cli",
    "run_one",
]
