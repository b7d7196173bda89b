"""The layer contracts of pyproject.toml ([tool.importlinter]) hold: kinematics → drivers →
estimators → companion, each importing only those to its left, and none of them importing
sitl (simulators, benchmarks, evaluation, the demo) or filterpy (the tests' and benchmarks'
reference filters), not even inside a function. The same
check as `lint-imports` in .ci/run, here so that the README's test command fails too."""

from __future__ import annotations

from pathlib import Path

import pytest
from importlinter.cli import lint_imports

REPO = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(REPO)
    code = lint_imports(config_filename=str(REPO / "pyproject.toml"), no_cache=True, no_logo=True)
    assert code == 0, capsys.readouterr().out
