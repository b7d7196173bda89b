"""A chain of simulated XM430 servos behind a pseudo-terminal, as on a real half-duplex bus.

``SimulatedServoChain(ids, baudrate=...)`` creates the servos; ``start()`` opens a pty (raw
mode; ``.port`` is the slave path, open it like /dev/ttyUSB0) and serves Protocol 2.0
packets in a thread blocked in ``select`` — or, with ``start(serve=False)``, from the
caller's own loop (``fileno()``, ``serve_readable()``, ``next_write_s()``, ``write_due(now)``:
the world does this, one thread, no GIL hand-over per packet). Physics either runs in its own
thread stepped by the clock (``start(run_physics=True)``, the default) or is stepped by the
caller with ``step(dt_s)`` (a one-process world). Replies are paced as on the wire: an
instruction has fully arrived ``n × 10 / baud`` after its first byte, each servo answers
after its Return Delay Time, in turn, and a packet is written when its last byte would have
been sent (served from the caller, the replies to one instruction go out together when the
last one is through, as a USB adapter delivers them in one chunk).

Servos: ``motors`` gives each servo its own ``MotorParams`` (id order; e.g. from
``model.draw_motor_params``); without it every servo has its model's datasheet figures.

Load: ``load_torque_fn(positions_rad, velocities_rad_s, accelerations_rad_s2)`` returns the
torque (N·m) each servo must supply to the arm (its inverse dynamics), servo frame, in id
order; the servo's net torque is τ_motor − τ_load. Accelerations are those of the previous
step (explicit coupling; stable while the arm's reflected inertia stays below the servos').

Faults: ``inject_no_reply``, ``inject_corrupt_reply``, ``inject_hardware_alarm``,
``unplug`` (closes the pty: the client sees the port vanish), ``replug`` (a new pty, new
``.port``), ``clear_faults``. ``link_path`` keeps a symlink to the current pty (removed while
unplugged), like /dev/serial/by-id/…: a driver configured with it reconnects after a replug.

Over 600 lines, one job: the bus as a client meets it (its pty, the wire's pacing, every
Protocol 2.0 instruction executed against the control tables, the faults); the servos'
physics and firmware loop (``model``), the register map (``drivers.dynamixel.control_table``)
and the packets (``drivers.dynamixel.protocol``) live in their own files.
"""

from __future__ import annotations

import math
import operator
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence

from drivers.dynamixel import protocol as p
from drivers.dynamixel.control_table import MODEL_XM430_W210, XM430

from .model import MotorParams, ServoModel

__all__ = ["SimulatedServoChain", "LoadTorqueFn", "substep_count"]

# a catch-up lets the packet server in at least this often (s of its own run time): a reply
# then waits about this long per GIL hand-over, as a real servo's never waits at all
_YIELD_EVERY_S = 0.5e-3

_THETA = operator.attrgetter("theta_rad")
_OMEGA = operator.attrgetter("omega_rad_s")
_ALPHA = operator.attrgetter("alpha_rad_s2")
LoadTorqueFn = Callable[[Sequence[float], Sequence[float], Sequence[float]], Sequence[float]]
_MAX_SUBSTEP_S = 0.5e-3


def substep_count(dt_s: float) -> int:
    """How many equal sub-steps (each ≤ 0.5 ms) ``SimulatedServoChain.step(dt_s)`` takes."""
    return max(1, math.ceil(dt_s / _MAX_SUBSTEP_S - 1e-9))


# Up to this many substeps (a 2 ms world step is 4) run under one lock without yielding; a
# longer catch-up yields between substeps so the packet server is not held up.
_SUBSTEPS_UNDER_ONE_LOCK = 4


class SimulatedServoChain:
    def __init__(
        self,
        ids: Iterable[int] = (1, 2, 3),
        *,
        baudrate: int = 4_000_000,
        model_number: int = MODEL_XM430_W210,
        clock: Callable[[], float] = time.monotonic,
        load_torque_fn: LoadTorqueFn | None = None,
        initial_positions_rad: Sequence[float] | None = None,
        physics_period_s: float = 1e-3,
        link_path: str | None = None,
        motors: Sequence[MotorParams] | None = None,
    ) -> None:
        self.ids = tuple(int(i) for i in ids)
        if len(set(self.ids)) != len(self.ids) or not all(0 <= i <= 252 for i in self.ids):
            raise ValueError(f"ids must be distinct, 0..252: {self.ids}")
        self.baudrate = int(baudrate)
        if not 9600 <= self.baudrate <= 10_500_000:
            raise ValueError(
                f"baudrate must be 9600..10500000 (XM430: 9600 to 4.5M), got {baudrate}"
            )
        self.byte_s = 10.0 / self.baudrate
        self.clock = clock
        self.load_torque_fn = load_torque_fn
        self.physics_period_s = physics_period_s
        init = (
            list(initial_positions_rad)
            if initial_positions_rad is not None
            else [math.pi] * len(self.ids)
        )
        if motors is not None and len(motors) != len(self.ids):
            raise ValueError(
                f"motors: one MotorParams per servo ({len(self.ids)}), got {len(motors)}"
            )
        self.servos = {
            sid: ServoModel(
                sid,
                model_number=model_number,
                initial_position_rad=init[k],
                motor=motors[k] if motors is not None else None,
            )
            for k, sid in enumerate(self.ids)
        }
        self._ordered = [self.servos[i] for i in self.ids]  # id order (the models persist)
        self.lock = threading.RLock()
        self.port: str | None = None
        self.link_path = link_path
        self._master: int | None = None
        self._slave: int | None = None
        self._wake_r, self._wake_w = -1, -1
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._parser = p.StreamParser()
        self._line_free_t = 0.0
        self._last_rx_s = clock()
        self._no_reply: dict[int, int | None] = {}
        self._corrupt: dict[int, int] = {}
        self.packets_served = 0
        self.replugged = threading.Event()
        self._started = False
        self.serves_in_caller = False  # start(serve=False): the caller serves the pty
        self._pending: deque[tuple[float, bytes]] = deque()  # (monotonic due time, packet)
        self._read_pause_until = 0.0
        self._unpublished = False  # stepped since the Present* fields were last written

    # ---- lifecycle -------------------------------------------------------------------

    def _open_pty(self) -> None:
        link = self.link_path
        if link is not None and os.path.lexists(link) and not os.path.islink(link):
            raise FileExistsError(f"link path {link} exists and is not a symlink: not replacing it")
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.port = os.ttyname(slave)
        self._parser.clear()
        if self.link_path is not None:  # a stable name, as udev's /dev/serial/by-id/ link
            tmp = f"{self.link_path}.{os.getpid()}.tmp"
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.port, tmp)
            os.replace(tmp, self.link_path)

    def _remove_link(self) -> None:
        if self.link_path is not None:
            try:
                os.unlink(self.link_path)
            except FileNotFoundError:
                pass

    def start(self, *, run_physics: bool = True, serve: bool = True) -> SimulatedServoChain:
        """Open the pty and start serving. ``serve=False``: no server thread; the caller
        selects on ``fileno()``, calls ``serve_readable()`` when it is readable and
        ``write_due(now)`` at ``next_write_s()`` (a one-thread world: no GIL hand-overs)."""
        if self._started:
            return self
        self._stop.clear()
        self._wake_r, self._wake_w = os.pipe()
        try:
            self._open_pty()
        except OSError:
            os.close(self._wake_r)
            os.close(self._wake_w)
            self._wake_r = self._wake_w = -1
            raise
        self.serves_in_caller = not serve
        if serve:
            t = threading.Thread(target=self._serve, name="servo-chain-pty", daemon=True)
            self._threads.append(t)
        if run_physics:
            self._threads.append(
                threading.Thread(target=self._physics, name="servo-chain-physics", daemon=True)
            )
        for th in self._threads:
            th.start()
        self._started = True
        return self

    def close(self) -> None:
        self._started = False
        self._pending.clear()
        self._stop.set()
        self._wake()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads = []
        self._close_pty()
        self._remove_link()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> SimulatedServoChain:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def _close_pty(self) -> None:
        with self.lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None

    # ---- faults ----------------------------------------------------------------------

    def inject_no_reply(self, servo_id: int, count: int | None = None) -> None:
        """The servo ignores the next ``count`` packets addressed to it (None: until cleared)."""
        with self.lock:
            self._no_reply[servo_id] = count

    def inject_corrupt_reply(self, servo_id: int, count: int = 1) -> None:
        """The servo's next ``count`` replies carry a bad CRC."""
        with self.lock:
            self._corrupt[servo_id] = count

    def inject_hardware_alarm(self, servo_id: int, bits: int) -> None:
        """Latch Hardware Error Status bits (alert bit on every reply; Shutdown bits cut
        torque); REBOOT clears them."""
        with self.lock:
            self.servos[servo_id].raise_alarm(int(bits))

    def clear_faults(self) -> None:
        with self.lock:
            self._no_reply.clear()
            self._corrupt.clear()

    def unplug(self) -> None:
        """Close the pty as if the USB adapter had been pulled (the link goes too)."""
        self._close_pty()
        self._remove_link()
        self._wake()

    def replug(self) -> str:
        """A new pty (a new path, as a re-enumerated adapter; ``link_path``, if given, now
        points at it); returns ``.port``."""
        with self.lock:
            self._close_pty()
            self._open_pty()
        self._wake()
        assert self.port is not None
        return self.port

    # ---- physics ---------------------------------------------------------------------

    def true_positions_rad(self) -> tuple[float, ...]:
        """Unquantised servo-frame shaft angles, id order."""
        with self.lock:
            return tuple(self.servos[i].theta_rad for i in self.ids)

    def true_velocities_rad_s(self) -> tuple[float, ...]:
        with self.lock:
            return tuple(self.servos[i].omega_rad_s for i in self.ids)

    def step(self, dt_s: float) -> None:
        """Advance every servo by dt_s (subdivided into ≤ 0.5 ms steps)."""
        if dt_s <= 0:
            return
        n = substep_count(dt_s)
        h = dt_s / n
        servos = self._ordered
        if n <= _SUBSTEPS_UNDER_ONE_LOCK:
            # The normal step of a world (2 ms: 4 substeps, ~0.1 ms of CPU): one lock for all
            # of it and no GIL hand-over between substeps. ``time.sleep(0)`` costs ~30 µs of
            # CPU and ~90 µs of wall time each (a timer-slack sleep and two context switches):
            # at 4 per step it was a fifth of a world's CPU. Same arithmetic, same order.
            load_fn = self.load_torque_fn
            with self.lock:
                self._check_watchdog()
                for s in servos:
                    s.config()  # table changes since the last step (instructions, pokes)
                for _ in range(n):
                    if load_fn is not None:
                        loads = load_fn(
                            list(map(_THETA, servos)),
                            list(map(_OMEGA, servos)),
                            list(map(_ALPHA, servos)),
                        )
                        for s, tau in zip(servos, loads, strict=True):
                            # the settings decoded once per step (under the lock nobody
                            # else writes the tables; an alarm raised in a substep forces
                            # a fresh decode)
                            s.step_with(s.decoded_config(), h, float(tau))
                    else:
                        for s in servos:
                            s.step_with(s.decoded_config(), h, 0.0)
                # Present* are written when next looked at (``_publish_pending``: before any
                # instruction is executed, or present_ticks/field): the same bytes as at
                # the end of this step, since nothing moves in between.
                self._unpublished = True
            return
        with self.lock:
            self._check_watchdog()
        t_yield = time.perf_counter()
        for k in range(n):
            # the lock is taken per substep, not for the whole step: a catch-up after the
            # physics thread was starved (up to 100 substeps, milliseconds of CPU) must not
            # hold up the packet server, whose replies a real servo sends regardless
            last = k == n - 1
            with self.lock:
                if self.load_torque_fn is not None:
                    loads = self.load_torque_fn(
                        [s.theta_rad for s in servos],
                        [s.omega_rad_s for s in servos],
                        [s.alpha_rad_s2 for s in servos],
                    )
                else:
                    loads = (0.0,) * len(servos)
                for s, tau in zip(servos, loads, strict=True):
                    s.step(h, float(tau))
                due = n > 1 and time.perf_counter() - t_yield >= _YIELD_EVERY_S
                if last or due or k % 4 == 3:  # Present* fresh to ≤ 2 ms even in a catch-up
                    for s in servos:
                        s.publish()
                    self._unpublished = False
            if n > 1 and (last or due):
                # drop the GIL, the Present* fresh: the server thread, woken by the release of
                # the lock (or waiting for the GIL), gets in now instead of after the whole
                # catch-up (releasing and at once re-taking the lock would starve it). Every
                # _YIELD_EVERY_S of the catch-up's time, not every substep: on a loaded host
                # each yield can cost a time slice, and a catch-up of dozens fell behind
                # real time; nor every few substeps, whose cost depends on the arm's load.
                time.sleep(0)
                t_yield = time.perf_counter()

    def _publish_pending(self) -> None:
        """Write the Present* fields of the last step if they are not yet (call holding the
        lock)."""
        if self._unpublished:
            self._unpublished = False
            for s in self._ordered:
                s.publish()

    def _check_watchdog(self) -> None:
        now = self.clock()
        for s in self.servos.values():
            wd = int.from_bytes(s.table[98:99], "little", signed=True)
            if wd > 0 and s.torque_enabled and now - self._last_rx_s > wd * 0.020:
                s.watchdog_expired()

    def _physics(self) -> None:
        last = self.clock()
        while not self._stop.is_set():
            time.sleep(self.physics_period_s)
            now = self.clock()
            dt = now - last
            last = now
            self.step(min(dt, 0.05))

    # ---- packet server ---------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            master = self._master
            fds = [self._wake_r] + ([master] if master is not None else [])
            try:
                r, _, _ = select.select(fds, [], [], 0.5)
            except (OSError, ValueError):
                time.sleep(0.01)
                continue
            if self._wake_r in r:
                try:
                    os.read(self._wake_r, 64)
                except OSError:
                    pass
            if master is None or master not in r:
                continue
            if not self._read_from(master):
                time.sleep(0.005)

    def _read_from(self, master: int) -> bool:
        """Read what has arrived on the pty and handle every complete packet in it; False
        after a read error (the caller naps: an unplugged pty reads as an error)."""
        try:
            data = os.read(master, 4096)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        t_rx = time.monotonic()
        self._parser.feed(data)
        while (item := self._parser.pop()) is not None:
            self._handle(item, t_rx)
        return True

    # ---- serving from the caller's loop (start(serve=False)) ---------------------------

    def fileno(self) -> int | None:
        """The pty master to select on for reading (None while unplugged or pausing after
        a read error)."""
        if self._read_pause_until and time.monotonic() < self._read_pause_until:
            return None
        return self._master

    def serve_readable(self) -> None:
        """Read what has arrived on the pty and handle it (replies are queued at their wire
        times: ``next_write_s``/``write_due``)."""
        master = self._master
        if master is not None and not self._read_from(master):
            self._read_pause_until = time.monotonic() + 0.005  # as the server thread's nap

    def next_write_s(self) -> float | None:
        """Monotonic time the next queued reply is due (None: nothing queued)."""
        pending = self._pending
        return pending[0][0] if pending else None

    def write_due(self, now_s: float) -> None:
        """Write the queued replies due by now_s (a packet goes out when its last byte would
        have been sent, as from the server thread)."""
        pending = self._pending
        while pending and pending[0][0] <= now_s:
            self._write(pending.popleft()[1])

    def _send_at(self, t: float, packet: bytes) -> None:
        if self.serves_in_caller:
            self._pending.append((t, packet))
            return
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self._write(packet)

    def _write(self, packet: bytes) -> None:
        """The packet onto the pty, if it is plugged in; lost, as on a wire, if the other
        side has gone."""
        master = self._master
        if master is None:
            return
        try:
            os.write(master, packet)
        except OSError:
            pass

    def _take_no_reply(self, sid: int) -> bool:
        if sid not in self._no_reply:
            return False
        c = self._no_reply[sid]
        if c is not None:
            if c <= 1:
                del self._no_reply[sid]
            else:
                self._no_reply[sid] = c - 1
        return True

    def _maybe_corrupt(self, sid: int, pkt: bytes) -> bytes:
        c = self._corrupt.get(sid, 0)
        if c <= 0:
            return pkt
        if c == 1:
            del self._corrupt[sid]
        else:
            self._corrupt[sid] = c - 1
        return pkt[:-1] + bytes((pkt[-1] ^ 0x5A,))

    def _handle(self, item: p.Packet | p.CorruptFrame, t_rx: float) -> None:
        if isinstance(item, p.CorruptFrame):
            with self.lock:
                s = self.servos.get(item.servo_id)
                if s is None or self._take_no_reply(item.servo_id):
                    return
                reply = p.encode_status(s.servo_id, p.StatusError.CRC | s.error_byte)
                rdt = s.return_delay_s
            t0 = max(t_rx, self._line_free_t) + rdt
            self._line_free_t = t0 + len(reply) * self.byte_s
            self._send_at(self._line_free_t, reply)
            return
        if item.is_status:
            return  # another master's status packet: not for us
        wire_end = max(t_rx, self._line_free_t) + (10 + len(item.params)) * self.byte_s
        replies: list[tuple[float, bytes]] = []  # (return delay before it, packet)
        with self.lock:
            self._last_rx_s = self.clock()
            self.packets_served += 1
            replies = self._execute(item)
        self._line_free_t = wire_end
        if self.serves_in_caller and len(replies) > 1:
            # The servos' replies to one instruction go out in one write when the last of
            # them would be through (as a USB adapter hands them over in one chunk): the
            # transaction completes at the same time, with one write and one wake-up.
            for rdt, pkt in replies:
                self._line_free_t = (self._line_free_t + rdt) + len(pkt) * self.byte_s
            self._send_at(self._line_free_t, b"".join(pkt for _, pkt in replies))
            return
        for rdt, pkt in replies:
            t0 = self._line_free_t + rdt
            self._line_free_t = t0 + len(pkt) * self.byte_s
            self._send_at(self._line_free_t, pkt)

    def answer(self, pkt: p.Packet) -> bytes:
        """The servos' replies to one instruction packet at once, no wire time (a chain
        stepped by its caller on a simulated clock: ``sitl.servos.loopback``)."""
        with self.lock:
            self._last_rx_s = self.clock()
            self.packets_served += 1
            return b"".join(pkt for _, pkt in self._execute(pkt))

    def _status(self, s: ServoModel, err: int, params: bytes = b"") -> tuple[float, bytes]:
        pkt = p.encode_status(s.servo_id, (err & 0x7F) | s.error_byte, params)
        return s.return_delay_s, self._maybe_corrupt(s.servo_id, pkt)

    def _targets(self, sid: int) -> list[ServoModel]:
        if sid == p.BROADCAST_ID:
            return [self.servos[i] for i in sorted(self.ids) if not self._take_no_reply(i)]
        s = self.servos.get(sid)
        if s is None or self._take_no_reply(sid):
            return []
        return [s]

    def _execute(self, pkt: p.Packet) -> list[tuple[float, bytes]]:
        self._publish_pending()  # every instruction sees the Present* of the last step
        ins, sid, prm = pkt.instruction, pkt.servo_id, pkt.params
        out: list[tuple[float, bytes]] = []
        s: ServoModel | None
        bc = sid == p.BROADCAST_ID
        if ins == p.Instruction.PING:
            for s in self._targets(sid):
                out.append(self._status(s, 0, bytes(s.table[0:2]) + bytes((s.table[6],))))
            return out
        if ins in (p.Instruction.READ, p.Instruction.WRITE, p.Instruction.REG_WRITE):
            if len(prm) < (4 if ins == p.Instruction.READ else 3):
                for s in self._targets(sid):
                    out.append(self._status(s, p.StatusError.DATA_LENGTH))
                return [] if bc else out
            addr = prm[0] | (prm[1] << 8)
            for s in self._targets(sid):
                if ins == p.Instruction.READ:
                    n = prm[2] | (prm[3] << 8)
                    err, data = s.read(addr, n)
                    if not bc and s.status_return_level >= 1:
                        out.append(self._status(s, err, data))
                elif ins == p.Instruction.WRITE:
                    err = s.write(addr, prm[2:])
                    if not bc and s.status_return_level >= 2:
                        out.append(self._status(s, err))
                else:
                    err = s.check_write(addr, prm[2:])
                    if not err:
                        s.registered = (addr, bytes(prm[2:]))
                        s.table[69] = 1
                    if not bc and s.status_return_level >= 2:
                        out.append(self._status(s, err))
            return out
        if ins == p.Instruction.ACTION:
            for s in self._targets(sid):
                err = 0
                if s.registered is None:
                    err = p.StatusError.INSTRUCTION
                else:
                    err = s.write(*s.registered)
                    s.registered = None
                    s.table[69] = 0
                if not bc and s.status_return_level >= 2:
                    out.append(self._status(s, err))
            return out
        if ins in (p.Instruction.REBOOT, p.Instruction.FACTORY_RESET, p.Instruction.CLEAR):
            for s in self._targets(sid):
                if not bc and s.status_return_level >= 2:
                    out.append(self._status(s, 0))
                if ins == p.Instruction.REBOOT:
                    s.reboot()
                elif ins == p.Instruction.FACTORY_RESET:
                    s.factory_reset(prm[0] if prm else 0xFF)
            return out
        if ins in (p.Instruction.SYNC_READ, p.Instruction.FAST_SYNC_READ):
            if not bc or len(prm) < 5:
                return []
            addr, n = prm[0] | (prm[1] << 8), prm[2] | (prm[3] << 8)
            entries = []
            for i in prm[4:]:
                s = self.servos.get(i)
                if s is None or self._take_no_reply(i):
                    if ins == p.Instruction.FAST_SYNC_READ:
                        return []  # the chain breaks: no combined reply
                    continue
                if s.status_return_level < 1:
                    continue
                err, data = s.read(addr, n)
                if ins == p.Instruction.SYNC_READ:
                    out.append(self._status(s, err, data))
                else:
                    entries.append((s, (err & 0x7F) | s.error_byte, data if not err else bytes(n)))
            if entries:
                pk = p.encode_fast_sync_status([(s.servo_id, e, d) for s, e, d in entries])
                pk = self._maybe_corrupt(entries[0][0].servo_id, pk)
                out.append((entries[0][0].return_delay_s, pk))
            return out
        if ins == p.Instruction.SYNC_WRITE:
            if not bc or len(prm) < 4:
                return []
            addr, n = prm[0] | (prm[1] << 8), prm[2] | (prm[3] << 8)
            k = 4
            while k + 1 + n <= len(prm):
                i = prm[k]
                s = self.servos.get(i)
                if s is not None and not self._take_no_reply(i):
                    s.write(addr, prm[k + 1 : k + 1 + n])
                k += 1 + n
            return []
        if ins == p.Instruction.BULK_READ:
            if not bc:
                return []
            for i, addr, n, _ in _bulk_records(prm, with_data=False):
                s = self.servos.get(i)
                if s is None or self._take_no_reply(i) or s.status_return_level < 1:
                    continue
                err, data = s.read(addr, n)
                out.append(self._status(s, err, data))
            return out
        if ins == p.Instruction.BULK_WRITE:
            if not bc:
                return []
            for i, addr, _, data in _bulk_records(prm, with_data=True):
                s = self.servos.get(i)
                if s is not None and not self._take_no_reply(i):
                    s.write(addr, data)
            return []
        for s in self._targets(sid):
            if not bc:
                out.append(self._status(s, p.StatusError.INSTRUCTION))
        return out

    # ---- conveniences for tests and the world ----------------------------------------

    def present_ticks(self) -> tuple[int, ...]:
        with self.lock:
            self._publish_pending()
            return tuple(
                int.from_bytes(self.servos[i].table[132:136], "little", signed=True)
                for i in self.ids
            )

    def field(self, servo_id: int, name: str) -> int:
        f = XM430.by_name(name)
        with self.lock:
            self._publish_pending()
            t = self.servos[servo_id].table
            return int.from_bytes(t[f.address : f.address + f.size], "little", signed=f.signed)


def _bulk_records(prm: bytes, *, with_data: bool) -> Iterator[tuple[int, int, int, bytes]]:
    """The records of a BULK_READ (``with_data`` False) or BULK_WRITE parameter block:
    ``(id, address, length, data)``, each record ID, ADDR_L, ADDR_H, LEN_L, LEN_H (then LEN
    data bytes in a write); a truncated last record is left out."""
    k = 0
    while k + 5 <= len(prm):
        n = prm[k + 3] | (prm[k + 4] << 8)
        data = prm[k + 5 : k + 5 + n] if with_data else b""
        yield prm[k], prm[k + 1] | (prm[k + 2] << 8), n, data
        k += 5 + (n if with_data else 0)
