"""MAVLink to the autopilot: connection, reader, decode table, autopilot state, TIMESYNC,
assembled by ``link.AutopilotLink`` (see ``link``)."""

from drivers.mavlink.connection import (
    LinkError,
    enable_signing,
    load_signing_key,
    open_connection,
)
from drivers.mavlink.link import AutopilotLink
from drivers.mavlink.reader import MessageReader
from drivers.mavlink.timesync import TimesyncEstimate, TimesyncEstimator

__all__ = [
    "AutopilotLink",
    "LinkError",
    "MessageReader",
    "enable_signing",
    "load_signing_key",
    "open_connection",
    "TimesyncEstimate",
    "TimesyncEstimator",
]
