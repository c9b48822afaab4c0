"""Recording the link to a standard log (Vector ASC or BLF, python-can) and replaying it into a GncAdapter.

A :class:`LinkRecorder` is a ``can.Listener``: give it to :class:`~edl.avionics.GncAdapter` as ``recorder``
and it writes every frame the adapter received, in the order received, with its receive timestamp.

Time base. Both python-can writers store times relative to the first frame (ASC with 1 µs resolution,
BLF with 1 ns, and BLF's absolute start only to the millisecond, and not at all for simulation times
before 1990). So the recorder first writes a *time anchor*: an extended-identifier frame
(``ANCHOR_ID``, outside the 11-bit message set) whose 8-byte payload is the anchor time ``t0_ns``
(little-endian) and whose timestamp is ``t0_ns``. :func:`replay` reads it back and gives every later
frame the receive time ``t0_ns + round((t - t_anchor) / 1 µs) * 1 µs``, which equals the live adapter's
(1 µs-quantised) receive time whenever the live timestamps lie on the 1 µs grid (the simulated link's do:
``FaultyBus`` delivers on it and ``SimClock`` steps are whole µs).
"""

from __future__ import annotations

import pathlib

import can

from edl.errors import LinkError

from .gnc import GncAdapter

#: extended identifier of the time-anchor frame (never sent on the bus; the message set is 11-bit)
ANCHOR_ID = 0x1FFF_FA11
_SUFFIXES = (".asc", ".blf")


class LinkRecorder(can.Listener):
    """Write received frames to ``path`` (``.asc`` or ``.blf``), starting with the time anchor.

    Args:
        path: log file; the suffix picks the format.
        t0_ns: anchor time, integer ns on the link clock, a whole number of µs (usually the run start).
    """

    def __init__(self, path, t0_ns: int = 0):
        self.path = pathlib.Path(path)
        if self.path.suffix.lower() not in _SUFFIXES:
            raise LinkError(
                f"LinkRecorder path={str(path)!r}: suffix must be one of {_SUFFIXES} (ASC or BLF)"
            )
        if isinstance(t0_ns, bool) or not isinstance(t0_ns, int) or t0_ns < 0 or t0_ns % 1000:
            raise LinkError(
                f"LinkRecorder t0_ns={t0_ns!r}: expected a non-negative integer multiple of 1000 ns"
            )
        try:
            self._writer = can.Logger(str(self.path))
        except OSError as exc:
            raise LinkError(f"LinkRecorder path={str(path)!r}: cannot open for writing ({exc})") from exc
        self.t0_ns = t0_ns
        self.frames = 0
        self._writer.on_message_received(
            can.Message(
                arbitration_id=ANCHOR_ID,
                is_extended_id=True,
                data=t0_ns.to_bytes(8, "little"),
                timestamp=t0_ns / 1e9,
            )
        )

    def on_message_received(self, msg: can.Message) -> None:
        self._writer.on_message_received(msg)
        self.frames += 1

    def stop(self) -> None:
        self._writer.stop()

    def __enter__(self) -> LinkRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def replay(path, adapter: GncAdapter, *, resolution_ns: int = 1000) -> int:
    """Feed a log written by :class:`LinkRecorder` into ``adapter`` (via ``adapter.process``).

    Returns the number of frames replayed. Raises LinkError if the file is not such a log.
    """
    path = pathlib.Path(path)
    if path.suffix.lower() not in _SUFFIXES:
        raise LinkError(f"replay path={str(path)!r}: suffix must be one of {_SUFFIXES}")
    if not path.is_file():
        raise LinkError(f"replay path={str(path)!r}: no such file")
    n = 0
    anchor = None
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            if anchor is None:
                if not (msg.is_extended_id and msg.arbitration_id == ANCHOR_ID and len(msg.data) == 8):
                    raise LinkError(
                        f"replay path={str(path)!r}: the first frame is not the LinkRecorder time anchor "
                        f"(id {ANCHOR_ID:#x}); record with edl.avionics.LinkRecorder"
                    )
                anchor = (int.from_bytes(bytes(msg.data), "little"), msg.timestamp)
                continue
            t0_ns, t_anchor = anchor
            steps = round((msg.timestamp - t_anchor) * (1e9 / resolution_ns))
            adapter.process(msg, t_received_ns=t0_ns + steps * resolution_ns)
            n += 1
    if anchor is None:
        raise LinkError(f"replay path={str(path)!r}: empty log (no time anchor)")
    return n
