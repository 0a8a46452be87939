"""Opening a CAN bus the python-can way, and a send wrapper that never raises or blocks.

:func:`open_bus` follows python-can's configuration layers (``can.util.load_config``): explicit
``--interface/--channel/--bitrate`` win over ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE`` (and
``CAN_CONFIG``) environment variables, which win over python-can's config files (``~/.canrc``,
``~/.can``, ``/etc/can.conf``; ``--config-context`` selects a section).  ``udp_multicast`` is refused:
its packets leave the machine.

On SocketCAN the socket also receives CAN FD frames (``fd=True`` unless configured otherwise): a classic
socket would not see them at all, so they could not be counted (the receiver counts them and never takes
one for an ECM frame).

:func:`pending` drains what a bus has already received, never blocking and never raising.

:func:`data_frame` builds the classic data frame every sender of the loop sends (python-can's
``can.Message`` with the same fields ``can.Message(timestamp=, arbitration_id=, is_extended_id=,
data=, check=False)`` sets), in half the time of the keyword constructor.

:class:`SafeSender` wraps ``bus.send(msg, timeout=0)``: a full transmit queue (ENOBUFS, python-can
issue 2004), a bus error, bus-off or a down interface is counted by reason and reported as ``False``;
nothing is raised into the real-time loop and nothing waits.
"""
from __future__ import annotations

import difflib
import errno as _errno
import socket as _socket
import struct
from collections.abc import Callable, Iterator
from typing import Any

import can

from gateway.errors import GatewayError

REFUSED_INTERFACES = ("udp_multicast",)


class BusConfigError(GatewayError):
    """The bus cannot be configured or opened (no interface, a refused one, a missing channel)."""


def _check_interface(name: str) -> None:
    if name not in can.interfaces.VALID_INTERFACES:
        known = sorted(set(can.interfaces.VALID_INTERFACES) - set(REFUSED_INTERFACES))
        close = difflib.get_close_matches(str(name), known, n=1)
        raise BusConfigError(f"unknown interface {name!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                             + f"; python-can's interfaces: {', '.join(known)}")


def resolve_config(interface: str | None = None, channel: Any = None, bitrate: int | None = None,
                   context: str | None = None, **extra: Any) -> dict:
    """The bus configuration python-can would use, explicit arguments first."""
    overrides = {k: v for k, v in (("interface", interface), ("channel", channel),
                                   ("bitrate", bitrate)) if v is not None}
    overrides.update({k: v for k, v in extra.items() if v is not None})
    if interface is not None:
        _check_interface(interface)
    try:
        cfg = can.util.load_config(config=overrides, context=context)
    except (can.CanInterfaceNotImplementedError, ValueError) as exc:
        if '"None"' in str(exc):
            raise BusConfigError("no CAN interface given: use --interface, CAN_INTERFACE or a "
                                 "python-can config file (~/.canrc, ~/.can, /etc/can.conf)") from None
        raise BusConfigError(str(exc)) from None
    if not cfg.get("interface"):
        raise BusConfigError("no CAN interface given: use --interface, CAN_INTERFACE or can.conf")
    _check_interface(cfg["interface"])
    if cfg["interface"] in REFUSED_INTERFACES:
        raise BusConfigError(f"interface {cfg['interface']!r} is not allowed here (its traffic leaves "
                             "the machine); use 'virtual' or 'socketcan'")
    if cfg.get("channel") is None:
        raise BusConfigError(f"no CAN channel given for interface {cfg['interface']!r}: use --channel, "
                             "CAN_CHANNEL or can.conf")
    return cfg


def open_bus(interface: str | None = None, channel: Any = None, bitrate: int | None = None,
             context: str | None = None, **extra: Any) -> can.BusABC:
    cfg = resolve_config(interface, channel, bitrate, context, **extra)
    if cfg["interface"] == "virtual":
        cfg.pop("bitrate", None)
    if cfg["interface"] == "socketcan" and "fd" not in cfg:
        # CAN FD frames are invisible to a classic socket: receive them (counted, never an ECM frame)
        cfg["fd"] = True
    try:
        return can.Bus(ignore_config=True, **cfg)
    except Exception as exc:  # noqa: BLE001 - any backend's failure to open (python-can backends raise
        # NameError, AttributeError, ... when their vendor library is missing) is one line for the user
        hint = ""
        if isinstance(exc, OSError) and exc.errno == _errno.EAFNOSUPPORT:
            hint = " (this kernel has no SocketCAN: run inside vcan_setup/run-in-vm, see docs/vcan-vm.md)"
        raise BusConfigError(f"cannot open {cfg['interface']} channel {cfg['channel']!r}: "
                             f"{type(exc).__name__}: {exc}{hint}") from None


def pending(bus: can.BusABC, limit: int,
            on_error: Callable[[BaseException], object] | None = None) -> Iterator[can.Message]:
    """The frames already received on ``bus``, without blocking: at most ``limit``.  A receive error
    ends the iteration (the caller's next poll sees the bus again); ``on_error(exc)`` is told first
    (the gateway counts them by type).  Nothing is raised."""
    recv = bus.recv
    n = 0
    while n < limit:
        try:
            msg = recv(timeout=0)
        except (can.CanError, OSError, ValueError) as exc:
            if on_error is not None:
                on_error(exc)
            return
        if msg is None:
            return
        n += 1
        yield msg


#: the fields of a can.Message that data_frame() sets (python-can 4.x): if python-can's message has
#: others, data_frame falls back to the constructor (an unset slot would raise when read)
_MESSAGE_FIELDS = frozenset(("arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
                             "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp"))


def _data_frame_new(timestamp: float, arbitration_id: int, is_extended_id: bool,
                    data: bytes | bytearray) -> can.Message:
    # can.Message.__init__ without its keyword parsing and default handling: ~0.3 us instead of ~0.65 us
    # a frame, ~520 frames per simulated second in a campaign (the constructor's own conversions:
    # the data as a bytearray, not copied when it is one; the dlc its length)
    msg = _new_message(can.Message)
    msg.timestamp = timestamp
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = is_extended_id
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = buf = data if isinstance(data, bytearray) else bytearray(data)
    msg.dlc = len(buf)
    return msg


def _data_frame_init(timestamp: float, arbitration_id: int, is_extended_id: bool,
                     data: bytes | bytearray) -> can.Message:
    return can.Message(timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=is_extended_id,
                       data=data, check=False)


_new_message = object.__new__
#: ``data_frame(timestamp, arbitration_id, is_extended_id, data) -> can.Message``: a classic data frame,
#: the same as ``can.Message(..., check=False)`` with those four fields (chosen once, at import)
data_frame: Callable[[float, int, bool, bytes | bytearray], can.Message] = (
    _data_frame_new if set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == _MESSAGE_FIELDS
    and "__dict__" not in dir(can.Message) else _data_frame_init)


#: getsockopt(SOL_SOCKET, SO_MEMINFO): the socket's memory counters (u32 each, linux/sock_diag.h);
#: index SK_MEMINFO_DROPS is the count of frames the kernel dropped because the receive queue was full
SO_MEMINFO = 55
SK_MEMINFO_VARS = 9
SK_MEMINFO_RCVBUF = 1
SK_MEMINFO_DROPS = 8


def socket_meminfo(bus: can.BusABC) -> tuple[int, int] | None:
    """``(rcvbuf_bytes, drops)`` of the bus's kernel socket (SocketCAN: the frames the kernel dropped
    since the socket was opened because its receive queue was full), None where the bus has no such
    socket (virtual, a test double) or the kernel does not say.  Never raises."""
    sock = getattr(bus, "socket", None)
    getsockopt = getattr(sock, "getsockopt", None)
    if getsockopt is None:
        return None
    try:
        raw = getsockopt(_socket.SOL_SOCKET, SO_MEMINFO, 4 * SK_MEMINFO_VARS)
        vals = struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4])
        return int(vals[SK_MEMINFO_RCVBUF]), int(vals[SK_MEMINFO_DROPS])
    except (OSError, TypeError, ValueError, IndexError, struct.error):
        return None


def describe(bus: can.BusABC) -> dict:
    return {"interface": type(bus).__name__, "channel": getattr(bus, "channel_info", None)}


def _reason(exc: BaseException) -> str:
    code = getattr(exc, "error_code", None)
    if code is None:
        code = getattr(exc, "errno", None)
    if isinstance(code, int) and code in _errno.errorcode:
        return _errno.errorcode[code]
    text = str(exc).lower()
    if "buffer full" in text:
        return "tx_buffer_full"
    return type(exc).__name__


class SafeSender:
    """``send(msg) -> bool``; failures counted in ``errors`` (reason -> count)."""

    __slots__ = ("bus", "errors", "sent", "failed", "last_error")

    def __init__(self, bus: can.BusABC):
        self.bus = bus
        self.errors: dict[str, int] = {}
        self.sent = 0
        self.failed = 0
        self.last_error: str | None = None

    def send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0)
        except (can.CanError, OSError, ValueError, TypeError) as exc:
            r = _reason(exc)
            self.errors[r] = self.errors.get(r, 0) + 1
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True


# SocketCAN error frame classes (linux/can/error.h), in the error frame's arbitration id
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100


def error_frame_classes(msg: can.Message) -> int:
    return int(msg.arbitration_id) & 0x1FF
