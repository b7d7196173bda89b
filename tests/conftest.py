"""Fixtures shared by the whole suite.

- ``servo_chain``: start simulated XM430 chains on a real pty, closed when the test ends
  (``servo_chain_module``: the same, closed when the module ends).
- ``bench_json``: ``bench_json(name, args)`` runs ``delta-companion bench NAME --json ARGS``
  once per session (a second test asking for the same run reads the same JSON), retried once
  where a world-driven bench missed its hold on a loaded machine.
- ``fake_clock``: a clock the test advances by hand, for code that takes ``clock=`` or a
  ``now`` argument (no real sleeps where nothing real has to run).

A companion config written from dicts is ``tests._toml.write_companion_toml``.

The fast subset is ``python -m pytest -m "not slow"``; ``slow`` marks real-process,
closed-loop and long tests (README, "Tests").

Run on two workers (``-n 2 --dist loadgroup``, pytest-xdist), the modules marked ``world``
(a simulated world, its servo chain and a companion in real time) and the users of the
session's bench runs go to one worker, one after another: two worlds never share the two
cores of a small machine, and each module's shared world and each ``bench_json`` run is made
once (and ``all_modes_run``, tests/companion/conftest.py); every other module runs whole on
whichever worker is free.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sitl.servos import SimulatedServoChain

# the session fixtures that run worlds: every test using one joins the world worker, so that
# each is made once (a session fixture is made once per worker)
SESSION_WORLDS = ("bench_json", "all_modes_run")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not (hasattr(config, "workerinput") or getattr(config.option, "numprocesses", None)):
        return  # not under pytest-xdist: one process runs everything in order anyway
    worlds = {item.path for item in items if item.get_closest_marker("world") is not None}
    for item in items:
        shared = set(SESSION_WORLDS) & set(getattr(item, "fixturenames", ()))
        # the others by module, as --dist loadfile would: a module's own fixtures made once
        group = "world" if item.path in worlds or shared else str(item.path)
        item.add_marker(pytest.mark.xdist_group(group))


# niceness of the offline tests under -n 2: CPU-bound (kinematics over the workspace, the
# estimators' long replays, the CLI's refusals four at a time), they took the core a world's
# processes need; the closed loops beside them (tests/companion, drivers, sitl) keep nice 0
BESIDE_WORLD_NICE = 10
OFFLINE_DIRS = ("kinematics", "estimators")


def _offline(item: pytest.Item) -> bool:
    parts = os.path.relpath(item.path, os.path.dirname(__file__)).split(os.sep)
    offline = item.get_closest_marker("offline") is not None
    return len(parts) == 1 or parts[0] in OFFLINE_DIRS or offline


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    """Under pytest-xdist as root (CI), an offline test (tests/kinematics, tests/estimators,
    the top-level tests, or marked ``offline``) runs at niceness ``BESIDE_WORLD_NICE`` (its
    thread and every process it starts), then back to 0: the simulated world on the other
    worker keeps real time. Elsewhere nothing changes."""
    lower = (
        item.get_closest_marker("xdist_group") is not None and os.geteuid() == 0 and _offline(item)
    )
    if lower:
        os.setpriority(os.PRIO_PROCESS, 0, BESIDE_WORLD_NICE)
    try:
        return (yield)
    finally:
        if lower:
            os.setpriority(os.PRIO_PROCESS, 0, 0)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    """Under pytest-xdist, a test marked ``alone`` (the demo: it refuses to score a world that
    fell behind real time) holds an exclusive lock shared by the workers, every other test a
    shared one: while it runs, the other worker finishes its test and waits."""
    run = getattr(item.config, "workerinput", {}).get("testrunuid")
    if run is None:
        return (yield)
    import fcntl
    import tempfile

    path = os.path.join(tempfile.gettempdir(), f"delta-companion-tests-{run}.lock")
    with open(path, "a") as fh:
        alone = item.get_closest_marker("alone") is not None
        fcntl.flock(fh, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        try:
            return (yield)
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class ChainFactory:
    """``factory(ids, **SimulatedServoChain kwargs, run_physics=…, serve=…)`` starts a chain on
    a new pty and returns it; every chain it started is closed by ``close_all``."""

    def __init__(self) -> None:
        self.chains: list[SimulatedServoChain] = []

    def __call__(
        self,
        ids: tuple[int, ...] | list[int] = (1, 2, 3),
        *,
        run_physics: bool = True,
        serve: bool = True,
        **kwargs: Any,
    ) -> SimulatedServoChain:
        chain = SimulatedServoChain(ids, **kwargs).start(run_physics=run_physics, serve=serve)
        self.chains.append(chain)
        return chain

    def close_all(self) -> None:
        for chain in reversed(self.chains):
            chain.close()  # idempotent: a test may have closed it already
        self.chains.clear()


def _chains() -> Iterator[ChainFactory]:
    factory = ChainFactory()
    try:
        yield factory
    finally:
        factory.close_all()


servo_chain = pytest.fixture(_chains, name="servo_chain")
servo_chain_module = pytest.fixture(_chains, scope="module", name="servo_chain_module")


class FakeClock:
    """A monotonic clock in seconds that moves only when the test says so."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self.t_s = t0_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> float:
        self.t_s += dt_s
        return self.t_s

    sleep = advance  # for code that takes a ``sleep=`` beside its ``clock=``


@pytest.fixture
def fake_clock() -> FakeClock:
    return FakeClock()


@pytest.fixture(scope="session")
def bench_json(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., dict[str, Any]]:
    """``bench_json(name, args)``: the JSON of ``delta-companion bench NAME --json ARGS``,
    each distinct run made once for the whole session; an assertion error (with its stderr)
    when the bench fails twice."""
    done: dict[tuple[str, tuple[str, ...]], dict[str, Any]] = {}

    def run(name: str, args: list[str] | tuple[str, ...]) -> dict[str, Any]:
        key = (name, tuple(args))
        if key not in done:
            home = tmp_path_factory.mktemp(f"bench-{name}")
            for _attempt in range(2):  # a world-driven bench can miss its hold under load
                r = subprocess.run(
                    [sys.executable, "-m", "companion", "bench", name, "--json", *args],
                    capture_output=True,
                    text=True,
                    timeout=300,
                    env=dict(os.environ, HOME=str(home)),
                )
                if r.returncode == 0:
                    break
            assert r.returncode == 0, r.stderr[-2000:]
            text = r.stdout.strip()
            done[key] = json.loads(text if text.startswith("{") else text.splitlines()[-1])
        return done[key]

    return run
