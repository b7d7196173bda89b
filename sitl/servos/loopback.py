"""A simulated chain on a simulated clock, without a pty: what a lockstep bench hands the
real driver (``drivers.dynamixel.bus.DynamixelBus``) instead of a serial port.

``SimClock(chain)``: ``now()`` is the simulated time (s); ``sleep(dt)`` steps the chain's
physics by dt (in pieces of at most ``step_s``) and moves the clock on. A caller that
steps the chain itself (a world) uses ``advance_to(t)`` to keep the clock with it.

``LoopbackTransport(chain)``: pyserial-like (``write``, ``read``, ``in_waiting``,
``timeout``, ``reset_input_buffer``, ``close``; no ``fileno``). Every instruction written is
executed by the chain at once and its replies are ready to read: a transaction takes no
simulated time (the wire's ~0.1 ms per exchange at 4 Mbaud and the host's latency are left
out). Everything else is the same code as on the pty: the driver's packets, the servos'
control tables and firmware model.
"""

from __future__ import annotations

from typing import Any

from drivers.dynamixel import protocol as p

__all__ = ["LoopbackTransport", "SimClock"]


class SimClock:
    def __init__(self, chain: Any = None, t0_s: float = 1000.0, step_s: float = 0.002) -> None:
        self.chain = chain
        self.t_s = float(t0_s)
        self.step_s = float(step_s)

    def now(self) -> float:
        return self.t_s

    def sleep(self, dt_s: float) -> None:
        end = self.t_s + max(0.0, float(dt_s))
        while self.t_s < end - 1e-12:
            h = min(self.step_s, end - self.t_s)
            if self.chain is not None:
                self.chain.step(h)
            self.t_s += h

    def advance_to(self, t_s: float) -> None:
        self.t_s = max(self.t_s, float(t_s))


class LoopbackTransport:
    def __init__(self, chain: Any) -> None:
        self.chain = chain
        self.timeout: float | None = 0.0
        self._parser = p.StreamParser()
        self._rx = bytearray()
        self.closed = False

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def write(self, data: bytes) -> int:
        if self.closed:
            raise OSError("loopback transport closed")
        self._parser.feed(bytes(data))
        while (item := self._parser.pop()) is not None:
            if isinstance(item, p.Packet) and not item.is_status:
                self._rx += self.chain.answer(item)
        return len(data)

    def read(self, n: int = 1) -> bytes:
        out = bytes(self._rx[:n])
        del self._rx[:n]
        return out

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True
