"""``moc-sim demo correlator``: a short, self-contained demonstration of the MOC device model.

A synthetic Mars scene is the landmark's reference map. An OT-MACH composite filter is trained over the
descent's distortions (±15° rotation, ±10 % scale), its trade-off (α, β, γ) tuned on a validation split,
coded for the paper's 8-bit real bipolar SLM (MED projection + 3σ histogram stretch), and correlated,
ideally and through the full optical device model, with a held-out frame (random rotation, scale, shift
and detector noise). Writes ``correlator_demo.png``: input frame, filter (spatial) ideal and SLM-coded,
the coded filter's code histogram, and both correlation planes with PSR-ranked peaks.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from edl.cli.options import integer, seed, writable_dir


def run_correlator_demo(out_dir: Path, *, size: int = 512, seed: int = 0) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    import correlator as c
    from correlator.bench import full_optical_model
    from correlator.slm import SLM, encode_filter
    from correlator.synthetic import mars_scene
    from correlator.tuning import tune_tradeoff
    from correlator.views import make_views, random_views, training_views

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    ref = mars_scene(size, seed=seed)
    train = training_views(ref, np.linspace(-15, 15, 21), np.linspace(0.9, 1.1, 7))
    val = random_views(ref, 12, shift_range_px=(-10, 10), generator=rng)
    tuned = tune_tradeoff(train.images, val.images, val.truth_px, generator=rng)
    slm = SLM.bipolar_real(8)
    coded, info = encode_filter(tuned.filter, slm, stretch_k=3.0)

    a, s = rng.uniform(-15, 15), rng.uniform(0.9, 1.1)
    shift = rng.uniform(-0.1 * size, 0.1 * size, 2)
    view = make_views(ref, a, s, shift_px=shift)
    g = torch.Generator().manual_seed(seed)
    frame = view.images + 0.1 * float(view.images.std()) * torch.randn(view.images.shape, generator=g)
    truth = view.truth_px[0]

    ideal_plane = c.correlate(frame, tuned.filter[None])[0, 0]
    optics = full_optical_model()
    opt_plane = c.correlate(frame, coded[None], optics, generator=g)[0, 0]
    res = {}
    for name, plane in (("ideal", ideal_plane), ("optical_8bit", opt_plane)):
        p = c.find_peaks(plane, k=3, min_separation=15)
        p = p[torch.argsort(p.psr, descending=True)]  # PSR-ranked
        err = float(np.hypot(float(p.dx[0]) - truth[0], float(p.dy[0]) - truth[1]))
        res[name] = {
            "dx": float(p.dx[0]),
            "dy": float(p.dy[0]),
            "psr": [float(v) for v in p.psr],
            "error_px": err,
            "peaks": p,
        }

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(2, 3, figsize=(14, 9.5))
    ax[0, 0].imshow(frame[0].numpy(), cmap="gray")
    ax[0, 0].set_title(
        f"input frame: rot {a:+.1f}°, scale {s:.3f}, shift ({truth[0]:+.1f}, {truth[1]:+.1f}) px"
    )
    cx, cy = (size - 1) / 2 + truth[0], (size - 1) / 2 + truth[1]
    ax[0, 0].plot(cx, cy, "r+", ms=18, mew=2, label="true landmark")
    ax[0, 0].legend(loc="lower right")
    # impulse response: the (flipped) template, centred where the landmark sits in the reference view
    h = np.fft.ifft2(tuned.filter.numpy()).real
    q = size // 2
    crop = h[q - 48 : q + 48, q - 48 : q + 48]
    lim = float(np.abs(crop).max())
    ax[0, 1].imshow(crop, cmap="RdBu_r", vmin=-lim, vmax=lim, extent=(-48, 48, 48, -48))
    ax[0, 1].set_title(
        f"OT-MACH filter, spatial (central 96 px)\nα={tuned.alpha:g} β={tuned.beta:g} γ={tuned.gamma:g}"
    )
    ax[0, 2].imshow(np.fft.fftshift(coded.real.numpy() * 127), cmap="RdBu_r", vmin=-127, vmax=127)
    ax[0, 2].set_title("filter SLM pattern: 8-bit real codes (MED + 3σ stretch)\nFourier plane, DC at centre")
    codes = np.round(coded.real.numpy() * 127).ravel()
    ax[1, 0].hist(codes, bins=255, range=(-127.5, 127.5), color="k")
    ax[1, 0].set_yscale("log")
    ax[1, 0].set_title(f"filter SLM codes ({100 * info['clipped_fraction']:.1f} % saturated at ±127)")
    for axis, (name, plane) in zip(
        ax[1, 1:], (("ideal", ideal_plane), ("optical_8bit", opt_plane)), strict=True
    ):
        shown = np.fft.fftshift(plane.numpy())
        axis.imshow(np.log10(np.maximum(shown / shown.max(), 1e-6)), cmap="inferno", vmin=-4, vmax=0)
        p = res[name]["peaks"]
        for i in range(3):
            px = (float(p.dx[i]) + size // 2, float(p.dy[i]) + size // 2)
            axis.plot(*px, "o", mfc="none", mec="cyan" if i == 0 else "w", ms=14 if i == 0 else 9)
            axis.annotate(
                f"#{i + 1} PSR {float(p.psr[i]):.1f}",
                px,
                color="cyan" if i == 0 else "w",
                xytext=(10, -10 - 12 * i),
                textcoords="offset points",
                fontsize=9,
            )
        axis.set_title(
            f"{name} correlation plane, log10 intensity\npeak error {res[name]['error_px']:.2f} px vs truth"
        )
    for axis in ax.ravel():
        if axis is not ax[1, 0]:
            axis.set_xticks([])
            axis.set_yticks([])
    fig.tight_layout()
    png = out_dir / "correlator_demo.png"
    fig.savefig(png, dpi=80)
    plt.close(fig)
    summary = {
        "truth_px": [float(truth[0]), float(truth[1])],
        "tradeoff": {"alpha": tuned.alpha, "beta": tuned.beta, "gamma": tuned.gamma, "metric": tuned.metric},
        "slm": info,
        **{k: {kk: vv for kk, vv in v.items() if kk != "peaks"} for k, v in res.items()},
        "figure": str(png),
        "seconds": time.perf_counter() - t0,
    }
    (out_dir / "correlator_demo.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


def _demo(args) -> int:
    out = writable_dir(args.out, "--out")
    s = run_correlator_demo(out, size=args.size, seed=args.seed)
    print(f"truth (dx, dy) = ({s['truth_px'][0]:+.2f}, {s['truth_px'][1]:+.2f}) px")
    print(
        f"tuned trade-off: alpha={s['tradeoff']['alpha']:g} beta={s['tradeoff']['beta']:g} gamma={s['tradeoff']['gamma']:g}"
    )
    for k in ("ideal", "optical_8bit"):
        r = s[k]
        print(
            f"{k:>13}: found ({r['dx']:+.2f}, {r['dy']:+.2f}) px, error {r['error_px']:.2f} px, PSR top-3 "
            + ", ".join(f"{v:.1f}" for v in r["psr"])
        )
    print(f"figure: {s['figure']}  ({s['seconds']:.1f} s)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="short self-contained demonstrations")
    dsub = p.add_subparsers(dest="demo", metavar="WHAT", required=True)
    c = dsub.add_parser(
        "correlator", help="OT-MACH + 8-bit SLM + optical correlation on a synthetic Mars scene"
    )
    c.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    c.add_argument(
        "--size", type=integer(128, 4096), default=512, help="frame size, px, 128..4096 (default 512)"
    )
    c.add_argument("--seed", type=seed, default=0, help="random seed, in [0, 2**63) (default 0)")
    c.set_defaults(func=_demo)
