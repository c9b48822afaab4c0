"""Opening a CAN bus from configuration, and the simulated clock the link runs on.

Everything in ``edl.avionics`` talks to a ``can.BusABC``; which one is configuration:

- ``interface="virtual"`` (default): python-can's in-process bus. ``preserve_timestamps=True`` is passed
  so that a frame keeps the simulated-clock timestamp its sender gave it (the virtual bus would otherwise
  stamp it with the host's wall clock).
- ``interface="socketcan"``, ``channel="vcan0"`` (or ``can0``): a Linux SocketCAN device, virtual (vcan) or
  a real adapter, for hardware in the loop. ``fd=True`` opens it in CAN FD mode. Receive timestamps are then
  the kernel's wall-clock stamps, so the nodes must run on a wall clock too (``clock=time.time_ns``).
- any other python-can interface name, with its keyword arguments in ``kwargs``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

import can

from edl.errors import LinkError

DEFAULT_UDP_GROUP = "239.74.163.2"
"""``udp_multicast`` group when none is given (administratively scoped IPv4 multicast, RFC 2365; a run's own
port keeps runs side by side apart)."""


@dataclass(frozen=True)
class LinkBusConfig:
    """Which CAN bus a node opens.

    Attributes:
        interface: python-can interface name ("virtual", "socketcan", ...).
        channel: channel name ("moc-link" for virtual, "vcan0"/"can0" for socketcan).
        fd: open in CAN FD mode (the message set is CAN FD; ``False`` only for classic-only tooling).
        bitrate: nominal (arbitration) bit rate [bit/s], used by interfaces that configure the controller.
        data_bitrate: CAN FD data-phase bit rate [bit/s].
        kwargs: further interface-specific keyword arguments.
    """

    interface: str = "virtual"
    channel: str = "moc-link"
    fd: bool = True
    bitrate: int = 1_000_000
    data_bitrate: int = 2_000_000
    kwargs: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        if not isinstance(self.interface, str) or not self.interface:
            raise LinkError(
                f"LinkBusConfig.interface={self.interface!r}: expected a python-can interface name"
            )
        if not isinstance(self.channel, str) or not self.channel:
            raise LinkError(f"LinkBusConfig.channel={self.channel!r}: expected a non-empty channel name")
        for name in ("bitrate", "data_bitrate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 10_000 <= v <= 12_000_000:
                raise LinkError(
                    f"LinkBusConfig.{name}={v!r}: expected an integer bit rate in [10 kbit/s, 12 Mbit/s]"
                )
        if self.data_bitrate < self.bitrate:
            raise LinkError(
                f"LinkBusConfig.data_bitrate={self.data_bitrate}: must be >= bitrate={self.bitrate} (CAN FD BRS)"
            )
        if not isinstance(self.kwargs, MappingProxyType):
            object.__setattr__(self, "kwargs", MappingProxyType(dict(self.kwargs)))


def open_bus(config: LinkBusConfig = LinkBusConfig(), *, channel: str | None = None) -> can.BusABC:
    """Open the bus described by ``config`` (``channel`` overrides ``config.channel``).

    Raises:
        LinkError: the interface cannot be opened (names interface and channel, with python-can's reason).
    """
    ch = channel or config.channel
    kwargs = dict(config.kwargs)
    if config.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", True)
        kwargs.setdefault("protocol", can.CanProtocol.CAN_FD if config.fd else can.CanProtocol.CAN_20)
    elif config.interface == "socketcan":
        kwargs.setdefault("fd", config.fd)
    else:
        kwargs.setdefault("fd", config.fd)
        kwargs.setdefault("bitrate", config.bitrate)
        if config.fd:
            kwargs.setdefault("data_bitrate", config.data_bitrate)
    try:
        return can.Bus(interface=config.interface, channel=ch, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        raise LinkError(
            f"cannot open CAN interface={config.interface!r} channel={ch!r}: {exc}; "
            "for socketcan create the device first (ip link add dev vcan0 type vcan && ip link set up vcan0)"
        ) from exc


class SimClock:
    """Integer-nanosecond simulated clock shared by the nodes and the fault wrapper.

    Call it to read the time (``clock() -> int``); ``advance(dt_ns)`` / ``set(t_ns)`` move it forward.
    """

    __slots__ = ("_t",)

    def __init__(self, t0_ns: int = 0):
        if isinstance(t0_ns, bool) or not isinstance(t0_ns, int) or t0_ns < 0:
            raise LinkError(f"SimClock t0_ns={t0_ns!r}: expected a non-negative integer number of ns")
        self._t = t0_ns

    def __call__(self) -> int:
        return self._t

    def advance(self, dt_ns: int) -> int:
        if isinstance(dt_ns, bool) or not isinstance(dt_ns, int) or dt_ns < 0:
            raise LinkError(f"SimClock.advance dt_ns={dt_ns!r}: expected a non-negative integer number of ns")
        self._t += dt_ns
        return self._t

    def set(self, t_ns: int) -> None:
        if isinstance(t_ns, bool) or not isinstance(t_ns, int) or t_ns < self._t:
            raise LinkError(
                f"SimClock.set t_ns={t_ns!r}: must be an integer >= the current time {self._t} ns"
            )
        self._t = t_ns
