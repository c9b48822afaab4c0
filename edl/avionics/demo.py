"""Run the MOC and GN&C nodes on a (faulty) bus and account for every fix: the ``moc-sim link demo``.

:func:`run_link` is the co-simulation loop of the link alone (one integer-ns :class:`SimClock`, 1 ms
steps = one filter cycle): video frames go to the MOC's port every ``frame_period_ns``, the MOC correlates
and sends fixes through a :class:`FaultyBus`, the GN&C adapter polls every step and sends a state hint
every ``hint_period_ns``. After the frames stop the loop runs ``drain_ns`` more so that delayed frames
and a final heartbeat arrive; then the adapter is finalized and :func:`accounting` balances the books.

:func:`synthetic_scene` builds the demo's scene: a seeded smooth random texture, ``n_landmarks`` landmark
filters (OT-MACH on the scene under a Gaussian window around each landmark) and frames that are the
scene translated by a known sub-pixel drift (Fourier shift), so every fix has a true (dx, dy).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from edl.errors import LinkError

from .bus import LinkBusConfig, SimClock, open_bus
from .codec import ID_MOC_FIX, RejectReason
from .faults import FaultConfig, FaultyBus
from .gnc import SEQ_REASONS, GncAdapter, GncConfig, GncStats
from .moc_node import MocConfig, MocCounters, MocNode
from .record import LinkRecorder

_RUN_IDS = itertools.count()


def combined_faults() -> FaultConfig:
    """The issue's combined mix: 10 % drops, Gilbert-Elliott bursts, a 200 ms bus-off, 1 % corruption.

    Bursts: enter with 1 % per frame, leave with 20 % (mean 5 frames), everything lost inside.
    The bus-off window starts at 0.6 s.
    """
    return FaultConfig(
        drop_rate=0.10,
        burst_enter=0.01,
        burst_exit=0.20,
        burst_drop_rate=1.0,
        corrupt_rate=0.01,
        bus_off_windows=((600_000_000, 200_000_000),),
    )


@dataclass
class LinkRun:
    """Outcome of :func:`run_link`: both nodes' counters, the wrapper's, the measurements and the books."""

    moc: MocCounters
    gnc: GncStats
    faults: dict
    measurements: list
    truth: dict  # frame_id -> (dx_px, dy_px) true drift, when the frame source provides it
    accounting: dict = field(default_factory=dict)
    moc_state: dict = field(default_factory=dict)  # mode, bank, psr_threshold at the end of the run
    last_status: object = None  # the last MOC_STATUS the GN&C accepted
    fault_counts: dict = field(default_factory=dict)  # "moc" / "gnc" -> FaultyBus.counts


def accounting(
    moc: MocCounters, gnc: GncStats, fault_bus: FaultyBus | None = None, fix_id: int = ID_MOC_FIX
) -> dict:
    """Balance the fix books of one run (call after ``GncAdapter.finalize``).

    Returns a dict with the MOC side, the GN&C side, the per-cause attribution of missing fixes from the
    fault wrapper's own counts, and three booleans that must all be True:

    - ``moc_balanced``: generated = sent + tx_failed + unencodable + overflow + still pending.
    - ``link_balanced``: sent = accepted + rejected (by reason) + missing + resync_skipped (seqs jumped
      over by a resynchronisation after more than ``seq_window`` consecutive losses: lost, but not
      *missing*, since the adapter cannot tell an outage from a MOC restart).
    - ``missing_explained``: missing + resync_skipped = dropped (random + burst) + aborted by bus-off +
      corrupted (caught by the E2E CRC) + still in flight, from the wrapper's counts (only with a fault bus
      and no babble on the fix id).
    """
    rejected = {r.value: gnc.fix_rejected[r] for r in sorted(SEQ_REASONS) if gnc.fix_rejected[r]}
    out = {
        "generated": moc.fixes_generated,
        "sent": moc.fixes_sent,
        "tx_failed_bus_off": moc.fixes_tx_failed,
        "unencodable": moc.fixes_unencodable,
        "overflow": moc.fixes_overflow,
        "pending": moc.fixes_unaccounted,
        "accepted": gnc.fixes_accepted,
        "rejected": rejected,
        "missing": gnc.missing,
        "resync_skipped": gnc.resync_skipped,
        "frame_rejects_not_seq": {
            r.value: n for r, n in sorted(gnc.fix_rejected.items()) if r not in SEQ_REASONS and n
        },
    }
    out["moc_balanced"] = (
        moc.fixes_generated
        == (
            moc.fixes_sent
            + moc.fixes_tx_failed
            + moc.fixes_unencodable
            + moc.fixes_overflow
            + moc.fixes_unaccounted
        )
        and moc.fixes_unaccounted >= 0
    )
    out["link_balanced"] = (
        moc.fixes_sent == gnc.fixes_accepted + sum(rejected.values()) + gnc.missing + gnc.resync_skipped
    )
    if fault_bus is not None:
        cause = {
            "dropped_random": fault_bus.count("dropped_random", fix_id),
            "dropped_burst": fault_bus.count("dropped_burst", fix_id),
            "aborted_bus_off": fault_bus.count("aborted_bus_off", fix_id),
            "corrupted": fault_bus.count("corrupted", fix_id),
            "in_flight": sum(1 for e in fault_bus._heap if not e[2] and e[3].arbitration_id == fix_id),
        }
        out["missing_by_cause"] = cause
        babble_on_fix = fault_bus.count("babble", fix_id)
        out["missing_explained"] = babble_on_fix == 0 and gnc.missing + gnc.resync_skipped == sum(
            cause.values()
        )
        out["crc_explained"] = gnc.fix_rejected[RejectReason.CRC] == cause["corrupted"] + babble_on_fix
    return out


def format_accounting(acc: dict) -> str:
    """Human-readable table of :func:`accounting`."""
    lines = [
        f"MOC   generated {acc['generated']:7d} = sent {acc['sent']} + tx failed (bus-off) {acc['tx_failed_bus_off']}"
        f" + unencodable {acc['unencodable']} + overflow {acc['overflow']} + pending {acc['pending']}"
        f"   [{'OK' if acc['moc_balanced'] else 'MISMATCH'}]",
        f"LINK  sent      {acc['sent']:7d} = accepted {acc['accepted']}"
        + "".join(f" + {k} {v}" for k, v in acc["rejected"].items())
        + f" + missing {acc['missing']}"
        + (f" + resync_skipped {acc['resync_skipped']}" if acc.get("resync_skipped") else "")
        + f"   [{'OK' if acc['link_balanced'] else 'MISMATCH'}]",
    ]
    if "missing_by_cause" in acc:
        c = acc["missing_by_cause"]
        lines.append(
            f"      missing   {acc['missing'] + acc.get('resync_skipped', 0):7d}"
            + (" (incl. resync_skipped)" if acc.get("resync_skipped") else "")
            + " = "
            + " + ".join(f"{k} {v}" for k, v in c.items())
            + f"   [{'OK' if acc['missing_explained'] else 'MISMATCH'}]"
        )
    if acc["frame_rejects_not_seq"]:
        lines.append(
            "      fix frames rejected before the sequence check: "
            + ", ".join(f"{k} {v}" for k, v in acc["frame_rejects_not_seq"].items())
            + (
                f"   [crc {'OK' if acc.get('crc_explained', True) else 'MISMATCH'}]"
                if "crc_explained" in acc
                else ""
            )
        )
    return "\n".join(lines)


def run_link(
    processor,
    frame_source: Callable[[int], np.ndarray],
    *,
    faults: FaultConfig | None = None,
    gnc_faults: FaultConfig | None = None,
    seed: int = 0,
    duration_ns: int = 2_000_000_000,
    frame_period_ns: int = 20_000_000,
    step_ns: int = 1_000_000,
    drain_ns: int = 400_000_000,
    hint_period_ns: int = 20_000_000,
    altitude_m: Callable[[int], float] = lambda t_ns: 2000.0,
    bus: LinkBusConfig | None = None,
    moc_config: MocConfig | None = None,
    gnc_config: GncConfig | None = None,
    log_path=None,
    truth: Callable[[int], tuple[float, float]] | None = None,
    tap: can.Listener | None = None,
    commands: dict | None = None,
) -> LinkRun:
    """Run both nodes for ``duration_ns`` (+ ``drain_ns``) of simulated time; see the module docstring.

    Args:
        processor: the MOC processor ``(image, t_exposure_ns) -> list[Fix]``.
        frame_source: ``frame_id -> (H, W) image``.
        faults: fault mix on the MOC's transmit side; ``gnc_faults`` on the GN&C's (None: none).
        bus, moc_config, gnc_config: configurations (None: defaults).
        seed: seeds the fault wrappers' generators (MOC side ``seed``, GN&C side ``seed + 1``).
        log_path: record what the GN&C received to this ``.asc`` / ``.blf`` file.
        truth: ``frame_id -> (dx, dy)`` true drift, stored in the result for checks.
        tap: a ``can.Listener`` that also gets every frame the GN&C received (tests, monitors).
        commands: ``{t_ns: dict of GncAdapter.send_command arguments}`` sent at those times.
    """
    faults = faults if faults is not None else FaultConfig()
    bus = bus if bus is not None else LinkBusConfig()
    moc_config = moc_config if moc_config is not None else MocConfig()
    gnc_config = gnc_config if gnc_config is not None else GncConfig()
    commands = dict(commands or {})
    for name, v in (
        ("duration_ns", duration_ns),
        ("frame_period_ns", frame_period_ns),
        ("step_ns", step_ns),
        ("drain_ns", drain_ns),
        ("hint_period_ns", hint_period_ns),
    ):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (v == 0 and name != "drain_ns"):
            raise LinkError(f"run_link {name}={v!r}: expected a positive integer number of ns")
    for name, v in (("frame_period_ns", frame_period_ns), ("hint_period_ns", hint_period_ns)):
        if v % step_ns:
            raise LinkError(
                f"run_link {name}={v} is not a multiple of step_ns={step_ns}; the loop steps at step_ns"
            )
    clock = SimClock(0)
    channel = f"{bus.channel}-{next(_RUN_IDS)}" if bus.interface == "virtual" else bus.channel
    recorder = LinkRecorder(log_path, t0_ns=0) if log_path is not None else None
    listeners = [x for x in (recorder, tap) if x is not None]
    fan_out = _FanOut(listeners) if listeners else None
    frames_truth: dict[int, tuple[float, float]] = {}
    moc_raw = open_bus(bus, channel=channel)
    try:
        gnc_raw = open_bus(bus, channel=channel)
    except LinkError:
        moc_raw.shutdown()
        raise
    moc_bus = FaultyBus(moc_raw, faults, np.random.default_rng(seed), clock)
    gnc_bus = (
        gnc_raw
        if gnc_faults is None
        else FaultyBus(gnc_raw, gnc_faults, np.random.default_rng(seed + 1), clock)
    )
    try:
        moc = MocNode(moc_bus, processor, clock, config=moc_config)
        gnc = GncAdapter(gnc_bus, clock, config=gnc_config, recorder=fan_out)
        frame_id = 0
        for t in range(0, duration_ns + drain_ns, step_ns):
            clock.set(t)
            if t < duration_ns and t % frame_period_ns == 0:
                moc.submit_frame(frame_id, t, frame_source(frame_id))
                if truth is not None:
                    frames_truth[frame_id] = truth(frame_id)
                frame_id += 1
            if t in commands:
                gnc.send_command(**commands[t])
            if t % hint_period_ns == 0:
                gnc.send_state_hint(altitude_m(t), (1.0, 0.0, 0.0, 0.0), t)
            moc.step()
            gnc.poll()
        gnc.finalize()
        run = LinkRun(
            moc=moc.counters,
            gnc=gnc.stats,
            faults={f"{e}:{i:#x}": n for (e, i), n in sorted(moc_bus.counts.items())},
            measurements=gnc.measurements,
            truth=frames_truth,
            moc_state={"mode": moc.mode, "bank": moc.bank, "psr_threshold": moc.psr_threshold},
            last_status=gnc.last_status,
            fault_counts={"moc": moc_bus.counts, "gnc": getattr(gnc_bus, "counts", None)},
        )
        run.accounting = accounting(moc.counters, gnc.stats, moc_bus)
        return run
    finally:
        if recorder is not None:
            recorder.stop()
        moc_bus.shutdown()
        gnc_bus.shutdown()


class _FanOut(can.Listener):
    def __init__(self, listeners):
        self.listeners = listeners

    def on_message_received(self, msg: can.Message) -> None:
        for listener in self.listeners:
            listener.on_message_received(msg)


# ------------------------------------------------------------------------------------ demo scene
def _smooth_texture(rng: np.random.Generator, n: int, corr_px: float) -> np.ndarray:
    """Gaussian random field with correlation length ``corr_px`` (white noise low-passed in Fourier space)."""
    f = np.fft.fftfreq(n)
    k2 = f[:, None] ** 2 + f[None, :] ** 2
    spec = np.fft.fft2(rng.standard_normal((n, n))) * np.exp(-2 * (np.pi * corr_px) ** 2 * k2)
    tex = np.fft.ifft2(spec).real
    return ((tex - tex.mean()) / tex.std()).astype(np.float32)


def fourier_shift(image: np.ndarray, dx_px: float, dy_px: float) -> np.ndarray:
    """Translate ``image`` by (+dx columns, +dy rows) px, circularly, exactly band-limited (Fourier shift)."""
    h, w = image.shape
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    phase = np.exp(-2j * np.pi * (fx * dx_px + fy * dy_px))
    return np.fft.ifft2(np.fft.fft2(image) * phase).real.astype(np.float32)


def synthetic_scene(
    rng: np.random.Generator, *, size: int = 128, n_landmarks: int = 20, sigma_px: float = 10.0
):
    """Scene, landmark filters and ids for the demo.

    Returns:
        scene (size, size) float32, filters (K, size, size) complex64, landmark_ids (K,) int64 (100, 101, ...).
    """
    import correlator

    scene = 10.0 + _smooth_texture(rng, size, corr_px=1.5)
    margin = size // 4
    centres = rng.integers(margin, size - margin, size=(n_landmarks, 2))
    yy, xx = np.mgrid[0:size, 0:size]
    filters = []
    for cy, cx in centres:
        window = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma_px**2)).astype(np.float32)
        view = (scene - scene.mean()) * window + scene.mean()
        filters.append(correlator.otmach(view[None], 0.1, 0.1, 0.8).numpy())
    return scene, np.stack(filters).astype(np.complex64), np.arange(100, 100 + n_landmarks, dtype=np.int64)
