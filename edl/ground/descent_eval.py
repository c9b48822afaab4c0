"""Tracking through a rendered descent, open loop: the bank, the scheduler and the tracker against truth.

The scenario's nominal trajectory is flown without GN&C in the loop (``edl.truth.world`` + ``edl.truth.phases``: the
prescribed mocap profile, or the physics descent with the truth-side descent controller), now over the
terrain maps. From the first visible pose (:func:`edl.ground.plan.visible_span`) down to ``min_altitude_m``
every camera tick is

1. rendered by the flight camera, MuJoCo's :class:`edl.truth.camera.CameraRenderer` (never pyrender: the bank was
   trained on pyrender views of the maps, so the two renderers differ as a real camera differs from the
   maps), and passed through the sensor truth model :class:`edl.truth.sensor.SensorModel` at nominal levels
   (:func:`nominal_sensor`: haze, spin blur at the true spin rate, attitude jitter, a 0.5 px defocus, PRNU,
   shot, read and dark noise, 8-bit ADC);
2. given a navigation hint: altitude and image rotation (:func:`edl.ground.plan.scene_rotation_deg`) from
   truth plus nominal knowledge errors (1-σ ``altimeter_sigma_frac`` of the altitude and
   ``attitude_sigma_deg``, drawn per frame from ``scenario.rng("descent_eval")``), and, by default, **no
   pixel predictions** (``predicted_px=None``): acquisition is blind, tracking uses the tracker's own
   predictions. With ``position_sigma_m`` set, navigation also predicts every landmark's pixel (as the
   closed loop's MOC does from the GN&C hint): the landmark projected with the true pose displaced by a
   horizontal position error drawn per frame (1-σ ``position_sigma_m``), with the gate
   ``sigma_px = hypot(position_sigma_m f / h, attitude_sigma f, 1 px)``;
3. scheduled (:class:`correlator.schedule.FilterScheduler`, budget ``moc_filter_rate_hz / camera_rate_hz``),
   correlated (:func:`correlator.match` on the SLM-coded filters, ideal correlator, top-2 peaks per filter)
   and tracked (:class:`correlator.tracker.Tracker`).

Each fix is compared with the ground truth: the landmark's map point projected with the frame's true pose
(``CameraTruth.project``). :func:`summarize` reports lock held (fraction of frames from the first visible one
with at least one landmark in LOCK), hand-off gaps (:func:`correlator.tracker.lock_coverage`), fix error
median / p95 in px and in metres per altitude band beside the paper's Table 1 ground sampling
``p = 2 h tan(15°) / 512`` (for the scenario's camera: ``p = h / f_px``), and the filters used.
:func:`write_figures` draws the paper's Fig. 2–3 analogues: a descent strip of frames with the tracked
landmarks, and PSR / fix error against altitude.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from edl.config.scenario import Scenario
from edl.errors import ScenarioError
from edl.ground.plan import BankPlanConfig, nominal_sensor, scene_rotation_deg


@dataclass(frozen=True)
class EvalConfig:
    """Knobs of the open-loop evaluation (SI; see module docstring)."""

    moc_filter_rate_hz: float = 1000.0
    altimeter_sigma_frac: float = 0.01
    attitude_sigma_deg: float = 1.0
    position_sigma_m: float | None = None
    top_k: int = 2
    max_frames: int | None = None
    start_altitude_m: float | None = None
    strip_frames: int = 8


@dataclass
class FrameRecord:
    """One evaluated frame: truth altitude, scheduled filters, states, fixes with their true pixels."""

    t_ns: int
    altitude_m: float
    n_scheduled: int
    locked: tuple[str, ...]
    fixes: list = field(default_factory=list)  # (landmark, filter, state, u, v, u_true, v_true, psr, err_px)
    truth_px: dict = field(default_factory=dict)


@dataclass
class DescentResult:
    scenario: str
    records: list[FrameRecord]
    frame_results: list
    bands_m: list[tuple[float, float]]
    filters_used: set
    n_filters: int
    f_px: float
    wall_s: float
    strip: list = field(default_factory=list)  # (altitude, image, [(lid, u, v, state)], {lid: (u, v)})


def _fly(scenario: Scenario, world, levels, h_stop: float):
    """Yield (t_ns, phase, visible) at every camera tick of the nominal flight (world mutated in place)."""
    from edl.truth.phases import EdlSequencer, Phase, TruthDescentController, advance

    seq = EdlSequencer(world, scenario.phases)
    ctrl = TruthDescentController(world, scenario.phases) if world.prescribed is None else None
    every = scenario.sim.steps_per_tick("camera_rate_hz")
    limit_ns = round(scenario.sim.duration_s * 1e9)
    seen = {Phase.HEATSHIELD_OFF, Phase.FREE_FALL, Phase.POWERED_DESCENT, Phase.PRESCRIBED}
    while world.time_ns <= limit_ns:
        _r, R = world.camera_pose()
        vis = seq.phase in seen and (-R[:, 2])[2] < -math.cos(math.radians(60.0))
        yield int(world.time_ns), seq.phase, bool(vis)
        if seq.done:
            return
        advance(world, seq, ctrl, every)


def run_descent(
    scenario: Scenario, levels, bank, *, config: EvalConfig | None = None, log=None
) -> DescentResult:
    """Fly, render, sense, schedule, correlate and track (module docstring). Returns every frame's record."""
    import mujoco

    from correlator.device import DeviceConfig, MocDevice
    from correlator.schedule import NavHint
    from correlator.tracker import TrackerConfig
    from edl.truth.camera import CameraRenderer, terrain_height
    from edl.truth.sensor import SensorModel
    from edl.truth.world import World

    cfg = config or EvalConfig()
    bcfg = BankPlanConfig.from_dict(scenario.bank)
    world = World(scenario, terrain=levels)
    rng = scenario.rng("descent_eval")
    tgen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    renderer = CameraRenderer(world.model, world.terrain_scene, world.CAMERA, depth=False)
    intr = renderer.intrinsics
    sensor = SensorModel(nominal_sensor(scenario, intr.f_px), intr.height, intr.width, generator=tgen)
    # the MOC as flown (ideal optics, coded filters): scheduler, virtual-camera warps, correlation, tracker
    device = MocDevice(
        bank,
        config=DeviceConfig(
            frame_rate_hz=scenario.sim.camera_rate_hz, filter_rate_hz=cfg.moc_filter_rate_hz,
            top_k=cfg.top_k, band_margin=bcfg.band_margin,
        ),
        tracker_config=TrackerConfig(band_margin=bcfg.band_margin),
    )  # fmt: skip
    lm_pos = {e.landmark_id: np.array(e.spec.r_LN_N) for e in bank.entries}
    ids = list(lm_pos)
    P = np.stack([lm_pos[k] for k in ids])
    records, results, strip_raw = [], [], []
    used: set[int] = set()
    t0 = time.perf_counter()
    started = False
    try:
        for t_ns, _phase, vis in _fly(scenario, world, levels, bcfg.min_altitude_m):
            mujoco.mj_forward(world.model, world.data)
            r, R = world.camera_pose()
            z_ground = terrain_height(world.terrain_scene.levels, r[0], r[1])
            h = float(r[2] - z_ground)
            if h < bcfg.min_altitude_m:
                break
            if not vis or (cfg.start_altitude_m is not None and h > cfg.start_altitude_m):
                continue
            started = True
            frame = renderer.render(world.data)
            omega = world.omega_BN_B  # camera boresight = -z_B (mount tilt 0): spin rate about z_B
            x = sensor.apply(
                torch.from_numpy(frame.gray)[None], generator=tgen, spin_rate_rad_s=float(omega[2])
            )[0]
            alt_hint = h * (1.0 + cfg.altimeter_sigma_frac * float(rng.standard_normal()))
            rot_hint = scene_rotation_deg(R) + cfg.attitude_sigma_deg * float(rng.standard_normal())
            pred, sig_px = None, 10.0
            if cfg.position_sigma_m is not None:
                dr = np.zeros(3)
                dr[:2] = cfg.position_sigma_m * rng.standard_normal(2)
                from edl.ground.plan import project

                uv_nav = project(P, intr, r + dr, R)
                pred = {k: (float(uv_nav[i, 0]), float(uv_nav[i, 1])) for i, k in enumerate(ids)
                        if np.all(np.isfinite(uv_nav[i]))}  # fmt: skip
                sig_px = math.hypot(
                    cfg.position_sigma_m * intr.f_px / h,
                    math.radians(cfg.attitude_sigma_deg) * intr.f_px,
                    1.0,
                )
            hint = NavHint(
                t_ns=t_ns, altitude_m=alt_hint, rotation_deg=rot_hint, predicted_px=pred, sigma_px=sig_px,
                ground_height_m=float(z_ground), camera_R_NC=R, focal_px=intr.f_px,
            )  # fmt: skip
            res = device.process(x, hint)
            s = device.last_schedule
            used.update(s.indices)
            results.append(res)
            uv_true = frame.truth.project(P)
            truth = {k: (float(uv_true[i, 0]), float(uv_true[i, 1])) for i, k in enumerate(ids)}
            rec = FrameRecord(t_ns, h, len(s), res.locked, truth_px=truth)
            for f in res.fixes:
                ut, vt = truth[f.landmark_id]
                err = math.hypot(f.u - ut, f.v - vt)
                rec.fixes.append((f.landmark_id, f.filter_index, str(f.state), f.u, f.v, ut, vt, f.psr, err))
            records.append(rec)
            if cfg.strip_frames and len(records) % 5 == 1:  # strip candidates: every 5th frame
                strip_raw.append((h, x.numpy().copy(), len(records) - 1))
            if log and len(records) % 50 == 0:
                log(f"{len(records)} frames, h = {h:.0f} m, locked {res.locked}")
            if cfg.max_frames is not None and len(records) >= cfg.max_frames:
                break
    finally:
        renderer.close()
    if not started:
        raise ScenarioError(f"descent {scenario.name}: no visible frame above min_altitude_m")
    strip = _pick_strip(strip_raw, records, cfg.strip_frames)
    bands = sorted({e.spec.band_m for e in bank.entries}, reverse=True)
    return DescentResult(
        scenario.name, records, results, bands, used, len(bank), intr.f_px, time.perf_counter() - t0, strip
    )


def _pick_strip(cands, records, n):
    if not cands or n <= 0:
        return []
    sel = np.unique(np.linspace(0, len(cands) - 1, n).round().astype(int))
    out = []
    for i in sel:
        h, img, ri = cands[i]
        rec = records[ri]
        out.append((h, img, [(f[0], f[3], f[4], f[2]) for f in rec.fixes], rec.truth_px))
    return out


def summarize(res: DescentResult) -> dict:
    """The bars' numbers (module docstring) as a dict; ``table`` rows per altitude band."""
    from correlator.tracker import lock_coverage

    n = len(res.records)
    locked = [bool(r.locked) for r in res.records]
    cov = lock_coverage(res.frame_results)
    rows = []
    for lo, hi in res.bands_m:
        errs = [
            f[8]
            for r in res.records
            if lo <= r.altitude_m < hi
            or (hi == res.bands_m[0][1] and r.altitude_m >= hi and lo == res.bands_m[0][0])
            for f in r.fixes
            if f[2] == "lock"
        ]
        hc = math.sqrt(lo * hi)
        p = hc / res.f_px
        p_paper = 2.0 * hc * math.tan(math.radians(15.0)) / 512.0
        frames = sum(1 for r in res.records if lo <= r.altitude_m < hi)
        lock_f = sum(1 for r in res.records if lo <= r.altitude_m < hi and r.locked)
        if errs:
            med, p95 = float(np.median(errs)), float(np.percentile(errs, 95))
        else:
            med = p95 = float("nan")
        rows.append(
            {
                "band_m": (lo, hi), "frames": frames, "locked_frames": lock_f, "fixes": len(errs),
                "err_med_px": med, "err_p95_px": p95, "p_m": p, "p_paper_m": p_paper,
                "err_med_m": med * p, "err_p95_m": p95 * p,
            }
        )  # fmt: skip
    all_err = [f[8] for r in res.records for f in r.fixes if f[2] == "lock"]
    return {
        "scenario": res.scenario,
        "frames": n,
        "altitude_m": (res.records[0].altitude_m, res.records[-1].altitude_m) if n else (math.nan, math.nan),
        "lock_fraction": float(np.mean(locked)) if n else 0.0,
        "lock_coverage": cov,
        "gaps": cov["gaps"],
        "handoffs": cov["handoffs"],
        "err_med_px": float(np.median(all_err)) if all_err else math.nan,
        "err_p95_px": float(np.percentile(all_err, 95)) if all_err else math.nan,
        "fixes": len(all_err),
        "filters_in_bank": res.n_filters,
        "filters_used": len(res.filters_used),
        "table": rows,
        "wall_s": res.wall_s,
    }


def format_summary(s: dict) -> str:
    lines = [
        f"{s['scenario']}: {s['frames']} frames {s['altitude_m'][0]:.0f} -> {s['altitude_m'][1]:.0f} m, "
        f"lock held {100 * s['lock_fraction']:.2f} % of frames from first visibility (bar >= 99 %), "
        f"gaps {len(s['gaps'])} {s['gaps'][:5]}, hand-offs {len(s['handoffs'])}",
        f"  fix error (LOCK fixes, n={s['fixes']}): median {s['err_med_px']:.3f} px (bar <= 0.5), "
        f"p95 {s['err_p95_px']:.3f} px (bar <= 2); filters in bank {s['filters_in_bank']}, used "
        f"{s['filters_used']} (the paper: 8); {s['wall_s']:.0f} s",
        "  band [m]            frames  locked  fixes  med px  p95 px   p [m/px]  seed p  med m    p95 m",
    ]
    for r in s["table"]:
        lo, hi = r["band_m"]
        lines.append(
            f"  {lo:8.0f}-{hi:<8.0f} {r['frames']:7d} {r['locked_frames']:7d} {r['fixes']:6d} "
            f"{r['err_med_px']:7.3f} {r['err_p95_px']:7.3f} {r['p_m']:9.3f} {r['p_paper_m']:7.3f} "
            f"{r['err_med_m']:8.3f} {r['err_p95_m']:8.3f}"
        )
    return "\n".join(lines)


def write_figures(res: DescentResult, out_dir) -> list:
    """Fig. 2–3 analogues: ``descent_strip.png`` and ``psr_error_vs_altitude.png`` in ``out_dir``."""
    from pathlib import Path

    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if res.strip:
        n = len(res.strip)
        fig = Figure(figsize=(2.2 * n, 2.6), dpi=90)
        axes = fig.subplots(1, n, squeeze=False)[0]
        colours = {}
        for ax, (h, img, fixes, _truth) in zip(axes, res.strip, strict=True):
            ax.imshow(img, cmap="gray", vmin=0, vmax=float(np.percentile(img, 99.5)) or 1.0)
            for lid, u, v, state in fixes:
                c = colours.setdefault(lid, f"C{len(colours) % 10}")
                ax.plot([u - 0.5], [v - 0.5], "+" if state == "lock" else "x", color=c, ms=9, mew=1.5)
                ax.add_patch(Circle((u - 0.5, v - 0.5), 20, fill=False, color=c, lw=1))
            ax.set_title(f"h = {h:,.0f} m", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.suptitle(f"{res.scenario}: tracked landmarks (+ lock, x other)", fontsize=9)
        fig.tight_layout()
        p = out / "descent_strip.png"
        fig.savefig(p)
        paths.append(p)
    fig = Figure(figsize=(8, 5), dpi=90)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    by = {}
    for r in res.records:
        for f in r.fixes:
            by.setdefault(f[0], []).append((r.altitude_m, f[7], f[8]))
    for k, (lid, rows) in enumerate(by.items()):
        a = np.array(rows)
        ax1.plot(a[:, 0], a[:, 1], ".", ms=3, color=f"C{k % 10}", label=lid)
        ax2.plot(a[:, 0], a[:, 2], ".", ms=3, color=f"C{k % 10}")
    ax1.set_ylabel("PSR")
    ax1.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_ylabel("fix error [px]")
    ax2.set_xlabel("altitude [m]")
    ax2.axhline(0.5, color="k", lw=0.6, ls="--")
    ax2.axhline(2.0, color="k", lw=0.6, ls=":")
    if len(by) <= 12:
        ax1.legend(fontsize=6, ncol=4)
    ax1.invert_xaxis()
    fig.tight_layout()
    p = out / "psr_error_vs_altitude.png"
    fig.savefig(p)
    paths.append(p)
    return paths


__all__ = ["DescentResult", "EvalConfig", "nominal_sensor", "run_descent", "summarize", "write_figures"]
