"""A node's port on a shared CAN transport between processes (``udp_multicast``, ``socketcan``), and the
lock-step hand-shake that makes a two-process run equal to the in-process one.

python-can's in-process ``virtual`` bus gives the closed loop three properties it relies on: a node never
receives its own frames, a frame keeps the timestamp its sender gave it (``preserve_timestamps``), and a frame
sent before the receiver reads is always there when it reads. A networked transport keeps none of them:

- ``udp_multicast`` delivers every frame to every socket in the group, the sender's own included (python-can
  4.6 does not filter; ``receive_own_messages=True`` is refused, ``False`` still loops back);
- it stamps a received frame with the host's receive time (``SO_TIMESTAMPNS``), not the sender's simulated
  time, so a delivery delay the sender's :class:`~edl.avionics.FaultyBus` modelled would be replaced by the
  loop-back's microseconds;
- delivery is asynchronous: a frame sent by the other process may not have arrived when the reader polls.

:class:`WirePort` wraps the transport's ``can.BusABC`` and restores them:

- **own frames** are dropped: every frame sent is remembered (arbitration id, payload) and the first equal
  frame read back is discarded (the MOC and GN&C use disjoint identifiers, so a foreign frame never equals
  an own one; loop-back keeps the send order);
- **lock-step**: :meth:`take_sent` returns the (arbitration id, timestamp) of every frame put on the wire
  since the last call; the peer's port is told that list (:meth:`expect`) and waits until exactly those
  frames have arrived, checks their identifiers in order and gives each its sender's timestamp. After
  ``expect`` a poll sees what the in-process bus would show;
- **wall clock** (no ``expect``): frames are read as they come and stamped with ``clock()`` at receipt (the
  receiving node's clock: the GN&C's receive time is when it polls), as a real controller would.

Counters (:class:`WireCounters`) account for every frame read off the transport.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from edl.errors import LinkError

#: (arbitration id, timestamp [s]) of one frame put on the wire, as the peer's :meth:`WirePort.expect` takes it
SentFrame = tuple[int, float]


@dataclass
class WireCounters:
    """What a :class:`WirePort` did (every frame read off the transport is ``own_dropped`` or ``received``)."""

    sent: int = 0
    """Frames put on the transport."""
    own_dropped: int = 0
    """Own frames read back (loop-back) and discarded."""
    received: int = 0
    """Foreign frames read off the transport."""
    delivered: int = 0
    """Foreign frames handed to the node (``recv``)."""
    expected: int = 0
    """Frames the lock-step peer said it sent (:meth:`WirePort.expect`)."""
    wait_s: float = 0.0
    """Wall time spent waiting in :meth:`WirePort.expect` for frames in flight."""


class WirePort(can.BusABC):
    """A node's view of a shared transport (see the module docstring).

    Args:
        inner: the transport's bus (``edl.avionics.open_bus``); shut down with this port when ``owns_inner``.
        clock: the node's integer-ns clock, for the receive stamp in wall-clock mode (None: keep the
            transport's stamp).
        owns_inner: shut ``inner`` down with this port.
        own_echo: the transport loops a node's own frames back to it (``udp_multicast``: yes; SocketCAN
            without ``CAN_RAW_RECV_OWN_MSGS``: no, and then nothing is remembered).
    """

    def __init__(
        self,
        inner: can.BusABC,
        clock: Callable[[], int] | None = None,
        *,
        owns_inner: bool = True,
        own_echo: bool = True,
    ):
        if not isinstance(inner, can.BusABC):
            raise LinkError(f"WirePort inner={inner!r}: expected a can.BusABC")
        self.inner = inner
        self.clock = clock
        self.owns_inner = owns_inner
        self.own_echo = bool(own_echo)
        self.counters = WireCounters()
        self._own: deque[tuple[int, bytes]] = deque()
        self._sent: list[SentFrame] = []
        self._ready: deque[can.Message] = deque()
        self._lockstep = False
        self.channel_info = f"wire port on {getattr(inner, 'channel_info', inner)!s}"
        super().__init__(channel=getattr(inner, "channel", None))

    # ------------------------------------------------------------------------------------ lock-step
    def take_sent(self) -> list[SentFrame]:
        """The frames put on the wire since the last call, in order (the peer's :meth:`expect` list)."""
        out, self._sent = self._sent, []
        return out

    def expect(self, frames: Sequence[SentFrame], timeout_s: float = 10.0) -> None:
        """Wait until the peer's ``frames`` (its :meth:`take_sent`) have arrived, then make them readable
        with the sender's timestamps. From the first call on, the port is in lock-step: ``recv`` returns
        only frames announced this way.

        Raises:
            LinkError: they did not all arrive within ``timeout_s`` (a frame lost on the transport or a peer
                that sent frames it did not announce), or a frame's identifier is not the announced one
                (the two processes are out of step).
        """
        self._lockstep = True
        want = [(int(a), float(t)) for a, t in frames]
        self.counters.expected += len(want)
        got: list[can.Message] = []
        t0 = time.perf_counter()
        deadline = t0 + timeout_s
        while len(got) < len(want):
            left = deadline - time.perf_counter()
            if left <= 0:
                raise LinkError(
                    f"lock-step: {len(got)} of the {len(want)} frames the peer sent arrived within {timeout_s} s "
                    f"on {self.channel_info}; a frame was lost on the transport (UDP under load) or the peer "
                    "is not the node this port is paired with (another run on the same group and port?)"
                )
            msg = self._read(min(left, 0.5))
            if msg is not None:
                got.append(msg)
        self.counters.wait_s += time.perf_counter() - t0
        for msg, (arb, ts) in zip(got, want, strict=True):
            if msg.arbitration_id != arb:
                raise LinkError(
                    f"lock-step: got frame {msg.arbitration_id:#x} where the peer announced {arb:#x} on "
                    f"{self.channel_info}; another node is on this group and port (use a port of its own)"
                )
            msg.timestamp = ts
            self._ready.append(msg)

    # ------------------------------------------------------------------------------------ transport
    def _read(self, timeout: float | None) -> can.Message | None:
        """The next foreign frame off the transport (own loop-back frames dropped), or None."""
        end = None if timeout is None else time.perf_counter() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.perf_counter())
            msg = self.inner.recv(timeout=left)
            if msg is None:
                return None
            key = (msg.arbitration_id, bytes(msg.data))
            if self._own and key in self._own:
                self._own.remove(key)  # the first equal one: loop-back keeps the send order
                self.counters.own_dropped += 1
                continue
            self.counters.received += 1
            return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout=timeout)
        self.counters.sent += 1
        if self.own_echo:
            self._own.append((msg.arbitration_id, bytes(msg.data)))
        self._sent.append((msg.arbitration_id, float(msg.timestamp)))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._ready:
            self.counters.delivered += 1
            return self._ready.popleft(), False
        if self._lockstep:
            return None, False
        msg = self._read(timeout)
        if msg is None:
            return None, False
        if self.clock is not None:
            msg.timestamp = self.clock() / 1e9
        self.counters.delivered += 1
        return msg, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        if self.owns_inner:
            self.inner.shutdown()


__all__ = ["SentFrame", "WireCounters", "WirePort"]
