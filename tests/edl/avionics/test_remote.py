"""The MOC in another process (edl.avionics.remote, .wire, .session): the shared CAN transport's port, the
video link, the session message, and the lock-step that makes a node across the link equal to one in
process.

Checks, each against an independent reference:
- a WirePort on python-can's ``udp_multicast`` drops exactly its own loop-back frames and, in lock-step,
  hands the receiver the sender's timestamps (what python-can's virtual bus with ``preserve_timestamps``
  does, which the in-process loop relies on), and refuses a frame out of step or one that never came;
- the video link carries frames bit-exactly and JSON messages, and names what is wrong with a malformed one;
- a tracker result crosses the link with every float exact;
- the session round-trips through JSON, refuses bad fields and a node holding another bank;
- the MOC served on the video link + udp_multicast (a thread here; a process in
  tests/edl/harness/test_moc_node_run.py) gives the GN&C the same measurements, receive times and counters as
  the same MOC on the in-process virtual bus, with a fault mix (latency, jitter, drops, reordering) whose
  delivery times only survive if the sender's stamps are restored.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import threading

import can
import numpy as np
import pytest

from edl.avionics import GncAdapter, SimClock
from edl.avionics.bus import DEFAULT_UDP_GROUP, LinkBusConfig, open_bus
from edl.avionics.remote import (
    MAGIC,
    Kind,
    RemoteMoc,
    VideoLink,
    free_udp_port,
    result_from_json,
    result_to_json,
    serve,
)
from edl.avionics.session import MocSession, bank_digest, build_moc
from edl.avionics.wire import WirePort
from edl.errors import LinkError


def _udp(port: int) -> can.BusABC:
    return open_bus(
        LinkBusConfig(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, kwargs={"port": port})
    )


def _msg(arb: int, payload: bytes, ts: float) -> can.Message:
    return can.Message(arbitration_id=arb, data=payload, is_fd=True, is_extended_id=False, timestamp=ts)


# ------------------------------------------------------------------------------------ wire port
def test_a_wire_port_drops_its_own_frames_and_lockstep_gives_the_senders_timestamps():
    port = free_udp_port()
    a, b = WirePort(_udp(port)), WirePort(_udp(port))
    try:
        sent = [_msg(0x100 + k, bytes([k] * 12), 1.25 + 0.001 * k) for k in range(5)]
        for m in sent:
            a.send(m)
        announced = a.take_sent()
        assert announced == [(m.arbitration_id, m.timestamp) for m in sent]
        b.expect(announced, timeout_s=5.0)
        got = [b.recv(timeout=0) for _ in sent]
        assert b.recv(timeout=0) is None  # lock-step: nothing beyond what was announced
        assert [(g.arbitration_id, bytes(g.data), g.timestamp) for g in got] == [
            (m.arbitration_id, bytes(m.data), m.timestamp) for m in sent
        ]
        # the sender's own loop-back copies were read and dropped, never delivered to it
        b.send(_msg(0x200, b"\x01" * 8, 2.0))
        a.expect(b.take_sent(), timeout_s=5.0)
        assert a.recv(timeout=0).arbitration_id == 0x200
        assert a.counters.own_dropped == 5 and a.counters.received == 1
        # b reads its own copy back (and drops it) the next time it waits for a's frames
        a.send(_msg(0x105, b"\x02" * 8, 3.0))
        b.expect(a.take_sent(), timeout_s=5.0)
        assert b.recv(timeout=0).arbitration_id == 0x105
        assert b.counters.own_dropped == 1 and b.counters.received == 6
    finally:
        a.shutdown()
        b.shutdown()


def test_lockstep_refuses_a_frame_out_of_step_and_names_a_frame_that_never_came():
    port = free_udp_port()
    a, b = WirePort(_udp(port)), WirePort(_udp(port))
    try:
        a.send(_msg(0x101, b"\x00" * 8, 0.5))
        a.take_sent()
        with pytest.raises(LinkError, match=r"got frame 0x101 where the peer announced 0x102"):
            b.expect([(0x102, 0.5)], timeout_s=5.0)
        with pytest.raises(LinkError, match=r"0 of the 1 frames the peer sent arrived within 0.3 s"):
            b.expect([(0x103, 0.6)], timeout_s=0.3)
    finally:
        a.shutdown()
        b.shutdown()


def test_a_wire_port_in_wall_clock_mode_stamps_frames_on_arrival_with_its_clock():
    port = free_udp_port()
    clock = SimClock(7_000_000)
    a, b = WirePort(_udp(port)), WirePort(_udp(port), clock)
    try:
        a.send(_msg(0x120, b"\x05" * 8, 99.0))
        m = b.recv(timeout=5.0)
        assert m is not None and m.arbitration_id == 0x120 and m.timestamp == pytest.approx(7e-3)
    finally:
        a.shutdown()
        b.shutdown()


# ------------------------------------------------------------------------------------ video link
@pytest.fixture
def link_pair():
    s1, s2 = socket.socketpair()
    a, b = VideoLink(s1, timeout_s=5.0), VideoLink(s2, timeout_s=5.0)
    yield a, b
    a.close()
    b.close()


def test_the_video_link_carries_frames_exactly_and_json_messages(link_pair):
    a, b = link_pair
    rng = np.random.default_rng(3)
    img = rng.normal(size=(64, 48)).astype(np.float32)
    raw = rng.integers(0, 4096, size=(16, 16), dtype=np.uint16)
    a.send_frame(7, 123_456_789, img)
    a.send_json(Kind.STEP, {"t_ns": 5, "rx": [[0x130, 0.1]]})
    a.send_frame(8, 2**63, raw)
    kind, (fid, t_exp, got) = b.recv()
    assert kind is Kind.FRAME and (fid, t_exp) == (7, 123_456_789) and np.array_equal(got, img)
    assert b.expect(Kind.STEP) == {"t_ns": 5, "rx": [[0x130, 0.1]]}
    kind, (fid, t_exp, got) = b.recv()
    assert (fid, t_exp, got.dtype) == (8, 2**63, np.uint16) and np.array_equal(got, raw)
    st = b.stats()
    assert st["frames_received"] == 2 and st["transfer_ms_p50"] >= 0.0
    with pytest.raises(LinkError, match=r"expected a 2-D image"):
        a.send_frame(9, 0, np.zeros((2, 2, 2), np.float32))


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        (b"XXXX" + bytes(12), r"bad magic b'XXXX'"),
        (MAGIC + (9).to_bytes(2, "little") + (3).to_bytes(2, "little") + bytes(8), r"peer speaks version 9"),
        (
            MAGIC + (1).to_bytes(2, "little") + (77).to_bytes(2, "little") + bytes(8),
            r"unknown message kind 77",
        ),
        (
            MAGIC + (1).to_bytes(2, "little") + (4).to_bytes(2, "little") + (3).to_bytes(8, "little") + b"{x",
            r"the other end closed|not JSON",
        ),
    ],
)
def test_a_malformed_video_message_is_refused_with_what_is_wrong(link_pair, raw, message):
    a, b = link_pair
    a.sock.sendall(raw)
    a.sock.shutdown(socket.SHUT_WR)
    with pytest.raises(LinkError, match=message):
        b.recv()


def test_a_frame_whose_size_does_not_match_its_header_is_refused(link_pair):
    import struct

    a, b = link_pair
    head = struct.pack("<QQqIIB3x", 1, 2, 0, 10, 10, 1)
    body = head + bytes(10 * 10 * 4 - 4)
    a.sock.sendall(struct.pack("<4sHHQ", MAGIC, 1, int(Kind.FRAME), len(body)) + body)
    with pytest.raises(LinkError, match=r"says 10x10 float32 but carries 396 pixel bytes"):
        b.recv()


def test_a_tracker_result_crosses_the_link_with_every_float_exact():
    from correlator.tracker import Fix, FrameResult, TrackState

    f = Fix("lm-3", 2, 10, 255.1234567890123, 1 / 3, -0.1, 2e-9, 47.25, ((0.01, 0.0), (0.0, 0.02)),
            TrackState.LOCK, (1.5, -2.25, 3.0e3), 0.7)  # fmt: skip
    res = FrameResult(10, (f,), {"lm-3": TrackState.LOCK, "lm-4": TrackState.COAST},
                      (("lm-4", TrackState.LOCK, TrackState.COAST, "missed"), ("lm-3", None, TrackState.ACQUIRE, "new")),
                      True)  # fmt: skip
    import json

    back = result_from_json(json.loads(json.dumps(result_to_json(res))))
    assert back == res
    with pytest.raises(LinkError, match="malformed frame result"):
        result_from_json({"t_ns": 1})


# ------------------------------------------------------------------------------------ session
@pytest.fixture(scope="module")
def tiny_bank():
    """Two plain 128² filters of a synthetic Mars scene (two landmarks), SLM-coded."""
    from correlator.bank import FilterSpec, synthesize_bank
    from correlator.synthetic import mars_scene
    from correlator.views import training_views

    items = []
    for k, seed in enumerate((4, 9)):
        ref = mars_scene(128, seed=seed)
        views = training_views(ref, np.linspace(-4, 4, 5), [0.97, 1.0, 1.03], center=(63.5, 63.5))
        spec = FilterSpec(f"lm{k}", (10.0 * k, 0.0, 0.0), (100.0, 5000.0), (0.0, 360.0), (64.0, 64.0))
        items.append((spec, views.images))
    bank = synthesize_bank(items, tune=False, tradeoff=(1.0, 0.1, 0.0), slm="bipolar_real")
    frames = [mars_scene(128, seed=s) for s in (4, 9)]
    return bank, frames


def _session(bank, **link) -> MocSession:
    from edl.config.settings import LinkSettings

    lk = LinkSettings.model_validate({"predict_pixels": False, **link})
    return MocSession(
        link=lk.model_dump(mode="json"),
        frame_rate_hz=10.0,
        psr_sigma_c_px=50.0,
        optics_seed=None,
        faults_rng_state=np.random.default_rng(11).bit_generator.state,
        R_BC=(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
        intrinsics=None,
        r_CB_B=(0.0, 0.0, 0.0),
        site_height_m=0.0,
        ground_height_m=0.0,
        attitude_sigma_rad=2e-3,
        bank_digest=bank_digest(bank),
    )


def test_the_session_round_trips_and_refuses_bad_fields_and_another_bank(tiny_bank):
    import json

    bank, _ = tiny_bank
    s = _session(bank)
    assert MocSession.from_json(json.loads(json.dumps(s.to_json()))) == s
    d = s.to_json()
    with pytest.raises(LinkError, match=r"unknown fields \['colour'\]"):
        MocSession.from_json({**d, "colour": 1})
    with pytest.raises(LinkError, match=r"R_BC=.*expected 9 finite numbers"):
        MocSession.from_json({**d, "R_BC": [1.0, 0.0]})
    with pytest.raises(LinkError, match=r"link table: .*moc_device"):
        MocSession.from_json({**d, "link": {**d["link"], "moc_device": "laser"}})
    with pytest.raises(LinkError, match=r"version 2: this node speaks version 1"):
        MocSession.from_json({**d, "version": 2})
    other = dataclasses.replace(s, bank_digest="0" * 64)
    with pytest.raises(LinkError, match=r"MOC session is for bank 000000000000…, this node holds bank"):
        build_moc(
            other, bank, can.Bus(interface="virtual", channel="s-x", receive_own_messages=False), SimClock()
        )


# ------------------------------------------------------------------------------------ node across the link
FAULTS = {"latency_ns": 2_000_000, "jitter_ns": 1_500_000, "drop_rate": 0.1, "reorder_rate": 0.2,
          "reorder_delay_ns": 3_000_000}  # fmt: skip


def _fly_link(moc, gnc, clock, frames, n_ticks: int) -> list:
    """A scripted GN&C: a state hint every tick, a frame every 5th, MOC steps every tick (1 ms)."""
    out = []
    for k in range(n_ticks):
        clock.set(k * 1_000_000)
        gnc.send_state_hint(900.0, (1.0, 0.0, 0.0, 0.0), clock(), east_m=0.0, north_m=0.0)
        if k % 5 == 0:
            img = np.roll(frames[(k // 5) % 2], (k // 5 % 3, -(k // 5 % 4)), axis=(0, 1)).astype(np.float32)
            moc.submit_frame(k // 5, clock(), img)
        moc.step()
        out += [dataclasses.astuple(m) for m in gnc.poll()]
    return out


def test_the_moc_across_the_link_gives_the_gnc_what_the_in_process_moc_does(tiny_bank):
    bank, frames = tiny_bank
    session = _session(bank, faults=FAULTS)
    n = 150
    # in process, python-can's virtual bus (the loop's default)
    clock = SimClock(0)
    raw, gnc_bus = (open_bus(LinkBusConfig(channel="remote-ref")) for _ in range(2))
    node, _, faulty = build_moc(session, bank, raw, clock)
    gnc = GncAdapter(gnc_bus, clock)
    try:
        ref = _fly_link(node, gnc, clock, frames, n)
        ref_counters = dataclasses.asdict(node.counters)
    finally:
        faulty.shutdown()
        raw.shutdown()
        gnc_bus.shutdown()
    assert len(ref) >= 15 and all(math.isfinite(m[3]) for m in ref)
    events = {e for (e, _), k in faulty.counts.items() if k}
    assert {"dropped_random", "reordered", "delivered"} <= events  # the fault mix acted on this script

    # the node served on the video link, the CAN frames over udp_multicast
    port = free_udp_port()
    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    endpoint = f"tcp://127.0.0.1:{lst.getsockname()[1]}"
    lst.close()
    box: dict = {}

    def node_main():
        try:
            box["final"] = serve(bank, lambda: _udp(port), endpoint, timeout_s=30.0)
        except Exception as exc:  # reported by the main thread
            box["error"] = exc

    th = threading.Thread(target=node_main, daemon=True)
    th.start()
    clock = SimClock(0)
    gnc_port = WirePort(_udp(port), clock)
    remote = None
    try:
        for _ in range(100):  # the node thread binds its listener
            try:
                remote = RemoteMoc(endpoint, session, gnc_port, clock, timeout_s=30.0)
                break
            except LinkError:
                if "error" in box:
                    raise box["error"] from None
                threading.Event().wait(0.05)
        gnc = GncAdapter(gnc_port, clock)
        got = _fly_link(remote, gnc, clock, frames, n)
        final = remote.finish()
    finally:
        if remote is not None:
            remote.close()
        gnc_port.shutdown()
        th.join(30)
    assert "error" not in box, box.get("error")
    assert got == ref  # every measurement, its receive time and sequence number
    assert final["counters"] == ref_counters
    assert final["video"]["frames_received"] == n // 5
    assert final["wire"]["own_dropped"] == final["wire"]["sent"] and final["wire"]["received"] == n
