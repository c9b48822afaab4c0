"""The GN&C side of the link: fixes off the bus into timestamped measurements, with exact accounting.

:class:`GncAdapter` reads any ``can.BusABC``. Every received frame ends in exactly one outcome: an
accepted :class:`Measurement`, an accepted heartbeat, or a rejection with a :class:`RejectReason`.
:meth:`GncAdapter.poll` never raises: bus errors (bus-off) are counted and the next poll tries again,
so the adapter recovers by itself when the bus returns.

Sequence accounting (``MOC_FIX.seq``, +1 per fix frame the MOC put on the bus, modulo 65536). A fix
whose E2E CRC checks out has a trustworthy seq, but not necessarily a plausible one (a babbling or
faulty node, a replay, a MOC reboot). The MOC sends its fixes in exposure order, so the adapter also
keeps ``newest``, the latest exposure time delivered. With ``expected`` the next seq,
``W = seq_window`` and ``R = reorder_window``:

- ``d = (seq - expected) mod 65536 <= W``: in order after ``d`` missing fixes, which are noted as
  *pending missing*; ``expected = seq + 1``. Exposed before ``newest``: a replay, ``DUPLICATE`` (the
  window is left as it is).
- ``1 <= expected - seq <= R`` and pending missing, exposed no later than the fix that revealed the gap:
  it arrived late (``OUT_OF_ORDER``, and it is no longer missing).
- anything else exposed no later than ``newest`` (or than the seq's earlier use) is a ``DUPLICATE``
  (a replay, babble); later, it is a *jump*: counted (``seq_jumps``) and **held**, never a new baseline
  by itself. A jump frame that would be ``STALE`` or ``FUTURE`` is not held (``SEQ_JUMP`` at once), so
  implausible frames can neither confirm nor break a chain. Held frames form one chain, sorted by seq,
  spanning at most ``W`` (a reordered pair stays in it; a frame that does not fit restarts it; a frame
  of the current window that fits it joins it: a restarted MOC whose seqs caught up with the old ones).
  The chain resynchronises the stream once it has ``resync_frames`` frames, or at once when the last
  heartbeat announced a restart (its ``fixes_sent``, the MOC's next fix seq, disagrees with
  ``expected``, or its ``seq`` went back to 0 from 127 or less) and the chain matches it. A resync moves
  ``expected`` to the announced seq or the chain's first (``seq_resyncs``; the distance skipped forward is
  ``resync_skipped``, not *missing*: a reboot and an outage cannot be told apart), turns the old pending
  missing into lost, and delivers the held frames in order (with their own receive times, so their age
  checks are the live ones). A frame of the current stream accepted in order discards the chain: its
  frames end as ``SEQ_JUMP``.
- a pending missing seq more than ``reorder_window`` behind ``expected`` becomes *lost* for good.

Limitation: a forged frame *inside* the window (``d <= W``) with a plausible exposure time is
indistinguishable from a loss followed by the next fix and is taken as one (the genuine fixes it
skipped then arrive ``OUT_OF_ORDER``). A late fix whose seq a silent restart reused is ``DUPLICATE``.

Outcome set (every received frame is counted in exactly one, at any time:
``frames_received == frames_accounted``): ``fixes_accepted``; ``fix_rejected[reason]`` (reasons of
:class:`RejectReason`, ``SEQ_JUMP`` included); ``fix_held`` (jump frames waiting for a resync: they
move to accepted/rejected later, or to ``SEQ_JUMP`` when the chain is discarded or at
:meth:`GncAdapter.finalize`);
``status_accepted``; ``other_rejected[(message, reason)]``; ``internal_errors`` (must stay 0).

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

_HOLD = object()  # sequence verdict: a jump, held for a resync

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
        seq_window: a fix up to this many seqs ahead of the expected one is in order after a gap; further
            ahead (or behind beyond ``reorder_window``) is a jump, held until resynchronised.
        resync_frames: consistent jump frames that resynchronise the stream without a heartbeat.
        heartbeat_seq_slack: a heartbeat's ``fixes_sent`` this far behind ``expected`` is still
            consistent (fixes overtaking the heartbeat on the bus).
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
    seq_window: int = 1024
    resync_frames: int = 3
    heartbeat_seq_slack: int = 64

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
        for name, hi in (("seq_window", 32767), ("resync_frames", 64), ("heartbeat_seq_slack", 32767)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
                raise LinkError(f"GncConfig.{name}={v!r}: expected an integer in [1, {hi}]")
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
    rx_errors: int = 0  # recv raised (bus-off, controller error, OSError)
    internal_errors: int = 0  # must stay 0: an exception inside the classification
    fix_held: int = 0  # jump frames held for a resync (an outcome still open)
    seq_jumps: int = 0  # fix frames that arrived outside the sequence window (events, not outcomes)
    seq_resyncs: int = 0  # times the fix stream was resynchronised to a new baseline
    resync_skipped: int = 0  # seq numbers jumped over by resyncs (forward distance)
    moc_restarts: int = 0  # heartbeats announcing a restart (fixes_sent inconsistent or seq back to 0)
    rx_time_invalid: int = 0  # frames whose receive timestamp was not finite (the adapter clock used)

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
            + self.fix_held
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
            "fix_held": self.fix_held,
            "seq_jumps": self.seq_jumps,
            "seq_resyncs": self.seq_resyncs,
            "resync_skipped": self.resync_skipped,
            "moc_restarts": self.moc_restarts,
            "rx_time_invalid": self.rx_time_invalid,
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
        self._missing: OrderedDict[int, int] = OrderedDict()  # missing seq -> t_exp of the fix after it
        self._status_seq: int | None = None
        self._seen: OrderedDict[int, int] = OrderedDict()  # consumed seq -> its raw t_exposure_ns
        self._held: list[tuple[int, dict, int]] = []  # jump chain: (seq, raw signals, t_rx)
        self._restart_seq: int | None = None  # next fix seq announced by a restart heartbeat
        self._t_newest: int | None = None  # newest exposure time delivered (replays are not later)
        self._cmd_seq = 0
        self._hint_seq = 0
        self.tx_failures = 0

    # ------------------------------------------------------------------------------ receive
    def poll(self) -> list[Measurement]:
        """Read every frame waiting on the bus; return the new measurements. Never raises."""
        if self.bus is None:
            return []
        n0 = len(self.measurements)
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError) as exc:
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
            self.process(msg)
        return self.measurements[n0:]

    def _rx_ns(self, msg: can.Message) -> int:
        res = self.config.rx_resolution_ns
        if self.config.rx_time == "clock":
            return (self.clock() + res // 2) // res * res
        t = msg.timestamp
        if not (isinstance(t, int | float) and math.isfinite(t) and 0 <= t < 1.8e10):
            # no usable controller time stamp: the adapter's clock, or 0 (every fix then STALE / FUTURE)
            self.stats.rx_time_invalid += 1
            return 0 if self.clock is None else (self.clock() + res // 2) // res * res
        return round(t * (1e9 / res)) * res

    def process(self, msg: can.Message, t_received_ns: int | None = None) -> Measurement | None:
        """Classify one frame (exactly one outcome is counted); returns the measurement if accepted.

        ``t_received_ns`` overrides the receive time (replay). Never raises. A frame that completes a
        resync also releases the held frames before it: they are appended to ``measurements`` (what
        :meth:`poll` returns), this call returns only the frame's own measurement.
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
        if self._held and self._continues_chain(seq, raw["t_exposure_ns"], t_rx):
            # a restarted MOC whose seqs caught up with the old window: its fixes stay one chain
            return self._hold(seq, raw, t_rx, jump=False)
        late = self._sequence(seq, raw["t_exposure_ns"])
        if late is _HOLD:
            return self._hold(seq, raw, t_rx)
        if late is None:
            self._restart_seq = None
            if self._held:
                self._drop_held()
        elif not (late is RejectReason.OUT_OF_ORDER and self.config.accept_out_of_order):
            st.fix_rejected[late] += 1
            return None
        return self._accept(name, raw, t_rx)

    def _accept(self, name: str, raw: dict, t_rx: int) -> Measurement | None:
        """Content and time checks of a fix that passed the sequence check."""
        st = self.stats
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
        if self._t_newest is None or f.t_exposure_ns > self._t_newest:
            self._t_newest = f.t_exposure_ns
        self.measurements.append(m)
        return m

    def _sequence(self, seq: int, t_exp: int) -> RejectReason | object | None:
        """None (in order), OUT_OF_ORDER, DUPLICATE or _HOLD (a jump); updates the window."""
        st = self.stats
        if self._expected is None:
            self._expected = seq
        newest = self._t_newest
        d = (seq - self._expected) & 0xFFFF
        if d <= self.config.seq_window:
            if newest is not None and t_exp < newest:
                # in the window but exposed before a fix already delivered: a replay (the MOC sends its
                # fixes in exposure order); the window is left as it is
                return RejectReason.DUPLICATE
            if d:
                st.gaps += 1
                for k in range(d):
                    self._missing[(self._expected + k) & 0xFFFF] = t_exp
            self._expected = (seq + 1) & 0xFFFF
            window = self.config.reorder_window
            while self._missing:
                old = next(iter(self._missing))
                if (self._expected - old) & 0xFFFF <= window:
                    break
                del self._missing[old]
                st.missing_lost += 1
            st.missing_pending = len(self._missing)
            self._consume(seq, t_exp)
            return None
        behind = (self._expected - seq) & 0xFFFF
        if behind <= self.config.reorder_window and self._missing.get(seq, -1) >= t_exp:
            # a late fix fills its gap (exposed no later than the fix that revealed the gap; a newer one
            # reusing that seq is a restarted MOC's)
            del self._missing[seq]
            st.missing_pending = len(self._missing)
            self._consume(seq, t_exp)
            return RejectReason.OUT_OF_ORDER
        if newest is not None and t_exp <= newest:
            return RejectReason.DUPLICATE  # not later than a fix delivered: a replay, never a new stream
        prev = self._seen.get(seq)
        if behind <= self.config.reorder_window and prev is not None and t_exp <= prev:
            return RejectReason.DUPLICATE
        # far from the window, or a seq already used with a newer exposure (a restarted MOC): a jump
        return _HOLD

    def _consume(self, seq: int, t_exp: int) -> None:
        seen = self._seen
        seen[seq] = t_exp
        seen.move_to_end(seq)
        if len(seen) > self.config.reorder_window:
            seen.popitem(last=False)

    def _plausible(self, t_exp: int, t_rx: int) -> bool:
        """The exposure time would pass the age and future checks at this receive time."""
        cfg = self.config
        return t_exp <= t_rx + cfg.max_future_ns and t_rx - t_exp <= cfg.max_age_ns

    def _continues_chain(self, seq: int, t_exp: int, t_rx: int) -> bool:
        """``seq`` is a new seq after the held chain's first (inside its window), its exposure time fits
        the chain's order (no earlier than the held frames before it, no later than those after it), and
        it is deliverable at this receive time."""
        held = self._held
        first = held[0][0]
        off = (seq - first) & 0xFFFF
        if not (0 < off <= self.config.seq_window and self._plausible(t_exp, t_rx)):
            return False
        for s, r, _ in held:
            o, t = (s - first) & 0xFFFF, r["t_exposure_ns"]
            if o == off or (o < off and t > t_exp) or (o > off and t < t_exp):
                return False
        return True

    def _hold(self, seq: int, raw: dict, t_rx: int, *, jump: bool = True) -> Measurement | None:
        """A jump frame: join (or restart) the held chain; resynchronise when it is confirmed."""
        st = self.stats
        st.seq_jumps += jump
        if not self._plausible(raw["t_exposure_ns"], t_rx):
            # it could never be delivered (stale, or from the future): not held, so it can neither
            # confirm nor break a chain of genuine frames
            st.fix_rejected[RejectReason.SEQ_JUMP] += 1
            return None
        w = self.config.seq_window
        held = self._held
        entry = (seq, raw, t_rx)
        if held:
            first = held[0][0]
            span = (held[-1][0] - first) & 0xFFFF
            ahead, back = (seq - first) & 0xFFFF, (first - seq) & 0xFFFF
            again = [r["t_exposure_ns"] for s, r, _ in held if s == seq]
            if again and raw["t_exposure_ns"] <= again[0]:
                st.fix_rejected[RejectReason.DUPLICATE] += 1  # a held frame again
                return None
            if again:  # the seq of a held frame, exposed later: the MOC restarted again
                self._drop_held()
                held.append(entry)
            elif ahead <= w:  # inside the chain's window: in seq order (a reordered pair is tolerated)
                i = len(held)
                while i and (held[i - 1][0] - first) & 0xFFFF > ahead:
                    i -= 1
                held.insert(i, entry)
            elif back + span <= w:  # just before the chain (its first frame arrived late)
                held.insert(0, entry)
            else:
                self._drop_held()
                held.append(entry)
        else:
            held.append(entry)
        st.fix_held = len(held)
        first = held[0][0]
        base = first
        announced = False
        rs = self._restart_seq
        if rs is not None:
            if (first - rs) & 0xFFFF <= w:  # the announced next seq, or fixes after it (some lost)
                announced, base = True, rs
            elif (rs - first) & 0xFFFF <= self.config.heartbeat_seq_slack:  # fixes overtook the heartbeat
                announced = True
        if not announced and len(held) < self.config.resync_frames:
            return None
        self._held = []
        st.fix_held = 0
        st.seq_resyncs += 1
        if self._expected is not None:
            fwd = (base - self._expected) & 0xFFFF
            st.resync_skipped += fwd if fwd < 0x8000 else 0
        st.missing_lost += len(self._missing)
        self._missing.clear()
        st.missing_pending = 0
        self._seen.clear()
        self._expected = base
        self._restart_seq = None
        m = None
        for s, r, t in held:
            late = self._sequence(s, r["t_exposure_ns"])
            if late is None:
                m = self._accept("MOC_FIX", r, t)
            else:  # a frame not later than one released before it: counted, not delivered
                st.fix_rejected[late if late is not _HOLD else RejectReason.SEQ_JUMP] += 1
                m = None
        return m

    def _drop_held(self) -> None:
        if not self._held:
            return
        self.stats.fix_rejected[RejectReason.SEQ_JUMP] += len(self._held)
        self._held.clear()
        self.stats.fix_held = 0

    def _on_status(self, raw: dict, t_rx: int) -> None:
        try:
            status = self.codec.build("MOC_STATUS", raw)
        except FrameRejected as r:
            self._reject_other("MOC_STATUS", r.reason)
            return None
        restart = False
        if self._status_seq is not None:
            d = (status.seq - self._status_seq - 1) & 0xFF
            # back to 0 from a seq <= 127 is a restart; from 128..254 it reads as a wrap past lost
            # heartbeats (an 8-bit counter cannot tell them apart; fixes_sent or the chain still can)
            restart = status.seq == 0 and d >= 0x80
            if d < 0x80 and not restart:
                self.stats.status_missing += d
        e = self._expected
        if e is not None:
            fwd, back = (status.fixes_sent - e) & 0xFFFF, (e - status.fixes_sent) & 0xFFFF
            if fwd > self.config.seq_window and back > self.config.heartbeat_seq_slack:
                restart = True  # the MOC's next fix seq is nowhere near ours
        if restart:
            # not a new baseline by itself (a replayed or forged heartbeat must not poison the stream):
            # the next jump frame that matches it resynchronises at once
            self.stats.moc_restarts += 1
            self._restart_seq = status.fixes_sent
        self._status_seq = status.seq
        self.last_status = status
        self.last_status_rx_ns = t_rx
        self.stats.status_accepted += 1
        return None

    def finalize(self) -> GncStats:
        """End of run: fixes the last heartbeat says were sent but never seen become lost; so do all
        pending missing ones. Returns the stats."""
        st = self.stats
        self._drop_held()  # an unconfirmed chain at the end: SEQ_JUMP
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
        except (can.CanError, OSError) as exc:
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
