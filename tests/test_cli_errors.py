"""Bad input a careless user gives, through the installed `delta-companion` script: each is
one line on stderr naming what and why, the exit code of its kind (2 bad input, 1 a runtime
failure; README "Exit codes"), no traceback, nothing on stdout and no file or folder made.

The cases run in parallel, each its own process (about 0.2 s of CPU: the parser loads no
numpy). None opens a network port: every one is refused before (one finds its UDP port
taken); the two runtime failures talk to a pseudo-terminal nobody answers on.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import tty
import urllib.request
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from companion.cli import main
from companion.config import Config, config_to_dict
from companion.logs.mcap_writer import McapSink
from companion.logs.ticklog import TickLogWriter, TickRecord
from sitl.bench import results

SCRIPT = Path(sys.executable).with_name("delta-companion")


@dataclass(frozen=True)
class Case:
    argv: str  # split on spaces after {name} substitution (paths hold no spaces)
    says: str  # a piece of the one line, naming what is wrong
    code: int = 2
    absent: str = ""  # a path that must not exist afterwards


CASES: dict[str, Case] = {
    # what a careless user types
    "view_not_a_log": Case("view {garbage}", "not a tick log"),
    "view_empty_folder": Case("view {empty}", "no tick log there"),
    "gcs_signing_key_not_hex": Case("gcs --signing-key nothex status", "--signing-key"),
    "gcs_signing_key_short_file": Case("gcs --signing-key {key10} status", "32 raw bytes"),
    "gcs_url_bogus": Case("gcs --url bogus status", "udpin:HOST:PORT"),
    "gcs_url_port": Case("gcs --url udpin:0.0.0.0:99999 hold", "not a MAVLink URL"),
    "gcs_goal_nan": Case("gcs goal nan 0 0", "finite"),
    "gcs_target": Case("gcs --target-system 0 hold", "--target-system"),
    "world_gcs_port": Case("sitl world --gcs-port 99999", "[0, 65535]"),
    "world_servo_ids_x": Case("sitl world --servo-ids x", "three distinct servo ids"),
    "world_servo_ids_twice": Case("sitl world --servo-ids 1,1,2", "three distinct servo ids"),
    "world_mount": Case("sitl world --mount 1,2", "3 or 7"),
    "world_truth_log_folder": Case(
        "sitl world --truth-log {tmp}/missing/t.csv", "existing folder", absent="missing"
    ),
    "world_duration": Case("sitl world --duration -1", "--duration"),
    "world_port_taken": Case(
        "sitl world --gcs-port {busy_port} --truth-log {tmp}/t.csv", "in use", absent="t.csv"
    ),
    "autopilot_sysid": Case("sitl autopilot --sysid 0", "--sysid"),
    "autopilot_gcs_out": Case("sitl autopilot --gcs-out nohost", "HOST:PORT"),
    "sitl_servos_id": Case("sitl servos --ids 300", "[0, 252]"),
    "servos_write_too_big": Case(
        "servos write 1 goal_position 99999999999", "[-2147483648, 2147483647]"
    ),
    "servos_write_read_only": Case("servos write 1 model_number 5", "read-only"),
    "servos_write_negative_unsigned": Case("servos write 1 led -1", "[0, 1]"),
    "servos_field": Case("servos read 1 positoin", "no control-table field 'positoin'"),
    "servos_id": Case("servos ping 300", "[0, 252]"),
    "servos_port": Case("servos ping 1 --port {tmp}/no-such-port", "--port"),
    "imu_count": Case("imu read --count -1 --port {tmp}/x", "--count"),
    "imu_port": Case("imu info --port {tmp}/no-such-port", "--port"),
    "export_no_folder": Case(
        "export {jsonl} {tmp}/missing/out.mcap", "no folder", absent="missing"
    ),
    "export_not_a_log": Case("export {garbage} {tmp}/o.mcap", "not a tick log", absent="o.mcap"),
    "ik_above_joint_limit": Case("ik 0 0 0.3", "outside the joint range"),
    "ik_below_joint_limit": Case("ik 0.1 0.1 -0.1", "[-0.6, 1.55]"),
    "ik_mirror_branch": Case("ik 0.17 -0.01 0 --joint-range -3.14 3.14", "mirror"),
    "analyze_not_a_log": Case("analyze {garbage}", "not a tick log"),
    "analyze_bad_truth": Case("analyze {jsonl} --truth {badtruth}", "not a truth log"),
    "analyze_plots_folder": Case(
        "analyze {jsonl} --plots {tmp}/missing/deep", "--plots", absent="missing"
    ),
    "run_bad_config": Case("run --config {badcfg}", "servos.baud"),
    "demo_out_folder": Case("demo --out {tmp}/missing/x", "--out", absent="missing"),
    "bench_table_results": Case(
        "bench table --readme {readme} --results {tmp}/missing", "--results", absent="missing"
    ),
    "bench_out_folder": Case(
        "bench kinematics --out {tmp}/missing/k.json", "existing folder", absent="missing"
    ),
    "bench_loop_seconds": Case("bench loop --seconds -1", "--seconds"),
    "no_such_command": Case("fly", "invalid choice"),
    "unknown_option": Case("ik 0 0 -0.24 --fast", "delta-companion ik: unrecognized arguments"),
    "config_example_no_folder": Case(
        "config example -o {tmp}/missing/c.toml", "cannot write", absent="missing"
    ),
    "config_example_exists": Case("config example -o {jsonl}", "exists"),
    # runtime failures: a device that does not answer (a pty nobody serves)
    "servos_no_answer": Case(
        "servos ping 1 --port {pty} --timeout 0.01", "no status packet", code=1
    ),
    "imu_no_answer": Case("imu info --port {pty} --timeout 0.05 --retries 1", "no answer", code=1),
}

# More of the same kind, run in this process through ``companion.cli.main`` (milliseconds
# each, where a process costs 0.2-0.5 s of CPU): the same assertions.
MORE_CASES: dict[str, Case] = {
    "view_bad_addr": Case("view {mcap} --addr 99999", "port must be 0..65535"),
    "export_bad_truth": Case(
        "export {jsonl} {tmp}/o2.mcap --truth {badtruth}", "truth", absent="o2.mcap"
    ),
    "ik_unreachable": Case("ik 0.5 0 -0.24", "outside the workspace"),
    "design_write_problem": Case(
        "design --write-problem {tmp}/missing/p.toml", "cannot write", absent="missing"
    ),
    "analyze_missing": Case("analyze {tmp}/nope.jsonl", "No such file"),
    "run_missing_config": Case("run --config {tmp}/nope.toml", "cannot read the file"),
    "view_remote_addr": Case("view {mcap} --addr 10.1.2.3:8765", "not loopback"),
    "gcs_timeout": Case("gcs --timeout 0 hold", "--timeout"),
    "gcs_mode_name": Case("gcs mode flying", "invalid choice"),
    "world_companion_port": Case("sitl world --companion-port -1", "--companion-port"),
    "world_imu_rate": Case("sitl world --imu-rate 0", "--imu-rate"),
    "world_servo_baud": Case("sitl world --servo-baud 5", "--servo-baud"),
    "autopilot_lockstep": Case("sitl autopilot --lockstep 2", "--lockstep"),
    "servos_scan_range": Case("servos scan --first 9 --last 2", "--first 9"),
    "servos_tune_no_port": Case(
        "servos tune --port {tmp}/no-such-tty --json", "--port: cannot open"
    ),
    "calibrate_force_no_port": Case(
        "servos calibrate-force --port {tmp}/no-such-tty --json", "--port: cannot open"
    ),
    "calibrate_force_box": Case("servos calibrate-force --box-m 0.5", "--box-m must be in"),
    "imu_hold_seeds_bad": Case("bench imu-hold --seeds x", "--seeds must be"),
    "imu_rate": Case("imu configure --rate 5000 --port {tmp}/x", "--rate"),
    "export_suffix": Case("export {jsonl} {tmp}/out.txt", ".mcap or .jsonl", absent="out.txt"),
    "ik_joint_range": Case("ik 0 0 -0.3 --joint-range 1 0", "--joint-range"),
    "fk_nan": Case("fk 0 0 nan", "finite"),
    "workspace_grid": Case("workspace --grid 2", "--grid"),
    "sizing_grid": Case("sizing --grid 0", "grid"),
    "design_popsize": Case("design --popsize 0", "popsize"),
    "design_problem": Case("design --problem {tmp}/nope.toml", "nope.toml"),
    "analyze_skip": Case("analyze {jsonl} --skip-s -1", "--skip-s"),
    "analyze_nothing_to_score": Case("analyze {jsonl}", "no TRACK or HOLD_WORLD ticks"),
    "analyze_plots_a_file": Case("analyze {jsonl} --plots {garbage}", "a file, not a folder"),
    "run_duration": Case("run --config {badcfg} --duration -1", "--duration"),
    "demo_duration": Case("demo --duration -5 --out {tmp}/demo", "--duration", absent="demo"),
    "demo_scenarios": Case("demo --scenarios bogus --out {tmp}/demo", "bogus", absent="demo"),
    "bench_servos_ticks": Case("bench servos --ticks -1", "--ticks"),
    "bench_timesync_duration": Case("bench timesync --duration 0", "--duration"),
}


def _tick(t: float) -> TickRecord:
    return TickRecord(
        t=t, mode="HOLD_WORLD", flags=0, ctl="ours", goal_b=(0.0, 0.0, -0.24),
        lim_b=(0.0, 0.0, -0.24), th_cmd=(0.5, 0.5, 0.5), th_meas=(0.5, 0.5, 0.5),
        fk_b=(0.0, 0.0, -0.24), pose_t=t, pos=(0.0, 0.0, -5.0), q=(1.0, 0.0, 0.0, 0.0),
        goal_w=(0.0, 0.0, -4.9), ee_w=(0.0, 0.0, -4.9),
    )  # fmt: skip


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    tmp = tmp_path_factory.mktemp("bad-input")
    header = {"config": config_to_dict(Config()), "started_monotonic_s": 0.0}
    jsonl = TickLogWriter(tmp / "run.jsonl", header)
    mcap = McapSink(tmp / "run.mcap", header)
    for k in range(20):
        jsonl.write(_tick(1.0 + 0.005 * k))
        mcap.write(_tick(1.0 + 0.005 * k))
    jsonl.close()
    mcap.close()
    (tmp / "garbage.bin").write_bytes(b"\x00\xff binary, not a log \x89\n" * 4)
    (tmp / "key10.bin").write_bytes(bytes(10))
    (tmp / "badtruth.csv").write_text("a,b\n1,2\n")
    (tmp / "bad.toml").write_text("[servos]\nbaud = 5\n")
    (tmp / "README.md").write_text(f"intro\n{results.BEGIN}\nfigures\n{results.END}\n")
    (tmp / "empty").mkdir()
    master, slave = os.openpty()
    tty.setraw(slave)
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a UDP port someone holds
    busy.bind(("127.0.0.1", 0))
    try:
        yield {
            "tmp": str(tmp),
            "jsonl": str(tmp / "run.jsonl"),
            "mcap": str(tmp / "run.mcap"),
            "garbage": str(tmp / "garbage.bin"),
            "key10": str(tmp / "key10.bin"),
            "badtruth": str(tmp / "badtruth.csv"),
            "badcfg": str(tmp / "bad.toml"),
            "readme": str(tmp / "README.md"),
            "empty": str(tmp / "empty"),
            "pty": os.ttyname(slave),
            "busy_port": str(busy.getsockname()[1]),
        }
    finally:
        busy.close()
        os.close(master)
        os.close(slave)


def _run(argv: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen(
        [str(SCRIPT), *argv], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True,
    )  # fmt: skip
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:  # it started instead of refusing: stop all it started
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        err += "\n(still running after 60 s: killed)"
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


@pytest.mark.slow
def test_bad_input_is_one_line_its_exit_code_and_nothing_made(
    files: dict[str, str], tmp_path: Path
) -> None:
    assert SCRIPT.exists(), f"no {SCRIPT}: install the package (pip install -e '.[test]')"
    assert len(CASES) >= 40 and not set(CASES) & set(MORE_CASES)
    tmp = Path(files["tmp"])
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    env = dict(os.environ, HOME=str(tmp_path), XDG_STATE_HOME=str(tmp_path / "state"))
    env["LC_ALL"] = "C"  # argparse looks for message catalogs per parser otherwise: 20 % of a case
    env.pop("DELTA_COMPANION_TRACEBACK", None)
    before = sorted(tmp.rglob("*"))
    argvs = {name: c.argv.format(**files).split() for name, c in CASES.items()}
    with ThreadPoolExecutor(max_workers=4) as pool:
        runs = dict(zip(argvs, pool.map(lambda a: _run(a, cwd, env), argvs.values()), strict=True))
    wrong = [
        _wrong(n, c, runs[n].returncode, runs[n].stdout, runs[n].stderr, tmp)
        for n, c in CASES.items()
    ]
    wrong = [w for w in wrong if w]
    assert not wrong, "\n".join(wrong)
    assert sorted(tmp.rglob("*")) == before  # no file or folder made, none removed
    assert not any(cwd.iterdir()) and not (tmp_path / "state").exists()
    assert "figures" in (tmp / "README.md").read_text()  # bench table wrote nothing


def _wrong(name: str, case: Case, code: int, out: str, err: str, tmp: Path) -> str:
    lines = err.strip().splitlines()
    ok = (
        code == case.code
        and len(lines) == 1
        and case.says in lines[0]
        and lines[0].startswith("delta-companion")
        and "Traceback" not in err
        and out == ""
        and not (case.absent and (tmp / case.absent).exists())
    )
    return "" if ok else f"{name}: exit {code} (want {case.code}), stdout {out!r}, stderr {err!r}"


@pytest.mark.parametrize("name", sorted(MORE_CASES))
def test_more_bad_input_in_process(
    name: str, files: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    case = MORE_CASES[name]
    code = main(case.argv.format(**files).split())
    out, err = capsys.readouterr()
    assert not _wrong(name, case, code, out, err, Path(files["tmp"]))


@pytest.mark.slow
def test_view_plays_back_an_mcap_log(files: dict[str, str]) -> None:
    """`view run.mcap` serves a finished MCAP log's ticks, played back at their own pace."""
    proc = subprocess.Popen(
        [str(SCRIPT), "view", files["mcap"], "--addr", "127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())
        assert ready["following"] == files["mcap"]
        deadline = time.monotonic() + 10.0
        state: dict[str, Any] = {}
        while time.monotonic() < deadline and state.get("seq", 0) < 20:
            with urllib.request.urlopen(ready["view"] + "/state", timeout=2) as r:
                state = json.loads(r.read())
            time.sleep(0.05)
        assert state["seq"] == 20  # all 20 ticks, played back at their own pace
        assert state["mode"] == "HOLD_WORLD" and state["theta_source"] == "measured"
        assert state["theta_rad"] == pytest.approx([0.5, 0.5, 0.5])
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def test_analyze_without_truth_says_it_is_the_companions_own_pose(
    files: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["analyze", files["jsonl"], "--skip-s", "0"]) == 0
    out = capsys.readouterr().out
    assert "Hold a world point" in out and "not accuracy" in out and "--truth" in out
    assert "controller ours, pose source autopilot" in out
    assert "ratio to thesis" not in out and "X (mm)" in out
    assert main(["analyze", files["jsonl"], "--skip-s", "0", "--json"]) == 0
    hold = json.loads(capsys.readouterr().out)["hold_world"]
    assert "own pose" in hold["measured_against"] and "thesis_rmse_m" not in hold
    assert hold["rmse_m"][2] == pytest.approx(0.0)  # ee_w == goal_w in every tick


def test_gcs_help_is_plain_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["gcs", "--help"]) == 0
    out = capsys.readouterr().out
    assert "`" not in out and "Exit status" in out and "udpin:HOST:PORT" in out
