"""Worst-case frame lengths and the bus load the message set puts on a real CAN / CAN FD bus.

Classic CAN (ISO 11898-1, Davis, Burns, Bril & Lukkien, "Controller Area Network (CAN) schedulability
analysis: refuted, revisited and revised", Real-Time Systems 35, 2007, eq. 3): a data frame with ``s``
payload bytes is at most ``g + 8 s + 13 + floor((g + 8 s - 1) / 4)`` bits long, ``g = 34`` (11-bit
identifier) or ``54`` (29-bit): 34/54 stuffable header bits, 13 bits of CRC delimiter, ACK, EOF and
interframe space that are never stuffed, and one stuff bit after the first 5 and then every 4 further
bits (the worst case, since a stuff bit itself starts the next run).

CAN FD (ISO 11898-1:2015; Bosch CAN FD specification 1.0). Bits counted per phase:

- nominal (arbitration) bit rate: SOF, identifier, RRS, IDE, FDF, res, BRS (17 bits base format, 36
  extended) with their worst-case dynamic stuff bits, then CRC delimiter, ACK slot, ACK delimiter,
  EOF (7) and interframe space (3): 13 bits (the CRC delimiter, where the rate switches back, is counted
  here entirely: conservative).
- data bit rate: ESI, DLC (4), ``8 s`` data bits and their dynamic stuff bits, the stuff-bit count (4)
  and the CRC (17 bits for s <= 16, 21 for s > 16), and the fixed stuff bits of the CRC field (6 for
  CRC-17, 7 for CRC-21: one before the stuff count and one after every 4 bits).

Dynamic stuff bits of the whole stuffed region (SOF .. end of data, ``L`` bits) are at most
``floor((L - 1) / 4)``; the ``floor((A - 1) / 4)`` that fall in the arbitration field (``A`` bits) go at
the nominal rate and the rest at the data rate. The stuff bit that may follow BRS is counted at the
nominal rate (conservative).
"""

from __future__ import annotations

from dataclasses import dataclass

from edl.config.link import FD_LENGTHS  # valid CAN FD payload lengths (DLC 0..15), with FaultConfig
from edl.errors import LinkError


def _check_len(n_bytes: int, fd: bool) -> None:
    allowed = FD_LENGTHS if fd else tuple(range(9))
    if isinstance(n_bytes, bool) or n_bytes not in allowed:
        raise LinkError(
            f"n_bytes={n_bytes!r}: not a {'CAN FD' if fd else 'classic CAN'} payload length {allowed}"
        )


def classic_frame_bits(n_bytes: int, *, extended: bool = False) -> int:
    """Worst-case length [bit] of a classic CAN data frame with ``n_bytes`` (0..8) payload bytes."""
    _check_len(n_bytes, fd=False)
    g = 54 if extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4


def fd_frame_bits(n_bytes: int, *, extended: bool = False) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame with bit-rate switching."""
    _check_len(n_bytes, fd=True)
    arbitration = 36 if extended else 17
    stuffed = arbitration + 1 + 4 + 8 * n_bytes  # SOF .. end of data (ESI + DLC + data after BRS)
    dyn_total = (stuffed - 1) // 4
    dyn_nominal = (arbitration - 1) // 4
    crc_bits, fixed_stuff = (17, 6) if n_bytes <= 16 else (21, 7)
    nominal = arbitration + dyn_nominal + 13
    data = 1 + 4 + 8 * n_bytes + (dyn_total - dyn_nominal) + 4 + crc_bits + fixed_stuff
    return nominal, data


def frame_time_s(n_bytes: int, *, fd: bool, nominal_bps: float, data_bps: float | None = None) -> float:
    """Worst-case time [s] one frame occupies the bus."""
    if fd:
        nom, dat = fd_frame_bits(n_bytes)
        return nom / nominal_bps + dat / (data_bps or nominal_bps)
    return classic_frame_bits(n_bytes) / nominal_bps


@dataclass(frozen=True)
class BusLoadLine:
    """One message of the load budget: rate [Hz], payload [byte], worst-case time per frame [s], load."""

    name: str
    rate_hz: float
    n_bytes: int
    frame_time_s: float

    @property
    def load(self) -> float:
        return self.rate_hz * self.frame_time_s


def bus_load(
    messages: dict[str, tuple[float, int]], *, fd: bool, nominal_bps: float, data_bps: float | None = None
) -> tuple[list[BusLoadLine], float]:
    """Bus load of ``{name: (rate_hz, n_bytes)}``; returns the lines and the total load (fraction of 1)."""
    lines = [
        BusLoadLine(name, rate, n, frame_time_s(n, fd=fd, nominal_bps=nominal_bps, data_bps=data_bps))
        for name, (rate, n) in messages.items()
    ]
    return lines, sum(line.load for line in lines)
