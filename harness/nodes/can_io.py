"""The CAN bus of a node (the bridge, the plant's CAN front), on its executor like its Zenoh ports.

:class:`NodeCanBus` opens the plan's bus (``RunPlan.can.bus``) as python-can's own Bus
(``can_bridge.port``) and hands every received frame to the node's handler **on the node's
executor**, batched, as :class:`RxFrame` (frame + receive time of the node's own clock):

- real time (a node process): a reader thread blocks in ``bus.recv`` and calls
  ``executor.deliver`` — like the transport's callbacks, so reading the bus never blocks the
  executor; frames a flood pushed out of the executor's queue are counted (``overflowed``);
- lockstep (a ``SimExecutor``: one process, simulated time; bus ``virtual:<channel>``, or a
  real ``socketcan:<channel>``): no thread; a frame sent at simulated time t is delivered to
  every other node on the same bus of the same scheduler at t (a delivery event, before the timers
  of t), read from its python-can bus then: the receiver waits (up to ``SIM_RECEIVE_TIMEOUT_S``
  of wall time) until it has read every frame the other nodes sent — so the run is deterministic
  on a kernel bus too, where a frame reaches the other sockets asynchronously — plus any frame a
  foreign sender put on the bus. Zero bus delay in simulated time.

A receive error of the bus reaches the node as a BusError raised on its executor (the node stops
with that error, actuators safe). ``close()`` is idempotent.

The candump log (``log_path``) holds every frame sent (``T``, stamped when sent) and every frame
received (``R``, stamped when received, written by the reader thread), in time order (a line is
never stamped earlier than the one before it: two lines racing for the log by microseconds get
the later stamp). On udp_multicast the bus hands a node its own frames back: a received copy of
a frame this node sent recently is not logged (it is the ``T`` line already); nor is a datagram
that is no frame (``UndecodableFrame``: handed to the node, which counts it ``unsupported_frame``).
"""

from __future__ import annotations

import logging
import threading
import weakref
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from can_bridge.frames import CanFrame, UndecodableFrame
from can_bridge.port import FrameLog, PolledPort, ThreadedPort, log_channel
from controller.errors import BusError, TarcHilError
from harness.transport.executor import Executor
from harness.wire.plan import PlanCan


@dataclass(frozen=True)
class RxFrame:
    """One received frame and its receive time (ns of the receiving node's clock)."""

    frame: CanFrame
    t_rx_ns: int


FrameHandler = Callable[[list[RxFrame]], None]

_SIM_LINKS: "weakref.WeakKeyDictionary[Any, dict[str, list[NodeCanBus]]]" = weakref.WeakKeyDictionary()
SIM_RECEIVE_TIMEOUT_S = 5.0
"""Lockstep on a kernel bus: how long (wall time) a node waits for a frame another node sent."""
"""Lockstep: per simulation scheduler and bus name, the node buses on it (to wake them on a send)."""


class NodeCanBus:
    """A node's CAN bus (see the module docstring). ``log_path``: a candump log of every frame sent
    and received (its own udp_multicast echoes left out)."""

    def __init__(self, can: PlanCan, executor: Executor, handler: FrameHandler, *,
                 log_path: str | None = None, on_overflow: Callable[[int], None] | None = None) -> None:
        self.can = can
        self.executor = executor
        self.clock = executor.clock
        self._handler = handler
        self._on_overflow = on_overflow
        self._closed = False
        self.log = FrameLog(log_path, log_channel(can.bus)) if log_path else None
        self._log_lock = threading.Lock()
        self._log_last_ns = 0
        self._echoes = can.interface == "udp_multicast"
        self._sent_recent: deque[tuple[int, bytes]] = deque(maxlen=256)
        self._scheduler = getattr(executor, "scheduler", None)
        try:
            if self._scheduler is not None:
                if can.interface not in ("virtual", "socketcan"):
                    raise BusError(f"bus {can.bus!r}: a lockstep run (simulated time) needs a virtual or a socketcan bus")
                self.port: ThreadedPort | PolledPort = PolledPort(can.bus)
                self._pending: deque[tuple[int, bytes]] = deque()
                _SIM_LINKS.setdefault(self._scheduler, {}).setdefault(can.bus, []).append(self)
            else:
                self.port = ThreadedPort(can.bus, self._from_thread, self.clock.now_ns, self._error_from_thread).start()
        except BaseException:
            if self.log is not None:
                with self._log_lock:
                    self.log.close()
            raise

    # ------------------------------------------------------------------ receiving
    def _from_thread(self, frame: CanFrame, t_rx_ns: int) -> None:
        if self.log is not None:
            self._log(frame, t_rx_ns, rx=True)
        self.executor.deliver(self._on_batch, RxFrame(frame, t_rx_ns))  # type: ignore[arg-type]

    def _log(self, frame: CanFrame, t_ns: int, rx: bool) -> None:
        assert self.log is not None
        if isinstance(frame, UndecodableFrame):  # no frame: nothing a candump line could hold (counted, recorded)
            return
        with self._log_lock:
            if rx and self._echoes:
                key = (frame.arbitration_id, bytes(frame.data))
                if key in self._sent_recent:
                    self._sent_recent.remove(key)
                    return
            elif not rx and self._echoes:
                self._sent_recent.append((frame.arbitration_id, bytes(frame.data)))
            t = max(t_ns, self._log_last_ns)
            self._log_last_ns = t
            try:
                self.log.write(frame, t, rx=rx)
            except BusError as exc:
                if rx:  # on the reader thread: the node hears of it on its executor
                    self.executor.deliver(self._raise, exc)  # type: ignore[arg-type]
                else:
                    raise

    def _error_from_thread(self, exc: BusError) -> None:
        self.executor.deliver(self._raise, exc)  # type: ignore[arg-type]

    @staticmethod
    def _raise(errors: list[Any]) -> None:
        raise errors[0]

    def _on_batch(self, frames: list[Any]) -> None:
        lost = getattr(self.executor, "overflowed", lambda h: 0)(self._on_batch)
        if lost and self._on_overflow is not None:
            self._on_overflow(lost)
        if not self._closed:
            self._handler(frames)

    def _sim_drain(self, t_ns: int) -> None:
        if self._closed:
            return
        assert isinstance(self.port, PolledPort)
        frames = self.port.poll()
        while self._pending:  # frames the other nodes sent that have not arrived yet (a kernel bus)
            for f in frames:
                key = (f.arbitration_id, bytes(f.data))
                if key in self._pending:
                    self._pending.remove(key)
            if self._pending:
                more = self.port.poll(SIM_RECEIVE_TIMEOUT_S)
                if not more:
                    raise BusError(f"bus {self.can.bus!r}: {len(self._pending)} frame(s) another node sent did not "
                                   f"arrive within {SIM_RECEIVE_TIMEOUT_S:g} s")
                frames += more
        for f in frames:  # a SimExecutor hands each delivery over at once
            if self.log is not None:
                self._log(f, t_ns, rx=True)
            self.executor.deliver(self._on_batch, RxFrame(f, t_ns))  # type: ignore[arg-type]

    # ------------------------------------------------------------------ sending
    def send(self, frame: CanFrame) -> int:
        """Send ``frame`` now (logged); returns the send time (node clock). BusError on failure."""
        self.port.send(frame)
        t_ns = self.clock.now_ns()
        if self.log is not None:
            self._log(frame, t_ns, rx=False)
        if self._scheduler is not None:
            for other in _SIM_LINKS.get(self._scheduler, {}).get(self.can.bus, []):
                if other is not self and not other._closed:
                    other._pending.append((frame.arbitration_id, bytes(frame.data)))
                    self._scheduler.call_at(t_ns, other._sim_drain, delivery=True)
        return t_ns

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def frames_tx(self) -> int:
        return self.port.frames_tx

    @property
    def frames_rx(self) -> int:
        return self.port.frames_rx

    def flush(self) -> None:
        if self.log is not None:
            with self._log_lock:
                self.log.flush()

    def close_after(self, publish_final_status: Callable[[], None], log: logging.Logger, who: str) -> None:
        """A CAN node's last words: its final status (best effort: a transport already gone is no
        error here), then the bus closed (a failure to close is logged as ``who``'s)."""
        try:
            publish_final_status()
        except TarcHilError:
            pass
        try:
            self.close()
        except BusError as exc:
            log.warning("%s: closing the bus: %s", who, exc)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.port.close()
        finally:
            if self._scheduler is not None:
                links = _SIM_LINKS.get(self._scheduler, {}).get(self.can.bus, [])
                if self in links:
                    links.remove(self)
            if self.log is not None:
                with self._log_lock:
                    self.log.close()
