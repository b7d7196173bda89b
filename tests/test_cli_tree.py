"""The full `delta-companion` command tree is pinned: every subcommand name and its options
stay as the READMEs, docs and issues spell them, and each `--help` exits 0 (whichever package
registers the command)."""

from __future__ import annotations

import argparse

import pytest

from companion.cli import build_parser

COMMAND_TREE: dict[str, tuple[str, ...]] = {
    "analyze": ("--json", "--plots", "--skip-s", "--truth"),
    "bench": (),
    "bench estimators": ("--goal-seeds", "--goals", "--json", "--out", "--seed", "--ticks"),
    "bench imu-hold": (
        "--config",
        "--duration-s",
        "--gust-step",
        "--hold-s",
        "--imu-crossover-hz",
        "--imu-crossover-vertical-hz",
        "--imu-gain-horizontal",
        "--imu-gain-vertical",
        "--json",
        "--out",
        "--plot",
        "--seeds",
        "--settle-s",
        "--wind",
    ),
    "bench fuzz": ("--datagrams", "--hold", "--json", "--out", "--rate", "--seed"),
    "bench kinematics": ("--json", "--out", "--points", "--repeat"),
    "bench loop": ("--foxglove", "--json", "--out", "--seconds", "--seed"),
    "bench mavlink": ("--duration", "--flood-rate", "--json", "--out", "--pose-hz", "--repeat"),
    "bench servos": ("--baud", "--blocks", "--json", "--out", "--step-response", "--ticks"),
    "bench soak": (
        "--baseline-duration",
        "--duration",
        "--flood",
        "--json",
        "--out",
        "--rate",
        "--seed",
    ),
    "bench table": ("--check", "--readme", "--results"),
    "bench timesync": ("--duration", "--json", "--out", "--warmup"),
    "bench touch": (
        "--current-mode",
        "--fault",
        "--force",
        "--json",
        "--kt",
        "--lockstep",
        "--logs",
        "--out",
        "--pose-source",
        "--seconds",
        "--seeds",
        "--wall-m",
        "--wind",
    ),
    "bench tune": (
        "--duration-s",
        "--folder",
        "--hold-seeds",
        "--json",
        "--out",
        "--real-time",
        "--robust-from",
        "--seeds",
        "--settle-s",
        "--wind",
    ),
    "config": (),
    "config example": (
        "--autopilot-url",
        "--hardware",
        "--log-folder",
        "--output",
        "--servo-port",
        "--sim",
        "--systemd",
        "-o",
    ),
    "demo": (
        "--all",
        "--autopilot",
        "--duration",
        "--flavor",
        "--foxglove",
        "--gains",
        "--json",
        "--log-format",
        "--no-plots",
        "--out",
        "--scenarios",
        "--seed",
        "--settle",
        "--view",
        "--wind",
    ),
    "design": (
        "--base-radius",
        "--bench",
        "--grid",
        "--json",
        "--maxiter",
        "--method",
        "--no-polish",
        "--no-progress",
        "--plot",
        "--popsize",
        "--problem",
        "--seed",
        "--write-problem",
    ),
    "export": ("--ros2", "--truth"),
    "fk": ("--deg", "--geometry", "--json"),
    "gcs": (
        "--json",
        "--signing-key",
        "--target-component",
        "--target-system",
        "--timeout",
        "--url",
        "--verbose",
    ),
    "gcs clear-fault": (),
    "gcs goal": ("--frame",),
    "gcs hold": (),
    "gcs long": (),
    "gcs mode": (),
    "gcs reboot-servos": (),
    "gcs status": ("--follow",),
    "gcs touch": ("--direction", "--force", "--frame", "--seconds", "--stop"),
    "gcs traj": ("--duration", "--kind", "--scale"),
    "ik": ("--current", "--deg", "--geometry", "--joint-range", "--json"),
    "imu": (),
    "imu configure": (
        "--baud",
        "--coordinates",
        "--json",
        "--port",
        "--precision",
        "--rate",
        "--retries",
        "--timeout",
    ),
    "imu info": ("--baud", "--json", "--port", "--retries", "--timeout"),
    "imu read": ("--baud", "--count", "--json", "--port", "--retries", "--timeout"),
    "run": (
        "--config",
        "--duration",
        "--foxglove",
        "--foxglove-remote",
        "--log-dir",
        "--view",
        "--view-remote",
    ),
    "servos": (),
    "servos calibrate-force": (
        "--baud",
        "--box-m",
        "--config",
        "--json",
        "--mass-kg",
        "--max-rel-std",
        "--port",
        "--speed-m-s",
        "--timeout",
        "--torque-cap-nm",
        "--verbose",
        "--write-config",
        "-v",
    ),
    "servos ping": ("--baud", "--json", "--port", "--timeout"),
    "servos read": ("--baud", "--json", "--port", "--timeout"),
    "servos reboot": ("--baud", "--json", "--port", "--timeout"),
    "servos scan": ("--baud", "--first", "--json", "--last", "--port", "--timeout"),
    "servos tune": (
        "--baud",
        "--box-m",
        "--config",
        "--controller",
        "--ident-s",
        "--ident-torque-nm",
        "--json",
        "--max-deviation-rad",
        "--no-factory",
        "--port",
        "--timeout",
        "--verbose",
        "--write-config",
        "--write-ram",
        "-v",
    ),
    "servos write": ("--baud", "--json", "--port", "--timeout"),
    "sitl": (),
    "sitl autopilot": (
        "--airborne",
        "--clock-ppm",
        "--companion-out",
        "--companion-port",
        "--duration",
        "--flavor",
        "--gcs-out",
        "--gcs-port",
        "--lockstep",
        "--mocap-hz",
        "--mocap-msg",
        "--seed",
        "--sysid",
        "--wind",
    ),
    "sitl servos": (
        "--arm-load",
        "--baud",
        "--draw",
        "--draw-truth",
        "--faults-stdin",
        "--ids",
        "--link",
        "--model",
    ),
    "sitl world": (
        "--airborne",
        "--clock-ppm",
        "--companion-out",
        "--companion-port",
        "--duration",
        "--flavor",
        "--gcs-out",
        "--gcs-port",
        "--imu-rate",
        "--lockstep",
        "--mocap-hz",
        "--mocap-msg",
        "--mount",
        "--no-imu",
        "--no-servos",
        "--seed",
        "--servo-baud",
        "--servo-draw",
        "--servo-ids",
        "--surface",
        "--sysid",
        "--truth-log",
        "--truth-rate",
        "--wind",
    ),
    "sizing": ("--geometry", "--grid", "--json", "--payload-kg"),
    "view": ("--addr", "--remote"),
    "workspace": ("--geometry", "--grid", "--json", "--plot", "--z"),
}


def _tree(
    parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
) -> dict[str, tuple[str, ...]]:
    """{"bench soak": ("--baseline-duration", ...)}: every command and its options."""
    out: dict[str, tuple[str, ...]] = {}
    for action in parser._actions:  # argparse has no public walk
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                path = (*prefix, name)
                opts = {o for a in sub._actions for o in a.option_strings} - {"-h", "--help"}
                out[" ".join(path)] = tuple(sorted(opts))
                out |= _tree(sub, path)
    return out


def test_command_tree_is_unchanged() -> None:
    tree = _tree(build_parser())
    # demo, sitl and bench come from the package's entry points: an old install lacks them
    assert "bench" in tree, "no sitl commands: re-install the package (pip install -e '.[test]')"
    assert tree == COMMAND_TREE


@pytest.mark.parametrize("command", sorted(COMMAND_TREE))
def test_every_help_exits_0(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*command.split(), "--help"])
    assert exc.value.code == 0
    assert "usage: delta-companion " + command in capsys.readouterr().out.replace("\n", " ")
