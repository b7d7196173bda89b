"""The touch phase of a real-SITL flight, and its score against the wall's truth.

``press``: with the arm holding a world point (HOLD_WORLD), the servo process
(``sitl.real.servos --truth-url``) places a wall ``ahead_m`` beyond the true plate along the
drone's true heading (``sitl.real.wall``); the ground station sends ARM_TOUCH through the
autopilot along that direction (world NED: the autopilot's local frame has the truth's
axes), ``force_n`` for ``seconds``, and pumps the link until the companion says the touch
is done (or has let go); the wall is then removed.

``score_press`` (from the THETA_CSV's contact columns and the companion's tick-log events,
all on the host's monotonic clock): ``detect_latency_ms`` (the first truth contact → the
companion's "touch: contact" event), over the first contact (gaps under 0.2 s joined)
after its first ``SETTLE_S`` and before its last 0.1 s: ``force_rmse_n`` and
``force_mean_n`` of the pressing force (the wall's normal force) against ``set_force_n``,
``force_peak_n``; ``contact_peak_n`` over the whole contact; ``slip_rmse_m``, the true
plate's motion along the wall about where it first touched.
"""

from __future__ import annotations

import json
import math
import select
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["press", "score_press", "SETTLE_S", "WallError"]

SETTLE_S = 0.5  # the contact's first half second is the approach's transient


class WallError(RuntimeError):
    pass


def _ask(servos: subprocess.Popen[str], request: dict[str, Any], timeout_s: float = 5.0) -> Any:
    assert servos.stdin is not None and servos.stdout is not None
    servos.stdin.write(json.dumps(request) + "\n")
    servos.stdin.flush()
    ready, _, _ = select.select([servos.stdout], [], [], timeout_s)
    line = servos.stdout.readline() if ready else ""
    answer = json.loads(line or '{"error": "no answer from the servo process"}')
    if "error" in answer:
        raise WallError(f"the wall: {answer['error']}")
    return answer["wall"]


def press(
    gcs: Any, servos: subprocess.Popen[str], *, force_n: float, seconds: float,
    ahead_m: float, wall: dict[str, float], arm_compid: int,
) -> dict[str, Any]:  # fmt: skip
    """Place the wall, touch, wait for the end, remove the wall; what happened."""
    from companion.control.arm_api import ArmCommand, GoalFrame

    placed = _ask(servos, {"wall": {"ahead_m": ahead_m, **wall}})
    d = placed["direction_ned"]
    n_text = len(gcs.state.statustext)
    t0 = time.monotonic()
    r = gcs.command(arm_compid, ArmCommand.TOUCH,
                    [1.0, float(GoalFrame.WORLD_NED), force_n, seconds, *d])  # fmt: skip
    out: dict[str, Any] = {"wall": placed, "touch_result": r.result, "t_sent_s": t0}
    end = t0 + seconds + 20.0
    done = ""
    while r.result == 0 and time.monotonic() < end and not done:
        gcs.pump(0.2)
        for _, _, text in gcs.state.statustext[n_text:]:
            text = text.removeprefix("ARM: ")  # the companion's STATUSTEXT prefix
            if text.startswith(("touch done", "touch let go", "touch ended", "touch: no contact")):
                done = text
        n_text = len(gcs.state.statustext) if not done else n_text
    out["end_text"] = done
    out["texts"] = [t for _, _, t in gcs.state.statustext if "touch" in t][-8:]
    gcs.pump(2.0)  # the retract
    _ask(servos, {"wall": None})
    return out


def _spans(t: np.ndarray, on: np.ndarray) -> list[tuple[int, int]]:
    spans: list[tuple[int, int]] = []
    for k in np.flatnonzero(on > 0.5):
        if spans and t[k] - t[spans[-1][1]] < 0.2:
            spans[-1] = (spans[-1][0], int(k))
        else:
            spans.append((int(k), int(k)))
    return spans


def score_press(
    contact: dict[str, np.ndarray], set_force_n: float, direction_ned: list[float],
    events: list[tuple[float, str]],
) -> dict[str, Any]:  # fmt: skip
    """The figures of the module docstring."""
    t = contact["t_s"]
    d = np.asarray(direction_ned, dtype=float)
    f = np.stack([contact["f_n"], contact["f_e"], contact["f_d"]], axis=1)
    fn = np.nan_to_num(-(f @ d))  # the pressing force: the wall pushes back along −d
    spans = _spans(t, np.nan_to_num(contact["in_contact"]))
    res: dict[str, Any] = {"set_force_n": set_force_n, "contacts": len(spans)}
    t_event = next((te for te, text in events if text.startswith("touch: contact")), None)
    if not spans:
        res["contact_reported"] = t_event is not None
        return res
    i, j = spans[0]
    res["contact_s"] = float(t[j] - t[i])
    res["contact_peak_n"] = float(fn[i : j + 1].max())
    res["detect_latency_ms"] = None if t_event is None else 1e3 * (t_event - float(t[i]))
    sel = np.arange(i, j + 1)
    sel = sel[(t[sel] >= t[i] + SETTLE_S) & (t[sel] <= t[j] - 0.1)]
    if len(sel):
        err = fn[sel] - set_force_n
        res["force_mean_n"] = float(fn[sel].mean())
        res["force_rmse_n"] = float(math.sqrt(float(np.mean(err * err))))
        res["force_peak_n"] = float(fn[sel].max())
        plate = np.stack([contact["plate_n"], contact["plate_e"], contact["plate_d"]], axis=1)
        rel = plate[sel] - plate[i]
        tang = rel - np.outer(rel @ d, d)
        res["slip_rmse_m"] = float(math.sqrt(float(np.mean(np.sum(tang * tang, axis=1)))))
        res["press_s"] = float(t[sel[-1]] - t[sel[0]])
    return res


def read_events(tick_file: Path) -> list[tuple[float, str]]:
    from companion.logs.ticklog import read_ticks

    return [(float(k["t"]), str(k["event"])) for k in read_ticks(tick_file, events=True)
            if "event" in k]  # fmt: skip
