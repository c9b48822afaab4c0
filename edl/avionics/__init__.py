"""The MOC <-> GN&C avionics link on CAN FD (python-can + cantools), with fault injection.

Pieces (each depends only on ``can.BusABC``)::

    codec     moc.dbc message set, E2E CRC + counters, typed frames, validation with counted reasons
    bus       LinkBusConfig / open_bus (virtual by default, socketcan etc. by configuration), SimClock
    faults    FaultConfig + FaultyBus: drops, Gilbert-Elliott bursts, latency/jitter, reordering,
              corruption, babbling node, bus-off windows, all seeded and on a simulated clock
    moc_node  MocNode: video port -> pluggable processor (default: correlator.match) -> fixes on CAN
    gnc       GncAdapter: fixes -> timestamped Measurements, gap detection, exact accounting
    record    LinkRecorder (ASC/BLF) and replay() into a GncAdapter
    busload   worst-case frame lengths (bit stuffing) and bus load of the message set
    demo      the two nodes with faults on a synthetic scene (``moc-sim link demo``)
"""

from .bus import LinkBusConfig, SimClock, open_bus
from .busload import BusLoadLine, bus_load, classic_frame_bits, fd_frame_bits
from .codec import (
    CommandFrame,
    FixFlags,
    FixFrame,
    FrameRejected,
    Health,
    LinkCodec,
    Mode,
    RejectReason,
    StateHintFrame,
    StatusFrame,
    default_codec,
    e2e_crc,
)
from .faults import FaultConfig, FaultyBus
from .gnc import GncAdapter, GncConfig, Measurement
from .moc_node import CorrelatorProcessor, Fix, MocConfig, MocNode
from .record import LinkRecorder, replay

__all__ = [
    "BusLoadLine",
    "CommandFrame",
    "CorrelatorProcessor",
    "FaultConfig",
    "FaultyBus",
    "Fix",
    "FixFlags",
    "FixFrame",
    "FrameRejected",
    "GncAdapter",
    "GncConfig",
    "Health",
    "LinkBusConfig",
    "LinkCodec",
    "LinkRecorder",
    "Measurement",
    "MocConfig",
    "MocNode",
    "Mode",
    "RejectReason",
    "SimClock",
    "StateHintFrame",
    "StatusFrame",
    "bus_load",
    "classic_frame_bits",
    "default_codec",
    "e2e_crc",
    "fd_frame_bits",
    "open_bus",
    "replay",
]
