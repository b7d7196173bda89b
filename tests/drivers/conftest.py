"""Fixtures of the driver tests.

- ``udp_conn``: a MAVLink connection as the companion's (system 1, component 25) listening
  on a free UDP port of 127.0.0.1 (``udp_conn.port.getsockname()[1]``), closed when the
  test ends.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest


@pytest.fixture
def udp_conn() -> Iterator[Any]:
    from drivers.mavlink.link import open_connection

    conn = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=25)
    try:
        yield conn
    finally:
        conn.close()
