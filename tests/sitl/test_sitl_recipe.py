"""docs/sitl.md's by-hand recipe, run as a user runs it: the commands of its marked block, as
they stand, through the installed console script, in real processes over real sockets and
the world's pty. The only change is the one a user makes: every value of the example JSON
line in the block is replaced by the value the world printed for the same key. A line ending
in ``&`` runs in the background (its job number counts as a shell's); ``kill %N …`` sends
SIGTERM to those jobs in that order, each to exit 0."""

from __future__ import annotations

import json
import re
import select
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import pytest

from tests._proc import stop_process

SCRIPT = str(Path(sys.executable).with_name("delta-companion"))
DOC = Path(__file__).resolve().parents[2] / "docs" / "sitl.md"
MARK = "<!-- recipe:"


def recipe_lines(text: str) -> tuple[list[str], dict[str, str]]:
    """The commands of the first ``sh`` block after the recipe mark, and the example JSON
    line's key → value pairs (from the block's ``# {…}`` comment)."""
    after = text[text.index(MARK) :]
    block = after[after.index("```sh\n") + 6 :]
    block = block[: block.index("```")]
    commands: list[str] = []
    example: dict[str, str] = {}
    for line in block.splitlines():
        if line.startswith("# {"):
            example = dict(re.findall(r'"(\w+)": "([^"]*)"', line))
        elif line.strip() and not line.startswith("#"):
            commands.append(line.split(" # ", 1)[0].split("  #", 1)[0].strip())
    return commands, example


def _first_line(stream: IO[str], timeout_s: float) -> str:
    ready, _, _ = select.select([stream], [], [], timeout_s)
    assert ready, f"no line within {timeout_s} s"
    return stream.readline()


def test_recipe_is_the_world_config_run_gcs_sequence() -> None:
    commands, example = recipe_lines(DOC.read_text())
    heads = [" ".join(shlex.split(c)[:3]) for c in commands]
    assert heads == [
        "delta-companion sitl world",
        "delta-companion config example",
        "delta-companion run --config",
        "delta-companion gcs --url",
        "kill %2 %1",
    ]
    assert {"gcs", "companion", "servo_port"} <= example.keys()


@pytest.mark.slow
@pytest.mark.world
def test_recipe_runs_as_written(tmp_path: Path) -> None:
    commands, example = recipe_lines(DOC.read_text())
    jobs: list[subprocess.Popen[Any]] = []
    real: dict[str, str] = {}
    try:
        for line in commands:
            background = line.endswith("&")
            argv = shlex.split(line.rstrip("&"))
            # what the user types: the world's values where the example's stand
            swap = {example[k]: real[k] for k in example if k in real}
            argv = [swap.get(a, a) for a in argv]
            if argv[0] == "kill":
                for job in argv[1:]:
                    proc = jobs[int(job.lstrip("%")) - 1]
                    proc.terminate()
                    assert proc.wait(timeout=20) == 0, (job, proc.args)
                continue
            assert argv[0] == "delta-companion", line
            argv[0] = SCRIPT
            if background:
                err = (tmp_path / f"job{len(jobs) + 1}.err").open("w")
                proc = subprocess.Popen(
                    argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=err, text=True
                )
                jobs.append(proc)
                if argv[1:3] == ["sitl", "world"]:  # the user reads its endpoints first
                    assert proc.stdout is not None
                    real = json.loads(_first_line(proc.stdout, 30.0))
                    assert example.keys() <= real.keys(), real
                continue
            end = time.monotonic() + 30.0
            while True:  # exit 3: the arm not up yet (a busy machine starts it slowly): again
                r = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=30)
                if argv[1] != "gcs" or r.returncode != 3 or time.monotonic() > end:
                    break
                time.sleep(0.5)
            assert r.returncode == 0, (line, r.stdout, r.stderr)
            if argv[1] == "gcs":
                # the arm answered through the world's autopilot: its state, as it starts
                assert r.stdout.startswith("mode STOWED") and "faults none" in r.stdout, r.stdout
        assert (tmp_path / "sim.toml").is_file() and list((tmp_path / "logs").glob("ticks-*"))
    finally:
        for proc in reversed(jobs):
            stop_process(proc)
