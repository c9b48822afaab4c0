"""The MOC's on-board loop: one frame in, landmark fixes out (bank + scheduler + correlator + tracker).

Per frame, with the navigation hint the GN&C sends (altitude, image rotation, optionally predicted
landmark pixels)::

    schedule = tracker.schedule(scheduler, hint)          # <= filter budget of this frame
    peaks    = correlator.match(frame, bank[schedule], optics, k=top_k)
    result   = tracker.update(hint, schedule, peaks)      # fixes with covariance, track states

This is the device as a whole, independent of how frames arrive or fixes leave (the CAN node in
``edl.link`` and the descent evaluation both drive it). The frame budget is
``floor(filter_rate_hz / frame_rate_hz)`` (the seed's MOC: 1000 filters/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .bank import FilterBank
from .correlate import match, prepare_filters
from .errors import CorrelatorError
from .schedule import FilterScheduler, NavHint, Schedule
from .tracker import FrameResult, Tracker, TrackerConfig


@dataclass(frozen=True)
class DeviceConfig:
    """MOC device parameters.

    Attributes:
        frame_rate_hz: camera frame rate, Hz.
        filter_rate_hz: filter correlations per second of the device (seed: 1000).
        top_k: peaks per filter passed to the tracker (> 1 lets gating pick a weaker true peak).
        use_coded: correlate with the SLM-coded filters (the device) rather than the ideal ones.
        chunk: filters per correlation chunk.
        band_margin, angle_margin_deg, edge_margin_px: scheduler margins (see correlator.schedule).
        fill_budget: correlate the full budget on every frame (an optical correlator tests filters at its
            fixed rate whether or not they are wanted): the scheduled filters first, then other bank
            filters in index order, in one correlation call; only the scheduled filters' peaks reach the
            tracker. For workload measurements (benchmarks/closed_loop.py); results are unchanged.
    """

    frame_rate_hz: float = 20.0
    filter_rate_hz: float = 1000.0
    top_k: int = 1
    use_coded: bool = True
    chunk: int = 8
    band_margin: float = 0.05
    angle_margin_deg: float = 5.0
    edge_margin_px: float = 0.0
    fill_budget: bool = False

    def __post_init__(self):
        if not (self.frame_rate_hz > 0 and self.filter_rate_hz >= self.frame_rate_hz):
            raise CorrelatorError(
                f"DeviceConfig: frame_rate_hz={self.frame_rate_hz} and filter_rate_hz={self.filter_rate_hz} "
                "need 0 < frame rate <= filter rate (at least one filter per frame)"
            )
        if isinstance(self.top_k, bool) or not isinstance(self.top_k, int) or self.top_k < 1:
            raise CorrelatorError(f"DeviceConfig.top_k={self.top_k!r}: expected an integer >= 1")


class MocDevice:
    """The MOC: a loaded bank, an optical model (None = ideal), a scheduler and a tracker.

    Args:
        bank: the :class:`~correlator.bank.FilterBank` loaded from its file.
        optics: :class:`correlator.optics.OpticalModel` or None (ideal correlator).
        config: :class:`DeviceConfig`.
        tracker_config: :class:`correlator.tracker.TrackerConfig`.
        generator: torch.Generator for the optical model's detector noise (required when it is noisy).
    """

    def __init__(
        self,
        bank: FilterBank,
        *,
        optics=None,
        config: DeviceConfig | None = None,
        tracker_config: TrackerConfig | None = None,
        generator: torch.Generator | None = None,
    ):
        if not isinstance(bank, FilterBank):
            raise CorrelatorError(f"bank: expected a correlator.bank.FilterBank, got {type(bank).__name__}")
        self.bank = bank
        self.optics = optics
        self.config = config or DeviceConfig()
        self.generator = generator
        self.frame_shape = tuple(bank.frame_shape)
        self._filters = prepare_filters(bank.coded if self.config.use_coded else bank.ideal)
        self.scheduler = FilterScheduler(
            bank,
            self.frame_shape,
            frame_rate_hz=self.config.frame_rate_hz,
            filter_rate_hz=self.config.filter_rate_hz,
            band_margin=self.config.band_margin,
            angle_margin_deg=self.config.angle_margin_deg,
            edge_margin_px=self.config.edge_margin_px,
        )
        self.tracker = Tracker(bank, self.frame_shape, tracker_config)
        self.last_schedule: Schedule | None = None
        self.filters_run = 0

    @property
    def budget(self) -> int:
        return self.scheduler.budget

    def process(self, frame, hint: NavHint) -> FrameResult:
        """Correlate one (H, W) frame with the filters scheduled for ``hint`` and update the tracks."""
        schedule = self.tracker.schedule(self.scheduler, hint)
        self.last_schedule = schedule
        idx = list(schedule.indices)
        run = idx
        if self.config.fill_budget and len(idx) < self.budget and len(self.bank):
            taken = set(idx)
            rest = [i for i in range(len(self.bank)) if i not in taken] or list(range(len(self.bank)))
            run = idx + [rest[j % len(rest)] for j in range(self.budget - len(idx))]
        if run:
            peaks = match(
                torch.as_tensor(frame)[None] if not isinstance(frame, torch.Tensor) else frame[None],
                self._filters.select(run),
                self.optics,
                chunk=self.config.chunk,
                generator=self.generator,
                k=self.config.top_k,
                psr_threshold=self.tracker.config.psr_threshold,
            )
            self.filters_run += len(run)
            if len(run) > len(idx):  # the padding's peaks are discarded
                peaks = _first_filters(peaks, len(idx)) if idx else None
        else:
            peaks = None
        return self.tracker.update(hint, schedule, peaks if peaks is not None else _no_peaks())


def _first_filters(peaks, n: int):
    """The peaks of the first ``n`` filters (dimension 1 of every field)."""
    from dataclasses import fields

    return type(peaks)(**{f.name: getattr(peaks, f.name)[:, :n] for f in fields(peaks)})


def _no_peaks():
    from .peaks import Peaks

    z = torch.zeros(1, 0)
    return Peaks(dx=z, dy=z, psr=z, peak=z, valid=z.bool(), row=z.long(), col=z.long())
