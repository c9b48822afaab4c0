"""Fault injection: a ``can.BusABC`` that wraps another bus and degrades what a node puts on it.

:class:`FaultyBus` sits between a node and its bus (``node -> FaultyBus -> inner bus``). On ``send`` it
applies, in this order, per frame (only frames whose identifier is in ``FaultConfig.ids``, all if None):

1. **bus-off**: inside a bus-off window the controller refuses to send (``can.CanOperationError``, as a
   python-can interface does) and ``recv`` raises too after discarding what arrived; frames still waiting
   in the wrapper when bus-off starts are aborted (the recovery resets the controller).
2. **loss**, a Gilbert-Elliott channel (Gilbert 1960, Elliott 1963): a two-state Markov chain stepped
   once per frame, good -> bad with probability ``burst_enter``, bad -> good with ``burst_exit`` (mean
   burst length ``1 / burst_exit`` frames), a frame lost with probability ``drop_rate`` in the good state
   and ``burst_drop_rate`` in the bad one. ``burst_enter = 0`` gives independent drops.
3. **corruption**: with probability ``corrupt_rate`` 1..``corrupt_bits_max`` distinct payload bits flip
   (models a fault in a node or gateway, which the CAN CRC does not see; the E2E CRC must).
4. **delay**: ``latency_ns`` plus uniform jitter in [0, ``jitter_ns``]; with probability ``reorder_rate``
   a further ``reorder_delay_ns`` (a frame stuck in a mailbox), so later frames overtake it.
5. **babbling node**: inside a babble window a foreign node sends ``babble_rate_hz`` frames of random
   payload on ``babble_id``; with ``babble_blocks=True`` it also wins arbitration against every frame
   with a higher identifier, which waits until the window ends (the "babbling idiot" failure).

Delivery times are rounded up to whole microseconds (the receive-timestamp resolution of the link, see
``edl.avionics.gnc``) and written into ``Message.timestamp`` (seconds). Frames are handed to the inner bus
when the clock has passed their delivery time, during any ``send``/``recv`` call or :meth:`FaultyBus.service`.
Everything random comes from the ``numpy.random.Generator`` passed in; the clock is a callable returning
integer ns (``edl.avionics.SimClock``), so runs are deterministic and need no sleeping.

Every action is counted per (event, identifier) in :attr:`FaultyBus.counts`; see :data:`EVENTS`.
"""

from __future__ import annotations

import heapq
import weakref
from collections import Counter
from collections.abc import Callable

import can
import numpy as np

from edl.config.link import FaultConfig, Window, _windows  # noqa: F401  (re-exported)
from edl.errors import LinkError

#: events counted by FaultyBus.counts[(event, arbitration_id)]
EVENTS = (
    "offered",  # frames the node tried to send
    "refused_bus_off",  # send() raised because the controller was bus-off
    "dropped_random",  # lost in the Gilbert-Elliott good state
    "dropped_burst",  # lost in the bad state
    "aborted_bus_off",  # accepted but still waiting when bus-off began
    "corrupted",  # payload bits flipped (frame still delivered)
    "reordered",  # got the extra reorder delay
    "held_by_babble",  # delayed to the end of a babble window (arbitration lost)
    "delivered",  # handed to the inner bus
    "babble",  # babble frames injected
    "rx_discarded_bus_off",  # frames that reached this node while it was bus-off
)

_OPEN: weakref.WeakSet = weakref.WeakSet()


def open_fault_buses() -> list[FaultyBus]:
    """FaultyBus instances not shut down yet (the test suite checks that none is left open)."""
    return [b for b in _OPEN if not b._is_shutdown]


def _in_window(windows: tuple[Window, ...], t_ns: int) -> Window | None:
    for start, dur in windows:
        if start <= t_ns < start + dur:
            return start, dur
    return None


def _ceil_us(t_ns: int) -> int:
    return -(-t_ns // 1000) * 1000


class FaultyBus(can.BusABC):
    """A ``can.BusABC`` that injects the faults of ``config`` into the frames sent through it.

    Args:
        inner: the bus the frames go to (closed with this one when ``owns_inner``).
        config: the fault mix.
        rng: seeded ``numpy.random.Generator`` (the only source of randomness).
        clock: callable returning the current time in integer ns (``SimClock``).
        owns_inner: shut ``inner`` down in :meth:`shutdown`.
    """

    def __init__(
        self,
        inner: can.BusABC,
        config: FaultConfig,
        rng: np.random.Generator,
        clock: Callable[[], int],
        *,
        owns_inner: bool = True,
        **kwargs,
    ):
        if not isinstance(inner, can.BusABC):
            raise LinkError(f"FaultyBus inner={inner!r}: expected a can.BusABC")
        if getattr(inner, "preserve_timestamps", True) is False:
            raise LinkError(
                "FaultyBus inner: a virtual bus opened without preserve_timestamps=True would overwrite the "
                "simulated delivery times with the wall clock; open it with edl.avionics.open_bus or pass "
                "preserve_timestamps=True"
            )
        if not isinstance(config, FaultConfig):
            raise LinkError(f"FaultyBus config={config!r}: expected a FaultConfig")
        if not isinstance(rng, np.random.Generator):
            raise LinkError(f"FaultyBus rng={rng!r}: expected a seeded numpy.random.Generator")
        self.inner = inner
        self.config = config
        self.rng = rng
        self.clock = clock
        self.owns_inner = owns_inner
        self.counts: Counter[tuple[str, int]] = Counter()
        self._bad = False  # Gilbert-Elliott state
        self._heap: list[tuple[int, int, bool, can.Message]] = []  # (t_release_ns, order, babble, msg)
        self._order = 0
        self._babble_done: dict[Window, int] = {}
        self._was_bus_off = False
        self.channel_info = f"FaultyBus({inner.channel_info})"
        self._can_protocol = inner.protocol
        super().__init__(channel=getattr(inner, "channel_info", None), **kwargs)
        _OPEN.add(self)

    # --------------------------------------------------------------------------------- helpers
    def count(self, event: str, arbitration_id: int | None = None) -> int:
        """Count of one event, for one identifier or summed over all."""
        if event not in EVENTS:
            raise LinkError(f"FaultyBus.count event={event!r}: expected one of {EVENTS}")
        if arbitration_id is not None:
            return self.counts[(event, arbitration_id)]
        return sum(n for (e, _), n in self.counts.items() if e == event)

    @property
    def in_flight(self) -> int:
        """Frames of this node accepted but not yet delivered (babble excluded)."""
        return sum(1 for e in self._heap if not e[2])

    @property
    def state(self) -> can.BusState:
        return (
            can.BusState.ERROR
            if _in_window(self.config.bus_off_windows, self.clock())
            else can.BusState.ACTIVE
        )

    def _check_bus_off(self, now: int) -> bool:
        off = _in_window(self.config.bus_off_windows, now) is not None
        if off and not self._was_bus_off:
            for _, _, babble, m in self._heap:
                if not babble:
                    self.counts[("aborted_bus_off", m.arbitration_id)] += 1
            self._heap.clear()
        self._was_bus_off = off
        return off

    def _push(self, t_release: int, msg: can.Message, babble: bool = False) -> None:
        self._order += 1
        heapq.heappush(self._heap, (t_release, self._order, babble, msg))

    def _babble(self, now: int) -> None:
        """Queue the babble frames due by ``now`` (frame k of a window at start + k / rate)."""
        cfg = self.config
        if cfg.babble_rate_hz <= 0:
            return
        for start, dur in cfg.babble_windows:
            if now < start:
                break
            span = min(now, start + dur - 1) - start
            due = int(span * cfg.babble_rate_hz / 1e9) + 1
            done = self._babble_done.get((start, dur), 0)
            for k in range(done, due):
                t_k = start + int(k * 1e9 / cfg.babble_rate_hz)
                payload = self.rng.integers(0, 256, cfg.babble_length, dtype=np.uint8).tobytes()
                msg = can.Message(
                    arbitration_id=cfg.babble_id,
                    data=payload,
                    is_extended_id=False,
                    is_fd=cfg.babble_length > 8,
                    bitrate_switch=cfg.babble_length > 8,
                )
                self._push(_ceil_us(t_k), msg, babble=True)
                self.counts[("babble", cfg.babble_id)] += 1
            self._babble_done[(start, dur)] = max(done, due)

    def service(self) -> None:
        """Deliver every frame whose time has come and inject due babble (called by send/recv too).

        The babbler is modelled at this node's port: it is silent while this controller is bus-off.
        """
        now = self.clock()
        if self._check_bus_off(now):
            return
        self._babble(now)
        heap = self._heap
        while heap and heap[0][0] <= now:
            t, _, babble, msg = heapq.heappop(heap)
            msg.timestamp = t / 1e9
            self.inner.send(msg)
            if not babble:
                self.counts[("delivered", msg.arbitration_id)] += 1

    # --------------------------------------------------------------------------------- BusABC
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        cfg = self.config
        now = self.clock()
        arb = msg.arbitration_id
        self.counts[("offered", arb)] += 1
        if self._check_bus_off(now):
            self.counts[("refused_bus_off", arb)] += 1
            raise can.CanOperationError(f"{self.channel_info}: controller is bus-off at t={now} ns")
        self.service()
        msg = can.Message(
            timestamp=msg.timestamp,
            arbitration_id=arb,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=bytearray(msg.data),
            is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator,
        )
        if cfg.ids is not None and arb not in cfg.ids:
            self._push(_ceil_us(now), msg)
            self.service()
            return
        rng = self.rng
        # Gilbert-Elliott: step the state, then draw the loss in the new state
        if self._bad:
            self._bad = rng.random() >= cfg.burst_exit
        else:
            self._bad = cfg.burst_enter > 0 and rng.random() < cfg.burst_enter
        p_loss = cfg.burst_drop_rate if self._bad else cfg.drop_rate
        if p_loss > 0 and rng.random() < p_loss:
            self.counts[("dropped_burst" if self._bad else "dropped_random", arb)] += 1
            return
        if cfg.corrupt_rate > 0 and len(msg.data) and rng.random() < cfg.corrupt_rate:
            n_bits = len(msg.data) * 8
            k = int(rng.integers(1, min(cfg.corrupt_bits_max, n_bits) + 1))
            for bit in rng.choice(n_bits, size=k, replace=False):
                msg.data[int(bit) // 8] ^= 1 << (int(bit) % 8)
            self.counts[("corrupted", arb)] += 1
        delay = cfg.latency_ns
        if cfg.jitter_ns:
            delay += int(rng.integers(0, cfg.jitter_ns + 1))
        if cfg.reorder_rate > 0 and rng.random() < cfg.reorder_rate:
            delay += cfg.reorder_delay_ns
            self.counts[("reordered", arb)] += 1
        t_release = _ceil_us(now + delay)
        if cfg.babble_blocks and cfg.babble_rate_hz > 0 and arb > cfg.babble_id:
            win = _in_window(cfg.babble_windows, t_release)
            if win is not None:
                t_release = _ceil_us(win[0] + win[1])
                self.counts[("held_by_babble", arb)] += 1
        self._push(t_release, msg)
        self.service()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        now = self.clock()
        if self._check_bus_off(now):
            while (m := self.inner.recv(timeout=0)) is not None:
                self.counts[("rx_discarded_bus_off", m.arbitration_id)] += 1
            raise can.CanOperationError(f"{self.channel_info}: controller is bus-off at t={now} ns")
        self.service()
        return self.inner.recv(timeout=timeout), False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        if self.owns_inner:
            self.inner.shutdown()
