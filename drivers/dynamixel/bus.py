"""A Dynamixel Protocol 2.0 bus on a half-duplex serial transport.

The bus is handed an open pyserial-like transport (``read``, ``write``, ``in_waiting``,
optionally ``fileno``); it never opens a port itself (see ``open_transport``). Every wait is
a blocking ``select`` on the transport's file descriptor bounded by a monotonic deadline
(or, without a descriptor, the serial read timeout set to the time left): no busy loop.

Errors: ``DynamixelError`` → ``ServoTimeoutError`` (no status packet before the deadline),
``CorruptPacketError`` (bad CRC/length), ``StatusPacketError`` (the servo reported an
error number), ``HardwareAlarmError`` (alert bit; carries the Hardware Error Status bits),
``PortGoneError`` (the device vanished: USB unplugged, pty closed).
"""

from __future__ import annotations

import errno
import logging
import os
import select
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from . import protocol as p
from .control_table import XM430, Field, HardwareError, decode_value, encode_value

__all__ = [
    "DynamixelError",
    "ServoTimeoutError",
    "CorruptPacketError",
    "StatusPacketError",
    "HardwareAlarmError",
    "PortGoneError",
    "DynamixelBus",
    "open_transport",
    "check_latency_timer",
    "LATENCY_FIX_HINT",
]

log = logging.getLogger(__name__)


class DynamixelError(Exception):
    """Base of every servo-bus error."""


class ServoTimeoutError(DynamixelError):
    def __init__(self, servo_id: int, what: str) -> None:
        super().__init__(f"servo {servo_id}: no status packet for {what}")
        self.servo_id = servo_id


class CorruptPacketError(DynamixelError):
    def __init__(self, servo_id: int, reason: str) -> None:
        super().__init__(f"servo {servo_id}: corrupt status packet ({reason})")
        self.servo_id = servo_id


class StatusPacketError(DynamixelError):
    def __init__(self, servo_id: int, error: int, what: str) -> None:
        try:
            name = p.StatusError(error & 0x7F).name
        except ValueError:
            name = f"0x{error & 0x7F:02x}"
        super().__init__(f"servo {servo_id}: {what} refused: {name}")
        self.servo_id = servo_id
        self.error = error


class HardwareAlarmError(DynamixelError):
    """The servo latched a hardware error (alert bit). ``bits`` is a ``HardwareError`` flag;
    the servo has shut its torque off for the bits set in Shutdown(63): REBOOT clears it."""

    def __init__(self, servo_id: int, bits: HardwareError, state: Any = None) -> None:
        super().__init__(f"servo {servo_id}: hardware alarm {bits!r}")
        self.servo_id = servo_id
        self.bits = HardwareError(bits)
        self.state = state


class PortGoneError(DynamixelError):
    """The serial device is gone (unplugged adapter, closed pty)."""


LATENCY_FIX_HINT = (
    "fix now: echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/latency_timer ; "
    'for good, a udev rule /etc/udev/rules.d/99-dynamixel.rules: ACTION=="add", '
    'SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{{latency_timer}}="1"'
)


def check_latency_timer(port: str, *, sysfs_root: str | Path = "/sys") -> int | None:
    """For a /dev/ttyUSB* port (symlinks resolved), read the FTDI latency timer (ms) and log a
    warning with the one-line fix when it is above 1 ms. None when not applicable."""
    try:
        real = os.path.realpath(port)
    except OSError:
        return None
    tty = os.path.basename(real)
    if not tty.startswith("ttyUSB"):
        return None
    path = Path(sysfs_root) / "bus" / "usb-serial" / "devices" / tty / "latency_timer"
    try:
        ms = int(path.read_text().strip())
    except (OSError, ValueError):
        return None
    if ms > 1:
        log.warning(
            "%s: USB latency timer is %d ms (a 200 Hz servo loop needs 1 ms); %s",
            port,
            ms,
            LATENCY_FIX_HINT.format(tty=tty),
        )
    return ms


def open_transport(url: str, baudrate: int) -> Any:
    """Open a serial port or pyserial URL non-blocking (timeout=0) and check its latency
    timer. The bus does its own waiting with select."""
    import serial  # heavy import kept local

    check_latency_timer(url)
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=1.0)
    except (serial.SerialException, OSError) as e:
        raise PortGoneError(f"cannot open {url}: {e}") from e


def _is_port_error(e: BaseException) -> bool:
    """An I/O failure that means the device is gone: OSError (EIO on an unplugged adapter),
    ValueError (pyserial on a closed port), pyserial's SerialException family."""
    return isinstance(e, (OSError, ValueError)) or type(e).__name__.startswith("Serial")


class DynamixelBus:
    """Protocol 2.0 transactions on one half-duplex bus.

    ``timeout_s`` is the slack allowed beyond the wire time of the expected reply (bytes at
    ``baudrate`` plus each servo's Return Delay Time as configured here).
    """

    def __init__(
        self,
        transport: Any,
        *,
        baudrate: int,
        clock: Callable[[], float] = time.monotonic,
        timeout_s: float = 0.010,
        return_delay_s: float = 0.0005,
    ) -> None:
        self.transport = transport
        self.baudrate = int(baudrate)
        if self.baudrate <= 0:
            raise ValueError(f"baudrate must be positive, got {baudrate}")
        self.clock = clock
        self.timeout_s = float(timeout_s)
        self.return_delay_s = float(return_delay_s)
        self._byte_s = 10.0 / self.baudrate
        self._parser = p.StreamParser()
        try:
            self._fd: int | None = int(transport.fileno())
        except (AttributeError, OSError, ValueError, TypeError):
            self._fd = None
        # a non-blocking descriptor (pyserial's, open_transport's) is read before select is
        # asked: after the hold-off the replies are usually there, one system call not two
        try:
            self._read_first = self._fd is not None and not os.get_blocking(self._fd)
        except OSError:
            self._read_first = False
        self.closed = False

    # ---- raw I/O ---------------------------------------------------------------------

    def close(self) -> None:
        self.closed = True
        try:
            self.transport.close()
        except Exception:  # noqa: BLE001 - closing a dead port must not raise
            pass

    def _gone(self, e: BaseException) -> PortGoneError:
        self.closed = True
        return PortGoneError(f"serial port gone: {e}")

    def _write(self, data: bytes) -> None:
        if self.closed:
            raise PortGoneError("bus closed")
        try:
            if self._fd is not None:
                view = memoryview(data)
                while view:
                    try:
                        n = os.write(self._fd, view)
                    except BlockingIOError:
                        select.select([], [self._fd], [], 0.05)
                        continue
                    view = view[n:]
            else:
                self.transport.write(data)
        except Exception as e:
            if _is_port_error(e):
                raise self._gone(e) from e
            raise

    def _read_some(self, deadline: float) -> bool:
        """Wait until bytes arrive or the deadline passes; feed them. False on timeout."""
        left = deadline - self.clock()
        if left <= 0:
            return False
        try:
            if self._fd is not None:
                data = b""
                if self._read_first:  # a tty at VMIN 0 answers b"" when it has nothing
                    try:
                        data = os.read(self._fd, 4096)
                    except BlockingIOError:
                        pass
                if not data:
                    r, _, _ = select.select((self._fd,), (), (), left)
                    if not r:
                        return False
                    try:
                        data = os.read(self._fd, 4096)
                    except BlockingIOError:
                        return True
                if not data:
                    raise self._gone(OSError(errno.EIO, "device returned no data (unplugged?)"))
            else:
                self.transport.timeout = left
                data = self.transport.read(max(1, int(getattr(self.transport, "in_waiting", 0))))
                if not data:
                    return False
        except PortGoneError:
            raise
        except Exception as e:
            if _is_port_error(e):
                raise self._gone(e) from e
            raise
        self._parser.feed(data)
        return True

    def _flush_input(self) -> None:
        """Drop stale bytes (late replies of a timed-out transaction) before sending."""
        self._parser.clear()
        if self._fd is None:
            try:
                self.transport.reset_input_buffer()
            except Exception:  # noqa: BLE001
                pass
            return
        try:
            while True:
                r, _, _ = select.select((self._fd,), (), (), 0)
                if not r:
                    return
                if not os.read(self._fd, 4096):
                    raise self._gone(OSError(errno.EIO, "device returned no data"))
        except BlockingIOError:
            return
        except OSError as e:
            raise self._gone(e) from e

    def _deadline(self, n_tx: int, n_rx: int, n_servos: int = 1) -> float:
        wire = (n_tx + n_rx) * self._byte_s + n_servos * self.return_delay_s
        return self.clock() + wire + self.timeout_s

    def _receive(self, servo_id: int, deadline: float, what: str) -> p.Packet:
        """The next status packet from ``servo_id`` (other ids' packets are dropped)."""
        while True:
            item = self._parser.pop()
            if item is None:
                if not self._read_some(deadline):
                    raise ServoTimeoutError(servo_id, what)
                continue
            if isinstance(item, p.CorruptFrame):
                raise CorruptPacketError(servo_id, item.reason)
            if item.is_status and item.servo_id == servo_id:
                return item

    def _check(self, pkt: p.Packet, what: str, check_alert: bool) -> p.Packet:
        if pkt.error_number:
            raise StatusPacketError(pkt.servo_id, pkt.error, what)
        if check_alert and pkt.alert:
            bits = self.hardware_error(pkt.servo_id)
            raise HardwareAlarmError(pkt.servo_id, bits)
        return pkt

    def transact(
        self, packet: bytes, servo_id: int, n_rx: int, what: str, *, check_alert: bool = True
    ) -> p.Packet:
        self._flush_input()
        deadline = self._deadline(len(packet), n_rx)
        self._write(packet)
        return self._check(self._receive(servo_id, deadline, what), what, check_alert)

    # ---- instructions ----------------------------------------------------------------

    def ping(self, servo_id: int) -> tuple[int, int]:
        """(model number, firmware version)."""
        pkt = self.transact(p.ping(servo_id), servo_id, 14, "PING", check_alert=False)
        if len(pkt.params) < 3:
            raise CorruptPacketError(servo_id, "short PING reply")
        return pkt.params[0] | (pkt.params[1] << 8), pkt.params[2]

    def scan(self, ids: Iterable[int] = range(0, 253)) -> dict[int, tuple[int, int]]:
        """Ping each id in turn; {id: (model, firmware)} of those that answer."""
        found = {}
        for sid in ids:
            try:
                found[sid] = self.ping(sid)
            except (ServoTimeoutError, CorruptPacketError):
                continue
        return found

    def read(self, servo_id: int, address: int, length: int, *, check_alert: bool = True) -> bytes:
        pkt = self.transact(
            p.read(servo_id, address, length),
            servo_id,
            11 + length,
            f"READ {address}",
            check_alert=check_alert,
        )
        if len(pkt.params) != length:
            raise CorruptPacketError(servo_id, f"READ returned {len(pkt.params)} of {length} bytes")
        return pkt.params

    def write(
        self,
        servo_id: int,
        address: int,
        data: bytes,
        *,
        expect_reply: bool = True,
        check_alert: bool = True,
    ) -> None:
        pkt = p.write(servo_id, address, data)
        if servo_id == p.BROADCAST_ID or not expect_reply:
            self._flush_input()
            self._write(pkt)
            return
        self.transact(pkt, servo_id, 11, f"WRITE {address}", check_alert=check_alert)

    def reg_write(self, servo_id: int, address: int, data: bytes) -> None:
        pkt = p.reg_write(servo_id, address, data)
        if servo_id == p.BROADCAST_ID:
            self._flush_input()
            self._write(pkt)
            return
        self.transact(pkt, servo_id, 11, f"REG_WRITE {address}")

    def action(self, servo_id: int = p.BROADCAST_ID) -> None:
        if servo_id == p.BROADCAST_ID:
            self._flush_input()
            self._write(p.action(servo_id))
            return
        self.transact(p.action(servo_id), servo_id, 11, "ACTION")

    def reboot(self, servo_id: int) -> None:
        self.transact(p.reboot(servo_id), servo_id, 11, "REBOOT", check_alert=False)

    def hardware_error(self, servo_id: int) -> HardwareError:
        f = XM430.HARDWARE_ERROR_STATUS
        return HardwareError(self.read(servo_id, f.address, f.size, check_alert=False)[0])

    def read_field(self, servo_id: int, field: Field | str) -> int:
        f = XM430.by_name(field) if isinstance(field, str) else field
        return decode_value(f, self.read(servo_id, f.address, f.size))

    def write_field(self, servo_id: int, field: Field | str, value: int, **kw: Any) -> None:
        f = XM430.by_name(field) if isinstance(field, str) else field
        if not f.writable:
            raise ValueError(f"{f.name} is read-only")
        self.write(servo_id, f.address, encode_value(f, int(value)), **kw)

    def sync_write(self, address: int, length: int, data: Mapping[int, bytes]) -> None:
        """One broadcast packet, no reply."""
        self._flush_input()
        self._write(p.sync_write(address, length, data))

    def sync_read(
        self, address: int, length: int, ids: Sequence[int], *, fast: bool = False
    ) -> dict[int, tuple[int, bytes]]:
        """{id: (error byte, data)} in one SYNC_READ (or FAST_SYNC_READ). The caller checks
        the error bytes (alert bit), so that one servo's alarm does not hide the others."""
        pkt = (p.fast_sync_read if fast else p.sync_read)(address, length, ids)
        self._flush_input()
        self._write(pkt)
        return self.receive_sync_read(address, length, ids, fast=fast, n_tx=len(pkt))

    def sync_write_read(
        self,
        write_address: int,
        write_length: int,
        data: Mapping[int, bytes],
        read_address: int,
        read_length: int,
        ids: Sequence[int],
        *,
        fast: bool = False,
        read_packet: bytes | None = None,
    ) -> dict[int, tuple[int, bytes]]:
        """A control tick: SYNC_WRITE then SYNC_READ (or FAST_SYNC_READ) sent in one write
        call; returns {id: (error byte, data)} like ``sync_read``."""
        if read_packet is None:
            read_packet = (p.fast_sync_read if fast else p.sync_read)(
                read_address, read_length, ids
            )
        out = p.sync_write(write_address, write_length, data) + read_packet
        return self.send_and_sync_read(out, read_address, read_length, ids, fast=fast)

    def send_and_sync_read(
        self,
        out: bytes,
        read_address: int,
        read_length: int,
        ids: Sequence[int],
        *,
        fast: bool = False,
    ) -> dict[int, tuple[int, bytes]]:
        """Send ``out`` (packets ending with a SYNC_READ or FAST_SYNC_READ of ``ids``, built
        by the caller) in one write call and receive the read's replies, as
        ``sync_write_read`` does."""
        self._flush_input()
        self._write(out)
        return self.receive_sync_read(read_address, read_length, ids, fast=fast, n_tx=len(out))

    def _hold_off(self, n_bytes: int, n_servos: int) -> None:
        """Sleep (not spin) through the wire time of what was just sent and the expected
        replies, so that one wake-up usually collects every reply."""
        wait = n_bytes * self._byte_s + n_servos * self.return_delay_s
        if wait > 50e-6:
            time.sleep(wait)

    def receive_sync_read(
        self, address: int, length: int, ids: Sequence[int], *, fast: bool = False, n_tx: int = 0
    ) -> dict[int, tuple[int, bytes]]:
        n = len(ids)
        rx = 8 + (length + 4) * n if fast else (11 + length) * n
        self._hold_off(n_tx + rx, n)
        if fast:
            deadline = self._deadline(n_tx, 8 + (length + 4) * n, n)
            pkt = self._receive(p.BROADCAST_ID, deadline, "FAST_SYNC_READ")
            try:
                entries = p.decode_fast_sync_status(pkt, length, n)
            except p.ProtocolError as e:
                raise CorruptPacketError(p.BROADCAST_ID, str(e)) from e
            out = {sid: (err, data) for sid, err, data in entries}
            if set(out) != set(ids):
                raise CorruptPacketError(p.BROADCAST_ID, f"ids {sorted(out)} != {sorted(ids)}")
            return out
        deadline = self._deadline(n_tx, (11 + length) * n, n)
        out = {}
        # the usual case in one step: the replies, in order, whole (else packet by packet)
        parser = self._parser
        while parser.pending < (11 + length) * n and self._read_some(deadline):
            pass
        quick = parser.pop_statuses(ids, length)
        if quick is not None:
            for sid, (err, params) in zip(ids, quick, strict=True):
                if err & 0x7F:
                    raise StatusPacketError(sid, err, f"SYNC_READ {address}")
                out[sid] = (err, params)
            return out
        for sid in ids:
            pkt = self._receive(sid, deadline, f"SYNC_READ {address}")
            if len(pkt.params) != length:
                raise CorruptPacketError(sid, f"SYNC_READ returned {len(pkt.params)} bytes")
            if pkt.error_number:
                raise StatusPacketError(sid, pkt.error, f"SYNC_READ {address}")
            out[sid] = (pkt.error, pkt.params)
        return out

    def bulk_read(self, items: Sequence[tuple[int, int, int]]) -> dict[int, tuple[int, bytes]]:
        """items (id, address, length) → {id: (error byte, data)}."""
        pkt = p.bulk_read(items)
        self._flush_input()
        self._write(pkt)
        deadline = self._deadline(len(pkt), sum(11 + n for _, _, n in items), len(items))
        out = {}
        for sid, addr, n in items:
            st = self._receive(sid, deadline, f"BULK_READ {addr}")
            if st.error_number:
                raise StatusPacketError(sid, st.error, f"BULK_READ {addr}")
            if len(st.params) != n:
                raise CorruptPacketError(sid, "BULK_READ length")
            out[sid] = (st.error, st.params)
        return out

    def bulk_write(self, items: Sequence[tuple[int, int, bytes]]) -> None:
        self._flush_input()
        self._write(p.bulk_write(items))
