"""`delta-companion run` refuses a bad signing key file or rates table: exit 2, the field named,
no traceback, and nothing opened — no packet to the servos, no datagram to the autopilot."""

from __future__ import annotations

import socket

import pytest

from companion.config import ConfigError, parse_config
from tests.companion._run_proc import run_once

chain_mod = pytest.importorskip("sitl.servos.chain")


@pytest.fixture(scope="module")
def chain():
    c = chain_mod.SimulatedServoChain((1, 2, 3)).start()
    try:
        yield c
    finally:
        c.close()


@pytest.fixture
def autopilot_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    try:
        yield s
    finally:
        s.close()


def _bad_key_cases(tmp_path):
    short = tmp_path / "short.key"
    short.write_bytes(b"x" * 31)
    folder = tmp_path / "keydir"
    folder.mkdir()
    return {
        "missing": (str(tmp_path / "nope.key"), "no such file"),
        "directory": (str(folder), "is a directory"),
        "31 bytes": (str(short), "32 raw bytes or 64 hex digits"),
    }


def _run(tmp_path, chain, ap, extra: str):
    cfgp = tmp_path / "bad.toml"
    cfgp.write_text(
        f'[servos]\nport = "{chain.port}"\n'
        f'[autopilot]\nurl = "udpout:127.0.0.1:{ap.getsockname()[1]}"\n'
        f'[log]\nfolder = "{tmp_path / "logs"}"\n{extra}'
    )
    return run_once(cfgp, tmp_path, "--duration", "1")


def _nothing_opened(chain, ap):
    assert chain.packets_served == 0  # not one byte to the servos
    with pytest.raises(BlockingIOError):
        ap.recv(65536)  # the autopilot link was never opened (no HEARTBEAT)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["missing", "directory", "31 bytes"])
def test_bad_signing_key_file_exits_2_before_opening_anything(
    tmp_path, chain, autopilot_socket, case
):
    path, why = _bad_key_cases(tmp_path)[case]
    r = _run(tmp_path, chain, autopilot_socket, f'[mavlink]\nsigning_key_file = "{path}"\n')
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    problems = [ln for ln in r.stderr.splitlines() if "mavlink.signing_key_file" in ln]
    assert len(problems) == 1 and why in problems[0], r.stderr
    _nothing_opened(chain, autopilot_socket)


@pytest.mark.slow
def test_unknown_rate_message_exits_2_before_opening_anything(tmp_path, chain, autopilot_socket):
    r = _run(tmp_path, chain, autopilot_socket, "[autopilot.rates_hz]\nATTITUDE_QUATERNON = 100\n")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    problems = [ln for ln in r.stderr.splitlines() if "autopilot.rates_hz" in ln]
    assert len(problems) == 1, r.stderr
    assert "ATTITUDE_QUATERNON: unknown message" in problems[0]
    assert "ATTITUDE_QUATERNION" in problems[0]  # the allowed names are listed
    _nothing_opened(chain, autopilot_socket)


def test_key_file_of_32_bytes_or_64_hex_digits_is_accepted(tmp_path):
    key = bytes(range(32))
    raw, hexf = tmp_path / "raw.key", tmp_path / "hex.key"
    raw.write_bytes(key)
    hexf.write_text(key.hex() + "\n")
    for f in (raw, hexf):
        assert parse_config({"mavlink": {"signing_key_file": str(f)}}).signing_key() == key


def test_every_key_named_in_the_docstring_is_accepted():
    """The module docstring's list of [mavlink] keys is what the loader takes (it listed
    `tlog`, which the loader refused)."""
    import companion.config as c

    doc = c.__doc__ or ""
    start = doc.index("[mavlink]")
    block = doc[start : doc.index("[control]", start)]
    keys = [k.strip() for k in block.replace("[mavlink]", "").replace("\n", " ").split(",")]
    keys = [k for k in keys if k]
    assert "accept_unsigned_telemetry" in keys
    defaults = {f: getattr(c.MavlinkConfig(), f) for f in keys}
    for k, v in defaults.items():
        if k == "signing_key_file":
            continue  # checked above (it must name an existing file)
        try:
            parse_config({"mavlink": {k: list(v) if isinstance(v, tuple) else v}})
        except ConfigError as e:  # pragma: no cover - the failure message
            pytest.fail(f"[mavlink] {k} from the docstring refused: {e}")
