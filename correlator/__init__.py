"""The MOC device model: OT-MACH synthesis, SLM coding, optical correlation, peaks, banks and tracking.

Pure torch/kornia; imports nothing of ``edl`` or ``guidance``. Public entry points::

    H = correlator.otmach(train, alpha, beta, gamma)          # (H, W) complex64, DC at [0, 0]
    planes = correlator.correlate(frames, filters, optics)    # (B, K, H, W) intensity
    peaks = correlator.find_peaks(planes)                     # dx, dy, psr of shape (B, K)
    peaks = correlator.match(frames, filters, chunk=8)        # streamed correlate + find_peaks

Modules: :mod:`~correlator.preprocess`, :mod:`~correlator.otmach`, :mod:`~correlator.views` (training
views), :mod:`~correlator.tuning` (α, β, γ), :mod:`~correlator.slm` (coding domains, MED, histogram
stretch), :mod:`~correlator.optics` (4f device model), :mod:`~correlator.correlate`,
:mod:`~correlator.peaks`, :mod:`~correlator.bank` (bank files), :mod:`~correlator.schedule`,
:mod:`~correlator.tracker`, :mod:`~correlator.bench`.
"""

from .correlate import PreparedFilters, correlate, match, prepare_filters
from .errors import BankFileError, CorrelatorError, SLMError
from .optics import OpticalModel
from .otmach import is_hermitian, otmach
from .peaks import Peaks, find_peaks
from .preprocess import DEFAULT_PREPROCESS, Preprocess
from .slm import SLM, encode_filter, make_slm

__all__ = [
    "DEFAULT_PREPROCESS",
    "SLM",
    "BankFileError",
    "CorrelatorError",
    "OpticalModel",
    "Peaks",
    "PreparedFilters",
    "Preprocess",
    "SLMError",
    "correlate",
    "encode_filter",
    "find_peaks",
    "is_hermitian",
    "make_slm",
    "match",
    "otmach",
    "prepare_filters",
]
