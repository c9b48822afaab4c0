"""The scenario's ``[link.faults]`` schema: :class:`FaultConfig`, the fault mix of one
``edl.avionics.FaultyBus`` (validated once; the bus itself lives in :mod:`edl.avionics.faults`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from edl.config.quantities import CanId, Fraction, Rate_hz, Time_ns, bounded, quantity
from edl.errors import LinkError

#: valid CAN FD payload lengths (DLC 0..15)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

Window = tuple[int, int]
_Window = tuple[Time_ns, Time_ns]


def _windows(name: str, value) -> tuple[Window, ...]:
    try:
        out = tuple((int(a), int(b)) for a, b in value)
    except (TypeError, ValueError) as exc:
        raise LinkError(f"FaultConfig.{name}={value!r}: expected ((start_ns, duration_ns), ...)") from exc
    for start, dur in out:
        if start < 0 or dur <= 0:
            raise LinkError(
                f"FaultConfig.{name}: window ({start}, {dur}) needs start >= 0 and duration > 0 ns"
            )
    return tuple(sorted(out))


@dataclass(frozen=True)
class FaultConfig:
    """Fault mix of one :class:`FaultyBus` (all probabilities per frame; times integer ns).

    Attributes:
        drop_rate: loss probability in the good state, [0, 1].
        burst_enter: P(good -> bad) per frame, [0, 1].
        burst_exit: P(bad -> good) per frame, (0, 1]; mean burst length 1 / burst_exit frames.
        burst_drop_rate: loss probability in the bad state, [0, 1].
        latency_ns: fixed delay, >= 0.
        jitter_ns: uniform extra delay in [0, jitter_ns], >= 0.
        reorder_rate: probability of the extra ``reorder_delay_ns``, [0, 1].
        reorder_delay_ns: extra delay of a reordered frame, >= 0.
        corrupt_rate: probability that a frame's payload is corrupted, [0, 1].
        corrupt_bits_max: corruption flips 1..corrupt_bits_max distinct bits, >= 1.
        bus_off_windows: ((start_ns, duration_ns), ...) of controller bus-off.
        babble_windows: ((start_ns, duration_ns), ...) of a babbling node.
        babble_rate_hz: babble frames per second inside a window, >= 0.
        babble_id: identifier the babbler sends on (0x000: the highest priority).
        babble_length: babble payload length [byte] (a CAN FD length).
        babble_blocks: frames with an identifier above babble_id wait until the window ends.
        ids: identifiers the faults apply to (None: all); others pass unchanged (bus-off still applies).
    """

    drop_rate: Fraction = 0.0
    burst_enter: Fraction = 0.0
    burst_exit: bounded(Fraction, lo_open=True) = 1.0
    burst_drop_rate: Fraction = 1.0
    latency_ns: Time_ns = 0
    jitter_ns: Time_ns = 0
    reorder_rate: Fraction = 0.0
    reorder_delay_ns: Time_ns = 2_000_000
    corrupt_rate: Fraction = 0.0
    corrupt_bits_max: quantity("a bit count", "", 1, 512, integer=True, why="a 64-byte frame") = 3
    bus_off_windows: tuple[_Window, ...] = ()
    babble_windows: tuple[_Window, ...] = ()
    babble_rate_hz: bounded(Rate_hz, lo=0.0, lo_open=False, hi=1.0e6) = 0.0
    babble_id: bounded(CanId, hi=0x7FF, why="an 11-bit identifier") = 0x000
    babble_length: quantity("a CAN FD payload length", "byte", 0, 64, integer=True) = 8
    babble_blocks: bool = False
    ids: frozenset[CanId] | None = None

    def __post_init__(self):
        for name in ("drop_rate", "burst_enter", "burst_drop_rate", "reorder_rate", "corrupt_rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
                raise LinkError(f"FaultConfig.{name}={v!r}: expected a probability in [0, 1]")
        if isinstance(self.burst_exit, bool) or not 0.0 < self.burst_exit <= 1.0:
            raise LinkError(f"FaultConfig.burst_exit={self.burst_exit!r}: expected a probability in (0, 1]")
        for name in ("latency_ns", "jitter_ns", "reorder_delay_ns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise LinkError(f"FaultConfig.{name}={v!r}: expected an integer number of ns >= 0")
        if (
            isinstance(self.corrupt_bits_max, bool)
            or not isinstance(self.corrupt_bits_max, int)
            or self.corrupt_bits_max < 1
        ):
            raise LinkError(
                f"FaultConfig.corrupt_bits_max={self.corrupt_bits_max!r}: expected an integer >= 1"
            )
        if not math.isfinite(self.babble_rate_hz) or self.babble_rate_hz < 0:
            raise LinkError(f"FaultConfig.babble_rate_hz={self.babble_rate_hz!r}: expected a rate >= 0 Hz")
        if not isinstance(self.babble_id, int) or not 0 <= self.babble_id <= 0x7FF:
            raise LinkError(
                f"FaultConfig.babble_id={self.babble_id!r}: expected an 11-bit identifier 0..0x7FF"
            )
        if self.babble_length not in FD_LENGTHS:
            raise LinkError(f"FaultConfig.babble_length={self.babble_length!r}: expected one of {FD_LENGTHS}")
        object.__setattr__(self, "bus_off_windows", _windows("bus_off_windows", self.bus_off_windows))
        object.__setattr__(self, "babble_windows", _windows("babble_windows", self.babble_windows))
        if self.ids is not None:
            object.__setattr__(self, "ids", frozenset(int(i) for i in self.ids))

    @classmethod
    def from_mapping(cls, values: dict) -> FaultConfig:
        """Build from a plain mapping (TOML section); unknown keys are refused with the list of known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise LinkError(f"FaultConfig: unknown field(s) {unknown}; known fields are {sorted(known)}")
        return cls(**values)
