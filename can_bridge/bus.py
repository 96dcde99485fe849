"""CAN buses by name, as python-can's own Bus objects (context managers; ``shutdown()`` twice is fine).

Names (``--can`` values):

- ``socketcan:<channel>`` — a kernel SocketCAN interface: ``socketcan:vcan0``, ``socketcan:can0``.
  Frames this socket sends are not delivered back to it (python-can's ``receive_own_messages``
  stays False); other sockets on the same host see them.
- ``udp_multicast`` / ``udp_multicast:<port>`` / ``udp_multicast:<group>:<port>`` (IPv6 groups in
  brackets), optional ``?ttl=N`` — python-can's UDP multicast bus (needs ``msgpack``), the
  default where the kernel has no AF_CAN. Defaults: group 239.74.163.2 (python-can's IPv4
  group), port 43113, **ttl 0**: multicast datagrams with TTL 0 are delivered on this host only
  and never transmitted (checked here: eth0's transmit counter did not move while 3000 frames
  were sent); use ``?ttl=1`` only for a bench spanning hosts on one link. Every process bound to
  the port hears every frame — **including the sender itself**: a udp_multicast bus receives
  each frame it sends (python-can drops the sender's address, and the echo comes back with
  ``is_rx=True``), so the host and robot objects drop frames with their own transmit IDs
  (``own_echo``, recognised by content; see ``can_bridge.checks``). Give concurrent runs
  different ports, or their frames mix.
- ``virtual`` / ``virtual:<channel>`` — python-can's in-process bus (unit tests); no echo.
- ``auto`` — ``socketcan:vcan0`` where the kernel has AF_CAN and a ``vcan0`` interface,
  ``udp_multicast`` otherwise; one log line says which and why.

Errors opening or using a bus are :class:`controller.errors.BusError` naming the bus and the cause;
an unparseable name is a :class:`BusNameError` (also a ConfigError).
"""

from __future__ import annotations

import errno
import logging
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import can

from can_bridge.frames import CanFrame
from controller.errors import BusError, ConfigError

log = logging.getLogger("can_bridge.bus")

DEFAULT_UDP_GROUP = "239.74.163.2"
DEFAULT_UDP_PORT = 43113
DEFAULT_UDP_TTL = 0
DEFAULT_SOCKETCAN_CHANNEL = "vcan0"
DEFAULT_VIRTUAL_CHANNEL = "tarc-hil"
Interface = Literal["socketcan", "udp_multicast", "virtual"]


class BusNameError(ConfigError, BusError):
    """A bus name that does not parse (a configuration error about the bus)."""

    def __init__(self, value: object, rule: str, unknown_kind: bool = False) -> None:
        super().__init__("can", value, rule)
        self.unknown_kind = unknown_kind
        """True when the name is no bus kind at all (a caller may list the kinds it takes)."""


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus name."""

    interface: Interface
    channel: str
    port: int | None = None
    ttl: int | None = None

    @property
    def name(self) -> str:
        """The canonical name (parses back to this spec)."""
        if self.interface == "udp_multicast":
            group = f"[{self.channel}]" if ":" in self.channel else self.channel
            ttl = f"?ttl={self.ttl}" if self.ttl != DEFAULT_UDP_TTL else ""
            return f"udp_multicast:{group}:{self.port}{ttl}"
        return f"{self.interface}:{self.channel}"


def parse_bus_name(name: str) -> BusSpec:
    """The spec of a bus name (``auto`` is resolved by :func:`open_bus`, not here)."""
    if not isinstance(name, str) or not name:
        raise BusNameError(name, "a bus name is 'socketcan:<channel>', 'udp_multicast[:<group>][:<port>][?ttl=N]', "
                                 "'virtual[:<channel>]' or 'auto'", unknown_kind=True)
    kind, _, rest = name.partition(":")
    if kind.startswith("udp_multicast?"):  # options straight after the kind: udp_multicast?ttl=1
        kind, rest = "udp_multicast", name[len("udp_multicast"):]
    if kind == "socketcan":
        if not rest or any(c.isspace() for c in rest) or "/" in rest or len(rest) > 15:
            raise BusNameError(name, "socketcan needs an interface name, e.g. socketcan:vcan0 or socketcan:can0")
        return BusSpec("socketcan", rest)
    if kind == "virtual":
        return BusSpec("virtual", rest or DEFAULT_VIRTUAL_CHANNEL)
    if kind == "udp_multicast":
        return _parse_udp(name, rest)
    raise BusNameError(name, "unknown interface: use socketcan:<channel>, udp_multicast[...], virtual[:<channel>] or auto",
                       unknown_kind=True)


def _is_decimal(text: str) -> bool:
    """ASCII digits only: ``str.isdigit`` also takes '²' or '٣', which ``int`` then refuses."""
    return text.isascii() and text.isdigit()


def _parse_udp(name: str, rest: str) -> BusSpec:
    rest, _, query = rest.partition("?")
    ttl = DEFAULT_UDP_TTL
    if query:
        key, _, value = query.partition("=")
        if key != "ttl" or not _is_decimal(value) or not 0 <= int(value) <= 255:
            raise BusNameError(name, "the only option is ?ttl=N with N in 0..255 (0: this host only)")
        ttl = int(value)
    group, port_text = DEFAULT_UDP_GROUP, ""
    if rest.startswith("["):
        group, sep, tail = rest[1:].partition("]")
        if not sep or (tail and not tail.startswith(":")):
            raise BusNameError(name, "an IPv6 group is written in brackets: udp_multicast:[ff15::1]:43113")
        port_text = tail[1:]
        if tail == ":":
            raise BusNameError(name, "nothing after the ':': give a port (1..65535) or leave the ':' out")
    elif rest.count(":") == 1:
        group, port_text = rest.split(":")
        if not port_text:
            raise BusNameError(name, "nothing after the ':': give a port (1..65535) or leave the ':' out")
    elif rest and _is_decimal(rest):
        port_text = rest
    elif rest:
        group = rest
    port = DEFAULT_UDP_PORT
    if port_text:
        if not _is_decimal(port_text) or not 1 <= int(port_text) <= 65535:
            raise BusNameError(name, f"port {port_text!r} must be an integer in 1..65535")
        port = int(port_text)
    try:
        family = socket.AF_INET6 if ":" in group else socket.AF_INET
        packed = socket.inet_pton(family, group)
    except OSError:
        raise BusNameError(name, f"group {group!r} is not an IP address") from None
    is_multicast = (packed[0] >> 4) == 0xE if family == socket.AF_INET else packed[0] == 0xFF
    if not is_multicast:
        raise BusNameError(name, f"group {group!r} is not a multicast address (224.0.0.0/4 or ff00::/8)")
    return BusSpec("udp_multicast", group, port, ttl)


def socketcan_support(channel: str = DEFAULT_SOCKETCAN_CHANNEL) -> tuple[bool, str]:
    """(usable, reason): does this kernel give AF_CAN raw sockets, and does ``channel`` exist?"""
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return False, "this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return False, f"the kernel refuses AF_CAN raw sockets ({exc.strerror or exc})"
    sock.close()
    if not Path("/sys/class/net", channel).exists():
        return False, f"the kernel has AF_CAN but no interface {channel!r} (ip link add dev {channel} type vcan)"
    return True, f"AF_CAN and {channel} present"


def udp_port_in_use(port: int) -> bool:
    """True if a UDP socket on this host is bound to ``port`` (a bus of another run, say): a bind
    without SO_REUSEADDR fails then (every udp_multicast bus binds its port with SO_REUSEADDR)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("", int(port)))
        except OSError:
            return True
    return False


IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)
"""Linux's IP_MULTICAST_ALL (49; not exported by every Python): off, a socket receives only the groups
it joined itself."""


def hold_udp_port(port: int) -> socket.socket:
    """A UDP socket bound to ``port`` as a udp_multicast bus binds it (SO_REUSEADDR, SO_REUSEPORT), so
    :func:`udp_port_in_use` sees the port taken while the buses that will use it are not open yet, and
    those buses can still bind it. It joins no group and, with IP_MULTICAST_ALL off, receives nothing.
    The caller closes it; BusError naming the port when it cannot be bound."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        try:
            s.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        except OSError:
            pass  # not Linux: it may receive the groups others joined (dropped once its buffer is full)
        s.bind(("", int(port)))
    except OSError as exc:
        s.close()
        raise BusError(f"udp_multicast port {port}: cannot hold it for the run: {exc.strerror or exc}") from None
    return s


def default_bus_name(channel: str = DEFAULT_SOCKETCAN_CHANNEL) -> str:
    """``socketcan:<channel>`` where usable, else ``udp_multicast`` — with one log line saying why."""
    ok, reason = socketcan_support(channel)
    if ok:
        log.info("CAN bus: socketcan:%s (%s)", channel, reason)
        return f"socketcan:{channel}"
    log.warning("CAN bus: udp_multicast (no SocketCAN here: %s)", reason)
    return "udp_multicast"


def open_bus(name: str) -> can.BusABC:
    """The python-can Bus for ``name`` (classic CAN, no FD); BusError naming the bus and the cause."""
    if name == "auto":
        name = default_bus_name()
    spec = parse_bus_name(name)
    try:
        if spec.interface == "socketcan":
            if not hasattr(socket, "AF_CAN"):
                raise BusError(f"bus {name!r}: this Python has no socket.AF_CAN (SocketCAN needs Linux)")
            return can.Bus(interface="socketcan", channel=spec.channel, receive_own_messages=False, fd=False)
        if spec.interface == "udp_multicast":
            return can.Bus(interface="udp_multicast", channel=spec.channel, port=spec.port, hop_limit=spec.ttl, fd=False)
        return can.Bus(interface="virtual", channel=spec.channel, receive_own_messages=False)
    except BusError:
        raise
    except can.CanInterfaceNotImplementedError as exc:
        hint = " (python-can's udp_multicast needs msgpack: pip install msgpack)" if "msgpack" in str(exc) else ""
        raise BusError(f"bus {name!r}: interface not available: {exc}{hint}") from exc
    except (can.CanError, OSError, ValueError) as exc:
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        hint = ""
        if spec.interface == "udp_multicast" and getattr(cause, "errno", None) == errno.ENODEV:
            hint = (" (no interface routes multicast here, e.g. a fresh network namespace: "
                    "ip route add 224.0.0.0/4 dev lo, or use --can none / socketcan)")
        raise BusError(f"bus {name!r}: cannot open: {cause}{hint}") from exc


def to_message(frame: CanFrame) -> can.Message:
    """The python-can Message for a frame."""
    return can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=frame.is_extended_id,
                       is_remote_frame=frame.is_remote_frame, is_error_frame=frame.is_error_frame, is_fd=frame.is_fd,
                       dlc=len(frame.data) if not frame.is_remote_frame else None)


def from_message(msg: can.Message) -> CanFrame:
    """The frame a python-can Message carries (data cut to its DLC)."""
    return CanFrame(arbitration_id=int(msg.arbitration_id), data=bytes(msg.data)[:msg.dlc] if msg.data else b"",
                    is_extended_id=bool(msg.is_extended_id), is_remote_frame=bool(msg.is_remote_frame),
                    is_error_frame=bool(msg.is_error_frame), is_fd=bool(msg.is_fd))


def send_frame(bus: can.BusABC, frame: CanFrame, timeout_s: float | None = None) -> None:
    """Send one frame; BusError naming the bus and the cause."""
    try:
        bus.send(to_message(frame), timeout=timeout_s)
    except (can.CanError, OSError) as exc:
        raise BusError(f"bus {bus.channel_info!r}: cannot send {frame}: {exc}") from exc


def recv_frame(bus: can.BusABC, timeout_s: float | None) -> CanFrame | None:
    """The next frame, or None after ``timeout_s``; BusError naming the bus and the cause."""
    try:
        msg = bus.recv(timeout=timeout_s)
    except (can.CanError, OSError) as exc:
        raise BusError(f"bus {bus.channel_info!r}: cannot receive: {exc}") from exc
    return None if msg is None else from_message(msg)


__all__ = [
    "DEFAULT_UDP_GROUP",
    "DEFAULT_UDP_PORT",
    "DEFAULT_UDP_TTL",
    "BusNameError",
    "BusSpec",
    "default_bus_name",
    "from_message",
    "open_bus",
    "parse_bus_name",
    "recv_frame",
    "send_frame",
    "socketcan_support",
    "to_message",
    "udp_port_in_use",
]
