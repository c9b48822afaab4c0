"""The MOC on-board loop: scheduling within the budget, lock on a moving landmark, fixes with truth."""

import numpy as np
import pytest
from scipy.ndimage import fourier_shift

from correlator.bank import FilterSpec, synthesize_bank
from correlator.device import DeviceConfig, MocDevice
from correlator.errors import CorrelatorError
from correlator.schedule import NavHint
from correlator.synthetic import mars_scene
from correlator.tracker import TrackState
from correlator.views import training_views


@pytest.fixture(scope="module")
def bank():
    ref = mars_scene(128, seed=4)
    views = training_views(ref, np.linspace(-10, 10, 5), [0.95, 1.0, 1.05])
    specs = [
        FilterSpec("site", (0.0, 0.0, 0.0), (400.0, 1000.0), (0.0, 360.0), (63.5, 63.5)),
        FilterSpec("site", (0.0, 0.0, 0.0), (1000.0, 3000.0), (0.0, 360.0), (63.5, 63.5)),
    ]
    return ref, synthesize_bank(
        [(s, views.images) for s in specs], tune=False, tradeoff=(1.0, 0.1, 0.0), slm="bipolar_real"
    )


def test_locks_and_reports_fixes_against_truth(bank):
    ref, b = bank
    dev = MocDevice(b, config=DeviceConfig(frame_rate_hz=500.0))  # budget 2: both filters fit
    assert dev.budget == 2
    errs, states = [], []
    for i in range(8):
        d = (1.3 * i, -0.7 * i)  # landmark drifting at a known sub-pixel rate
        frame = np.fft.ifft2(fourier_shift(np.fft.fft2(ref), (d[1], d[0]))).real.astype(np.float32)
        r = dev.process(frame, NavHint(t_ns=i * 2_000_000, altitude_m=800.0))
        states.append(r.states["site"])
        for f in r.fixes:
            errs.append(np.hypot(f.u - (63.5 + d[0]), f.v - (63.5 + d[1])))
    # M-of-N lock (3 of 5): locked from the third frame on
    assert states[2] == TrackState.LOCK and all(s == TrackState.LOCK for s in states[2:])
    assert max(errs) < 0.3  # the SLM-coded filter locates Fourier-shifted frames to a fraction of a pixel
    # only the band containing 800 m is eligible: one filter per frame
    assert dev.filters_run == 8


def test_fill_budget_runs_the_full_rate_and_changes_nothing_the_tracker_sees(bank):
    # budget 2, one eligible filter per frame: fill_budget correlates the other one too (discarded), so
    # filters_run doubles, while every fix, PSR and state equals the plain device's
    ref, b = bank
    plain = MocDevice(b, config=DeviceConfig(frame_rate_hz=500.0))
    full = MocDevice(b, config=DeviceConfig(frame_rate_hz=500.0, fill_budget=True))
    for i in range(6):
        d = (1.3 * i, -0.7 * i)
        frame = np.fft.ifft2(fourier_shift(np.fft.fft2(ref), (d[1], d[0]))).real.astype(np.float32)
        hint = NavHint(t_ns=i * 2_000_000, altitude_m=800.0)
        a, c = plain.process(frame, hint), full.process(frame, hint)
        assert a.states == c.states
        assert [(f.u, f.v, f.psr, f.filter_index) for f in a.fixes] == [
            (f.u, f.v, f.psr, f.filter_index) for f in c.fixes
        ]
    assert plain.filters_run == 6 and full.filters_run == 12
    # no eligible filter at all: the budget is still spent, nothing reaches the tracker
    r = full.process(np.zeros((128, 128), np.float32), NavHint(t_ns=20_000_000, altitude_m=20_000.0))
    assert r.fixes == () and full.filters_run == 14


def test_no_filter_outside_every_band(bank):
    _, b = bank
    dev = MocDevice(b, config=DeviceConfig(frame_rate_hz=20.0))
    r = dev.process(np.zeros((128, 128), np.float32), NavHint(t_ns=0, altitude_m=20_000.0))
    assert r.fixes == () and dev.filters_run == 0


def test_bad_config():
    with pytest.raises(CorrelatorError, match="frame rate"):
        DeviceConfig(frame_rate_hz=2000.0, filter_rate_hz=1000.0)
    with pytest.raises(CorrelatorError, match="FilterBank"):
        MocDevice("not a bank")
