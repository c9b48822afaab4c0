"""The MOC's configuration for one flight as a message, and the one builder of the MOC from it.

The closed loop builds its MOC (device + processor + node) from a :class:`MocSession`, in process or in a
separate ``moc-sim moc-node`` process that received the session over its video link
(:mod:`edl.avionics.remote`). One builder (:func:`build_moc`) for both is what makes the two runs equal.

What a session holds, and why each is not read by the node from elsewhere:

- ``link``: the scenario's ``[link]`` table (``edl.config.settings.LinkSettings``, re-validated on
  receipt): the device (``moc_device``, its rates, optics), the PSR threshold, the fault mix on the MOC's
  transmit side;
- ``frame_rate_hz`` (``[sim] moc_rate_hz``) and ``psr_sigma_c_px`` (``[nav]``: the tracker's σ model);
- the random streams the MOC draws from, as the flight's seed gives them: ``optics_seed`` (the optical
  model's detector noise, ``scenario.rng("moc_optics")``) and ``faults_rng_state`` (the state of
  ``scenario.rng("link_faults")``, a PCG64 state dict) — drawn once by the simulation so that the node's
  draws equal the in-process ones;
- the camera calibration the processor needs for its hint (``R_BC``, ``intrinsics``, ``r_CB_B``) and the
  site (``site_height_m``, ``ground_height_m``): on a real MOC these are its calibration file;
- ``bank_digest``: :func:`bank_digest` of the bank the simulation plans to fly with; a node holding another
  bank refuses the session.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass

import can
import numpy as np

from edl.errors import LinkError

#: version of the session message (and of the video link protocol, edl.avionics.remote)
SESSION_VERSION = 1


def bank_digest(bank) -> str:
    """SHA-256 of a ``correlator.bank.FilterBank``'s entries (canonical JSON) and tensor bytes: equal for the
    same bank in any process, whether it was planned, loaded or sent."""
    h = hashlib.sha256()
    entries = [e.to_dict() for e in bank.entries]
    h.update(json.dumps(entries, sort_keys=True, separators=(",", ":"), allow_nan=False).encode())
    for name, arr in sorted(bank._tensor_dict().items()):
        a = np.ascontiguousarray(arr)
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _floats(value, name: str, n: int) -> tuple[float, ...]:
    """``n`` finite floats (``correlator.bank``'s check), as a LinkError naming the session field."""
    from correlator.bank import _finite_tuple
    from correlator.errors import CorrelatorError

    try:
        return _finite_tuple(value, f"MOC session {name}", n)
    except CorrelatorError as exc:
        raise LinkError(str(exc)) from exc


@dataclass(frozen=True)
class MocSession:
    """Everything the MOC needs for one flight besides its bank (module docstring). JSON-able."""

    link: Mapping
    frame_rate_hz: float
    psr_sigma_c_px: float
    optics_seed: int | None
    faults_rng_state: Mapping
    R_BC: tuple[float, ...]
    intrinsics: tuple[int, int, float] | None
    r_CB_B: tuple[float, float, float]
    site_height_m: float
    ground_height_m: float
    attitude_sigma_rad: float
    bank_digest: str
    version: int = SESSION_VERSION

    def __post_init__(self):
        if self.version != SESSION_VERSION:
            raise LinkError(
                f"MOC session version {self.version!r}: this node speaks version {SESSION_VERSION}; run the "
                "simulation and the node from the same moc-sim"
            )
        from pydantic import ValidationError

        from edl.config.settings import LinkSettings

        try:
            LinkSettings.model_validate(dict(self.link))
        except ValidationError as exc:
            why = "; ".join(f"{'.'.join(map(str, e['loc'])) or '-'}: {e['msg']}" for e in exc.errors())
            raise LinkError(f"MOC session link table: {why}") from exc
        for name in (
            "frame_rate_hz",
            "psr_sigma_c_px",
            "site_height_m",
            "ground_height_m",
            "attitude_sigma_rad",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise LinkError(f"MOC session {name}={v!r}: expected a finite number")
        if not self.frame_rate_hz > 0:
            raise LinkError(f"MOC session frame_rate_hz={self.frame_rate_hz!r}: must be > 0")
        object.__setattr__(self, "R_BC", _floats(self.R_BC, "R_BC", 9))
        object.__setattr__(self, "r_CB_B", _floats(self.r_CB_B, "r_CB_B", 3))
        if self.intrinsics is not None:
            w, h, fov = _floats(self.intrinsics, "intrinsics", 3)
            if w != int(w) or h != int(h):
                raise LinkError(
                    f"MOC session intrinsics={self.intrinsics!r}: width and height must be integers"
                )
            object.__setattr__(self, "intrinsics", (int(w), int(h), fov))
        if self.optics_seed is not None and (
            isinstance(self.optics_seed, bool)
            or not isinstance(self.optics_seed, int)
            or self.optics_seed < 0
        ):
            raise LinkError(
                f"MOC session optics_seed={self.optics_seed!r}: expected a non-negative integer or null"
            )
        st = self.faults_rng_state
        if not isinstance(st, Mapping) or st.get("bit_generator") != "PCG64":
            raise LinkError(
                f"MOC session faults_rng_state: expected a numpy PCG64 state dict, got {str(st)[:80]!r}"
            )
        if not isinstance(self.bank_digest, str) or len(self.bank_digest) != 64:
            raise LinkError(f"MOC session bank_digest={self.bank_digest!r}: expected a SHA-256 hex digest")

    # ------------------------------------------------------------------------------------ JSON
    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d) -> MocSession:
        """A session from its JSON object (:meth:`to_json`).

        Raises:
            LinkError: not an object, a missing or unknown field, or a value :class:`MocSession` refuses.
        """
        if not isinstance(d, Mapping):
            raise LinkError(f"MOC session: expected a JSON object, got {type(d).__name__}")
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - names)
        missing = sorted(n for n in names if n not in d and n != "version")
        if unknown or missing:
            raise LinkError(f"MOC session: unknown fields {unknown}, missing fields {missing}")
        return cls(**dict(d))

    @property
    def link_settings(self):
        """The ``[link]`` table, typed (``edl.config.settings.LinkSettings``)."""
        from edl.config.settings import LinkSettings

        return LinkSettings.model_validate(dict(self.link))

    def faults_rng(self) -> np.random.Generator:
        """A fresh generator in the session's ``link_faults`` state (equal draws in any process)."""
        g = np.random.Generator(np.random.PCG64())
        try:
            g.bit_generator.state = dict(self.faults_rng_state)
        except (TypeError, ValueError, KeyError) as exc:
            raise LinkError(f"MOC session faults_rng_state: not a valid PCG64 state ({exc})") from exc
        return g


def session_for(
    scenario,
    link,
    nav,
    bank,
    *,
    R_BC,
    intrinsics,
    r_CB_B,
    site_height_m: float,
    ground_height_m: float,
) -> MocSession:
    """The session of ``scenario`` (its ``[link]`` = ``link``, ``[nav]`` = ``nav`` settings) for ``bank``;
    ``intrinsics`` an ``edl.truth.camera.CameraIntrinsics`` (dropped when ``[link] predict_pixels`` is off)."""
    optics_seed = None
    if link.moc_device == "optical":
        optics_seed = int(scenario.rng("moc_optics").integers(2**62))
    return MocSession(
        link=link.model_dump(mode="json"),
        frame_rate_hz=float(scenario.sim.moc_rate_hz),
        psr_sigma_c_px=float(nav.psr_sigma_c_px),
        optics_seed=optics_seed,
        faults_rng_state=scenario.rng("link_faults").bit_generator.state,
        R_BC=tuple(np.asarray(R_BC, dtype=np.float64).ravel().tolist()),
        intrinsics=None
        if intrinsics is None or not link.predict_pixels
        else (int(intrinsics.width), int(intrinsics.height), float(intrinsics.fovy_deg)),
        r_CB_B=tuple(np.asarray(r_CB_B, dtype=np.float64).tolist()),
        site_height_m=float(site_height_m),
        ground_height_m=float(ground_height_m),
        attitude_sigma_rad=float(nav.initial_attitude_sigma_rad),
        bank_digest=bank_digest(bank),
    )


def moc_device(bank, link, frame_rate_hz: float, psr_sigma_c_px: float, optics_seed: int | None):
    """The ``correlator.device.MocDevice`` for a ``[link]`` table (``LinkSettings``).

    ``[link] moc_device`` picks what correlates: ``"coded"`` the bank's SLM-coded filters, digitally;
    ``"ideal"`` its unquantised filters, digitally; ``"optical"`` the coded filters through
    ``edl.config.settings.moc_optical_model(moc_optics)`` (``correlator.optics.OpticalModel``), its detector
    noise from a ``torch.Generator`` seeded with ``optics_seed``."""
    import torch

    from correlator.device import DeviceConfig, MocDevice
    from correlator.tracker import TrackerConfig
    from edl.config.settings import moc_optical_model

    optics = generator = None
    if link.moc_device == "optical":
        if optics_seed is None:
            raise LinkError(
                'moc_device = "optical" needs the session\'s optics_seed (the detector noise stream)'
            )
        optics = moc_optical_model(link.moc_optics)
        generator = torch.Generator().manual_seed(int(optics_seed))
    return MocDevice(
        bank,
        optics=optics,
        generator=generator,
        config=DeviceConfig(
            frame_rate_hz=frame_rate_hz,
            filter_rate_hz=link.moc_filter_rate_hz,
            use_coded=link.moc_device != "ideal",
            zoom_sigma_m=link.moc_zoom_sigma_m,
            input_slm_rate_hz=link.moc_input_slm_rate_hz,
        ),
        tracker_config=TrackerConfig(min_safe_tracks=link.moc_min_safe_tracks, psr_sigma_c=psr_sigma_c_px),
    )


def build_moc(session: MocSession, bank, bus: can.BusABC, clock: Callable[[], int]):
    """The MOC of ``session`` with ``bank`` on ``bus``: ``(node, processor, faulty_bus)``.

    ``node`` is an :class:`edl.avionics.MocNode` whose processor is an
    :class:`edl.avionics.moc_processor.MocProcessor` on the session's device; it sends through a
    :class:`edl.avionics.FaultyBus` (the ``[link] faults`` mix, drawing from the session's ``link_faults``
    state) that wraps ``bus`` (not closed with it).

    Raises:
        LinkError: ``bank`` is not the bank the session was made for.
    """
    from edl.avionics.faults import FaultConfig, FaultyBus
    from edl.avionics.moc_node import MocConfig, MocNode
    from edl.avionics.moc_processor import MocProcessor
    from edl.truth.camera import CameraIntrinsics

    digest = bank_digest(bank)
    if digest != session.bank_digest:
        raise LinkError(
            f"MOC session is for bank {session.bank_digest[:12]}…, this node holds bank {digest[:12]}… "
            f"({len(bank)} filters); give the node the simulation's bank (moc-sim moc-node --bank DIR)"
        )
    lk = session.link_settings
    device = moc_device(bank, lk, session.frame_rate_hz, session.psr_sigma_c_px, session.optics_seed)
    intr = None if session.intrinsics is None else CameraIntrinsics(*session.intrinsics)
    processor = MocProcessor(
        device,
        np.array(session.R_BC).reshape(3, 3),
        intrinsics=intr,
        r_CB_B=np.array(session.r_CB_B),
        site_height_m=session.site_height_m,
        ground_height_m=session.ground_height_m,
        attitude_sigma_rad=session.attitude_sigma_rad,
    )
    faulty = FaultyBus(
        bus, FaultConfig.from_mapping(dict(lk.faults)), session.faults_rng(), clock, owns_inner=False
    )
    node = MocNode(faulty, processor, clock, config=MocConfig(initial_psr_threshold=lk.psr_threshold))
    return node, processor, faulty


__all__ = ["SESSION_VERSION", "MocSession", "bank_digest", "build_moc", "moc_device", "session_for"]
