"""Fault injection and accounting: each fault alone, then the issue's combined mix.

Every run checks the books exactly (MOC: generated = sent + tx failed + ...; link: sent = accepted +
rejected by reason + missing; missing = the wrapper's own drop/abort/corruption counts) and that every
accepted measurement is bit-for-bit the fix the MOC generated (quantised), so no fault can slip a
garbled fix through. Fault statistics are checked against the model's closed form with a stated
tolerance. All runs use the simulated clock: 1 s of link time takes ~0.2 s here.
"""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from edl.avionics import (
    FaultConfig,
    FaultyBus,
    GncConfig,
    Health,
    Mode,
    RejectReason,
    SimClock,
    default_codec,
)
from edl.avionics.codec import ID_MOC_FIX
from edl.avionics.demo import combined_faults, run_link
from edl.errors import LinkError
from tests.edl.avionics.link_scripted import (
    FRAME_PERIOD_NS,
    IMAGE,
    N_FIX,
    ScriptedProcessor,
    expected_fix,
    quantised,
)

CODEC = default_codec()
FIX_ONLY = frozenset({ID_MOC_FIX})
MAX_SHIFT = GncConfig().max_abs_shift_px


class Tap(can.Listener):
    """Records every frame the GN&C received (an independent view for the checks)."""

    def __init__(self):
        self.frames: list[can.Message] = []

    def on_message_received(self, msg):
        self.frames.append(msg)

    def fixes(self):
        """(seq, rx_ns, t_exposure_ns, frame) for fix frames whose CRC is intact."""
        out = []
        for m in self.frames:
            if m.arbitration_id != ID_MOC_FIX or m.is_extended_id:
                continue
            try:
                f = CODEC.decode(m)
            except Exception:
                continue
            out.append((f.seq, round(m.timestamp * 1e6) * 1000, f.t_exposure_ns, f))
        return out


def run(faults=None, seconds=1.0, **kw):
    return run_link(
        ScriptedProcessor(),
        lambda fid: IMAGE,
        faults=faults,
        duration_ns=int(seconds * 1e9),
        frame_period_ns=FRAME_PERIOD_NS,
        **kw,
    )


def check_books(r, *, explained=True):
    acc = r.accounting
    assert acc["moc_balanced"], acc
    assert acc["link_balanced"], acc
    if explained:
        assert acc["missing_explained"], acc
        assert acc["crc_explained"], acc
    assert r.gnc.internal_errors == 0
    assert r.gnc.frames_accounted == r.gnc.frames_received
    # every accepted measurement is exactly what the MOC generated for (frame, slot), quantised
    for m in r.measurements:
        f = expected_fix(m.t_exposure_ns // FRAME_PERIOD_NS, m.filter_slot)
        assert m.landmark_id == f.landmark_id
        assert m.dx_px == quantised(f.dx_px, 1 / 64) and m.dy_px == quantised(f.dy_px, 1 / 64)
        assert m.psr == round(f.psr / 0.01) * 0.01
        assert m.frame_counter == (m.t_exposure_ns // FRAME_PERIOD_NS) & 0xFFFF


def n_out_of_range(r) -> int:
    """Fixes the GN&C must reject as out of range: |dx| or |dy| beyond 256 px after quantisation."""
    return sum(1 for m in r.measurements if abs(m.dx_px) > MAX_SHIFT or abs(m.dy_px) > MAX_SHIFT)


# -------------------------------------------------------------------------------------- clean link
def test_clean_link_delivers_everything_once():
    tap = Tap()
    r = run(tap=tap)
    check_books(r)
    assert r.moc.fixes_generated == 1000 == r.moc.fixes_sent  # 50 frames x 20 fixes in 1 s
    # out-of-range shifts are the only rejections; the count matches an independent recount of the script
    want_oor = sum(
        1
        for fid in range(50)
        for s in range(N_FIX)
        if max(
            abs(quantised(expected_fix(fid, s).dx_px, 1 / 64)),
            abs(quantised(expected_fix(fid, s).dy_px, 1 / 64)),
        )
        > MAX_SHIFT
    )
    assert want_oor > 0
    assert r.gnc.fix_rejected == {RejectReason.OUT_OF_RANGE: want_oor}
    assert r.gnc.fixes_accepted == 1000 - want_oor
    assert r.gnc.missing == 0
    # seq 0..999 arrive in order; age = (slot + 1) filter cycles exactly (no bus delay)
    assert [s for s, *_ in tap.fixes()] == list(range(1000))
    for m in r.measurements:
        assert m.latency_ns == (m.filter_slot + 1) * 1_000_000


# -------------------------------------------------------------------------------------- drops
def test_independent_drops():
    r = run(FaultConfig(drop_rate=0.10, ids=FIX_ONLY), seed=3)
    check_books(r)
    dropped = r.accounting["missing_by_cause"]["dropped_random"]
    assert r.gnc.missing == dropped
    # binomial(1000, 0.1): sd 9.5 frames; 4 sd
    assert abs(dropped - 100) < 4 * math.sqrt(1000 * 0.1 * 0.9)


def test_gilbert_elliott_bursts():
    # good state loses nothing, bad state everything: each gap the GN&C sees is one bad-state sojourn.
    p, q = 0.02, 0.25
    r = run(FaultConfig(burst_enter=p, burst_exit=q, burst_drop_rate=1.0, ids=FIX_ONLY), seconds=5.0, seed=11)
    check_books(r)
    lost = r.accounting["missing_by_cause"]["dropped_burst"]
    assert lost == r.gnc.missing and r.accounting["missing_by_cause"]["dropped_random"] == 0
    n = r.moc.fixes_sent + lost
    # stationary loss = P(bad) = p / (p + q) = 0.074; sojourns ~92 in 5000 frames, geometric length with
    # mean 1/q = 4 and sd sqrt(1-q)/q = 3.5 -> sd of the mean ~0.36; allow 4 sd on both statistics
    pi_bad = p / (p + q)
    assert abs(lost / n - pi_bad) < 4 * math.sqrt(pi_bad * (1 - pi_bad) / n) * math.sqrt(
        1 + 2 * (1 - p - q) / (p + q)
    )
    mean_burst = lost / r.gnc.gaps
    assert abs(mean_burst - 1 / q) < 4 * (math.sqrt(1 - q) / q) / math.sqrt(r.gnc.gaps)


# -------------------------------------------------------------------------------------- timing
def test_latency_and_jitter_make_late_fixes_stale():
    lat, jit = 25_000_000, 900_000  # jitter < 1 ms spacing: no reordering, only ageing
    tap = Tap()
    r = run(
        FaultConfig(latency_ns=lat, jitter_ns=jit, ids=FIX_ONLY),
        seed=5,
        tap=tap,
        gnc_config=GncConfig(max_age_ns=45_000_000),
    )
    check_books(r)
    fixes = tap.fixes()
    # every delivered fix: age - (slot + 1) cycles within [latency, latency + jitter] (+ the 1 µs grid)
    for _, rx, t_exp, f in fixes:
        extra = rx - t_exp - (f.filter_slot + 1) * 1_000_000
        assert lat <= extra <= lat + jit + 1000
    # independent recount of the staleness rule from the tap's receive times
    want_stale = sum(1 for _, rx, t_exp, _ in fixes if rx - t_exp > 45_000_000)
    assert want_stale > 40  # slot 19 is 45 ms + jitter old: nearly all 50 of them
    assert r.gnc.fix_rejected[RejectReason.STALE] == want_stale
    assert RejectReason.OUT_OF_ORDER not in r.gnc.fix_rejected


def test_reordering_is_detected_and_counted():
    tap = Tap()
    r = run(FaultConfig(reorder_rate=0.05, reorder_delay_ns=2_500_000, ids=FIX_ONLY), seed=7, tap=tap)
    check_books(r)
    reordered = r.fault_counts["moc"][("reordered", ID_MOC_FIX)]
    # independent: a fix arriving after one with a higher seq is out of order
    seqs = [s for s, *_ in tap.fixes()]
    late = sum(1 for i, s in enumerate(seqs) if i and s < max(seqs[:i]))
    assert late == r.gnc.fix_rejected[RejectReason.OUT_OF_ORDER]
    # a 2.5 ms hold is overtaken by the next fix 1 ms later unless it is the very last fix
    assert reordered - 1 <= late <= reordered and reordered > 20
    assert r.gnc.missing == 0


def test_accept_out_of_order_option():
    r = run(
        FaultConfig(reorder_rate=0.05, reorder_delay_ns=2_500_000, ids=FIX_ONLY),
        seed=7,
        gnc_config=GncConfig(accept_out_of_order=True),
    )
    check_books(r)
    assert RejectReason.OUT_OF_ORDER not in r.gnc.fix_rejected
    assert r.gnc.fixes_accepted + r.gnc.fix_rejected[RejectReason.OUT_OF_RANGE] == 1000


# -------------------------------------------------------------------------------------- corruption
def test_corruption_is_caught_by_e2e_crc():
    r = run(FaultConfig(corrupt_rate=0.05, corrupt_bits_max=8, ids=FIX_ONLY), seed=9)
    check_books(r)  # includes: every accepted fix equals the generated one
    corrupted = r.fault_counts["moc"][("corrupted", ID_MOC_FIX)]
    assert abs(corrupted - 50) < 4 * math.sqrt(1000 * 0.05 * 0.95)
    assert r.gnc.fix_rejected[RejectReason.CRC] == corrupted == r.gnc.missing


# -------------------------------------------------------------------------------------- babbling node
def test_babbling_idiot_blocks_lower_priority_and_is_counted():
    window = (300_000_000, 200_000_000)
    tap = Tap()
    r = run(
        FaultConfig(babble_windows=(window,), babble_rate_hz=2000.0, babble_id=0x000, babble_blocks=True),
        seed=2,
        tap=tap,
    )
    check_books(r)
    babble = r.fault_counts["moc"][("babble", 0x000)]
    assert babble == 400  # 2000 Hz x 0.2 s
    assert r.gnc.other_rejected[("?", RejectReason.UNKNOWN_ID)] == babble
    held = r.fault_counts["moc"][("held_by_babble", ID_MOC_FIX)]
    assert held == 200  # one fix per ms inside the 200 ms window lost arbitration
    # held fixes are released at the window end: those older than 50 ms then are stale (independent count)
    want_stale = sum(1 for _, rx, t_exp, _ in tap.fixes() if rx - t_exp > GncConfig().max_age_ns)
    assert r.gnc.fix_rejected[RejectReason.STALE] == want_stale > 100


def test_babble_on_the_fix_identifier_fails_the_crc():
    r = run(
        FaultConfig(
            babble_windows=((100_000_000, 100_000_000),),
            babble_rate_hz=3000.0,
            babble_id=ID_MOC_FIX,
            babble_length=24,
        ),
        seed=4,
    )
    check_books(r, explained=False)  # includes: no babble frame became a measurement
    babble = r.fault_counts["moc"][("babble", ID_MOC_FIX)]
    assert babble == 300
    assert r.gnc.fix_frames == 1000 + babble
    # A random 24-byte payload passes CRC-16 with probability 2**-16 (300 frames: 0.46 %). In this seeded run
    # one did, and the sequence check caught it: its random seq lies outside the window, so it was held as a
    # jump and dropped (SEQ_JUMP) when the next genuine fix arrived; every other babble frame failed the CRC.
    # Either way none is accepted, none moves the baseline and no real fix is lost.
    rej = r.gnc.fix_rejected
    assert rej[RejectReason.CRC] >= babble - 2
    assert rej[RejectReason.CRC] + rej[RejectReason.DUPLICATE] + rej[RejectReason.SEQ_JUMP] == babble
    assert r.gnc.seq_resyncs == 0
    assert r.gnc.missing == 0 and r.gnc.fixes_accepted + rej[RejectReason.OUT_OF_RANGE] == 1000


# -------------------------------------------------------------------------------------- bus-off
def test_moc_bus_off_keeps_state_and_recovers():
    window = (300_000_000, 200_000_000)
    r = run(
        FaultConfig(bus_off_windows=(window,)),
        commands={100_000_000: dict(mode=Mode.TRACK, psr_threshold=7.5)},
    )
    check_books(r)
    # one fix per 1 ms filter cycle: exactly 200 fix sends fall in the 200 ms window, and 2 heartbeats
    assert r.moc.fixes_tx_failed == 200
    assert r.moc.status_tx_failed == 2
    assert r.moc.bus_off_count == 1
    # the command before the bus-off still holds afterwards, counters kept counting
    assert r.moc_state["mode"] is Mode.TRACK and r.moc_state["psr_threshold"] == 7.5
    assert r.moc.fixes_sent == 800 and r.moc.frames_processed == 50
    assert r.last_status.mode is Mode.TRACK and r.last_status.health & Health.RECOVERED_FROM_BUS_OFF
    assert r.last_status.bus_off_count == 1 and r.last_status.fixes_sent == 800
    # fixes flow again after the window, and none were sent inside it
    t_exp = [m.t_exposure_ns for m in r.measurements]
    assert any(t >= window[0] + window[1] for t in t_exp)
    assert not any(
        window[0] + 1_000_000 <= t + (m.filter_slot + 1) * 1_000_000 < sum(window)
        for t, m in zip(t_exp, r.measurements, strict=True)
    )
    # the fix seq skipped nothing: failures do not consume sequence numbers
    assert r.gnc.missing == 0


def test_gnc_bus_off_never_raises_and_recovers():
    window = (300_000_000, 200_000_000)
    r = run(gnc_faults=FaultConfig(bus_off_windows=(window,)))
    check_books(r, explained=False)
    discarded = r.fault_counts["gnc"][("rx_discarded_bus_off", ID_MOC_FIX)]
    assert r.gnc.rx_errors == 200  # one failed poll per 1 ms step inside the window
    assert discarded == r.gnc.missing == 200
    assert any(m.t_exposure_ns >= sum(window) for m in r.measurements)


# -------------------------------------------------------------------------------------- combined
def test_combined_fault_mix_balances_exactly():
    """The issue's bar: 10 % drop + bursts + 200 ms bus-off + 1 % corruption; plus latency, jitter (which
    reorders), mailbox reordering and a babbling node, all at once."""
    base = combined_faults()
    r1 = run(base, seconds=2.0, seed=21)
    check_books(r1)
    c = r1.accounting["missing_by_cause"]
    assert r1.moc.fixes_tx_failed == 200  # 200 ms bus-off at one fix per ms
    assert c["dropped_random"] > 0 and c["dropped_burst"] > 0 and c["corrupted"] > 0

    everything = FaultConfig(
        **{
            **{f: getattr(base, f) for f in base.__dataclass_fields__},
            "latency_ns": 5_000_000,
            "jitter_ns": 3_000_000,
            "reorder_rate": 0.02,
            "babble_windows": ((1_200_000_000, 50_000_000),),
            "babble_rate_hz": 1000.0,
            "babble_blocks": True,
        }
    )
    r2 = run(everything, seconds=2.0, seed=22)
    check_books(r2)
    rej = r2.gnc.fix_rejected
    assert rej[RejectReason.OUT_OF_ORDER] > 0 and rej[RejectReason.STALE] > 0 and rej[RejectReason.CRC] > 0


# -------------------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"drop_rate": 1.5}, "FaultConfig.drop_rate=1.5"),
        ({"burst_exit": 0.0}, "FaultConfig.burst_exit"),
        ({"latency_ns": -1}, "FaultConfig.latency_ns=-1"),
        ({"latency_ns": 1.5}, "FaultConfig.latency_ns=1.5"),
        ({"bus_off_windows": ((10, 0),)}, "duration > 0"),
        ({"babble_id": 0x800}, "11-bit"),
        ({"babble_length": 9}, "babble_length=9"),
    ],
)
def test_fault_config_validation(kw, needle):
    with pytest.raises(LinkError) as exc:
        FaultConfig(**kw)
    assert needle in str(exc.value)


def test_fault_config_from_mapping_refuses_unknown_keys():
    assert FaultConfig.from_mapping({"drop_rate": 0.2}).drop_rate == 0.2
    with pytest.raises(LinkError, match="unknown field"):
        FaultConfig.from_mapping({"drop": 0.2})


def test_faulty_bus_refuses_a_wall_clock_virtual_bus():
    with (
        can.Bus(interface="virtual", channel="wall") as inner,
        pytest.raises(LinkError, match="preserve_timestamps"),
    ):
        FaultyBus(inner, FaultConfig(), np.random.default_rng(0), SimClock())


def test_faulty_bus_is_deterministic_per_seed():
    def deliveries(seed):
        clock = SimClock()
        with (
            can.Bus(interface="virtual", channel="det", preserve_timestamps=True) as rx,
            FaultyBus(
                can.Bus(interface="virtual", channel="det", preserve_timestamps=True),
                FaultConfig(drop_rate=0.3, jitter_ns=5_000_000, corrupt_rate=0.2),
                np.random.default_rng(seed),
                clock,
            ) as tx,
        ):
            for i in range(300):
                tx.send(can.Message(arbitration_id=0x100, data=bytes([i % 256] * 8)))
                clock.advance(1_000_000)
                tx.service()
            clock.advance(10_000_000)
            tx.service()
            out = []
            while (m := rx.recv(0)) is not None:
                out.append((m.timestamp, bytes(m.data)))
            return out

    a, b, c = deliveries(1), deliveries(1), deliveries(2)
    assert a == b and a != c
    assert 150 < len(a) < 270  # 300 x 0.7 = 210 expected, sd 8
