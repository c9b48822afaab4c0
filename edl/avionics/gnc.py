"""The GN&C side of the link: fixes off the bus into timestamped measurements, with exact accounting.

:class:`GncAdapter` reads any ``can.BusABC``. Every received frame ends in exactly one outcome: an
accepted :class:`Measurement`, an accepted heartbeat, or a rejection with a :class:`RejectReason`.
:meth:`GncAdapter.poll` never raises: bus errors (bus-off) are counted and the next poll tries again,
so the adapter recovers by itself when the bus returns.

Sequence accounting (``MOC_FIX.seq``, +1 per fix frame the MOC put on the bus, modulo 65536). A fix
whose E2E CRC checks out has a trustworthy seq. With ``expected`` the next seq:

- ``d = (seq - expected) mod 65536 < 32768``: in order after ``d`` missing fixes, which are noted as
  *pending missing*; ``expected = seq + 1``.
- otherwise the fix is behind: if its seq is pending missing it arrived late (``OUT_OF_ORDER``, and it
  is no longer missing), else it is a ``DUPLICATE``.
- a pending missing seq more than ``reorder_window`` behind ``expected`` becomes *lost* for good.

So each seq the MOC sent is, at the end, exactly one of: accepted, rejected after the sequence check
(``STALE``, ``FUTURE``, ``OUT_OF_RANGE``, ``RESERVED_BITS``, ``OUT_OF_ORDER``) or missing (never received
intact: dropped, corrupted, aborted). :meth:`GncAdapter.finalize` adds the fixes sent after the last
one received, from the heartbeat's ``fixes_sent`` counter. Limitation: a run of 32768 or more
consecutive lost fixes (33 s at 1000 fixes/s) aliases the 16-bit counter.

Receive time: by default the frame's receive timestamp (``Message.timestamp``: the controller's RX
time stamp on a real bus, the delivery time on the simulated one), quantised to ``rx_resolution_ns``
(1 µs, the resolution of ASC logs and of typical CAN controller timer counters), which makes a replay
from an ASC or BLF log bit-identical to the live run. ``rx_time="clock"`` uses the adapter's clock.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import can

from edl.errors import LinkError

from .codec import (
    ID_MOC_FIX,
    CommandFrame,
    FixFlags,
    FrameRejected,
    LinkCodec,
    Mode,
    RejectReason,
    StateHintFrame,
    StatusFrame,
    default_codec,
)

LOG = logging.getLogger(__name__)

#: rejection reasons that consume a sequence number (the frame passed the CRC check)
SEQ_REASONS = frozenset(
    {
        RejectReason.STALE,
        RejectReason.FUTURE,
        RejectReason.OUT_OF_RANGE,
        RejectReason.RESERVED_BITS,
        RejectReason.OUT_OF_ORDER,
    }
)


@dataclass(frozen=True, slots=True)
class Measurement:
    """A landmark fix as the navigation filter gets it.

    Attributes:
        landmark_id: landmark recognised (0..65534).
        dx_px, dy_px: displacement of the landmark in the image, columns (+x) / rows (+y), px (1/64 px steps).
        psr: peak-to-sidelobe ratio (0.01 steps).
        t_exposure_ns: mid-exposure time of the frame the fix was measured in, ns.
        t_received_ns: receive time, ns (quantised to the adapter's rx resolution).
        frame_counter: video frame number modulo 65536.
        seq: link sequence number.
        filter_slot: filter position in the MOC's active window.
        flags: ``FixFlags`` bits.
    """

    landmark_id: int
    dx_px: float
    dy_px: float
    psr: float
    t_exposure_ns: int
    t_received_ns: int
    frame_counter: int
    seq: int
    filter_slot: int
    flags: int

    @property
    def valid(self) -> bool:
        """The MOC judged the peak valid (PSR above its threshold)."""
        return bool(self.flags & FixFlags.VALID)

    @property
    def latency_ns(self) -> int:
        return self.t_received_ns - self.t_exposure_ns


@dataclass(frozen=True)
class GncConfig:
    """Acceptance limits of the GN&C adapter.

    Attributes:
        max_age_ns: a fix received more than this after its exposure is STALE (50 ms: the navigation
            filter's measurement window at 20 Hz updates).
        max_future_ns: a fix exposed more than this after its receive time is FUTURE (clock fault).
        max_abs_shift_px: |dx|, |dy| beyond this are OUT_OF_RANGE (half the 512 px image).
        reorder_window: a missing seq this far behind the newest becomes lost for good (fixes).
        first_fix_seq: seq the MOC starts at (0 at power-up); None: learn it from the first fix.
        accept_out_of_order: accept a late fix (still subject to the age check) instead of rejecting it.
        rx_time: "frame" (the frame's receive timestamp) or "clock" (the adapter's clock at reception).
        rx_resolution_ns: receive times are rounded to this (1 µs).
        heartbeat_timeout_ns: no MOC_STATUS for this long means the MOC is silent.
    """

    max_age_ns: int = 50_000_000
    max_future_ns: int = 1_000_000
    max_abs_shift_px: float = 256.0
    reorder_window: int = 1024
    first_fix_seq: int | None = 0
    accept_out_of_order: bool = False
    rx_time: Literal["frame", "clock"] = "frame"
    rx_resolution_ns: int = 1000
    heartbeat_timeout_ns: int = 350_000_000

    def __post_init__(self):
        for name in ("max_age_ns", "max_future_ns", "rx_resolution_ns", "heartbeat_timeout_ns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "rx_resolution_ns" else 0):
                raise LinkError(f"GncConfig.{name}={v!r}: expected a non-negative integer number of ns")
        if not 0 < self.max_abs_shift_px <= 512:
            raise LinkError(f"GncConfig.max_abs_shift_px={self.max_abs_shift_px!r}: expected (0, 512] px")
        if isinstance(self.reorder_window, bool) or not 1 <= self.reorder_window < 32768:
            raise LinkError(
                f"GncConfig.reorder_window={self.reorder_window!r}: expected 1..32767 (half the seq range)"
            )
        if self.first_fix_seq is not None and not 0 <= self.first_fix_seq <= 0xFFFF:
            raise LinkError(f"GncConfig.first_fix_seq={self.first_fix_seq!r}: expected None or 0..65535")
        if self.rx_time not in ("frame", "clock"):
            raise LinkError(f"GncConfig.rx_time={self.rx_time!r}: expected 'frame' or 'clock'")


@dataclass
class GncStats:
    """Counters of the adapter. ``fix_rejected`` counts fix frames by reason; ``other_rejected`` the rest."""

    frames_received: int = 0
    fix_frames: int = 0
    fixes_accepted: int = 0
    fix_rejected: Counter = field(default_factory=Counter)
    status_accepted: int = 0
    status_missing: int = 0
    other_rejected: Counter = field(default_factory=Counter)  # (message name or "?", reason) -> n
    missing_lost: int = 0  # seq numbers given up on (beyond the reorder window or at finalize)
    missing_pending: int = 0  # seq numbers missing but still inside the reorder window
    gaps: int = 0  # gap events (a run of missing seqs counts once)
    rx_errors: int = 0  # recv raised (bus-off, controller error)
    internal_errors: int = 0  # must stay 0: an exception inside the classification

    @property
    def missing(self) -> int:
        return self.missing_lost + self.missing_pending

    @property
    def frames_accounted(self) -> int:
        """Received frames with an outcome; equals ``frames_received`` by construction (tested)."""
        return (
            self.fixes_accepted
            + sum(self.fix_rejected.values())
            + self.status_accepted
            + sum(self.other_rejected.values())
            + self.internal_errors
        )

    @property
    def fix_seq_accounted(self) -> int:
        """Sequence numbers accounted for: should equal the MOC's ``fixes_sent`` once finalized."""
        return self.fixes_accepted + sum(self.fix_rejected[r] for r in SEQ_REASONS) + self.missing

    def summary(self) -> dict:
        return {
            "frames_received": self.frames_received,
            "fixes_accepted": self.fixes_accepted,
            "fix_rejected": {r.value: n for r, n in sorted(self.fix_rejected.items())},
            "missing_lost": self.missing_lost,
            "missing_pending": self.missing_pending,
            "gaps": self.gaps,
            "status_accepted": self.status_accepted,
            "status_missing": self.status_missing,
            "other_rejected": {f"{m}:{r.value}": n for (m, r), n in sorted(self.other_rejected.items())},
            "rx_errors": self.rx_errors,
            "internal_errors": self.internal_errors,
        }


class GncAdapter:
    """Decode ``MOC_FIX`` / ``MOC_STATUS`` into measurements; send commands and state hints.

    Args:
        bus: any ``can.BusABC`` or None (offline use: :meth:`process` and :func:`edl.avionics.replay`).
        clock: integer-ns clock (needed for ``rx_time="clock"`` and for ``moc_alive``).
        config: :class:`GncConfig`.
        codec: :class:`~edl.avionics.LinkCodec`.
        recorder: a ``can.Listener`` (e.g. :class:`~edl.avionics.LinkRecorder`) given every frame received.
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        clock: Callable[[], int] | None = None,
        *,
        config: GncConfig = GncConfig(),
        codec: LinkCodec | None = None,
        recorder: can.Listener | None = None,
    ):
        if bus is not None and not isinstance(bus, can.BusABC):
            raise LinkError(f"GncAdapter bus={bus!r}: expected a can.BusABC or None")
        if config.rx_time == "clock" and clock is None:
            raise LinkError("GncAdapter: config.rx_time='clock' needs a clock")
        self.bus = bus
        self.clock = clock
        self.config = config
        self.codec = codec or default_codec()
        self.recorder = recorder
        self.stats = GncStats()
        self.measurements: list[Measurement] = []
        self.last_status: StatusFrame | None = None
        self.last_status_rx_ns: int | None = None
        self._expected: int | None = config.first_fix_seq
        self._missing: OrderedDict[int, None] = OrderedDict()
        self._status_seq: int | None = None
        self._cmd_seq = 0
        self._hint_seq = 0
        self.tx_failures = 0

    # ------------------------------------------------------------------------------ receive
    def poll(self) -> list[Measurement]:
        """Read every frame waiting on the bus; return the new measurements. Never raises."""
        new: list[Measurement] = []
        if self.bus is None:
            return new
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except can.CanError as exc:
                self.stats.rx_errors += 1
                LOG.debug("GN&C rx error (%s); retrying on the next poll", exc)
                break
            except Exception:  # a driver bug must not stop the GN&C loop either
                self.stats.rx_errors += 1
                LOG.exception("GN&C rx failed")
                break
            if msg is None:
                break
            if self.recorder is not None:
                try:
                    self.recorder.on_message_received(msg)
                except Exception:
                    LOG.exception("GN&C recorder failed; frame still processed")
            m = self.process(msg)
            if m is not None:
                new.append(m)
        return new

    def _rx_ns(self, msg: can.Message) -> int:
        res = self.config.rx_resolution_ns
        if self.config.rx_time == "clock":
            return (self.clock() + res // 2) // res * res
        return round(msg.timestamp * (1e9 / res)) * res

    def process(self, msg: can.Message, t_received_ns: int | None = None) -> Measurement | None:
        """Classify one frame (exactly one outcome is counted); returns the measurement if accepted.

        ``t_received_ns`` overrides the receive time (replay). Never raises.
        """
        self.stats.frames_received += 1
        try:
            t_rx = self._rx_ns(msg) if t_received_ns is None else t_received_ns
            return self._classify(msg, t_rx)
        except Exception:
            self.stats.internal_errors += 1
            LOG.exception("GN&C adapter failed on %s", msg)
            return None

    def _reject_other(self, name: str, reason: RejectReason) -> None:
        self.stats.other_rejected[(name, reason)] += 1

    def _classify(self, msg: can.Message, t_rx: int) -> Measurement | None:
        st = self.stats
        is_fix = msg.arbitration_id == ID_MOC_FIX and not msg.is_extended_id
        if is_fix:
            st.fix_frames += 1
        try:
            name, raw = self.codec.unpack(msg)
        except FrameRejected as r:
            if is_fix:
                st.fix_rejected[r.reason] += 1
            else:
                known = None if msg.is_extended_id else self.codec.by_id.get(msg.arbitration_id)
                self._reject_other(known or "?", r.reason)
            return None
        if name == "MOC_STATUS":
            return self._on_status(raw, t_rx)
        if name != "MOC_FIX":
            self._reject_other(name, RejectReason.NOT_FOR_ME)
            return None
        seq = raw["seq"]
        late = self._sequence(seq)
        if late is not None and not (late is RejectReason.OUT_OF_ORDER and self.config.accept_out_of_order):
            st.fix_rejected[late] += 1
            return None
        try:
            f = self.codec.build(name, raw)
        except FrameRejected as r:
            st.fix_rejected[r.reason] += 1
            return None
        cfg = self.config
        reason = None
        if abs(f.dx_px) > cfg.max_abs_shift_px or abs(f.dy_px) > cfg.max_abs_shift_px:
            reason = RejectReason.OUT_OF_RANGE
        elif f.t_exposure_ns > t_rx + cfg.max_future_ns:
            reason = RejectReason.FUTURE
        elif t_rx - f.t_exposure_ns > cfg.max_age_ns:
            reason = RejectReason.STALE
        if reason is not None:
            st.fix_rejected[reason] += 1
            return None
        m = Measurement(
            f.landmark_id,
            f.dx_px,
            f.dy_px,
            f.psr,
            f.t_exposure_ns,
            t_rx,
            f.frame_counter,
            f.seq,
            f.filter_slot,
            f.flags,
        )
        st.fixes_accepted += 1
        self.measurements.append(m)
        return m

    def _sequence(self, seq: int) -> RejectReason | None:
        st = self.stats
        if self._expected is None:
            self._expected = seq
        d = (seq - self._expected) & 0xFFFF
        if d < 0x8000:
            if d:
                st.gaps += 1
                for k in range(d):
                    self._missing[(self._expected + k) & 0xFFFF] = None
            self._expected = (seq + 1) & 0xFFFF
            window = self.config.reorder_window
            while self._missing:
                old = next(iter(self._missing))
                if (self._expected - old) & 0xFFFF <= window:
                    break
                del self._missing[old]
                st.missing_lost += 1
            st.missing_pending = len(self._missing)
            return None
        if seq in self._missing:
            del self._missing[seq]
            st.missing_pending = len(self._missing)
            return RejectReason.OUT_OF_ORDER
        return RejectReason.DUPLICATE

    def _on_status(self, raw: dict, t_rx: int) -> None:
        try:
            status = self.codec.build("MOC_STATUS", raw)
        except FrameRejected as r:
            self._reject_other("MOC_STATUS", r.reason)
            return None
        if self._status_seq is not None:
            d = (status.seq - self._status_seq - 1) & 0xFF
            if d < 0x80:
                self.stats.status_missing += d
        self._status_seq = status.seq
        self.last_status = status
        self.last_status_rx_ns = t_rx
        self.stats.status_accepted += 1
        return None

    def finalize(self) -> GncStats:
        """End of run: fixes the last heartbeat says were sent but never seen become lost; so do all
        pending missing ones. Returns the stats."""
        st = self.stats
        if self.last_status is not None and self._expected is not None:
            d = (self.last_status.fixes_sent - self._expected) & 0xFFFF
            if 0 < d < 0x8000:
                st.gaps += 1
                st.missing_lost += d
                self._expected = self.last_status.fixes_sent
        st.missing_lost += len(self._missing)
        self._missing.clear()
        st.missing_pending = 0
        return st

    def moc_alive(self) -> bool:
        """A heartbeat arrived within ``heartbeat_timeout_ns`` of the adapter clock."""
        if self.last_status_rx_ns is None or self.clock is None:
            return False
        return self.clock() - self.last_status_rx_ns <= self.config.heartbeat_timeout_ns

    # ------------------------------------------------------------------------------ transmit
    def _send(self, frame) -> bool:
        if self.bus is None:
            raise LinkError("GncAdapter: no bus to send on (constructed with bus=None)")
        now = self.clock() if self.clock is not None else 0
        msg = self.codec.encode(frame, timestamp_s=now / 1e9)
        try:
            self.bus.send(msg, timeout=0)
        except can.CanError as exc:
            self.tx_failures += 1
            LOG.debug("GN&C tx failed: %s", exc)
            return False
        return True

    def send_command(
        self,
        mode: Mode,
        *,
        bank: int = 0,
        filter_first: int = 0,
        filter_count: int = 0,
        psr_threshold: float = 6.0,
    ) -> bool:
        """Send MOC_CMD; False (counted in ``tx_failures``) if the bus refused it. Bad values raise LinkError."""
        self._cmd_seq = (self._cmd_seq + 1) & 0xFF
        return self._send(
            CommandFrame(self._cmd_seq, Mode(mode), bank, filter_first, filter_count, psr_threshold)
        )

    def send_state_hint(
        self,
        altitude_m: float,
        q_BN,
        t_state_ns: int,
        *,
        east_m: float = 0.0,
        north_m: float = 0.0,
        pos_sigma_m: float = math.inf,
    ) -> bool:
        """Send GNC_STATE_HINT (altitude above the site [m], q_BN scalar first, time of validity [ns],
        estimated horizontal site-frame position [m] and its 1-σ [m]; ``inf`` = unknown)."""
        q = tuple(float(c) for c in q_BN)
        norm = sum(c * c for c in q) ** 0.5
        if len(q) != 4 or not abs(norm - 1.0) <= 1e-6:
            raise LinkError(
                f"send_state_hint q_BN={q_BN!r}: expected a unit quaternion (w, x, y, z), |q| = {norm:g}"
            )
        frame = StateHintFrame(
            self._hint_seq,
            float(altitude_m),
            q,
            t_state_ns,
            float(east_m),
            float(north_m),
            float(pos_sigma_m),
        )
        self._hint_seq = (self._hint_seq + 1) & 0xFF
        return self._send(frame)


__all__ = ["SEQ_REASONS", "GncAdapter", "GncConfig", "GncStats", "Measurement"]
