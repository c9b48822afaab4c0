"""MOC node and GN&C adapter behaviour, the correlator-backed processor end to end, logging/replay,
bus load, socketcan (where the kernel allows), the CLI, and the open-bus check itself."""

from __future__ import annotations

import dataclasses

import can
import numpy as np
import pytest
from conftest import leaked_buses

from edl.avionics import (
    CorrelatorProcessor,
    FaultConfig,
    FixFlags,
    GncAdapter,
    GncConfig,
    LinkBusConfig,
    LinkRecorder,
    MocNode,
    Mode,
    RejectReason,
    SimClock,
    bus_load,
    classic_frame_bits,
    default_codec,
    fd_frame_bits,
    open_bus,
    replay,
)
from edl.avionics.demo import combined_faults, fourier_shift, run_link, synthetic_scene
from edl.errors import LinkError
from tests.edl.avionics.link_scripted import FRAME_PERIOD_NS, IMAGE, ScriptedProcessor

CODEC = default_codec()


# ------------------------------------------------------------------------------------ MOC node
def _pair(channel, processor, clock):
    cfg = LinkBusConfig(channel=channel)
    moc_bus, gnc_bus = open_bus(cfg), open_bus(cfg)
    return moc_bus, gnc_bus, MocNode(moc_bus, processor, clock), GncAdapter(gnc_bus, clock)


def test_commands_modes_and_rejections():
    clock = SimClock(10 * FRAME_PERIOD_NS)  # scripted frame 10 onwards: shifts inside the accepted range
    proc = ScriptedProcessor(n_fix=2)
    moc_bus, gnc_bus, moc, gnc = _pair("cmd", proc, clock)
    with moc_bus, gnc_bus:
        gnc.send_command(Mode.STANDBY)
        moc.step()
        moc.submit_frame(0, clock(), IMAGE)
        clock.advance(1_000_000)
        moc.step()
        assert moc.mode is Mode.STANDBY and proc.calls == 0 and moc.counters.frames_ignored == 1
        # a corrupted command is rejected and counted, the mode stays
        bad = CODEC.encode(dataclasses.replace(CODEC.decode(_cmd(Mode.ACQUIRE, 9)), seq=9))
        bad.data[5] ^= 0x01
        gnc_bus.send(bad)
        moc.step()
        assert moc.counters.cmd_rejected == 1 and moc.mode is Mode.STANDBY
        gnc.send_command(Mode.ACQUIRE, psr_threshold=50.0)
        moc.submit_frame(1, clock(), IMAGE)
        moc.step()
        for _ in range(3):
            clock.advance(1_000_000)
            moc.step()
        gnc.poll()
        assert moc.mode is Mode.ACQUIRE and proc.calls == 1 and len(gnc.measurements) == 2
        # the VALID flag follows the commanded threshold (50), not the processor's own opinion
        assert [m.valid for m in gnc.measurements] == [m.psr >= 50.0 for m in gnc.measurements]
        assert gnc.stats.status_accepted == 1 and gnc.last_status.mode is Mode.STANDBY  # first heartbeat


def _cmd(mode, seq):
    from edl.avionics import CommandFrame

    return CODEC.encode(CommandFrame(seq, mode, 0, 0, 0, 6.0))


def test_video_port_overrun_is_flagged():
    clock = SimClock(10 * FRAME_PERIOD_NS)
    moc_bus, gnc_bus, moc, gnc = _pair("video", ScriptedProcessor(n_fix=1), clock)
    with moc_bus, gnc_bus:
        moc.submit_frame(0, clock(), IMAGE)
        moc.submit_frame(1, clock(), IMAGE)  # overwrites frame 0 before the MOC ran
        moc.step()
        clock.advance(1_000_000)
        moc.step()
        gnc.poll()
        assert moc.counters.video_dropped == 1
        (m,) = gnc.measurements
        assert m.frame_counter == 1 and m.flags & FixFlags.VIDEO_OVERRUN
        with pytest.raises(LinkError, match="submit_frame image"):
            moc.submit_frame(2, 0, np.zeros((2, 3, 4)))


def test_processor_failure_does_not_stop_the_node():
    def broken(image, t):
        raise RuntimeError("SLM driver fault")

    clock = SimClock()
    moc_bus, gnc_bus, moc, gnc = _pair("broken", broken, clock)
    with moc_bus, gnc_bus:
        moc.submit_frame(0, 0, IMAGE)
        moc.step()
        gnc.poll()
        assert moc.counters.processor_errors == 1
        assert gnc.last_status.health & 0x1  # PROCESSOR_ERROR reported in the heartbeat


# ------------------------------------------------------------------------------------ correlator
@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(42)
    return synthetic_scene(rng, size=64, n_landmarks=4, sigma_px=8.0)


def test_correlator_processor_end_to_end(scene):
    """Frames translated by known sub-pixel drifts: the GN&C's decoded (dx, dy) equals correlator.match's
    own output within half a link quantum (1/128 px), and the truth within 0.2 px (the correlator's
    sub-pixel estimator on a 64 px Gaussian-windowed landmark; measured 0.02-0.1 px here)."""
    import correlator

    img, filters, ids = scene
    drifts = [(0.0, 0.0), (1.3, -0.7), (-2.45, 3.1), (4.2, 0.35)]
    proc = CorrelatorProcessor(filters, ids, psr_threshold=5.0)
    r = run_link(
        proc,
        lambda fid: fourier_shift(img, *drifts[fid]),
        duration_ns=4 * FRAME_PERIOD_NS,
        drain_ns=100_000_000,
        truth=lambda fid: drifts[fid],
    )
    assert r.accounting["link_balanced"] and r.gnc.fixes_accepted == 16
    for m in r.measurements:
        want = correlator.match(
            fourier_shift(img, *drifts[m.frame_counter])[None],
            filters[m.filter_slot][None],
            psr_threshold=5.0,
        )
        assert abs(m.dx_px - float(want.dx[0, 0])) <= 1 / 128 + 1e-6
        assert abs(m.dy_px - float(want.dy[0, 0])) <= 1 / 128 + 1e-6
        assert abs(m.psr - float(want.psr[0, 0])) <= 0.005 + 1e-4
        assert m.landmark_id == ids[m.filter_slot] and m.valid
        tx, ty = drifts[m.frame_counter]
        assert abs(m.dx_px - tx) < 0.2 and abs(m.dy_px - ty) < 0.2


def test_correlator_processor_selection_and_altitude_bands(scene):
    img, filters, ids = scene
    bands = np.array([[0, 1000], [500, 3000], [2000, 5000], [0, 100]], dtype=float)
    proc = CorrelatorProcessor(filters, ids, altitude_bands_m=bands)
    assert proc.active_filters() == 4  # no hint yet: the whole window
    from edl.avionics import StateHintFrame

    proc.on_state_hint(StateHintFrame(0, 2500.0, (1.0, 0.0, 0.0, 0.0), 0))
    assert [f.landmark_id for f in proc(img, 0)] == [ids[1], ids[2]]
    proc.configure(0, 2, 1, 6.0)
    assert [f.landmark_id for f in proc(img, 0)] == [ids[2]]
    with pytest.raises(LinkError, match=r"MOC_CMD\.bank=3"):
        proc.configure(3, 0, 0, 6.0)
    with pytest.raises(LinkError, match="landmark_ids"):
        CorrelatorProcessor(filters, ids[:2])


# ------------------------------------------------------------------------------------ log / replay
@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_replay_reproduces_the_run_bit_for_bit(tmp_path, suffix):
    path = tmp_path / f"link{suffix}"
    faults = dataclasses.replace(
        combined_faults(), latency_ns=3_000_000, jitter_ns=2_000_000, reorder_rate=0.02
    )
    live = run_link(
        ScriptedProcessor(),
        lambda fid: IMAGE,
        faults=faults,
        seed=8,
        duration_ns=1_000_000_000,
        log_path=path,
    )
    again = GncAdapter(None)
    n = replay(path, again)
    again.finalize()
    assert n == live.gnc.frames_received
    assert again.measurements == live.measurements  # dataclass equality: every field, exact floats and ints
    assert again.stats.summary() == live.gnc.summary()
    assert len(live.measurements) > 500


def test_replay_refuses_foreign_logs(tmp_path):
    path = tmp_path / "foreign.asc"
    with can.Logger(str(path)) as log:
        log.on_message_received(can.Message(arbitration_id=0x100, data=b"\x00" * 8, timestamp=1.0))
    with pytest.raises(LinkError, match="time anchor"):
        replay(path, GncAdapter(None))
    with pytest.raises(LinkError, match="suffix"):
        LinkRecorder(tmp_path / "x.txt")


# ------------------------------------------------------------------------------------ bus load
def test_frame_bit_lengths():
    # classic: Davis et al. 2007 give 135 bits for 8 data bytes and 55 for 0 with 11-bit ids (worst stuffing)
    assert classic_frame_bits(8) == 135 and classic_frame_bits(0) == 55
    assert classic_frame_bits(8, extended=True) == 160  # 54 + 64 + 13 + floor(117 / 4) = 160
    # FD, 24 bytes, hand count: nominal 17 arbitration + 4 stuff + 13 tail = 34;
    # data 1 ESI + 4 DLC + 192 + (floor(213/4) - 4 = 49 stuff) + 4 SBC + 21 CRC + 7 fixed stuff = 278
    assert fd_frame_bits(24) == (34, 278)
    # FD, 8 bytes: data 5 + 64 + (floor(85/4) - 4 = 17) + 4 + 17 + 6 = 113
    assert fd_frame_bits(8) == (34, 113)
    with pytest.raises(LinkError, match="payload length"):
        fd_frame_bits(9)


def test_message_set_fits_30_percent_of_the_stated_bus():
    # rates: 1000 fixes/s (one per filter cycle), 10 Hz heartbeat, 50 Hz state hint, commands <= 10 Hz
    rates = {
        name: (hz, CODEC.messages[name].length)
        for name, hz in (("MOC_FIX", 1000), ("MOC_STATUS", 10), ("GNC_STATE_HINT", 50), ("MOC_CMD", 10))
    }
    _, load = bus_load(rates, fd=True, nominal_bps=1e6, data_bps=2e6)
    # fix alone: (34 / 1e6 + 278 / 2e6) s x 1000 /s = 17.3 %
    assert 0.17 < load <= 0.30
    # the same 24-byte fix as three classic 8-byte frames would not fit (3 x 135 bit x 1000/s = 40.5 %)
    _, classic = bus_load({"fix_as_3_frames": (3000, 8)}, fd=False, nominal_bps=1e6)
    assert classic == pytest.approx(0.405)


# ------------------------------------------------------------------------------------ interfaces
def _vcan_available() -> bool:
    try:
        b = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    except (OSError, can.CanError, ImportError):
        return False
    b.shutdown()
    return True


@pytest.mark.skipif(
    not _vcan_available(), reason="socketcan vcan0 cannot be opened (no CAN support in this kernel)"
)
def test_link_over_socketcan_vcan0():
    # socketcan stamps frames with the kernel's wall clock, so the GN&C uses its own clock for rx times
    r = run_link(
        ScriptedProcessor(n_fix=5),
        lambda fid: IMAGE,
        duration_ns=100_000_000,
        drain_ns=50_000_000,
        bus=LinkBusConfig(interface="socketcan", channel="vcan0"),
        gnc_config=GncConfig(rx_time="clock"),
    )
    assert r.accounting["link_balanced"] and r.gnc.fixes_accepted > 0


def test_open_bus_errors_name_interface_and_channel():
    with pytest.raises(LinkError, match=r"interface='socketcan' channel='nonexistent0'"):
        open_bus(LinkBusConfig(interface="socketcan", channel="nonexistent0"))
    with pytest.raises(LinkError, match="data_bitrate"):
        LinkBusConfig(bitrate=1_000_000, data_bitrate=500_000)


def test_faulty_bus_on_gnc_side_fails_sends_during_bus_off():
    clock = SimClock()
    from edl.avionics import FaultyBus

    with FaultyBus(
        open_bus(LinkBusConfig(channel="g")),
        FaultConfig(bus_off_windows=((0, 10),)),
        np.random.default_rng(0),
        clock,
    ) as bus:
        gnc = GncAdapter(bus, clock)
        assert gnc.send_command(Mode.TRACK) is False and gnc.tx_failures == 1
        assert gnc.poll() == [] and gnc.stats.rx_errors == 1
        clock.advance(20)
        assert gnc.send_command(Mode.TRACK) is True


# ------------------------------------------------------------------------------------ leak check + CLI
def test_leak_check_sees_an_open_bus():
    # the autouse fixture relies on leaked_buses(); prove it reports a bus that is open, and not after close
    bus = open_bus(LinkBusConfig(channel="leak"))
    try:
        assert any("leak" in s for s in leaked_buses())
    finally:
        bus.shutdown()
    assert leaked_buses() == []


def test_cli_link_demo(capsys):
    from edl.cli import main

    rc = main(
        [
            "link",
            "demo",
            "--seconds",
            "0.3",
            "--size",
            "64",
            "--landmarks",
            "4",
            "--bus-off-at-ms",
            "100",
            "--bus-off-ms",
            "50",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert out.count("[OK]") == 3 and "MISMATCH" not in out
    # bus-off [100, 150) ms; frames at 100, 120, 140 ms each send their 4 fixes 1..4 ms later: 12 fail
    assert "tx failed (bus-off) 12 " in out


def test_gnc_rejects_stale_and_future_and_duplicates():
    gnc = GncAdapter(None)
    from edl.avionics import FixFrame

    def fix(seq, t_exp):
        return CODEC.encode(FixFrame(seq, 0, 1, 0.5, 0.5, 10.0, 1, 0, t_exp))

    for msg, rx in (
        (fix(0, 0), 1_000_000),
        (fix(1, 0), 60_000_000),
        (fix(2, 5_000_000), 1_000_000),
        (fix(2, 0), 2_000_000),
        (fix(5, 0), 2_000_000),
        (fix(3, 0), 2_000_000),
    ):
        gnc.process(msg, t_received_ns=rx)
    rej = gnc.stats.fix_rejected
    assert gnc.stats.fixes_accepted == 2  # seq 0 and seq 5
    assert rej[RejectReason.STALE] == 1 and rej[RejectReason.FUTURE] == 1
    assert rej[RejectReason.DUPLICATE] == 1 and rej[RejectReason.OUT_OF_ORDER] == 1  # seq 3 arrived after 5
    assert gnc.finalize().missing == 1  # seq 4 never came
