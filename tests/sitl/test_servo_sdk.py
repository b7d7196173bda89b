"""The official ROBOTIS dynamixel-sdk against the simulated chain over a real pty."""

from __future__ import annotations

import multiprocessing as mp
import statistics
import time
from collections.abc import Iterator
from typing import Any

import pytest

dxl = pytest.importorskip("dynamixel_sdk")

BAUD = 1_000_000


def _chain_process(conn: Any) -> None:
    """Child process: one SimulatedServoChain per "new" command; other commands call its
    methods. The SDK busy-waits holding the GIL, so the simulator gets its own interpreter,
    as a real servo has its own microcontroller."""
    from sitl.servos import SimulatedServoChain

    chain = None
    while True:
        cmd, args = conn.recv()
        if cmd == "quit":
            break
        if cmd == "new":
            if chain is not None:
                chain.close()
            chain = SimulatedServoChain([1, 2, 3], baudrate=BAUD).start()
            conn.send(chain.port)
        else:
            assert chain is not None
            conn.send(getattr(chain, cmd)(*args))
    if chain is not None:
        chain.close()


class RemoteChain:
    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.port = self.call("new")

    def call(self, cmd: str, *args: Any) -> Any:
        self.conn.send((cmd, args))
        return self.conn.recv()

    def inject_hardware_alarm(self, servo_id: int, bits: int) -> None:
        self.call("inject_hardware_alarm", servo_id, bits)


@pytest.fixture(scope="module")
def chain_conn() -> Iterator[Any]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_chain_process, args=(child,), daemon=True)
    proc.start()
    try:
        yield parent
    finally:
        try:
            parent.send(("quit", ()))
        except OSError:
            pass
        proc.join(timeout=5)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=5)


@pytest.fixture
def chain(chain_conn: Any) -> RemoteChain:
    return RemoteChain(chain_conn)  # a fresh chain (new pty) for every test


@pytest.fixture
def sdk(chain: RemoteChain):  # type: ignore[no-untyped-def]
    # the SDK's own default timeouts (LATENCY_TIMER 16: 2 × 16 + 2 ms + bytes), as a user
    # runs it against a real bus
    port = dxl.PortHandler(chain.port)
    assert port.setBaudRate(BAUD)
    try:
        yield port, dxl.PacketHandler(2.0)
    finally:
        port.closePort()


def test_ping_returns_model_1030(sdk) -> None:  # type: ignore[no-untyped-def]
    port, ph = sdk
    for sid in (1, 2, 3):
        model, result, error = ph.ping(port, sid)
        assert (model, result, error) == (1030, dxl.COMM_SUCCESS, 0)
    _, result, _ = ph.ping(port, 9)
    assert result == dxl.COMM_RX_TIMEOUT
    found, result = ph.broadcastPing(port)
    assert result == dxl.COMM_SUCCESS and sorted(found) == [1, 2, 3]
    assert all(v[0] == 1030 for v in found.values())


def test_torque_enable_and_eeprom_lock(sdk, chain) -> None:  # type: ignore[no-untyped-def]
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 1, 11, 1) == (dxl.COMM_SUCCESS, 0)  # mode while torque off
    assert ph.write1ByteTxRx(port, 1, 11, 3) == (dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (dxl.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, 64) == (1, dxl.COMM_SUCCESS, 0)
    # as on a real XM430: EEPROM (Operating Mode) is locked while torque is on → Access Error
    result, error = ph.write1ByteTxRx(port, 1, 11, 1)
    assert result == dxl.COMM_SUCCESS and error == 7
    assert ph.read1ByteTxRx(port, 1, 11) == (3, dxl.COMM_SUCCESS, 0)
    # out-of-range value → Data Range Error; read-only field → Access Error
    assert ph.write1ByteTxRx(port, 2, 64, 5)[1] == 4
    assert ph.write2ByteTxRx(port, 2, 126, 5)[1] == 7
    # a 2-byte write to a 4-byte field → Data Length Error
    assert ph.write2ByteTxRx(port, 2, 116, 5)[1] == 5


def test_sync_write_then_sync_read_positions(sdk, chain) -> None:  # type: ignore[no-untyped-def]
    port, ph = sdk
    goals = {1: 1800, 2: 2048, 3: 2300}
    gsw = dxl.GroupSyncWrite(port, ph, 116, 4)
    for sid, g in goals.items():
        assert ph.write1ByteTxRx(port, sid, 64, 1) == (dxl.COMM_SUCCESS, 0)
        gsw.addParam(sid, list(g.to_bytes(4, "little")))
    assert gsw.txPacket() == dxl.COMM_SUCCESS
    gsr_goal = dxl.GroupSyncRead(port, ph, 116, 4)
    gsr = dxl.GroupSyncRead(port, ph, 132, 4)
    for sid in goals:
        gsr.addParam(sid)
        gsr_goal.addParam(sid)
    assert gsr_goal.txRxPacket() == dxl.COMM_SUCCESS
    assert {sid: gsr_goal.getData(sid, 116, 4) for sid in goals} == goals
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        assert gsr.txRxPacket() == dxl.COMM_SUCCESS
        present = {sid: gsr.getData(sid, 132, 4) for sid in goals}
        if all(abs(present[s] - goals[s]) <= 3 for s in goals):
            break
        time.sleep(0.05)
    assert all(abs(present[s] - goals[s]) <= 3 for s in goals), present
    assert gsr.fastSyncRead() == dxl.COMM_SUCCESS  # FAST_SYNC_READ (0x8A) too
    assert all(abs(gsr.getData(s, 132, 4) - goals[s]) <= 3 for s in goals)


def test_hardware_error_field_and_alert_bit(sdk, chain) -> None:  # type: ignore[no-untyped-def]
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (dxl.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 70) == (0, dxl.COMM_SUCCESS, 0)
    chain.inject_hardware_alarm(2, 0x20 | 0x04)  # overload + overheating
    value, result, error = ph.read1ByteTxRx(port, 2, 70)
    assert result == dxl.COMM_SUCCESS and value == 0x24 and error & 0x80
    assert "Hardware error" in ph.getRxPacketError(error)
    assert ph.read1ByteTxRx(port, 2, 64)[0] == 0  # Shutdown(63) default 0x34 cut the torque
    assert ph.write1ByteTxRx(port, 2, 64, 1)[1] & 0x7F == 1  # only a REBOOT re-enables
    assert ph.ping(port, 1)[2] == 0  # the other servos are fine
    assert ph.reboot(port, 2)[0] == dxl.COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 2, 70) == (0, dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (dxl.COMM_SUCCESS, 0)


def test_bulk_read_write_and_reg_write_action(sdk, chain) -> None:  # type: ignore[no-untyped-def]
    port, ph = sdk
    bw = dxl.GroupBulkWrite(port, ph)
    bw.addParam(1, 65, 1, [1])  # LED
    bw.addParam(3, 84, 2, [0x20, 0x03])  # Position P Gain 800
    assert bw.txPacket() == dxl.COMM_SUCCESS
    br = dxl.GroupBulkRead(port, ph)
    br.addParam(1, 65, 1)
    br.addParam(3, 84, 2)
    assert br.txRxPacket() == dxl.COMM_SUCCESS
    assert br.getData(1, 65, 1) == 1 and br.getData(3, 84, 2) == 800
    assert ph.regWriteTxRx(port, 2, 65, 1, [1]) == (dxl.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 69)[0] == 1 and ph.read1ByteTxRx(port, 2, 65)[0] == 0
    assert ph.action(port, 2) == dxl.COMM_SUCCESS
    time.sleep(0.01)  # the SDK does not wait for ACTION's status packet: let it land, then
    port.clearPort()  # drop it (a real XM430 answers a unicast ACTION too)
    assert ph.read1ByteTxRx(port, 2, 65)[0] == 1


def test_status_return_level_and_return_delay(sdk, chain) -> None:  # type: ignore[no-untyped-def]
    port, ph = sdk
    # Status Return Level 1: reply to PING and READ only (this write already gets none)
    assert ph.write1ByteTxRx(port, 3, 68, 1)[0] == dxl.COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 3, 68) == (1, dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 3, 65, 1)[0] == dxl.COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 3, 65) == (1, dxl.COMM_SUCCESS, 0)  # ...but it was applied

    # Return Delay Time: 250 × 2 µs = 500 µs before the reply, honoured by the pacing
    def median_read_s() -> float:
        ts = []
        for _ in range(25):
            t0 = time.perf_counter()
            assert ph.read1ByteTxRx(port, 1, 9)[1] == dxl.COMM_SUCCESS
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts)

    # a shared machine can hide 0.5 ms in one burst of reads: up to three tries, each with
    # the delay on and then off; a chain that ignores the delay never shows the difference
    tries = []
    for _ in range(3):
        assert ph.write1ByteTxRx(port, 1, 9, 250) == (dxl.COMM_SUCCESS, 0)
        slow = median_read_s()
        assert ph.write1ByteTxRx(port, 1, 9, 0) == (dxl.COMM_SUCCESS, 0)
        fast = median_read_s()
        tries.append((slow, fast))
        if slow - fast > 0.0003:
            break
    assert max(sl - fa for sl, fa in tries) > 0.0003, tries
