"""``moc-sim terrain build|preview``: build (or load from the cache) the pyramid, export or picture it.

Parameters come from a scenario (``--scenario``: an embedded name or a ``.toml`` path, loaded by
:func:`edl.config.scenario.load_scenario`, so ``extends`` is resolved and the whole file validated; its
``[terrain]`` table is used) or from a parameter file (``--params``: a TOML file with a ``[terrain]`` table
or a terrain-only file whose top level is that table; a file that is a scenario, one with ``extends`` or a
``[scenario]`` table, is loaded as ``--scenario``), and ``--set KEY=VALUE`` overrides (VALUE parsed as a
TOML value). Relative ``dem_path``/``mask_path`` resolve against the file's folder.

    moc-sim terrain build --scenario mars-edl [--set grid_size=256] [--export DIR]
    moc-sim terrain build --params scenarios/x.toml [--set grid_size=256] [--export DIR]
    moc-sim terrain preview --scenario scenarios/x.toml --out pyramid.png

Errors (bad parameters, unreadable files, an output that cannot be written) exit 2 with one line
(``edl.cli``).
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

from edl.cli.options import writable_dir, writable_file
from edl.errors import TerrainError


def _scenario_table(name_or_path: str) -> tuple[dict, Path | None]:
    """A scenario's ``[terrain]`` table (``extends`` resolved) and the folder its relative paths resolve in."""
    from edl.config.scenario import load_scenario

    sc = load_scenario(name_or_path)
    return dict(sc.terrain), (Path(sc.source).parent if sc.source else None)


def _load_params(args):
    from edl.config.terrain import TerrainParams

    table: dict = {}
    base_dir = None
    if args.scenario and args.params:
        raise TerrainError("give --scenario or --params, not both")
    if args.scenario:
        table, base_dir = _scenario_table(args.scenario)
    elif args.params:
        path = Path(args.params)
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise TerrainError(f"--params {str(path)!r}: no such file") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise TerrainError(f"--params {str(path)!r}: cannot read TOML ({exc})") from exc
        if "extends" in doc or "scenario" in doc:  # a scenario file: its extends chain counts
            table, base_dir = _scenario_table(str(path))
        else:
            terrain = doc.get("terrain", doc)
            if not isinstance(terrain, dict):
                raise TerrainError(
                    f"--params {str(path)!r}: terrain = {terrain!r}: expected a [terrain] table"
                )
            table = dict(terrain)
            base_dir = path.parent
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise TerrainError(f"--set {item!r}: expected KEY=VALUE (e.g. --set grid_size=256)")
        try:
            table[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            table[key.strip()] = value  # a bare string
    return TerrainParams.from_dict(table, base_dir=base_dir)


def _summary(pyr) -> str:
    lines = [f"terrain pyramid {pyr.content_hash} ({'cache' if pyr.from_cache else 'built'})"]
    lines.append(" lvl  spacing_m  texel_m  extent_km   h_min_m   h_max_m  mask_mean  craters")
    for lv in pyr.levels:
        lines.append(
            f" {lv.index:3d} {lv.spacing_m:10.3f} {lv.spacing_m / lv.texture_factor:8.3f} {lv.extent_m / 1000:10.3f}"
            f" {float(lv.height_m.min()):9.1f} {float(lv.height_m.max()):9.1f} {float(lv.mask.mean()):10.3f}"
            f" {lv.meta.get('n_craters_rendered', 0):8d}"
        )
    bd = pyr.backdrop
    lines.append(
        f" backdrop: {bd.texture.shape[1]}x{bd.texture.shape[0]} px, lat {bd.lat_range_deg}, lon {bd.lon_range_deg},"
        f" R = {bd.radius_m / 1000:.1f} km"
    )
    return "\n".join(lines)


def _cmd_build(args) -> int:
    from edl.terrain.pyramid import build_pyramid

    params = _load_params(args)
    if args.export:
        writable_dir(args.export, "--export")  # before the build, not after it
    t0 = time.perf_counter()
    pyr = build_pyramid(params, cache_dir=args.cache_dir, use_cache=not args.no_cache)
    dt = time.perf_counter() - t0
    print(_summary(pyr))
    print(f" time: {dt:.2f} s")
    if args.export:
        from edl.terrain.export import level_to_geotiff

        out = Path(args.export)
        for lv in pyr.levels:
            grid_path, tex_path = level_to_geotiff(
                lv,
                out / f"level{lv.index}.tif",
                params.site_lat_deg,
                params.site_lon_deg,
                params.body_radius_m,
            )
            print(f" wrote {grid_path} and {tex_path}")
    return 0


def _hillshade(h, spacing):
    import numpy as np

    gy, gx = np.gradient(h.astype(np.float64), spacing)
    az, el = np.radians(315.0), np.radians(45.0)
    sx, sy, sz = np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)
    n = np.sqrt(gx * gx + gy * gy + 1)
    return np.clip((-gx * sx - gy * sy + sz) / n, 0, 1)


def preview_figure(pyr, path: str | Path) -> Path:
    """Write a PNG: per level, hillshade | albedo | shaded texture, with the next level's outline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    nl = len(pyr.levels)
    fig, axes = plt.subplots(nl, 3, figsize=(10.5, 3.4 * nl), squeeze=False)
    for lv in pyr.levels:
        x_min, x_max, y_min, y_max = lv.bounds_m
        ext = [
            (x_min - lv.spacing_m / 2) / 1000,
            (x_max + lv.spacing_m / 2) / 1000,
            (y_min - lv.spacing_m / 2) / 1000,
            (y_max + lv.spacing_m / 2) / 1000,
        ]
        panels = (
            (_hillshade(lv.height_m, lv.spacing_m), "hillshade"),
            (lv.albedo, "albedo"),
            (lv.shaded, "shaded (baked shadows)"),
        )
        for col, (img, title) in enumerate(panels):
            ax = axes[lv.index, col]
            ax.imshow(img, origin="lower", extent=ext, cmap="gray", interpolation="nearest")
            ax.set_title(f"level {lv.index} ({lv.spacing_m:g} m grid) - {title}", fontsize=8)
            ax.set_xlabel("east [km]", fontsize=7)
            ax.set_ylabel("north [km]", fontsize=7)
            ax.tick_params(labelsize=6)
            if lv.index + 1 < nl:
                child = pyr.levels[lv.index + 1]
                cx0, cx1, cy0, cy1 = child.bounds_m
                ax.add_patch(
                    Rectangle(
                        (cx0 / 1000, cy0 / 1000),
                        (cx1 - cx0) / 1000,
                        (cy1 - cy0) / 1000,
                        fill=False,
                        edgecolor="red",
                        linewidth=1.0,
                    )
                )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _cmd_preview(args) -> int:
    from edl.terrain.pyramid import build_pyramid

    params = _load_params(args)
    writable_file(args.out, "--out")  # before the build, not after it
    pyr = build_pyramid(params, cache_dir=args.cache_dir, use_cache=not args.no_cache)
    out = preview_figure(pyr, args.out)
    print(f"wrote {out}")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        default=None,
        help="embedded scenario name or .toml path (extends resolved): its [terrain]",
    )
    p.add_argument("--params", default=None, help="TOML file with a [terrain] table (or a terrain-only file)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one [terrain] key")
    p.add_argument(
        "--cache-dir", default=None, help="cache root (default $MOC_SIM_CACHE or ~/.cache/moc-sim)"
    )
    p.add_argument("--no-cache", action="store_true", help="build fresh and write nothing to the cache")


def register(subparsers) -> None:
    parser = subparsers.add_parser("terrain", help="build or preview the multi-resolution terrain pyramid")
    sub = parser.add_subparsers(dest="terrain_command", metavar="{build,preview}", required=True)
    b = sub.add_parser("build", help="build (or load from the cache) the pyramid; optionally export GeoTIFFs")
    _common(b)
    b.add_argument("--export", metavar="DIR", help="write every level as GeoTIFFs into DIR")
    b.set_defaults(func=_cmd_build)
    p = sub.add_parser("preview", help="write a picture of the pyramid (hillshade, albedo, shaded per level)")
    _common(p)
    p.add_argument("--out", default="terrain_preview.png", help="output PNG path")
    p.set_defaults(func=_cmd_preview)
