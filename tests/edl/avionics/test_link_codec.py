"""The message set: DBC layout, E2E CRC, quantisation round trips over every signal's range, rejection
reasons, and a fuzz of random frames into the GN&C decoder."""

from __future__ import annotations

import binascii
import math

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edl.avionics import (
    CommandFrame,
    FixFrame,
    FrameRejected,
    GncAdapter,
    Mode,
    RejectReason,
    StateHintFrame,
    StatusFrame,
    default_codec,
    e2e_crc,
)
from edl.avionics.busload import FD_LENGTHS
from edl.avionics.codec import ID_MOC_FIX
from edl.errors import LinkError

CODEC = default_codec()
FRAME_TYPES = {"MOC_FIX": FixFrame, "MOC_CMD": CommandFrame, "MOC_STATUS": StatusFrame}


def test_dbc_layout_is_fd_and_non_overlapping():
    # every message must be a valid CAN FD length, and its signals must tile the payload without overlap
    # (an overlap would make two fields share bits: a silent corruption the codec could not detect)
    for name, msg in CODEC.messages.items():
        assert msg.is_fd, name
        assert msg.length in FD_LENGTHS, name
        used = np.zeros(msg.length * 8, dtype=int)
        for s in msg.signals:
            used[s.start : s.start + s.length] += 1
        assert used.max() == 1, f"{name}: overlapping signals"
        # no unused bits either: every spare bit is a named reserved field checked to be zero
        assert used.min() == 1, f"{name}: {int((used == 0).sum())} unused bits"


def test_crc_is_crc16_xmodem():
    # catalogue check value of CRC-16/XMODEM (poly 0x1021, init 0) over b"123456789" is 0x31C3
    assert binascii.crc_hqx(b"123456789", 0) == 0x31C3
    # e2e_crc covers the identifier: the same payload on another id gives another CRC
    assert e2e_crc(0x100, b"\x00" * 22) != e2e_crc(0x101, b"\x00" * 22)
    assert e2e_crc(0x100, b"123") == binascii.crc_hqx(b"\x01\x00123", 0)


def _fix(**kw):
    base = dict(
        seq=1,
        frame_counter=2,
        landmark_id=3,
        dx_px=1.25,
        dy_px=-2.5,
        psr=12.34,
        flags=1,
        filter_slot=4,
        t_exposure_ns=123_456_789_000,
    )
    base.update(kw)
    return FixFrame(**base)


# ---------------------------------------------------------------------------------- round trips
ROUNDTRIP_SIGNALS = [
    (m, s) for m, sigs in CODEC.signals.items() for s in sigs if s != "crc16" and not s.startswith("reserved")
]


@pytest.mark.parametrize(("msg_name", "sig"), ROUNDTRIP_SIGNALS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_signal_roundtrip_over_range(msg_name, sig, data):
    """Each signal, raw values drawn over its full DBC range (ends included by hypothesis' shrinking
    towards bounds): decode(encode(v)) returns exactly raw * scale, and a physical value drawn in the
    range comes back within scale / 2 (the quantisation bound of round-to-nearest)."""
    spec = CODEC.signals[msg_name][sig]
    hi = (
        0x0F if (msg_name, sig) == ("MOC_FIX", "flags") else spec.raw_max
    )  # bits 4..7 reserved (tested apart)
    raw = data.draw(st.integers(spec.raw_min, hi), label="raw")
    physical = raw if spec.scale == 1 else raw * spec.scale
    frame = _frame_with(msg_name, sig, physical)
    got = CODEC.decode(CODEC.encode(frame))
    assert _get(got, sig) == (raw if spec.scale == 1 else raw * spec.scale)
    if spec.scale != 1:
        v = data.draw(st.floats(spec.minimum, spec.maximum, allow_nan=False), label="value")
        got = CODEC.decode(CODEC.encode(_frame_with(msg_name, sig, v)))
        assert abs(_get(got, sig) - v) <= spec.scale / 2 * (1 + 1e-9)


def _frame_with(msg_name: str, sig: str, value):
    if msg_name == "GNC_STATE_HINT":
        q = [1.0, 0.0, 0.0, 0.0]
        if sig.startswith("q_BN_"):
            i = "wxyz".index(sig[-1])
            # keep the quaternion unit: put the rest of the norm into another component
            q = [0.0, 0.0, 0.0, 0.0]
            q[i] = value
            q[(i + 1) % 4] = math.sqrt(max(0.0, 1.0 - value * value))
            return StateHintFrame(seq=0, altitude_m=10.0, q_BN=tuple(q), t_state_ns=0)
        kw = dict(seq=0, altitude_m=10.0, q_BN=tuple(q), t_state_ns=0)
        if sig == "pos_sigma_code":
            from edl.avionics.codec import decode_sigma

            sig, value = "pos_sigma_m", decode_sigma(int(value))
        kw[sig] = value
        return StateHintFrame(**kw)
    cls = FRAME_TYPES[msg_name]
    defaults = {f: 0 for f in cls.__slots__}
    if cls is FixFrame:
        defaults.update(dx_px=0.0, dy_px=0.0, psr=0.0)
    if cls is CommandFrame:
        defaults.update(mode=Mode.ACQUIRE, psr_threshold=0.0)
    if cls is StatusFrame:
        defaults.update(mode=Mode.ACQUIRE)
    defaults[sig] = Mode(value) if sig == "mode" else value
    return cls(**defaults)


def _get(frame, sig: str):
    if sig == "pos_sigma_code":  # the log-scale code of pos_sigma_m
        from edl.avionics.codec import encode_sigma

        return encode_sigma(frame.pos_sigma_m)
    if sig.startswith("q_BN_"):
        return frame.q_BN["wxyz".index(sig[-1])]
    return getattr(frame, sig)


@given(
    seq=st.integers(0, 65535),
    fc=st.integers(0, 65535),
    lid=st.integers(0, 65534),
    dx=st.floats(-512, 511.984375),
    dy=st.floats(-512, 511.984375),
    psr=st.floats(0, 655.35),
    flags=st.integers(0, 15),
    slot=st.integers(0, 255),
    t=st.integers(0, 2**64 - 1),
)
@settings(max_examples=300, deadline=None)
def test_fix_roundtrip_all_fields(seq, fc, lid, dx, dy, psr, flags, slot, t):
    f = FixFrame(seq, fc, lid, dx, dy, psr, flags, slot, t)
    g = CODEC.decode(CODEC.encode(f))
    # integer fields exact; scaled ones within half a step (1/128 px, 0.005 PSR)
    assert (g.seq, g.frame_counter, g.landmark_id, g.flags, g.filter_slot, g.t_exposure_ns) == (
        seq,
        fc,
        lid,
        flags,
        slot,
        t,
    )
    assert abs(g.dx_px - dx) <= 1 / 128 and abs(g.dy_px - dy) <= 1 / 128
    assert abs(g.psr - psr) <= 0.005 + 1e-12


# ---------------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("dx_px", 512.0, "MOC_FIX.dx_px=512.0"),
        ("psr", -0.01, "MOC_FIX.psr"),
        ("landmark_id", 65535, "MOC_FIX.landmark_id=65535"),
        ("t_exposure_ns", 1.5, "expected an integer"),
        ("dy_px", float("nan"), "not finite"),
        ("flags", 0x10, "reserved"),
    ],
)
def test_encode_refuses_out_of_range_naming_the_signal(field, value, needle):
    with pytest.raises(LinkError) as exc:
        CODEC.encode(_fix(**{field: value}))
    assert needle in str(exc.value)


def _corrupt(msg: can.Message, **kw) -> can.Message:
    out = can.Message(
        arbitration_id=msg.arbitration_id, data=bytearray(msg.data), is_fd=msg.is_fd, is_extended_id=False
    )
    for k, v in kw.items():
        setattr(out, k, v)
    return out


def _resign(arb: int, data: bytearray) -> bytearray:
    crc = e2e_crc(arb, bytes(data[2:]))
    data[0], data[1] = crc & 0xFF, crc >> 8
    return data


def test_decode_reasons():
    good = CODEC.encode(_fix())
    assert CODEC.decode(good) == CODEC.decode(good)
    cases = []
    cases.append((_corrupt(good, arbitration_id=0x7F0), RejectReason.UNKNOWN_ID))
    cases.append((_corrupt(good, data=bytearray(good.data[:20])), RejectReason.MALFORMED))
    cases.append((_corrupt(good, is_remote_frame=True), RejectReason.MALFORMED))
    flipped = bytearray(good.data)
    flipped[9] ^= 0x10
    cases.append((_corrupt(good, data=flipped), RejectReason.CRC))
    # right CRC, reserved flag bit set -> reserved_bits
    d = bytearray(good.data)
    d[14] |= 0x80
    cases.append((_corrupt(good, data=_resign(ID_MOC_FIX, d)), RejectReason.RESERVED_BITS))
    # right CRC, landmark id 65535 (reserved "none") -> out_of_range
    d = bytearray(good.data)
    d[6], d[7] = 0xFF, 0xFF
    cases.append((_corrupt(good, data=_resign(ID_MOC_FIX, d)), RejectReason.OUT_OF_RANGE))
    # a hint payload whose CRC was computed for MOC_FIX's identifier: caught because the CRC covers the id
    hint32 = CODEC.encode(StateHintFrame(0, 100.0, (1.0, 0.0, 0.0, 0.0), 0))
    cases.append((_corrupt(hint32, data=_resign(ID_MOC_FIX, bytearray(hint32.data))), RejectReason.CRC))
    # a fix (24 bytes) on GNC_STATE_HINT's identifier (32 bytes): malformed length
    cases.append((_corrupt(good, arbitration_id=0x140), RejectReason.MALFORMED))
    # right CRC, reserved nibble of MOC_CMD set -> reserved_bits
    cmd = CODEC.encode(CommandFrame(1, Mode.TRACK, 0, 0, 0, 5.0))
    d = bytearray(cmd.data)
    d[3] = (d[3] & 0x0F) | 0x50  # reserved_a nibble
    cases.append((_corrupt(cmd, data=_resign(cmd.arbitration_id, d)), RejectReason.RESERVED_BITS))
    hint = CODEC.encode(StateHintFrame(0, 100.0, (1.0, 0.0, 0.0, 0.0), 0))
    d = bytearray(hint.data)
    d[8:10] = (16384).to_bytes(2, "little")  # w = 0.5 -> |q| = 0.5
    cases.append((_corrupt(hint, data=_resign(hint.arbitration_id, d)), RejectReason.OUT_OF_RANGE))
    for msg, reason in cases:
        with pytest.raises(FrameRejected) as exc:
            CODEC.decode(msg)
        assert exc.value.reason is reason, (msg, exc.value)


def test_every_single_double_triple_bit_flip_is_caught():
    # CRC-16/XMODEM has Hamming distance 4 over this length: all 1-3 bit errors must be detected.
    # Exhaustive for 1 and 2 bits over the 176 covered bits + the 16 CRC bits, sampled for 3 bits.
    good = CODEC.encode(_fix())
    n = len(good.data) * 8
    rng = np.random.default_rng(5)
    flips = [(i,) for i in range(n)] + [(i, j) for i in range(n) for j in range(i + 1, n)]
    flips += [tuple(rng.choice(n, 3, replace=False)) for _ in range(3000)]
    for bits in flips:
        d = bytearray(good.data)
        for b in bits:
            d[b // 8] ^= 1 << (b % 8)
        with pytest.raises(FrameRejected) as exc:
            CODEC.decode(_corrupt(good, data=d))
        assert exc.value.reason is RejectReason.CRC


# ---------------------------------------------------------------------------------- fuzz
def test_fuzz_random_frames_into_gnc_decoder():
    """20 000 random frames (random ids around and inside the set, random lengths, payloads, flags, and
    valid frames with random mutations) into the GN&C adapter: nothing escapes, every frame gets exactly
    one outcome, no internal error, and every accepted measurement was a frame we built intact."""
    rng = np.random.default_rng(1234)
    gnc = GncAdapter(None)
    ids = [0x000, 0x080, 0x100, 0x140, 0x200, 0x7FF, 0x101, 0x0FF]
    intact = set()
    n = 20_000
    for i in range(n):
        kind = rng.integers(0, 4)
        if kind == 0:  # pure garbage
            length = int(rng.choice(FD_LENGTHS))
            msg = can.Message(
                arbitration_id=int(rng.choice(ids))
                if rng.random() < 0.8
                else int(rng.integers(0, 0x1FFFFFFF)),
                is_extended_id=bool(rng.random() < 0.1),
                data=rng.integers(0, 256, length, dtype=np.uint8).tobytes(),
                is_fd=length > 8 or bool(rng.random() < 0.5),
                is_remote_frame=bool(rng.random() < 0.02),
                is_error_frame=bool(rng.random() < 0.02),
                check=False,
            )
        else:  # a valid fix, then mutated (kind 1: untouched, 2: bit flips, 3: truncated/extended)
            f = _fix(
                seq=int(i & 0xFFFF),
                t_exposure_ns=int(rng.integers(0, 2**63)),
                landmark_id=int(rng.integers(0, 65535)),
            )
            msg = CODEC.encode(f)
            if kind == 2:
                d = bytearray(msg.data)
                for b in rng.choice(len(d) * 8, int(rng.integers(1, 9)), replace=False):
                    d[int(b) // 8] ^= 1 << (int(b) % 8)
                msg = _corrupt(msg, data=d)
            elif kind == 3:
                msg = _corrupt(msg, data=bytearray(msg.data[: int(rng.integers(0, 24))]))
            else:
                intact.add((f.seq, f.landmark_id, f.t_exposure_ns))
        msg.timestamp = float(rng.uniform(0, 1e9))
        gnc.process(msg)
    s = gnc.stats
    assert s.frames_received == n
    assert s.frames_accounted == n
    assert s.internal_errors == 0
    for m in gnc.measurements:
        assert (m.seq, m.landmark_id, m.t_exposure_ns) in intact


def test_state_hint_position_and_log_sigma_round_trip():
    # position at the DBC's 0.01 m; sigma through the log code: never decoded tighter than sent, at most one
    # 4.4 % step looser (2^(1/16)); inf and > 2.9 km are "unknown"; a negative sigma is refused
    from edl.avionics.codec import decode_sigma, encode_sigma

    for sigma in (0.0, 0.05, 0.3, 1.0, 7.5, 120.0, 2000.0):
        f = StateHintFrame(
            3, 1234.5, (1.0, 0.0, 0.0, 0.0), 7, east_m=-1503.27, north_m=820.01, pos_sigma_m=sigma
        )
        got = CODEC.decode(CODEC.encode(f))
        assert abs(got.east_m + 1503.27) <= 0.005 and abs(got.north_m - 820.01) <= 0.005
        assert (
            max(sigma, 0.05) * (1 - 1e-9) <= got.pos_sigma_m <= max(sigma, 0.05) * 2 ** (1 / 16) * (1 + 1e-9)
        )
    assert (
        CODEC.decode(CODEC.encode(StateHintFrame(0, 10.0, (1.0, 0.0, 0.0, 0.0), 0))).pos_sigma_m == math.inf
    )
    assert encode_sigma(5000.0) == 255 and decode_sigma(255) == math.inf
    with pytest.raises(LinkError, match="pos_sigma_m"):
        encode_sigma(-1.0)
    with pytest.raises(LinkError, match="pos_sigma_m"):
        encode_sigma(float("nan"))
    with pytest.raises(LinkError, match="east_m"):
        CODEC.encode(StateHintFrame(0, 10.0, (1.0, 0.0, 0.0, 0.0), 0, east_m=2.0e6))
