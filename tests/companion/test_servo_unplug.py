"""A servo adapter that disappears, met as a user meets it: `delta-companion
run` on the simulated chain's pty behind a stable link (as /dev/serial/by-id/…); the pty is
closed and the link removed (a pulled USB adapter), then a new pty and link appear.

Must: FAULT and a STATUSTEXT within 3 missed transactions, the loop and the MAVLink
component keep their rates while unplugged, the port is reopened about once a second, and
the arm comes back held, still in FAULT (not resuming what it did by itself)."""

from __future__ import annotations

import json
import signal
import time

import pytest

from companion.logs.ticklog import read_ticks
from tests.companion._run_proc import (
    Gcs,
    chain_command,
    run_companion,
    start_chain,
    stop_process,
    write_config,
)

RATE_HZ = 200


@pytest.mark.slow
def test_unplugged_adapter_faults_at_once_keeps_the_loop_and_comes_back_held(tmp_path):
    link = tmp_path / "servo-bus"
    chain, port = start_chain(tmp_path, link=link)
    gcs = Gcs()
    logs = tmp_path / "logs"
    cfg = write_config(
        tmp_path / "c.toml",
        port,
        gcs.url,
        str(logs),
        extra="tlog = false\n[mavlink]\nstate_rate_hz = 50\n",
    )
    cfg.write_text(cfg.read_text().replace('start_mode = "stowed"', 'start_mode = "hold_body"'))
    proc = run_companion([], cfg, 30.0, tmp_path)
    res = {}
    try:
        assert gcs.wait_text("start in HOLD_BODY", 20.0) is not None, gcs.texts
        gcs.pump(0.5)
        assert "ok" in chain_command(chain, "unplug")
        t_unplug = time.monotonic()
        t_fault = gcs.wait_text("FAULT", 2.0, after=t_unplug)
        n0 = len(gcs.texts)
        gcs.pump(1.5)  # unplugged: the component must go on at its rate
        res["unplugged_window"] = (t_unplug, time.monotonic())
        assert "port" in chain_command(chain, "replug")
        t_replug = time.monotonic()
        t_back = gcs.wait_text("servo bus back", 5.0, after=t_replug)
        gcs.pump(0.3)  # held, back on the bus
        proc.send_signal(signal.SIGTERM)  # shutdown from FAULT: no stow, the arm held
        out, err = proc.communicate(timeout=30)
    finally:
        stop_process(proc)
        stop_process(chain)
        gcs.close()
    assert not [x for t, x in gcs.texts if "FAULT" in x and t < t_unplug], gcs.texts
    assert t_fault is not None and t_fault - t_unplug < 0.2, (gcs.texts[-5:], err[-1500:])
    # reopened about once a second: back within ~1 s of the replug
    assert t_back is not None and t_back - t_replug < 3.0, (gcs.texts[n0:], err[-1500:])
    assert proc.returncode == 0, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    events = [k for k in read_ticks(summary["tick_log"], events=True) if "event" in k]
    ticks = list(read_ticks(summary["tick_log"]))
    t_f = next(k["t"] for k in events if k["event"].startswith("FAULT"))
    t_b = next(k["t"] for k in events if k["event"].startswith("servo bus back"))
    # unplugged: the ticks between the FAULT and the port's return
    gone = [k for k in ticks if t_f <= k["t"] < t_b]
    assert all(k["mode"] == "FAULT" for k in gone)
    t = [k["t"] for k in gone]
    assert len(t) > 2, "no unplugged ticks logged"
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    span = t[-1] - t[0]
    rate = (len(t) - 1) / span
    assert span > 1.0 and rate > 0.25 * RATE_HZ, (rate, span)  # loaded machines: 1/4
    assert max(gaps) < 1.0, max(gaps)  # the old code froze ~4.6 s in one tick
    # the component went on: HEARTBEATs while unplugged
    a, b = res["unplugged_window"]
    assert any(a <= h <= b for h in gcs.heartbeats)
    # back: reading the servos again, held in FAULT (not resuming HOLD_BODY by itself)
    back = [k for k in ticks if k["t"] >= t_b]
    assert len(back) > 20, len(back)
    assert {k["mode"] for k in back} == {"FAULT"}, {k["mode"] for k in back}
    assert all(k["th_meas"] is not None for k in back)
    print(
        json.dumps(
            {
                "unplug_to_fault_statustext_s": round(t_fault - t_unplug, 4),
                "loop_rate_unplugged_hz": round(rate, 1),
                "max_tick_gap_unplugged_ms": round(1e3 * max(gaps), 1),
            }
        )
    )


class _Texts:
    """Stands in for the ArmComponent: records the STATUSTEXTs the service sends."""

    def __init__(self) -> None:
        self.texts: list[str] = []
        self.missed_at_fault: int | None = None
        self.svc = None

    def statustext(self, text, *a, **k):
        self.texts.append(text)
        if text.startswith("FAULT") and self.missed_at_fault is None:
            self.missed_at_fault = self.svc.stats.servo_errors  # transactions missed so far
        return True

    def service(self, now):
        return None


def test_servos_that_stop_answering_fault_within_three_transactions(tmp_path):
    """The adapter is there, the servos are silent (a cut bus cable): each transaction
    times out; the third missed one is a FAULT with its STATUSTEXT (the old code needed 20)."""
    from companion.config import parse_config
    from companion.service import build_loop, servos_from_config
    from sitl.servos.chain import SimulatedServoChain

    chain = SimulatedServoChain((1, 2, 3)).start()
    try:
        cfg = parse_config({"servos": {"port": chain.port}, "control": {"start_mode": "hold_body"}})
        comp = _Texts()
        svc = build_loop(cfg, servos_from_config(cfg), component=comp, pose_sync=False)
        comp.svc = svc
        svc.start()
        for _ in range(20):
            svc.tick(time.monotonic())
            time.sleep(0.005)
        assert svc.modes.mode.name == "HOLD_BODY"
        before = svc.stats.servo_errors  # a reply lost on a loaded machine is no fault
        for sid in (1, 2, 3):
            chain.inject_no_reply(sid)
        for _ in range(10):
            t0 = time.monotonic()
            svc.tick(time.monotonic())
            assert time.monotonic() - t0 < 0.1  # one transaction's timeout, not more
        assert comp.missed_at_fault is not None, comp.texts
        assert comp.missed_at_fault - before <= 3, (before, comp.missed_at_fault)
        assert any("FAULT" in t and "missed" in t for t in comp.texts), comp.texts
        chain.clear_faults()  # answering again: held, still in FAULT until cleared
        for _ in range(20):
            svc.tick(time.monotonic())
        assert svc.modes.mode.name == "FAULT" and svc.stats.consecutive_servo_errors == 0
        svc.close()
    finally:
        chain.close()
