"""The MOC in its own process: the video link, the node's serve loop, and the simulation's end of it.

The paper's MOC is a box that receives camera frames over a video link and talks to the flight computer on
its avionics bus. ``moc-sim moc-node`` (:func:`serve`) is that box: it holds a bank, builds the MOC from the
session the simulation sends (:mod:`edl.avionics.session`: one builder for in-process and remote), receives
frames on the **video link** (a TCP stream, this module) and exchanges fixes, heartbeats, commands and state
hints with the GN&C on a **CAN transport** shared by the processes (``udp_multicast`` here; ``socketcan``
on a host with kernel CAN), through an :class:`edl.avionics.wire.WirePort`.

Video link messages (each: header ``<4sHHQ`` = magic ``b"MOCV"``, :data:`SESSION_VERSION`, kind, payload
length; then the payload). JSON payloads are UTF-8 objects; a frame is ``<QQqIIB3x`` (frame id, exposure
time ns, sender's wall clock ns, height, width, dtype code) followed by the pixels, C order::

    simulation -> node   HELLO {session, clock}   FRAME   STEP {t_ns, rx}   BYE {}
    node -> simulation   READY {bank_digest, filters, pid}   DONE {tx, results}   FINAL {...}   ERROR {error}

Lock-step clock (``clock = "lockstep"``): the node's clock is the simulation's. Each link tick the
simulation sends ``STEP`` with its time and the CAN frames its GN&C put on the transport since the last
tick (``rx``); the node waits for exactly those (:meth:`WirePort.expect`), sets its clock, runs one
:meth:`MocNode.step` and answers ``DONE`` with the frames it sent (``tx``) and the tracker's results of the
frames it processed; the simulation waits for those frames before its GN&C polls. Frames go in order on the
same stream, before the ``STEP`` that must see them. Every message and frame then meets the other side
exactly when it does in process, so the telemetry is the same bytes (tested).

Counted on the video link (``FINAL["video"]``): frames and bytes, the transfer time per frame (the
sender's wall clock at send to the node's at receipt: one host's clock, or NTP-synchronised hosts) and the
frames the node overwrote before processing (``MocCounters.video_dropped``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import socket
import struct
import subprocess
import sys
import time
from dataclasses import asdict
from enum import IntEnum
from pathlib import Path

import numpy as np

from edl.avionics.session import SESSION_VERSION, MocSession, bank_digest, build_moc
from edl.errors import LinkError

LOG = logging.getLogger(__name__)

MAGIC = b"MOCV"
_HEADER = struct.Struct("<4sHHQ")
_FRAME = struct.Struct("<QQqIIB3x")
#: largest payload accepted: a 4096² float64 frame (128 MiB); a JSON message: 64 MiB
MAX_PAYLOAD = 4096 * 4096 * 8 + _FRAME.size
MAX_JSON = 64 << 20
#: video-link pixel types (code -> numpy dtype)
DTYPES = {1: np.dtype("<f4"), 2: np.dtype("<u2"), 3: np.dtype("u1"), 4: np.dtype("<f8")}
_CODES = {v: k for k, v in DTYPES.items()}
#: the announce line ``moc-sim moc-node`` prints on stdout once it listens
ANNOUNCE = "moc-node listening on "
CLOCKS = ("lockstep", "realtime")


class Kind(IntEnum):
    HELLO = 1
    READY = 2
    FRAME = 3
    STEP = 4
    DONE = 5
    BYE = 6
    FINAL = 7
    ERROR = 8


def parse_endpoint(text: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> (host, port); port 0 = any free port (a listener only).

    Raises:
        LinkError: not of that form, or a port outside 0..65535.
    """
    if not isinstance(text, str) or not text.startswith("tcp://"):
        raise LinkError(f"video link address {text!r}: expected tcp://HOST:PORT (e.g. tcp://127.0.0.1:0)")
    host, sep, port = text[len("tcp://") :].rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise LinkError(f"video link address {text!r}: expected tcp://HOST:PORT with a port in 0..65535")
    return host.strip("[]"), int(port)


class VideoLink:
    """One end of the video link on a connected stream socket (module docstring for the messages).

    Attributes:
        frames_sent / frames_received, bytes_sent / bytes_received: counted per end.
        transfer_ns: per received frame, receipt minus the sender's wall clock at send (ns).
    """

    def __init__(self, sock: socket.socket, *, timeout_s: float | None = None):
        self.sock = sock
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small STEP / DONE messages at once
        sock.settimeout(timeout_s)
        self.frames_sent = self.frames_received = 0
        self.bytes_sent = self.bytes_received = 0
        self.transfer_ns: list[int] = []

    # ------------------------------------------------------------------------------------ send
    def _send(self, kind: Kind, *parts: bytes | memoryview) -> None:
        n = sum(len(p) for p in parts)
        try:
            self.sock.sendall(_HEADER.pack(MAGIC, SESSION_VERSION, int(kind), n))
            for p in parts:
                self.sock.sendall(p)
        except OSError as exc:
            raise LinkError(f"video link: sending {kind.name} failed ({exc}); the other end is gone") from exc
        self.bytes_sent += _HEADER.size + n

    def send_json(self, kind: Kind, obj) -> None:
        self._send(kind, json.dumps(obj, allow_nan=True, separators=(",", ":")).encode())

    def send_frame(self, frame_id: int, t_exposure_ns: int, image) -> None:
        img = np.ascontiguousarray(image)
        code = _CODES.get(img.dtype.newbyteorder("<") if img.dtype.byteorder == ">" else img.dtype)
        if img.ndim != 2 or code is None:
            raise LinkError(
                f"video link frame: expected a 2-D image of {[str(d) for d in DTYPES.values()]}, "
                f"got {img.dtype} {img.shape}"
            )
        img = img.astype(DTYPES[code], copy=False)
        head = _FRAME.pack(
            int(frame_id), int(t_exposure_ns), time.time_ns(), img.shape[0], img.shape[1], code
        )
        self._send(Kind.FRAME, head, memoryview(img).cast("B"))
        self.frames_sent += 1

    # ------------------------------------------------------------------------------------ receive
    def _read(self, n: int) -> bytearray:
        buf = bytearray(n)
        view, got = memoryview(buf), 0
        while got < n:
            try:
                k = self.sock.recv_into(view[got:], n - got)
            except TimeoutError as exc:
                raise LinkError(
                    f"video link: nothing from the other end within {self.sock.gettimeout()} s"
                ) from exc
            except OSError as exc:
                raise LinkError(f"video link: receive failed ({exc})") from exc
            if k == 0:
                raise LinkError("video link: the other end closed the connection")
            got += k
        self.bytes_received += n
        return buf

    def recv(self):
        """The next message: ``(Kind, payload)``; payload a dict (JSON kinds) or
        ``(frame_id, t_exposure_ns, image)`` (FRAME).

        Raises:
            LinkError: closed, timed out, or a malformed message (bad magic, version, kind, length, frame
                header, pixel type or size), named.
        """
        magic, version, kind, n = _HEADER.unpack(self._read(_HEADER.size))
        if magic != MAGIC:
            raise LinkError(
                f"video link: bad magic {bytes(magic)!r} (expected {MAGIC!r}); not a moc-sim peer"
            )
        if version != SESSION_VERSION:
            raise LinkError(f"video link: peer speaks version {version}, this end {SESSION_VERSION}")
        try:
            kind = Kind(kind)
        except ValueError as exc:
            raise LinkError(f"video link: unknown message kind {kind}") from exc
        limit = MAX_PAYLOAD if kind is Kind.FRAME else MAX_JSON
        if n > limit:
            raise LinkError(f"video link: {kind.name} of {n} bytes exceeds the limit of {limit}")
        body = self._read(n)
        if kind is not Kind.FRAME:
            try:
                obj = json.loads(body.decode())
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise LinkError(f"video link: {kind.name} payload is not JSON ({exc})") from exc
            if not isinstance(obj, dict):
                raise LinkError(f"video link: {kind.name} payload must be a JSON object")
            return kind, obj
        if n < _FRAME.size:
            raise LinkError(f"video link: FRAME of {n} bytes is shorter than its {_FRAME.size}-byte header")
        fid, t_exp, t_sent, h, w, code = _FRAME.unpack_from(body)
        dt = DTYPES.get(code)
        if dt is None:
            raise LinkError(f"video link: FRAME pixel type code {code} (known: {sorted(DTYPES)})")
        if h == 0 or w == 0 or n - _FRAME.size != h * w * dt.itemsize:
            raise LinkError(
                f"video link: FRAME {fid} says {h}x{w} {dt} but carries {n - _FRAME.size} pixel bytes"
            )
        img = np.frombuffer(body, dtype=dt, offset=_FRAME.size).reshape(h, w)
        self.frames_received += 1
        self.transfer_ns.append(time.time_ns() - t_sent)
        return kind, (fid, t_exp, img)

    def expect(self, want: Kind) -> dict:
        """The next message, which must be ``want`` (an ``ERROR`` from the peer is raised as its text)."""
        kind, obj = self.recv()
        if kind is Kind.ERROR:
            raise LinkError(f"MOC node failed: {obj.get('error', obj)}")
        if kind is not want:
            raise LinkError(f"video link: expected {want.name}, got {kind.name}")
        return obj

    def stats(self) -> dict:
        t = np.asarray(self.transfer_ns, dtype=np.float64) * 1e-6
        q = (lambda p: float(np.percentile(t, p))) if t.size else (lambda p: math.nan)
        return {
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "bytes_sent": self.bytes_sent,
            "bytes_received": self.bytes_received,
            "transfer_ms_p50": q(50),
            "transfer_ms_p99": q(99),
            "transfer_ms_max": float(t.max()) if t.size else math.nan,
        }

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


# ---------------------------------------------------------------------------------------- results
def result_to_json(res) -> dict:
    """A ``correlator.tracker.FrameResult`` as JSON (every float exact: JSON keeps Python's repr)."""
    return {
        "t_ns": int(res.t_ns),
        "fixes": [
            {
                "landmark_id": f.landmark_id,
                "filter_index": int(f.filter_index),
                "t_ns": int(f.t_ns),
                "u": float(f.u),
                "v": float(f.v),
                "dx": float(f.dx),
                "dy": float(f.dy),
                "psr": float(f.psr),
                "cov": [[float(x) for x in row] for row in f.cov],
                "state": str(f.state.value),
                "r_LN_N": [float(x) for x in f.r_LN_N],
                "px_scale": float(f.px_scale),
            }
            for f in res.fixes
        ],
        "states": {k: str(v.value) for k, v in res.states.items()},
        "events": [[a, None if b is None else str(b.value), str(c.value), d] for a, b, c, d in res.events],
        "acquisition_wanted": bool(res.acquisition_wanted),
    }


def result_from_json(d: dict):
    """The ``FrameResult`` of :func:`result_to_json`."""
    from correlator.tracker import Fix, FrameResult, TrackState

    try:
        fixes = tuple(
            Fix(
                f["landmark_id"],
                f["filter_index"],
                f["t_ns"],
                f["u"],
                f["v"],
                f["dx"],
                f["dy"],
                f["psr"],
                tuple(tuple(r) for r in f["cov"]),
                TrackState(f["state"]),
                tuple(f["r_LN_N"]),
                f["px_scale"],
            )
            for f in d["fixes"]
        )
        return FrameResult(
            d["t_ns"],
            fixes,
            {k: TrackState(v) for k, v in d["states"].items()},
            tuple((a, None if b is None else TrackState(b), TrackState(c), r) for a, b, c, r in d["events"]),
            d["acquisition_wanted"],
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LinkError(f"video link: malformed frame result from the MOC node ({exc!r})") from exc


def device_record(device) -> dict:
    """The MOC device's rates and what the run used of them (telemetry attribute ``moc_device``)."""
    c = device.config
    return {
        "frame_rate_hz": c.frame_rate_hz,
        "filter_rate_hz": c.filter_rate_hz,
        "filter_budget": device.budget,
        "filters_run": device.filters_run,
        "input_slm_rate_hz": c.input_slm_rate_hz,
        "input_budget": device.input_budget,
        "input_demand": device.input_demand()[0],
        "inputs_run": device.inputs_run,
    }


def fault_counts(bus) -> dict:
    """A FaultyBus's counts as ``{"event:0xID": n}`` (sorted)."""
    counts = getattr(bus, "counts", {})
    return {f"{e}:{i:#x}": int(n) for (e, i), n in sorted(counts.items())}


# ---------------------------------------------------------------------------------------- node side
def serve(bank, bus_factory, endpoint: str = "tcp://127.0.0.1:0", *, announce=None, timeout_s: float = 600.0):
    """Run the MOC node for one simulation: listen on ``endpoint``, accept one connection, build the MOC from
    its HELLO session with ``bank``, then serve FRAME / STEP until BYE (module docstring). Returns the FINAL
    record it sent.

    Args:
        bank: the node's ``correlator.bank.FilterBank``.
        bus_factory: ``() -> can.BusABC``, the node's port on the CAN transport (opened once the session is in).
        announce: called with the bound ``tcp://host:port`` once listening (``moc-sim moc-node`` prints it).
        timeout_s: longest wait for the simulation (connection, and each message).
    """
    from edl.avionics.bus import SimClock
    from edl.avionics.wire import WirePort

    host, port = parse_endpoint(endpoint)
    digest = bank_digest(bank)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as lst:
        lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            lst.bind((host, port))
        except OSError as exc:
            raise LinkError(f"moc-node: cannot listen on {endpoint} ({exc})") from exc
        lst.listen(1)
        lst.settimeout(timeout_s)
        bound = lst.getsockname()
        if announce is not None:
            announce(f"tcp://{bound[0]}:{bound[1]}")
        try:
            conn, _ = lst.accept()
        except TimeoutError as exc:
            raise LinkError(f"moc-node: no simulation connected to {endpoint} within {timeout_s} s") from exc
    link = VideoLink(conn, timeout_s=timeout_s)
    port_bus = faulty = None
    try:
        hello = link.expect(Kind.HELLO)
        session = MocSession.from_json(hello.get("session"))
        clock_mode = hello.get("clock", "lockstep")
        if clock_mode not in CLOCKS:
            raise LinkError(f"moc-node: clock {clock_mode!r} not supported (known: {list(CLOCKS)})")
        if session.bank_digest != digest:
            raise LinkError(
                f"the simulation flies bank {session.bank_digest[:12]}…, this node holds bank {digest[:12]}… "
                f"({len(bank)} filters); start the node with the simulation's bank"
            )
        clock = SimClock(0)
        realtime = clock_mode == "realtime"
        port_bus = WirePort(bus_factory(), clock if realtime else None)
        node, processor, faulty = build_moc(session, bank, port_bus, clock)
        link.send_json(Kind.READY, {"bank_digest": digest, "filters": len(bank), "pid": os.getpid()})

        def final_record(extra: dict) -> dict:
            return {
                "counters": asdict(node.counters),
                "faults": fault_counts(faulty),
                "device": device_record(processor.device),
                "wire": asdict(port_bus.counters),
                "video": link.stats(),
                "predictions": processor.predictions,
                **extra,
            }

        if realtime:
            final = _serve_realtime(link, node, processor, clock, final_record)
        else:
            final = _serve_lockstep(link, node, processor, port_bus, clock, final_record, timeout_s)
        link.send_json(Kind.FINAL, final)
        return final
    except Exception as exc:
        with contextlib.suppress(LinkError):
            link.send_json(Kind.ERROR, {"error": f"{type(exc).__name__}: {exc}"})
        raise
    finally:
        if faulty is not None:
            faulty.shutdown()  # the fault wrapper (it does not own the port)
        if port_bus is not None:
            port_bus.shutdown()
        link.close()


def _serve_lockstep(link, node, processor, port_bus, clock, final_record, timeout_s: float) -> dict:
    """Lock-step: one MocNode.step per STEP, on the simulation's time (module docstring)."""
    n_done = 0
    while True:
        kind, msg = link.recv()
        if kind is Kind.FRAME:
            fid, t_exp, img = msg
            node.submit_frame(fid, t_exp, img)
        elif kind is Kind.STEP:
            port_bus.expect([tuple(x) for x in msg["rx"]], timeout_s=timeout_s)
            clock.set(int(msg["t_ns"]))
            node.step()
            new, inputs = processor.results[n_done:], processor.inputs[n_done:]
            n_done = len(processor.results)
            link.send_json(
                Kind.DONE,
                {
                    "tx": port_bus.take_sent(),
                    "results": [
                        [t, result_to_json(r), k, n] for (t, r, k), n in zip(new, inputs, strict=True)
                    ],
                    "moc_s": processor.seconds,
                },
            )
        elif kind is Kind.BYE:
            return final_record({})
        else:
            raise LinkError(f"moc-node: unexpected {kind.name} from the simulation")


def _serve_realtime(link, node, processor, clock, final_record, poll_s: float = 1e-3) -> dict:
    """Wall-clock pacing: the node's clock is the simulation's epoch (its first STEP) plus the wall time
    since, times the real-time ``factor``; it steps every ``poll_s`` and after every batch of messages.
    Frames that arrive while a frame is processed wait in the stream; all waiting messages are read before
    the next step, so a newer frame overwrites an older one (counted ``video_dropped``, a frame grabber's
    one slot). Results go back with FINAL."""
    import select

    epoch = None  # (wall ns, sim ns, factor)
    sock = link.sock
    while True:
        ready, _, _ = select.select([sock], [], [], poll_s)
        while ready:
            kind, msg = link.recv()
            if kind is Kind.FRAME:
                fid, t_exp, img = msg
                node.submit_frame(fid, t_exp, img)
            elif kind is Kind.STEP:  # the clock's epoch
                epoch = (int(msg["epoch_wall_ns"]), int(msg["t_ns"]), float(msg["factor"]))
            elif kind is Kind.BYE:
                res = [
                    [t, result_to_json(r), k, n]
                    for (t, r, k), n in zip(processor.results, processor.inputs, strict=True)
                ]
                return final_record({"results": res, "moc_s": processor.seconds})
            else:
                raise LinkError(f"moc-node: unexpected {kind.name} from the simulation")
            ready, _, _ = select.select([sock], [], [], 0)
        if epoch is not None:
            t = epoch[1] + int((time.time_ns() - epoch[0]) * epoch[2])
            if t > clock():
                clock.set(t)
            node.step()


# ---------------------------------------------------------------------------------------- simulation side
class RemoteMoc:
    """The simulation's handle on a MOC node in another process: the surface of :class:`MocNode` the loop
    drives (``submit_frame``, ``step``) and of its processor it reads (``results``, ``inputs``,
    ``seconds``), over the video link (module docstring).

    Args:
        endpoint: the node's video link address (``tcp://host:port``).
        session: the flight's :class:`MocSession`.
        gnc_port: the GN&C's :class:`~edl.avionics.wire.WirePort` on the shared CAN transport.
        clock: the simulation's integer-ns clock.
        process: the node's ``subprocess.Popen`` when this simulation spawned it (waited for at close).
        timeout_s: longest wait for any answer of the node.
        realtime_factor: None = lock-step; a number = wall-clock pacing at that many simulated seconds per
            wall second (1.0 = real time): each ``step`` waits until the wall clock reaches the simulated
            time and, when the simulation is behind, records by how much (``lateness_ns``; a step later than
            ``deadline_ns`` is a deadline miss). The node runs free on the same clock; its results come with
            its FINAL record.
        deadline_ns: the lateness that counts as a missed deadline (the link tick period).
    """

    def __init__(
        self,
        endpoint: str,
        session: MocSession,
        gnc_port,
        clock,
        *,
        process=None,
        timeout_s: float = 120.0,
        realtime_factor: float | None = None,
        deadline_ns: int = 2_000_000,
    ):
        host, port = parse_endpoint(endpoint)
        if port == 0:
            raise LinkError(
                f"video link address {endpoint!r}: give the node's port (it prints it when it listens)"
            )
        if realtime_factor is not None and not (math.isfinite(realtime_factor) and realtime_factor > 0):
            raise LinkError(f"realtime_factor={realtime_factor!r}: expected a finite number > 0")
        self.endpoint, self.clock, self.gnc_port, self.process = endpoint, clock, gnc_port, process
        self.timeout_s = float(timeout_s)
        self.realtime_factor = realtime_factor
        self.deadline_ns = int(deadline_ns)
        self.lateness_ns: list[int] = []
        self._epoch: tuple[int, int] | None = None
        try:
            sock = socket.create_connection((host, port), timeout=self.timeout_s)
        except OSError as exc:
            raise LinkError(
                f"cannot reach the MOC node at {endpoint} ({exc}); start it first: "
                "moc-sim moc-node --bank DIR --frames " + endpoint
            ) from exc
        self.link = VideoLink(sock, timeout_s=self.timeout_s)
        self.results: list = []
        self.inputs: list[int] = []
        self.seconds = 0.0  # wall time in step (lock-step: waiting for the node; real time: pacing sleeps)
        self.node_seconds = 0.0  # the node's own processing time (its MocProcessor.seconds)
        self.final: dict | None = None
        mode = "lockstep" if realtime_factor is None else "realtime"
        self.link.send_json(Kind.HELLO, {"session": session.to_json(), "clock": mode})
        ready = self.link.expect(Kind.READY)
        if ready.get("bank_digest") != session.bank_digest:
            raise LinkError(f"MOC node at {endpoint} holds another bank ({ready.get('bank_digest')!r})")
        self.node_pid = ready.get("pid")

    def submit_frame(self, frame_id: int, t_exposure_ns: int, image) -> None:
        self.link.send_frame(frame_id, t_exposure_ns, image)

    def step(self) -> None:
        t0 = time.perf_counter()
        if self.realtime_factor is not None:
            self._pace()
        else:
            self.link.send_json(Kind.STEP, {"t_ns": int(self.clock()), "rx": self.gnc_port.take_sent()})
            done = self.link.expect(Kind.DONE)
            self.gnc_port.expect([tuple(x) for x in done["tx"]], timeout_s=self.timeout_s)
            self._add_results(done["results"])
            self.node_seconds = float(done.get("moc_s", self.node_seconds))
        self.seconds += time.perf_counter() - t0

    def _pace(self) -> None:
        t = int(self.clock())
        now = time.time_ns()
        if self._epoch is None:
            self._epoch = (now, t)
            self.link.send_json(Kind.STEP, {"t_ns": t, "epoch_wall_ns": now, "factor": self.realtime_factor})
            return
        target = self._epoch[0] + int((t - self._epoch[1]) / self.realtime_factor)
        if now < target:
            time.sleep((target - now) * 1e-9)
            self.lateness_ns.append(0)
        else:
            self.lateness_ns.append(now - target)

    def _add_results(self, rows) -> None:
        for t, res, nsched, n_in in rows:
            self.results.append((int(t), result_from_json(res), int(nsched)))
            self.inputs.append(int(n_in))

    def pacing(self) -> dict:
        """Wall-clock pacing statistics (real-time mode): steps, deadline misses, lateness percentiles [ms]."""
        lat = np.asarray(self.lateness_ns, dtype=np.float64) * 1e-6
        if not lat.size:
            return {"steps": 0, "deadline_misses": 0}
        return {
            "steps": int(lat.size),
            "deadline_ms": self.deadline_ns * 1e-6,
            "deadline_misses": int(np.sum(lat > self.deadline_ns * 1e-6)),
            "lateness_ms_p50": float(np.percentile(lat, 50)),
            "lateness_ms_p99": float(np.percentile(lat, 99)),
            "lateness_ms_max": float(lat.max()),
        }

    @property
    def counters(self):
        """The node's ``MocCounters`` (from its FINAL record; None before :meth:`finish`)."""
        from edl.avionics.moc_node import MocCounters

        return None if self.final is None else MocCounters(**self.final["counters"])

    def finish(self) -> dict:
        """BYE -> the node's FINAL record (counters, fault counts, device record, wire and video stats; in
        real time also every frame's result)."""
        if self.final is None:
            self.link.send_json(Kind.BYE, {})
            self.final = self.link.expect(Kind.FINAL)
            self.final["video_sim"] = self.link.stats()
            if "results" in self.final:
                self._add_results(self.final.pop("results"))
                self.node_seconds = float(self.final.get("moc_s", 0.0))
        return self.final

    def close(self) -> None:
        """Finish (best effort), close the link, and wait for a spawned node."""
        try:
            if self.final is None:
                self.finish()
        except LinkError as exc:
            LOG.warning("MOC node did not finish cleanly: %s", exc)
        finally:
            self.link.close()
            if self.process is not None:
                try:
                    self.process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()


class LockstepNode:
    """A :class:`MocNode` in this process on a networked transport: each ``step`` first waits for the
    GN&C's frames sent since the last one, then lets the GN&C's port wait for the node's (the lock-step of
    the module docstring, without the video link)."""

    def __init__(self, node, moc_port, gnc_port, *, timeout_s: float = 30.0):
        self.node, self.moc_port, self.gnc_port, self.timeout_s = node, moc_port, gnc_port, float(timeout_s)

    @property
    def counters(self):
        return self.node.counters

    @property
    def bus(self):
        return self.node.bus

    def submit_frame(self, frame_id: int, t_exposure_ns: int, image) -> None:
        self.node.submit_frame(frame_id, t_exposure_ns, image)

    def step(self) -> None:
        self.moc_port.expect(self.gnc_port.take_sent(), timeout_s=self.timeout_s)
        self.node.step()
        self.gnc_port.expect(self.moc_port.take_sent(), timeout_s=self.timeout_s)


def free_udp_port() -> int:
    """A UDP port no socket here is bound to now (for a run's own multicast group port)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def spawn_node(
    bank_dir: Path, log_path: Path, *, interface: str, channel: str, udp_port: int, timeout_s: float = 120.0
):
    """Start ``moc-sim moc-node`` as a child process on a free video-link port, its stderr to ``log_path``;
    returns ``(process, endpoint)`` once the node listens.

    Raises:
        LinkError: the node exited or did not announce within ``timeout_s`` (its log's end in the message).
    """
    import select

    cmd = [
        sys.executable, "-m", "edl.cli", "moc-node", "--bank", str(bank_dir), "--interface", interface,
        "--channel", channel, "--port", str(udp_port), "--frames", "tcp://127.0.0.1:0",
    ]  # fmt: skip
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    deadline = time.monotonic() + timeout_s
    line = ""
    while time.monotonic() < deadline:
        r, _, _ = select.select([proc.stdout], [], [], 0.5)
        if r:
            line = proc.stdout.readline()
            if line.startswith(ANNOUNCE):
                return proc, line[len(ANNOUNCE) :].strip()
            if not line:
                break
        if proc.poll() is not None:
            break
    proc.kill()
    proc.wait(timeout=10)
    err = Path(log_path).read_text(errors="replace") if Path(log_path).exists() else ""
    raise LinkError(
        f"moc-node did not start within {timeout_s} s (exit {proc.poll()}); its last output: "
        f"{(line + err).strip()[-800:] or '(none)'}"
    )


__all__ = [
    "ANNOUNCE",
    "DTYPES",
    "Kind",
    "LockstepNode",
    "RemoteMoc",
    "VideoLink",
    "device_record",
    "fault_counts",
    "free_udp_port",
    "parse_endpoint",
    "result_from_json",
    "result_to_json",
    "serve",
    "spawn_node",
]
