"""The MOC as a node on the avionics bus: video port in, correlator, fixes and heartbeat out on CAN.

:class:`MocNode` speaks only CAN (through any ``can.BusABC``): it consumes ``MOC_CMD`` (mode, bank,
filter window, PSR threshold) and ``GNC_STATE_HINT`` and produces ``MOC_FIX`` and ``MOC_STATUS``.
Frames arrive on the "video port" (:meth:`MocNode.submit_frame`, an in-memory hand-off with one slot:
a frame not yet processed when the next arrives is overwritten and counted, as on a frame grabber).

Timing model: the device cycles its filters at ``filter_cycle_ns`` (1 ms: 1000 filters per second, the
JPL MOC's rate), so the i-th fix of a frame becomes ready ``(i + 1)`` filter cycles after the step that
processed it and is sent in the first :meth:`MocNode.step` at or after that time.

The processor is pluggable: any callable ``(image (H, W) float32, t_exposure_ns) -> list[Fix]``. If it has
``configure(bank, filter_first, filter_count, psr_threshold)`` the node calls it for every accepted
command (a LinkError from it rejects the command); if it has ``on_state_hint(hint)`` the node passes every
accepted ``GNC_STATE_HINT``. :class:`CorrelatorProcessor` is the plain device on ``correlator.match``.

Bus faults never take the node down: a failed send (bus-off, controller error, ``OSError`` from the
driver) drops that frame (a fix is worthless late), counts it, and leaves mode, bank, counters and the
frame counter untouched; the seq counter advances only for frames actually put on the bus, so the
receiver's gap count sees wire losses only. A ``recv`` that raises is counted (``rx_errors``) and the
next :meth:`MocNode.step` reads again.

Received frames. Every frame read off the bus is counted in exactly one outcome
(``MocCounters.rx_frames == MocCounters.rx_accounted``):

- ``rx_ignored``: not a message the MOC consumes (fixes, heartbeats, foreign identifiers);
- ``cmd_accepted`` / ``hints_accepted``: applied;
- ``cmd_rejected`` / ``hints_rejected``: failed decoding (CRC, length, classic frame, reserved bits,
  range) or refused by the processor's ``configure``;
- ``cmd_repeated``: the seq of the command last applied (GN&C re-sends), not re-applied;
- ``cmd_old``: a seq behind the last applied one (modulo 256, half range): an older command is never
  re-applied. A GN&C that restarted its counter is followed after ``resync_frames`` such commands with
  consecutive seqs (each the previous + 1; the last may equal the last applied seq): the last of them is
  applied (``cmd_resyncs``). Limitation: commands carry no time stamp or boot epoch, so a replayed run of
  ``resync_frames`` consecutive old commands cannot be told from a restarted GN&C and is applied;
- ``hints_old``: ``t_state_ns`` older than the hint in use; ``hints_future``: ``t_state_ns`` more than
  ``hint_max_future_ns`` after the node clock (a clock fault must not make the hint fresh forever);
- ``rx_internal_errors``: an unexpected exception while handling the frame (must stay 0).

The heartbeat's ``cmd_rejected`` (saturating at 255) is ``cmd_rejected`` only, as the DBC defines it
(commands that failed decoding or the processor's checks); ``cmd_repeated`` and ``cmd_old`` are not in it.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can
import numpy as np

from edl.errors import LinkError

from .codec import (
    ID_GNC_STATE_HINT,
    ID_MOC_CMD,
    CommandFrame,
    FixFlags,
    FixFrame,
    FrameRejected,
    Health,
    LinkCodec,
    Mode,
    StateHintFrame,
    StatusFrame,
    default_codec,
)

LOG = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Fix:
    """One landmark fix from the processor (before the link quantises it).

    Attributes:
        landmark_id: landmark the filter recognises (0..65534).
        dx_px, dy_px: sub-pixel displacement of the landmark in the frame, columns (+x) and rows (+y), px.
        psr: peak-to-sidelobe ratio.
        valid: psr passed the threshold.
        filter_slot: position of the filter in the active window (0..255).
    """

    landmark_id: int
    dx_px: float
    dy_px: float
    psr: float
    valid: bool = True
    filter_slot: int = 0


Processor = Callable[[np.ndarray, int], Sequence[Fix]]


def _check_int(name: str, v, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise LinkError(f"{name}={v!r}: expected an integer {rng}")
    return v


@dataclass(frozen=True)
class MocConfig:
    """MOC node timing and limits (integer ns).

    Attributes:
        filter_cycle_ns: one filter correlation per cycle (1 ms = 1000 filters/s).
        heartbeat_period_ns: MOC_STATUS period (100 ms = 10 Hz).
        hint_max_age_ns: a state hint older than this sets Health.HINT_STALE.
        max_pending_fixes: fixes waiting to be sent beyond this are dropped (counted ``fixes_overflow``).
        initial_mode, initial_psr_threshold: state at power-up.
        hint_max_future_ns: a state hint stamped more than this after the node clock is refused.
        resync_frames: consecutive consistent older-seq commands that resynchronise the command counter.
    """

    filter_cycle_ns: int = 1_000_000
    heartbeat_period_ns: int = 100_000_000
    hint_max_age_ns: int = 200_000_000
    max_pending_fixes: int = 4096
    initial_mode: Mode = Mode.ACQUIRE
    initial_psr_threshold: float = 6.0
    hint_max_future_ns: int = 50_000_000
    resync_frames: int = 3

    def __post_init__(self):
        _check_int("MocConfig.filter_cycle_ns", self.filter_cycle_ns, 1)
        _check_int("MocConfig.heartbeat_period_ns", self.heartbeat_period_ns, 1)
        _check_int("MocConfig.hint_max_age_ns", self.hint_max_age_ns, 1)
        _check_int("MocConfig.max_pending_fixes", self.max_pending_fixes, 1)
        _check_int("MocConfig.hint_max_future_ns", self.hint_max_future_ns, 0)
        _check_int("MocConfig.resync_frames", self.resync_frames, 1, 64)
        object.__setattr__(self, "initial_mode", Mode(self.initial_mode))
        if not 0.0 <= self.initial_psr_threshold <= 655.35:
            raise LinkError(
                f"MocConfig.initial_psr_threshold={self.initial_psr_threshold!r}: expected [0, 655.35]"
            )


@dataclass
class MocCounters:
    """What the MOC node did (never reset, survive bus-off)."""

    frames_submitted: int = 0
    frames_processed: int = 0
    frames_ignored: int = 0  # arrived in STANDBY / SAFE
    video_dropped: int = 0  # overwritten at the video port
    processor_errors: int = 0
    fixes_generated: int = 0  # returned by the processor
    fixes_sent: int = 0  # put on the bus (= next fix seq, modulo 65536)
    fixes_tx_failed: int = 0  # send raised (bus-off, controller error)
    fixes_overflow: int = 0  # pending queue full
    fixes_unencodable: int = 0  # a value the message set cannot carry (e.g. landmark id 65535)
    status_sent: int = 0
    status_tx_failed: int = 0
    tx_failures: int = 0
    bus_off_count: int = 0
    rx_frames: int = 0
    rx_errors: int = 0  # recv raised (bus-off, controller error, OSError)
    cmd_accepted: int = 0
    cmd_rejected: int = 0
    hints_accepted: int = 0
    hints_rejected: int = 0
    rx_ignored: int = 0  # frames of other messages
    cmd_repeated: int = 0  # the last applied command again (not re-applied)
    cmd_old: int = 0  # older than the last applied command (never re-applied)
    cmd_resyncs: int = 0  # command counter resynchronised (a restarted GN&C)
    hints_old: int = 0  # t_state_ns older than the hint in use
    hints_future: int = 0  # t_state_ns beyond the node clock + hint_max_future_ns
    rx_internal_errors: int = 0  # must stay 0

    @property
    def rx_accounted(self) -> int:
        """Received frames with an outcome; equals ``rx_frames`` (tested)."""
        return (
            self.rx_ignored
            + self.cmd_accepted
            + self.cmd_rejected
            + self.cmd_repeated
            + self.cmd_old
            + self.hints_accepted
            + self.hints_rejected
            + self.hints_old
            + self.hints_future
            + self.rx_internal_errors
        )

    @property
    def fixes_unaccounted(self) -> int:
        return (
            self.fixes_generated
            - self.fixes_sent
            - self.fixes_tx_failed
            - self.fixes_overflow
            - self.fixes_unencodable
        )


class MocNode:
    """The MOC box: video port, processor, CAN I/O.

    Args:
        bus: any ``can.BusABC`` (possibly a :class:`~edl.avionics.FaultyBus`). Not closed by the node.
        processor: ``(image, t_exposure_ns) -> list[Fix]``; see the module docstring for optional hooks.
        clock: integer-ns clock (``SimClock``; ``time.time_ns`` on a real bus).
        config: :class:`MocConfig`.
        codec: :class:`~edl.avionics.LinkCodec` (default: the packaged DBC).
    """

    def __init__(
        self,
        bus: can.BusABC,
        processor: Processor,
        clock: Callable[[], int],
        *,
        config: MocConfig = MocConfig(),
        codec: LinkCodec | None = None,
    ):
        if not isinstance(bus, can.BusABC):
            raise LinkError(f"MocNode bus={bus!r}: expected a can.BusABC")
        if not callable(processor):
            raise LinkError(
                f"MocNode processor={processor!r}: expected a callable (image, t_exposure_ns) -> fixes"
            )
        self.bus = bus
        self.processor = processor
        self.clock = clock
        self.config = config
        self.codec = codec or default_codec()
        self.counters = MocCounters()
        self.mode = config.initial_mode
        self.bank = 0
        self.filter_first = 0
        self.filter_count = 0
        self.psr_threshold = float(config.initial_psr_threshold)
        self.hint: StateHintFrame | None = None
        self._slot: tuple[int, int, np.ndarray] | None = None
        self._overrun = False
        self._pending: deque[tuple[int, FixFrame]] = deque()
        self._fix_seq = 0
        self._status_seq = 0
        self._cmd_seq: int | None = None
        self._cmd_chain: tuple[int, int] | None = None  # (last older seq, consecutive count)
        self._next_heartbeat = 0
        self._health = 0
        self._tx_ok_since_failure = True

    # ------------------------------------------------------------------------------ video port
    def submit_frame(self, frame_id: int, t_exposure_ns: int, image) -> None:
        """Hand a video frame to the MOC (one slot; an unprocessed frame is overwritten and counted).

        Args:
            frame_id: camera frame number (the fix carries it modulo 65536).
            t_exposure_ns: mid-exposure time, integer ns on the node clock.
            image: (H, W) real image.
        """
        _check_int("submit_frame frame_id", frame_id, 0)
        _check_int("submit_frame t_exposure_ns", t_exposure_ns, 0, 2**64 - 1)
        img = np.asarray(image)
        if img.ndim != 2 or not np.issubdtype(img.dtype, np.number) or np.iscomplexobj(img):
            raise LinkError(f"submit_frame image: expected a real (H, W) array, got {img.dtype} {img.shape}")
        self.counters.frames_submitted += 1
        if self._slot is not None:
            self.counters.video_dropped += 1
            self._overrun = True
        self._slot = (frame_id, t_exposure_ns, img)

    # ------------------------------------------------------------------------------ rx
    def _on_command(self, cmd: CommandFrame) -> None:
        c = self.counters
        if self._cmd_seq is not None:
            d = (cmd.seq - self._cmd_seq) & 0xFF
            chain = self._cmd_chain
            continues = chain is not None and (cmd.seq - chain[0]) & 0xFF == 1
            if d == 0 and not continues:
                c.cmd_repeated += 1  # GN&C re-sends on change until acknowledged by the heartbeat
                return
            if d >= 0x80 or d == 0:
                # behind (or the last seq again, right after older ones): a restarted GN&C counts
                # 1, 2, 3, ... again; its commands are followed once resync_frames consecutive seqs came
                n = chain[1] + 1 if continues else 1
                self._cmd_chain = (cmd.seq, n)
                if n < self.config.resync_frames:
                    c.cmd_old += 1
                    return
                c.cmd_resyncs += 1
        self._cmd_chain = None
        configure = getattr(self.processor, "configure", None)
        if configure is not None:
            configure(cmd.bank, cmd.filter_first, cmd.filter_count, cmd.psr_threshold)
        self._cmd_seq = cmd.seq
        self.mode = cmd.mode
        self.bank = cmd.bank
        self.filter_first = cmd.filter_first
        self.filter_count = cmd.filter_count
        self.psr_threshold = cmd.psr_threshold
        self.counters.cmd_accepted += 1

    def _on_hint(self, hint: StateHintFrame, now: int) -> None:
        c = self.counters
        if hint.t_state_ns > now + self.config.hint_max_future_ns:
            c.hints_future += 1
            return
        if self.hint is not None and hint.t_state_ns < self.hint.t_state_ns:
            c.hints_old += 1
            return
        hook = getattr(self.processor, "on_state_hint", None)
        if hook is not None:
            hook(hint)
        self.hint = hint
        c.hints_accepted += 1

    def _receive(self, now: int) -> None:
        c = self.counters
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError) as exc:
                c.rx_errors += 1
                LOG.debug("MOC rx error (%s); retrying on the next step", exc)
                return
            except Exception:  # a driver bug must not take the box down either
                c.rx_errors += 1
                LOG.exception("MOC rx failed")
                return
            if msg is None:
                return
            c.rx_frames += 1
            if msg.is_extended_id or msg.arbitration_id not in (ID_MOC_CMD, ID_GNC_STATE_HINT):
                c.rx_ignored += 1
                continue
            is_cmd = msg.arbitration_id == ID_MOC_CMD
            try:
                frame = self.codec.decode(msg)
                if is_cmd:
                    self._on_command(frame)
                else:
                    self._on_hint(frame, now)
            except (FrameRejected, LinkError) as exc:
                LOG.debug("MOC rejected %s: %s", "command" if is_cmd else "state hint", exc)
                if is_cmd:
                    c.cmd_rejected += 1
                else:
                    c.hints_rejected += 1
            except Exception:
                c.rx_internal_errors += 1
                LOG.exception("MOC failed on %s", msg)

    # ------------------------------------------------------------------------------ processing
    def _process(self, now: int) -> None:
        if self._slot is None:
            return
        frame_id, t_exp, img = self._slot
        self._slot = None
        if self.mode not in (Mode.ACQUIRE, Mode.TRACK):
            self.counters.frames_ignored += 1
            return
        self.counters.frames_processed += 1
        try:
            fixes = list(self.processor(img.astype(np.float32, copy=False), t_exp))
        except Exception:  # a processing fault must not take the box down: flag it, keep running
            LOG.exception("MOC processor failed on frame %d", frame_id)
            self.counters.processor_errors += 1
            self._health |= Health.PROCESSOR_ERROR
            return
        base_flags = FixFlags.VIDEO_OVERRUN if self._overrun else FixFlags(0)
        self._overrun = False
        for i, fix in enumerate(fixes):
            self.counters.fixes_generated += 1
            if len(self._pending) >= self.config.max_pending_fixes:
                self.counters.fixes_overflow += 1
                continue
            self._pending.append(
                (
                    now + (i + 1) * self.config.filter_cycle_ns,
                    self._to_frame(fix, frame_id, t_exp, base_flags),
                )
            )

    def _to_frame(self, fix: Fix, frame_id: int, t_exp: int, flags: FixFlags) -> FixFrame:
        """Quantisation-ready frame: clip to the signal ranges and flag what was clipped."""
        s = self.codec.signals["MOC_FIX"]
        dx, dy, psr = float(fix.dx_px), float(fix.dy_px), float(fix.psr)
        lo, hi = s["dx_px"].minimum, s["dx_px"].maximum
        if not (math.isfinite(dx) and math.isfinite(dy) and lo <= dx <= hi and lo <= dy <= hi):
            flags |= FixFlags.SHIFT_CLIPPED
            dx = min(max(dx if math.isfinite(dx) else 0.0, lo), hi)
            dy = min(max(dy if math.isfinite(dy) else 0.0, lo), hi)
        if not (math.isfinite(psr) and 0.0 <= psr <= s["psr"].maximum):
            flags |= FixFlags.PSR_CLIPPED
            psr = min(max(psr if math.isfinite(psr) else 0.0, 0.0), s["psr"].maximum)
        if fix.valid and psr >= self.psr_threshold:
            flags |= FixFlags.VALID
        return FixFrame(
            seq=0,
            frame_counter=frame_id & 0xFFFF,
            landmark_id=int(fix.landmark_id),
            dx_px=dx,
            dy_px=dy,
            psr=psr,
            flags=int(flags),
            filter_slot=int(fix.filter_slot) & 0xFF,
            t_exposure_ns=t_exp,
        )

    # ------------------------------------------------------------------------------ tx
    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0)
        except (can.CanError, OSError) as exc:
            self.counters.tx_failures += 1
            if self._tx_ok_since_failure:
                self.counters.bus_off_count += 1
                LOG.info("MOC tx failed (%s); holding state until the bus returns", exc)
            self._tx_ok_since_failure = False
            return False
        if not self._tx_ok_since_failure:
            self._health |= Health.RECOVERED_FROM_BUS_OFF
        self._tx_ok_since_failure = True
        return True

    def _send_fixes(self, now: int) -> None:
        c = self.counters
        while self._pending and self._pending[0][0] <= now:
            _, f = self._pending.popleft()
            frame = FixFrame(
                self._fix_seq,
                f.frame_counter,
                f.landmark_id,
                f.dx_px,
                f.dy_px,
                f.psr,
                f.flags,
                f.filter_slot,
                f.t_exposure_ns,
            )
            try:
                msg = self.codec.encode(frame, timestamp_s=now / 1e9)
            except LinkError:
                LOG.exception("MOC could not encode fix %s", frame)
                c.fixes_unencodable += 1
                continue
            if self._send(msg):
                c.fixes_sent += 1
                self._fix_seq = (self._fix_seq + 1) & 0xFFFF
            else:
                c.fixes_tx_failed += 1

    def _status(self, now: int) -> StatusFrame:
        c = self.counters
        health = self._health
        if c.video_dropped:
            health |= Health.VIDEO_OVERRUN
        if self.hint is None or now - self.hint.t_state_ns > self.config.hint_max_age_ns:
            health |= Health.HINT_STALE
        active = getattr(self.processor, "active_filters", None)
        return StatusFrame(
            seq=self._status_seq,
            mode=self.mode,
            health=int(health),
            bank=self.bank,
            active_filters=min(int(active() if callable(active) else (active or 0)), 0xFFFF),
            frame_counter=c.frames_processed & 0xFFFF,
            fixes_sent=c.fixes_sent & 0xFFFF,
            tx_failures=c.tx_failures & 0xFFFF,
            bus_off_count=min(c.bus_off_count, 255),
            cmd_rejected=min(c.cmd_rejected, 255),
            video_dropped=min(c.video_dropped, 255),
        )

    def step(self) -> None:
        """One scheduler pass at the clock's current time: receive, process, send due fixes, heartbeat."""
        now = self.clock()
        self._receive(now)
        self._process(now)
        self._send_fixes(now)
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.config.heartbeat_period_ns
            if self._send(self.codec.encode(self._status(now), timestamp_s=now / 1e9)):
                self.counters.status_sent += 1
                self._status_seq = (self._status_seq + 1) & 0xFF
            else:
                self.counters.status_tx_failed += 1

    @property
    def fixes_pending(self) -> int:
        return len(self._pending)


class CorrelatorProcessor:
    """The plain MOC device: ``correlator.match`` over a filter stack, one fix per active filter.

    Args:
        filters: (K, H, W) complex64 frequency-domain filters (DC at [0, 0]) or a list of such stacks
            (one per bank, selected by ``MOC_CMD.bank``).
        landmark_ids: per bank, (K,) landmark id of each filter.
        altitude_bands_m: optional per bank (K, 2) [min, max] altitude [m] each filter is trained for; in
            TRACK mode (state hint present) only filters whose band contains the hint altitude run.
        psr_threshold: initial PSR threshold (commands override it).
        chunk: filters per correlation chunk (``correlator.match``).
        peak_kwargs: further ``correlator.find_peaks`` arguments (exclusion, sidelobe).

    A fix's (dx, dy) is the displacement of the filter's reference view in the frame (``Peaks.dx/dy``).
    """

    def __init__(
        self,
        filters,
        landmark_ids,
        *,
        altitude_bands_m=None,
        psr_threshold: float = 6.0,
        chunk: int = 8,
        **peak_kwargs,
    ):
        import torch

        import correlator

        self._correlator = correlator
        stacks = [filters] if not isinstance(filters, list | tuple) else list(filters)
        ids = [landmark_ids] if not isinstance(filters, list | tuple) else list(landmark_ids)
        bands = (
            [None] * len(stacks)
            if altitude_bands_m is None
            else ([altitude_bands_m] if not isinstance(filters, list | tuple) else list(altitude_bands_m))
        )
        if not (len(stacks) == len(ids) == len(bands)) or not stacks:
            raise LinkError(
                f"CorrelatorProcessor: {len(stacks)} filter stacks, {len(ids)} landmark id arrays and "
                f"{len(bands)} altitude band arrays; pass one of each per bank"
            )
        self.banks = []
        for b, (stack, lid, band) in enumerate(zip(stacks, ids, bands, strict=True)):
            prepared = correlator.prepare_filters(stack)
            k = len(prepared)
            lid = np.asarray(lid)
            if (
                lid.shape != (k,)
                or not np.issubdtype(lid.dtype, np.integer)
                or lid.min() < 0
                or lid.max() > 0xFFFE
            ):
                raise LinkError(
                    f"CorrelatorProcessor landmark_ids[{b}]: expected ({k},) integers in [0, 65534], got "
                    f"{lid.dtype} {lid.shape}"
                )
            if band is not None:
                band = np.asarray(band, dtype=np.float64)
                if band.shape != (k, 2) or not np.all(band[:, 0] <= band[:, 1]):
                    raise LinkError(
                        f"CorrelatorProcessor altitude_bands_m[{b}]: expected ({k}, 2) [min, max] rows"
                    )
            self.banks.append((prepared, lid.astype(np.int64), band))
        self.psr_threshold = float(psr_threshold)
        self.chunk = chunk
        self.peak_kwargs = peak_kwargs
        self.bank = 0
        self.first = 0
        self.count = 0
        self.altitude_m: float | None = None
        self._torch = torch

    def configure(self, bank: int, filter_first: int, filter_count: int, psr_threshold: float) -> None:
        """Apply a MOC_CMD selection; raises LinkError (the node then rejects the command)."""
        if not 0 <= bank < len(self.banks):
            raise LinkError(
                f"MOC_CMD.bank={bank}: this MOC holds {len(self.banks)} bank(s) (0..{len(self.banks) - 1})"
            )
        k = len(self.banks[bank][0])
        if not 0 <= filter_first < k:
            raise LinkError(f"MOC_CMD.filter_first={filter_first}: bank {bank} has {k} filters (0..{k - 1})")
        if filter_count > 256:
            raise LinkError(
                f"MOC_CMD.filter_count={filter_count}: at most 256 filters per window (filter_slot is 8 bit)"
            )
        self.bank, self.first, self.count, self.psr_threshold = (
            bank,
            filter_first,
            filter_count,
            psr_threshold,
        )

    def on_state_hint(self, hint: StateHintFrame) -> None:
        self.altitude_m = hint.altitude_m

    def _window(self) -> np.ndarray:
        prepared, _, band = self.banks[self.bank]
        k = len(prepared)
        stop = k if self.count == 0 else min(k, self.first + self.count)
        idx = np.arange(self.first, min(stop, self.first + 256))
        if band is not None and self.altitude_m is not None:
            idx = idx[(band[idx, 0] <= self.altitude_m) & (self.altitude_m <= band[idx, 1])]
        return idx

    def active_filters(self) -> int:
        return len(self._window())

    def __call__(self, image: np.ndarray, t_exposure_ns: int) -> list[Fix]:
        prepared, lid, _ = self.banks[self.bank]
        idx = self._window()
        if len(idx) == 0:
            return []
        sub = prepared if len(idx) == len(prepared) else self._select(prepared, idx)
        peaks = self._correlator.match(
            image[None], sub, chunk=self.chunk, psr_threshold=self.psr_threshold, **self.peak_kwargs
        )
        dx, dy, psr, valid = (t[0].cpu().numpy() for t in (peaks.dx, peaks.dy, peaks.psr, peaks.valid))
        return [
            Fix(int(lid[j]), float(dx[i]), float(dy[i]), float(psr[i]), bool(valid[i]), filter_slot=i)
            for i, j in enumerate(idx)
        ]

    def _select(self, prepared, idx: np.ndarray):
        return prepared.select(idx)
