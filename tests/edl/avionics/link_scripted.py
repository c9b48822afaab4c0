"""A deterministic stand-in processor for link tests: fixes computed from the frame's exposure time, so a
test can recompute exactly what the MOC generated and compare it with what the GN&C accepted."""

from __future__ import annotations

import numpy as np

from edl.avionics import Fix

FRAME_PERIOD_NS = 20_000_000
N_FIX = 20  # fixes per frame: 20 per 20 ms = 1000 fixes/s, one per 1 ms filter cycle
IMAGE = np.zeros((8, 8), dtype=np.float32)


def expected_fix(frame_id: int, slot: int) -> Fix:
    """Fix number ``slot`` of frame ``frame_id`` (values chosen to exercise sign, sub-pixel and range)."""
    dx = ((frame_id * 37 + slot * 11) % 4001 - 2000) / 7.3  # -274 .. 274 px: some beyond |256| (out of range)
    dy = ((frame_id * 13 + slot * 29) % 1001 - 500) / 9.1
    psr = ((frame_id * 7 + slot * 3) % 900) / 10.0
    return Fix(landmark_id=1000 + slot, dx_px=dx, dy_px=dy, psr=psr, valid=psr >= 6.0, filter_slot=slot)


class ScriptedProcessor:
    def __init__(self, n_fix: int = N_FIX, frame_period_ns: int = FRAME_PERIOD_NS):
        self.n_fix = n_fix
        self.frame_period_ns = frame_period_ns
        self.calls = 0

    def __call__(self, image, t_exposure_ns):
        self.calls += 1
        frame_id = t_exposure_ns // self.frame_period_ns
        return [expected_fix(frame_id, s) for s in range(self.n_fix)]


def quantised(v: float, step: float) -> float:
    return round(v / step) * step
