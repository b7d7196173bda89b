"""Safety behaviour of the service loop against the simulated servo chain on a real pty:
pose staleness at the timeout edge, what a restart says, reach episodes (issue 12, 14)."""

import math

from companion.commands import ArmMode
from companion.ticklog import read_ticks
from drivers.samples import OdometrySample
from tests.companion.test_service import _service, chain  # noqa: F401 - the fixture

Q = (1.0, 0.0, 0.0, 0.0)


class _Poses:
    """Odometry samples of a drone hovering at the origin, level, at chosen times."""

    def __init__(self) -> None:
        self.pending: list[OdometrySample] = []

    def at(self, rx_t: float, p=(0.0, 0.0, 0.0), *, age_s: float = 0.0) -> None:
        """A pose arriving at rx_t, measured age_s before."""
        self.pending.append(OdometrySample(rx_t - age_s, rx_t, p, Q, None, None, "autopilot"))

    def __call__(self, now: float) -> list[OdometrySample]:
        out = [s for s in self.pending if s.rx_t_s <= now]
        self.pending = [s for s in self.pending if s.rx_t_s > now]
        return out


def _events(tl):
    return [e["event"] for e in read_ticks(tl.path, events=True) if "event" in e]


def test_poses_at_the_stale_edge_make_one_transition_not_one_per_pose(chain, tmp_path):  # noqa: F811
    """Issue 12 item 9: poses arriving right at the pose timeout flapped stale/fresh (92 log
    lines in 1.5 s); now at most a few transitions (stale, perhaps fresh again or stowed)."""
    svc, tl = _service(chain, tmp_path)
    poses = _Poses()
    svc.poll_samples = poses
    stale_s = svc.pose.stale_s
    t0, dt = 1000.0, 0.005
    t = t0
    for k in range(100):  # fresh poses at 100 Hz: hold the current point in the world
        poses.at(t0 + 0.01 * k)
    while t < t0 + 0.1:
        svc.tick(t)
        t += dt
    assert svc.hold_current().ok
    assert svc.modes.mode == ArmMode.HOLD_WORLD
    # from now on poses at 100 Hz whose age on arrival is about the timeout (± 4 ms)
    for k in range(160):
        poses.at(t + 0.01 * k, age_s=stale_s - 0.004 * (-1) ** k)
    t_end = t + 1.5
    while t < t_end:
        svc.tick(t)
        t += dt
    svc.close()
    pose_lines = [e for e in _events(tl) if "pose stale" in e or "pose fresh" in e]
    assert 1 <= len(pose_lines) <= 3, pose_lines
    assert all(math.isfinite(c) for c in svc.ctl_state.theta_rad)


class _Component:
    """What the service tells the ground station (the MAVLink component's STATUSTEXTs)."""

    def __init__(self) -> None:
        self.texts: list[str] = []

    def statustext(self, text: str) -> None:
        self.texts.append(text)

    def service(self, now: float) -> None:
        pass


def test_first_statustext_says_a_restart_does_not_restore_the_mode(chain, tmp_path):  # noqa: F811
    """Issue 12 item 10: a restart forgets a hold (it comes up STOWED: safe) and says so."""
    svc, _ = _service(chain, tmp_path)
    svc.component = comp = _Component()
    svc.tick(1000.0)
    svc.close()
    assert svc.modes.mode == ArmMode.STOWED
    assert comp.texts and "STOWED" in comp.texts[0] and "restart" in comp.texts[0]
