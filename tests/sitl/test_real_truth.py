"""sitl.real.truth: ArduPilot's dataflash truth (SIM2, SIM), read from a log written here in
the dataflash format (FMT records, then SIM2/SIM records as ArduCopter 4.6 writes them)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from sitl.real.truth import TruthError, read_ardupilot_truth

HEAD = b"\xa3\x95"


def _fmt(msg_id: int, name: str, fmt: str, cols: str, payload: str) -> bytes:
    size = 3 + struct.calcsize("<" + payload)  # header, id, then the fields
    return HEAD + struct.pack(
        "<BBB4s16s64s", 128, msg_id, size, name.encode(), fmt.encode(), cols.encode()
    )


def _write_log(path: Path, n: int, *, with_sim: bool = True) -> None:
    out = [_fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", "BB4s16s64s")]
    out.append(
        _fmt(200, "SIM2", "QdddfffffI", "TimeUS,PN,PE,PD,VN,VE,VD,As,ASpdU,UFC", "QdddfffffI")
    )
    out.append(
        _fmt(
            201,
            "SIM",
            "QccCfLLffff",
            "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4",
            "QhhHfiiffff",
        )
    )
    for i in range(n):
        t_us = 1_000_000 + 2500 * i  # 400 Hz
        pn, pe, pd = 0.01 * i, -0.002 * i, -5.0
        out.append(HEAD + struct.pack("<BQdddfffffI", 200, t_us, pn, pe, pd, 0, 0, 0, 0, 1, 0))
        if with_sim and i % 16 == 0:  # 25 Hz
            yaw = 0.001 * i
            q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            out.append(HEAD + struct.pack("<BQhhHfiiffff", 201, t_us, 0, 0, 0, 5.0, 0, 0, *q))
    path.write_bytes(b"".join(out))


def test_reads_sim2_positions_and_sim_quaternions(tmp_path: Path) -> None:
    log = tmp_path / "00000001.BIN"
    _write_log(log, 800)
    tr = read_ardupilot_truth(log)
    assert len(tr.t_pos_s) == 800 and len(tr.t_att_s) == 50
    np.testing.assert_allclose(tr.t_pos_s[:3], [1.0, 1.0025, 1.005])
    p, q = tr.at(np.array([1.0 + 2500e-6 * 100.5]))
    np.testing.assert_allclose(p[0], [1.005, -0.201, -5.0], atol=1e-9)
    yaw = 2 * math.atan2(q[0, 3], q[0, 0])
    assert yaw == pytest.approx(0.1005, abs=1e-4)


def test_a_log_without_sim_says_which_parameters_it_needs(tmp_path: Path) -> None:
    log = tmp_path / "00000002.BIN"
    _write_log(log, 100, with_sim=False)
    with pytest.raises(TruthError, match="LOG_BITMASK 831 and LOG_DISARMED 1"):
        read_ardupilot_truth(log)
