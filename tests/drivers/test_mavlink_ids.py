"""drivers.mavlink.ids repeats common.xml's numbers: each must be pymavlink's."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as m  # noqa: E402

from drivers.mavlink import ids  # noqa: E402


def test_every_id_is_common_xmls():
    names = [n for n in vars(ids) if n.isupper() and isinstance(getattr(ids, n), int)]
    assert len(names) > 30
    for n in names:
        ref = getattr(m, n if n.startswith("MAV_") else f"MAVLINK_MSG_ID_{n}")
        assert getattr(ids, n) == ref, n
    for n, mid in ids.MSG_IDS.items():
        assert m.mavlink_map[mid].msgname == n
