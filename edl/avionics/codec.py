"""Message set of the MOC <-> GN&C link: the DBC file, the E2E protection and the typed frames.

The DBC file ``edl/avionics/moc.dbc`` is the specification (cantools reads it; nothing here repeats a bit
position). This module adds what a DBC cannot say:

- **E2E protection** (in the spirit of AUTOSAR E2E profiles): every message carries ``crc16`` =
  CRC-16/XMODEM (poly 0x1021, init 0x0000, no reflection; ``binascii.crc_hqx``) over the 11-bit identifier
  as 2 big-endian bytes followed by the payload bytes after the 2-byte ``crc16`` field, and a ``seq``
  counter per message type. The CAN CRC already catches transmission errors; the E2E CRC catches what it
  cannot: corruption inside a node, a gateway or a driver, and frames put on the wrong identifier.
  CRC-16/XMODEM has Hamming distance 4 up to 32 751 data bits, so every 1-, 2- and 3-bit corruption of a
  frame is detected; a random payload passes with probability 2**-16.
- **Quantisation**: physical values are converted to raw integers here with ``round(value / scale)``
  (ties to even), so the codec is exact and does not depend on how cantools rounds. The decoded value is
  ``raw * scale``: round trip error at most ``scale / 2`` inside the signal's range.
- **Validation**: encoding refuses values outside the DBC range with a :class:`~edl.errors.LinkError`
  that names the message, the signal, the value and the range; decoding never raises anything but
  :class:`FrameRejected`, which carries a :class:`RejectReason`.

CAN FD was chosen over classic CAN (see ``docs/link.md``): a fix is 22 bytes of content (a 64-bit
exposure timestamp, an E2E CRC and counter, 1/64 px shifts) and stays one self-contained frame.
"""

from __future__ import annotations

import binascii
import enum
import importlib.resources
import math
import numbers
from dataclasses import dataclass
from functools import cache

import can
import cantools

from edl.errors import LinkError

#: CAN identifiers of the message set (must match moc.dbc; checked when the codec loads it).
ID_MOC_CMD = 0x080
ID_MOC_FIX = 0x100
ID_GNC_STATE_HINT = 0x140
ID_MOC_STATUS = 0x200

#: Landmark id reserved for "no landmark".
LANDMARK_NONE = 0xFFFF


class Mode(enum.IntEnum):
    """MOC operating mode (``MOC_CMD.mode``, ``MOC_STATUS.mode``)."""

    STANDBY = 0  #: powered, no processing, heartbeat only
    ACQUIRE = 1  #: correlate every filter of the active window
    TRACK = 2  #: correlate the active window gated by the GN&C state hint (altitude band)
    SAFE = 3  #: no processing, heartbeat only (entered on command)


class FixFlags(enum.IntFlag):
    """``MOC_FIX.flags`` bits; bits 4..7 are reserved and must be zero."""

    VALID = 0x01  #: psr >= the commanded PSR threshold
    PSR_CLIPPED = 0x02  #: psr above 655.35 (or below 0) was clipped to the signal range
    SHIFT_CLIPPED = 0x04  #: |dx| or |dy| beyond the signal range was clipped
    VIDEO_OVERRUN = 0x08  #: frames were overwritten at the video port before this one was processed


FIX_FLAGS_RESERVED = 0xF0


class Health(enum.IntFlag):
    """``MOC_STATUS.health`` bits."""

    PROCESSOR_ERROR = 0x1
    VIDEO_OVERRUN = 0x2
    RECOVERED_FROM_BUS_OFF = 0x4
    HINT_STALE = 0x8


class RejectReason(enum.StrEnum):
    """Why a received frame was not turned into a measurement. One frame gets exactly one reason."""

    UNKNOWN_ID = "unknown_id"  #: identifier not in the message set (foreign or babbling node)
    NOT_FOR_ME = "not_for_me"  #: a message of the set that this node does not consume
    MALFORMED = "malformed"  #: remote/error frame, wrong length or wrong frame format
    CRC = "crc"  #: E2E CRC mismatch (corrupted payload)
    RESERVED_BITS = "reserved_bits"  #: a reserved field or flag bit is not zero
    OUT_OF_RANGE = "out_of_range"  #: a decoded value is outside its physical/plausible range
    STALE = "stale"  #: older than the receiver's freshness limit when received
    FUTURE = "future"  #: timestamped in the future of the receive time (clock fault)
    DUPLICATE = "duplicate"  #: a replay: seq already seen, or exposed no later than a fix already delivered
    OUT_OF_ORDER = "out_of_order"  #: arrived after a later frame of the same stream
    SEQ_JUMP = "seq_jump"  #: seq outside the receiver's window and never confirmed by a resync


class FrameRejected(LinkError):
    """A frame failed decoding or validation; ``reason`` says why, ``detail`` what exactly."""

    def __init__(self, reason: RejectReason, detail: str):
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


# --------------------------------------------------------------------------------------------- frames
@dataclass(frozen=True, slots=True)
class FixFrame:
    """Content of ``MOC_FIX`` (physical units; see the DBC comments for scale and range)."""

    seq: int
    frame_counter: int
    landmark_id: int
    dx_px: float
    dy_px: float
    psr: float
    flags: int
    filter_slot: int
    t_exposure_ns: int


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """Content of ``MOC_CMD``. ``filter_count == 0`` means every filter from ``filter_first`` on."""

    seq: int
    mode: Mode
    bank: int
    filter_first: int
    filter_count: int
    psr_threshold: float


@dataclass(frozen=True, slots=True)
class StateHintFrame:
    """Content of ``GNC_STATE_HINT``: altitude above the site [m], attitude ``q_BN`` (scalar first), time,
    estimated horizontal position in the site frame [m] and its 1-σ uncertainty [m] (``inf`` = unknown; on
    the wire a log-scale code, :func:`encode_sigma`)."""

    seq: int
    altitude_m: float
    q_BN: tuple[float, float, float, float]
    t_state_ns: int
    east_m: float = 0.0
    north_m: float = 0.0
    pos_sigma_m: float = math.inf


SIGMA_CODE_UNKNOWN = 255
_SIGMA_BASE_M = 0.05


def encode_sigma(sigma_m: float) -> int:
    """``pos_sigma_code`` of a 1-σ position uncertainty (m): ``round(16 log2(sigma / 0.05 m))`` clipped to
    [0, 254], rounded up so the MOC never sees a tighter sigma than navigation's by more than half a step;
    ``inf`` (or anything above 2.9 km) is 255 = unknown. Negative or NaN raises LinkError."""
    s = float(sigma_m)
    if not s >= 0.0:
        raise LinkError(f"GNC_STATE_HINT.pos_sigma_m={sigma_m!r}: expected a sigma >= 0 m or inf (unknown)")
    if s <= _SIGMA_BASE_M:
        return 0
    if math.isinf(s):
        return SIGMA_CODE_UNKNOWN
    code = math.ceil(16.0 * math.log2(s / _SIGMA_BASE_M) - 1e-9)
    return SIGMA_CODE_UNKNOWN if code >= SIGMA_CODE_UNKNOWN else code


def decode_sigma(code: int) -> float:
    """The 1-σ position uncertainty (m) of a ``pos_sigma_code``; 255 -> inf (unknown)."""
    return math.inf if code >= SIGMA_CODE_UNKNOWN else _SIGMA_BASE_M * 2.0 ** (code / 16.0)


@dataclass(frozen=True, slots=True)
class StatusFrame:
    """Content of ``MOC_STATUS`` (the heartbeat). Counters wrap (16 bit) or saturate (8 bit) as in the DBC."""

    seq: int
    mode: Mode
    health: int
    bank: int
    active_filters: int
    frame_counter: int
    fixes_sent: int
    tx_failures: int
    bus_off_count: int
    cmd_rejected: int
    video_dropped: int


Frame = FixFrame | CommandFrame | StateHintFrame | StatusFrame

# frame field -> DBC signal name, per message (identity except the quaternion)
_FIELDS: dict[str, dict[str, str]] = {
    "MOC_FIX": {f: f for f in FixFrame.__slots__},
    "MOC_CMD": {f: f for f in CommandFrame.__slots__},
    "MOC_STATUS": {f: f for f in StatusFrame.__slots__},
    "GNC_STATE_HINT": {
        "seq": "seq",
        "altitude_m": "altitude_m",
        "t_state_ns": "t_state_ns",
        "east_m": "east_m",
        "north_m": "north_m",
    },
}
_RESERVED: dict[str, tuple[str, ...]] = {
    "MOC_CMD": ("reserved_a", "reserved_b"),
    "GNC_STATE_HINT": (),
    "MOC_FIX": (),
    "MOC_STATUS": (),
}
_QUAT = ("q_BN_w", "q_BN_x", "q_BN_y", "q_BN_z")


def e2e_crc(arbitration_id: int, payload_after_crc: bytes) -> int:
    """CRC-16/XMODEM over the identifier (2 bytes, big-endian) and the payload after the CRC field."""
    return binascii.crc_hqx(payload_after_crc, binascii.crc_hqx(arbitration_id.to_bytes(2, "big"), 0))


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """Raw integer range and scale of one DBC signal (value = raw * scale)."""

    name: str
    scale: float
    raw_min: int
    raw_max: int
    unit: str

    @property
    def minimum(self) -> float:
        return self.raw_min * self.scale

    @property
    def maximum(self) -> float:
        return self.raw_max * self.scale


def _raw_range(sig) -> tuple[int, int]:
    """Raw integer range of a cantools signal: its DBC [min|max] converted, clipped to the bit width."""
    if sig.is_signed:
        lo_bits, hi_bits = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo_bits, hi_bits = 0, (1 << sig.length) - 1
    if sig.minimum is None and sig.maximum is None:
        return lo_bits, hi_bits
    scale, offset = sig.scale, sig.offset
    if isinstance(scale, int) and scale == 1 and offset == 0:
        return max(lo_bits, int(sig.minimum)), min(hi_bits, int(sig.maximum))
    lo = math.ceil((sig.minimum - offset) / scale - 1e-9)
    hi = math.floor((sig.maximum - offset) / scale + 1e-9)
    return max(lo_bits, lo), min(hi_bits, hi)


class LinkCodec:
    """Encode typed frames to ``can.Message`` and decode/validate received messages.

    Args:
        dbc_path: DBC file; default the packaged ``edl/avionics/moc.dbc``.

    The codec checks at load that the DBC defines the four messages at the identifiers above with a
    ``crc16`` signal at bit 0 and a ``seq`` signal; a DBC that does not is refused with a LinkError.
    """

    def __init__(self, dbc_path=None):
        path = dbc_path if dbc_path is not None else importlib.resources.files("edl.avionics") / "moc.dbc"
        try:
            self.db = cantools.database.load_file(str(path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise LinkError(f"dbc_path={str(path)!r}: cannot load the message set ({exc})") from exc
        self.messages = {}
        self.signals: dict[str, dict[str, SignalSpec]] = {}
        expected = {
            "MOC_CMD": ID_MOC_CMD,
            "MOC_FIX": ID_MOC_FIX,
            "GNC_STATE_HINT": ID_GNC_STATE_HINT,
            "MOC_STATUS": ID_MOC_STATUS,
        }
        for name, frame_id in expected.items():
            try:
                msg = self.db.get_message_by_name(name)
            except KeyError as exc:
                raise LinkError(
                    f"dbc_path={str(path)!r}: message {name} missing; use edl/avionics/moc.dbc"
                ) from exc
            if msg.frame_id != frame_id or msg.is_extended_frame:
                raise LinkError(
                    f"dbc_path={str(path)!r}: {name} has id {msg.frame_id:#x}, the link expects {frame_id:#x} (11 bit)"
                )
            crc = msg.get_signal_by_name("crc16")
            if crc.start != 0 or crc.length != 16 or crc.byte_order != "little_endian":
                raise LinkError(f"dbc_path={str(path)!r}: {name}.crc16 must be 0|16@1+ (bytes 0..1)")
            msg.get_signal_by_name("seq")
            self.messages[name] = msg
            self.signals[name] = {
                s.name: SignalSpec(s.name, s.scale, *_raw_range(s), s.unit or "") for s in msg.signals
            }
        self.by_id = {m.frame_id: name for name, m in self.messages.items()}
        self._plan = {
            name: [
                (
                    f,
                    sig,
                    self.signals[name][sig].scale,
                    self.signals[name][sig].raw_min,
                    self.signals[name][sig].raw_max,
                )
                for f, sig in _FIELDS[name].items()
            ]
            for name in self.messages
        }
        self.lengths = {m.frame_id: m.length for m in self.messages.values()}

    # ----------------------------------------------------------------------------------- encoding
    def _raw(self, msg_name: str, sig_name: str, value) -> int:
        spec = self.signals[msg_name][sig_name]
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise LinkError(f"{msg_name}.{sig_name}={value!r}: expected a real number")
        if spec.scale == 1:
            if not isinstance(value, numbers.Integral):
                raise LinkError(
                    f"{msg_name}.{sig_name}={value!r}: expected an integer (the signal has scale 1)"
                )
            raw = int(value)
        else:
            v = float(value)
            if not math.isfinite(v):
                raise LinkError(f"{msg_name}.{sig_name}={value!r}: not finite; pass a finite value")
            raw = round(v / spec.scale)
        if not spec.raw_min <= raw <= spec.raw_max:
            raise LinkError(
                f"{msg_name}.{sig_name}={value!r} {spec.unit}: outside the signal range "
                f"[{spec.minimum:g}, {spec.maximum:g}] (scale {spec.scale:g}); clip or fix the value"
            )
        return raw

    def _pack(self, name: str, raw: dict[str, int]) -> can.Message:
        msg = self.messages[name]
        raw["crc16"] = 0
        for r in _RESERVED[name]:
            raw[r] = 0
        data = bytearray(msg.encode(raw, scaling=False, strict=False, padding=False))
        crc = e2e_crc(msg.frame_id, bytes(data[2:]))
        data[0] = crc & 0xFF
        data[1] = crc >> 8
        return can.Message(
            arbitration_id=msg.frame_id, data=data, is_extended_id=False, is_fd=True, bitrate_switch=True
        )

    def encode(self, frame: Frame, *, timestamp_s: float = 0.0) -> can.Message:
        """Encode a typed frame; raises LinkError naming the signal when a value is out of range."""
        if isinstance(frame, FixFrame):
            name = "MOC_FIX"
        elif isinstance(frame, CommandFrame):
            name = "MOC_CMD"
        elif isinstance(frame, StatusFrame):
            name = "MOC_STATUS"
        elif isinstance(frame, StateHintFrame):
            name = "GNC_STATE_HINT"
        else:
            raise LinkError(
                f"frame: expected one of FixFrame, CommandFrame, StatusFrame, StateHintFrame, got {frame!r}"
            )
        raw = {}
        for field, sig, scale, lo, hi in self._plan[name]:
            v = getattr(frame, field)
            t = type(v)
            # fast path for plain int / float; anything else (or any problem) goes through _raw's checks
            if scale == 1 and t is int and lo <= v <= hi:
                raw[sig] = v
            elif scale != 1 and (t is float or t is int) and v == v and lo <= (r := round(v / scale)) <= hi:
                raw[sig] = r
            else:
                raw[sig] = self._raw(name, sig, v)
        if name == "MOC_FIX" and raw["flags"] & FIX_FLAGS_RESERVED:
            raise LinkError(f"MOC_FIX.flags={frame.flags:#04x}: bits 4..7 are reserved and must be zero")
        if name == "GNC_STATE_HINT":
            if len(frame.q_BN) != 4:
                raise LinkError(f"GNC_STATE_HINT.q_BN={frame.q_BN!r}: expected 4 components (w, x, y, z)")
            for sig, q in zip(_QUAT, frame.q_BN, strict=True):
                raw[sig] = self._raw(name, sig, float(q))
            raw["pos_sigma_code"] = encode_sigma(frame.pos_sigma_m)
        out = self._pack(name, raw)
        out.timestamp = timestamp_s
        return out

    # ----------------------------------------------------------------------------------- decoding
    def decode(self, msg: can.Message) -> Frame:
        """Decode and validate one received message; raises only :class:`FrameRejected`.

        ``decode(msg) == build(*unpack(msg))``: :meth:`unpack` does the structural checks (known 11-bit
        identifier, data frame, DBC length, E2E CRC), :meth:`build` the content checks (reserved fields
        zero, raw values inside their DBC range, known flags). A receiver that tracks sequence counters
        reads ``seq`` between the two, since after the CRC check it can be trusted.
        """
        return self.build(*self.unpack(msg))

    def unpack(self, msg: can.Message) -> tuple[str, dict[str, int]]:
        """Structural checks and raw signal values: returns (message name, {signal: raw int})."""
        arb = msg.arbitration_id
        name = None if msg.is_extended_id else self.by_id.get(arb)
        if name is None:
            raise FrameRejected(RejectReason.UNKNOWN_ID, f"id {arb:#x} (extended={msg.is_extended_id})")
        if msg.is_error_frame or msg.is_remote_frame:
            raise FrameRejected(RejectReason.MALFORMED, f"{name}: error/remote frame")
        if not msg.is_fd:
            raise FrameRejected(RejectReason.MALFORMED, f"{name}: classic CAN frame, the link is CAN FD only")
        data = bytes(msg.data)
        if len(data) != self.lengths[arb]:
            raise FrameRejected(
                RejectReason.MALFORMED, f"{name}: {len(data)} bytes, expected {self.lengths[arb]}"
            )
        crc = data[0] | (data[1] << 8)
        want = e2e_crc(arb, data[2:])
        if crc != want:
            raise FrameRejected(RejectReason.CRC, f"{name}: crc16 {crc:#06x} != {want:#06x}")
        try:
            raw = self.messages[name].decode(data, decode_choices=False, scaling=False)
        except Exception as exc:  # cantools raises several types; any of them means a bad payload
            raise FrameRejected(RejectReason.MALFORMED, f"{name}: {exc}") from exc
        return name, raw

    def build(self, name: str, raw: dict[str, int]) -> Frame:
        """Content checks on raw values from :meth:`unpack` and the typed frame in physical units."""
        for r in _RESERVED[name]:
            if raw[r] != 0:
                raise FrameRejected(RejectReason.RESERVED_BITS, f"{name}.{r}={raw[r]} (must be 0)")
        specs = self.signals[name]
        for sig, v in raw.items():
            s = specs[sig]
            if not s.raw_min <= v <= s.raw_max:
                raise FrameRejected(
                    RejectReason.OUT_OF_RANGE, f"{name}.{sig} raw {v} outside [{s.raw_min}, {s.raw_max}]"
                )
        if name == "MOC_FIX":
            if raw["flags"] & FIX_FLAGS_RESERVED:
                raise FrameRejected(RejectReason.RESERVED_BITS, f"MOC_FIX.flags={raw['flags']:#04x}")
            return FixFrame(
                seq=raw["seq"],
                frame_counter=raw["frame_counter"],
                landmark_id=raw["landmark_id"],
                dx_px=raw["dx_px"] * specs["dx_px"].scale,
                dy_px=raw["dy_px"] * specs["dy_px"].scale,
                psr=raw["psr"] * specs["psr"].scale,
                flags=raw["flags"],
                filter_slot=raw["filter_slot"],
                t_exposure_ns=raw["t_exposure_ns"],
            )
        if name == "MOC_STATUS":
            return StatusFrame(
                **{f: raw[f] for f in StatusFrame.__slots__ if f != "mode"}, mode=Mode(raw["mode"])
            )
        if name == "MOC_CMD":
            return CommandFrame(
                seq=raw["seq"],
                mode=Mode(raw["mode"]),
                bank=raw["bank"],
                filter_first=raw["filter_first"],
                filter_count=raw["filter_count"],
                psr_threshold=raw["psr_threshold"] * specs["psr_threshold"].scale,
            )
        q = tuple(raw[s] * specs[s].scale for s in _QUAT)
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > 1e-3:
            # 4 components quantised to 1/32767 give |q| within 4 * 1.5e-5 of 1; 1e-3 flags a broken quaternion
            raise FrameRejected(RejectReason.OUT_OF_RANGE, f"GNC_STATE_HINT.q_BN norm {norm:.6f} != 1")
        return StateHintFrame(
            seq=raw["seq"],
            altitude_m=raw["altitude_m"] * specs["altitude_m"].scale,
            q_BN=q,
            t_state_ns=raw["t_state_ns"],
            east_m=raw["east_m"] * specs["east_m"].scale,
            north_m=raw["north_m"] * specs["north_m"].scale,
            pos_sigma_m=decode_sigma(raw["pos_sigma_code"]),
        )


@cache
def default_codec() -> LinkCodec:
    """The codec of the packaged DBC, loaded once per process."""
    return LinkCodec()
