"""Run a command inside a private network namespace with loopback up.

Both SITLs bind 0.0.0.0 on fixed ports (ArduPilot tcp 5760–5763, PX4 udp 14550/14540/18570/
14580): outside a namespace two runs, or another program on the machine, would collide.
``in_private_netns()`` is true in a process started by ``netns_argv`` (it sets
``DELTA_NETNS=1``); ``netns_argv(argv)`` is the command line that runs argv there
(``unshare -n``, needs root or user namespaces).
"""

from __future__ import annotations

import os
import shutil

__all__ = ["NetnsError", "in_private_netns", "netns_argv", "netns_available"]

ENV_FLAG = "DELTA_NETNS"


class NetnsError(RuntimeError):
    pass


def in_private_netns() -> bool:
    return os.environ.get(ENV_FLAG) == "1"


def netns_available() -> bool:
    return shutil.which("unshare") is not None and shutil.which("ip") is not None


def netns_argv(argv: list[str]) -> list[str]:
    """``unshare -n bash -c 'ip link set lo up && exec "$@"' bash argv…`` with DELTA_NETNS=1."""
    if not netns_available():
        raise NetnsError("needs `unshare` (util-linux) and `ip` (iproute2) on PATH")
    return [
        "unshare", "-n", "bash", "-c",
        f'ip link set lo up && export {ENV_FLAG}=1 && exec "$@"', "bash", *argv,
    ]  # fmt: skip
