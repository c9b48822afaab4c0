"""The MOC device model: OT-MACH synthesis, SLM coding, optical correlation, peaks, banks and tracking.

Pure torch/kornia; imports nothing of ``edl`` or ``guidance``. Public entry points::

    H = correlator.otmach(train, alpha, beta, gamma)          # (H, W) complex64, DC at [0, 0]
    planes = correlator.correlate(frames, filters, optics)    # (B, K, H, W) intensity
    peaks = correlator.find_peaks(planes)                     # dx, dy, psr of shape (B, K)
    peaks = correlator.match(frames, filters, chunk=8)        # streamed correlate + find_peaks
"""

from .correlate import PreparedFilters, correlate, match, prepare_filters
from .errors import BankFileError, CorrelatorError, SLMError
from .otmach import is_hermitian, otmach
from .peaks import Peaks, find_peaks
from .preprocess import DEFAULT_PREPROCESS, Preprocess

__all__ = [
    "DEFAULT_PREPROCESS",
    "BankFileError",
    "CorrelatorError",
    "Peaks",
    "PreparedFilters",
    "Preprocess",
    "SLMError",
    "correlate",
    "find_peaks",
    "is_hermitian",
    "match",
    "otmach",
    "prepare_filters",
]
