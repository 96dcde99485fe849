"""A node's CAN bus: python-can's own Bus, read on a reader thread or polled, plus a candump log.

Two ways to receive, one way to send (:meth:`send`, raising :class:`BusError`):

- :class:`ThreadedPort` (a node process in real time): a daemon thread blocks in ``bus.recv``
  and hands every frame with **its receive time from the caller's clock** (``now_ns()`` read right
  after ``recv`` returned; python-can's ``Message.timestamp`` is wall-clock time and is never
  used) to ``on_frame(frame, t_rx_ns)``. The callback runs on the reader thread: keep it tiny
  (the nodes pass ``executor.deliver``). A bus error while receiving is reported once through
  ``on_error`` and ends the thread. A datagram python-can read but could not unpack into a frame
  (udp_multicast: anything on the port that is not a valid msgpack'd Message) is no bus error: it
  is handed over as an :class:`UndecodableFrame` (its reason) and the reading goes on.
  ``close()`` stops the thread (it wakes at least every ``poll_s``), then shuts the bus down;
  idempotent.
- :class:`PolledPort` (lockstep runs on simulated time, where no thread may run): ``poll()``
  returns the frames waiting now, without blocking (or waits for the first, ``poll(wait_s)``).
  python-can's ``virtual`` bus delivers a frame to the other buses of its channel inside
  ``send``; a kernel bus (SocketCAN) delivers it asynchronously, so a caller expecting a frame
  waits for it.

:class:`FrameLog` writes a candump-format log (``candump -L``; python-can's ``can.Logger`` picks
``CanutilsLogWriter`` for ``.log``), replayable with ``python -m can.player``: one line per frame,
``(t) <channel> <ID>#<DATA> T|R`` with t the writer's clock in seconds (the nodes use
CLOCK_MONOTONIC, the run's own time base, so the log lines up with summary.json), T for a frame
sent, R for a frame received.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable

import can

from can_bridge.bus import from_message, open_bus, parse_bus_name, to_message
from can_bridge.frames import CanFrame, UndecodableFrame
from controller.errors import BusError

FrameCallback = Callable[[CanFrame, int], None]
"""(frame, receive time in ns of the caller's clock)."""
ErrorCallback = Callable[[BusError], None]


def undecodable(exc: BaseException) -> UndecodableFrame | None:
    """The datagram behind a receive error that was no frame, or None for an error of the bus itself.

    python-can's udp_multicast bus raises CanOperationError *from* the unpacking's exception when a
    datagram on its port is not a Message it accepts (not msgpack; an 11-bit ID above 0x7FF, a DLC
    above 8, …): that datagram is consumed and the socket is fine. A socket failure is raised from an
    OSError (or without a cause) and stays a bus error."""
    cause = exc.__cause__
    if isinstance(exc, can.CanOperationError) and cause is not None and not isinstance(cause, OSError):
        return UndecodableFrame(reason=f"{exc}: {type(cause).__name__}: {cause}"[:200])
    return None


class _Port:
    """Shared part: the bus, sending, counts; ``close`` idempotent."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.spec = parse_bus_name(name)
        self.bus = open_bus(name)
        self.frames_tx = 0
        self.frames_rx = 0
        self._closed = False

    def send(self, frame: CanFrame) -> None:
        """Send one frame now; BusError naming the bus and the cause."""
        if self._closed:
            raise BusError(f"bus {self.name!r}: closed, cannot send {frame}")
        try:
            self.bus.send(to_message(frame), timeout=0.1)
        except (can.CanError, OSError, ValueError) as exc:
            raise BusError(f"bus {self.name!r}: cannot send {frame}: {exc}") from exc
        self.frames_tx += 1

    @property
    def closed(self) -> bool:
        return self._closed

    def _shutdown_bus(self) -> None:
        try:
            self.bus.shutdown()
        except (can.CanError, OSError):  # already gone: nothing left to release
            pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._shutdown_bus()

    def __enter__(self) -> "_Port":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ThreadedPort(_Port):
    """A bus read by a daemon thread (see the module docstring); call :meth:`start` once."""

    def __init__(self, name: str, on_frame: FrameCallback, now_ns: Callable[[], int],
                 on_error: ErrorCallback | None = None, poll_s: float = 0.1) -> None:
        super().__init__(name)
        self._on_frame = on_frame
        self._on_error = on_error
        self._now_ns = now_ns
        self._poll_s = float(poll_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "ThreadedPort":
        if self._thread is not None:
            raise BusError(f"bus {self.name!r}: reader already started")
        self._thread = threading.Thread(target=self._read, name=f"can-reader {self.name}", daemon=True)
        self._thread.start()
        return self

    def _read(self) -> None:
        bus, now_ns, on_frame, poll = self.bus, self._now_ns, self._on_frame, self._poll_s
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=poll)
            except (can.CanError, OSError, ValueError) as exc:
                bad = undecodable(exc)
                if bad is None:
                    if not self._stop.is_set() and self._on_error is not None:
                        self._on_error(BusError(f"bus {self.name!r}: cannot receive: {exc}"))
                    return
                t_rx = now_ns()
                self.frames_rx += 1
                on_frame(bad, t_rx)
                continue
            if msg is None:
                continue
            t_rx = now_ns()
            self.frames_rx += 1
            on_frame(from_message(msg), t_rx)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        if self._closed:
            return
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=max(1.0, 5 * self._poll_s))
        super().close()


class PolledPort(_Port):
    """A bus read only when asked (lockstep runs; see the module docstring)."""

    def poll(self, wait_s: float = 0.0) -> list[CanFrame]:
        """Every frame waiting now, or else the first to arrive within ``wait_s`` and any right behind
        it (0: never blocks); BusError on a receive error."""
        out: list[CanFrame] = []
        if self._closed:
            return out
        timeout = float(wait_s)
        while True:
            try:
                msg = self.bus.recv(timeout=timeout)
                timeout = 0.0
            except (can.CanError, OSError, ValueError) as exc:
                bad = undecodable(exc)
                if bad is None:
                    raise BusError(f"bus {self.name!r}: cannot receive: {exc}") from exc
                self.frames_rx += 1
                out.append(bad)
                continue
            if msg is None:
                return out
            self.frames_rx += 1
            out.append(from_message(msg))


class FrameLog:
    """A candump-format log of frames (see the module docstring); ``close`` idempotent."""

    def __init__(self, path: str | Path, channel: str) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(self.path), channel=channel)
        except (OSError, ValueError) as exc:
            raise BusError(f"CAN log {str(self.path)!r}: cannot open for writing: {exc}") from exc
        self.channel = channel
        self.lines = 0
        self._closed = False

    def write(self, frame: CanFrame, t_ns: int, rx: bool) -> None:
        """One line: ``frame`` sent (rx False) or received (rx True) at ``t_ns``."""
        if self._closed:
            return
        msg = to_message(frame)
        msg.timestamp = t_ns / 1e9
        msg.channel = self.channel
        msg.is_rx = bool(rx)
        try:
            self._writer.on_message_received(msg)
        except (OSError, ValueError) as exc:
            raise BusError(f"CAN log {str(self.path)!r}: cannot write: {exc}") from exc
        self.lines += 1

    def flush(self) -> None:
        if not self._closed:
            try:
                self._writer.file.flush()
            except (OSError, ValueError) as exc:
                raise BusError(f"CAN log {str(self.path)!r}: cannot flush: {exc}") from exc

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.stop()
        except (OSError, ValueError):  # the file is gone with its data already flushed
            pass


def log_channel(name: str) -> str:
    """The channel a log line names: the interface for SocketCAN (``vcan0``, ``can0``), else the
    bus kind (``udp_multicast``, ``virtual``): candump channel names have no dots or colons."""
    spec = parse_bus_name(name)
    return spec.channel if spec.interface == "socketcan" else spec.interface


__all__ = ["ErrorCallback", "FrameCallback", "FrameLog", "PolledPort", "ThreadedPort", "log_channel", "undecodable"]
