"""A minimal stand-in for ``companion.log_writer`` (helper io writes the real one to the
interface in LOGWRITER_API.md): used only until that module exists.

``ensure_log_writer()`` installs it as ``companion.log_writer`` when the real module is absent;
a test's subprocess does the same with ``python -c "import tests.companion._log_writer_standin
as s; s.ensure_log_writer(); ..."``.
"""

from __future__ import annotations

import queue
import sys
import threading
import types
from collections.abc import Callable
from typing import Any


class LogWriter:
    def __init__(
        self,
        open_sink: Callable[[int], Any],
        *,
        capacity: int = 4096,
        max_bytes: int = 64 * 2**20,
        max_files: int = 5,
        on_event: Callable[[str], None] = lambda _t: None,
    ) -> None:
        self._open = open_sink
        self._q: queue.Queue[Any] = queue.Queue(capacity)
        self._max_bytes = max_bytes
        self._max_files = max_files
        self._on_event = on_event
        self._dropped = 0
        self._sink = open_sink(0)
        self._index = 0
        self._bytes = 0
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def submit(self, record: Any) -> bool:
        try:
            self._q.put_nowait(record)
            return True
        except queue.Full:
            self._dropped += 1
            return False

    def dropped(self) -> int:
        return self._dropped

    def _run(self) -> None:
        while True:
            rec = self._q.get()
            if rec is None:
                break
            self._bytes += self._sink.write(rec)
            if self._bytes >= self._max_bytes and self._index + 1 < self._max_files:
                self._sink.close()
                self._index += 1
                self._sink = self._open(self._index)
                self._bytes = 0
        self._sink.close()

    def close(self, timeout_s: float = 2.0) -> None:
        self._q.put(None)
        self._th.join(timeout_s)


def ensure_log_writer() -> None:
    try:
        import companion.log_writer  # noqa: F401
    except ImportError:
        mod = types.ModuleType("companion.log_writer")
        mod.LogWriter = LogWriter  # type: ignore[attr-defined]
        sys.modules["companion.log_writer"] = mod
