"""Stage ``heights``: selenographic coordinates and the seed's height comparison per crater.

After the fix, every identified crater and every detected crater that is not in the catalogue
(a candidate new reference object) is placed on the surface by intersecting its ray from the
fixed camera with the DEM. Its height is then estimated the seed's way (section 6, eq. 10-12):
the catalogue objects in a sphere or cube of radius r (units of R) around it, weights
``D^-p / sum D^-p``, p chosen by leave-one-out RMS, and compared with the DEM height.

Writes ``heights.csv`` (one row per point), ``octants.csv`` (the seed's Table 2 columns per
octant) and ``heights.png``. See ``docs/catalogue-science.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.errors import ConfigError
from pipeline.geometry.camera import Pose, camera_from_sidecar, intersect_dem, rays_world
from pipeline.geometry.dem import open_dem
from pipeline.geometry.selenography import octant, xyz_to_latlon
from pipeline.io.stagefiles import (
    inlier_matches,
    read_craters,
    read_fix,
    write_heights,
    write_octants,
)
from pipeline.run.stage import Stage, StageContext
from pipeline.science.heights_comparison import SelectionTooLarge, compare_points, octant_table
from pipeline.science.idw import power_grid


@dataclass(frozen=True)
class HeightsConfig:
    """Options of the heights stage (config section ``heights``)."""

    radius_r: float = 0.05              # selection radius / cube half-side, units of R (87 km)
    shape: Literal["sphere", "cube"] = "sphere"
    p: Literal["auto"] | float = "auto"  # IDW power, or chosen by leave-one-out RMS
    p_min: float = 0.5                  # powers tried by "auto": p_min..p_max step p_step
    p_max: float = 6.0
    p_step: float = 0.25
    min_ref: int = 3                    # fewest reference objects for an estimate
    include_new: bool = True            # also the detections not in the catalogue

    #: the interval each number must lie in (pipeline.core.config: checked when loaded)
    RANGES: ClassVar[dict[str, str]] = {
        "radius_r": "(0, inf)", "p": "[0, inf)", "p_min": "[0, inf)", "p_max": "[0, inf)",
        "p_step": "(0, inf)", "min_ref": "[1, inf)"}
    #: pairs of keys whose first must not exceed the second (checked when loaded)
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = (("p_min", "p_max"),)


def _plot(path: Path, rows: list[dict]) -> None:
    from matplotlib.figure import Figure  # no pyplot: no global state, a faster import

    fig = Figure(figsize=(9, 4))
    axes = fig.subplots(1, 2)
    for kind, color in (("identified", "tab:green"), ("new", "tab:blue")):
        sel = [r for r in rows if r["kind"] == kind]
        if sel:
            axes[0].plot([r["h_dem_km"] for r in sel], [r["h_idw_km"] for r in sel], ".",
                         color=color, label=f"{kind} ({len(sel)})")
    if rows:
        lim = [min(min(r["h_dem_km"], r["h_idw_km"]) for r in rows),
               max(max(r["h_dem_km"], r["h_idw_km"]) for r in rows)]
        axes[0].plot(lim, lim, "k--", lw=0.8)
        axes[1].hist([r["delta_km"] for r in rows], bins=20)
    axes[0].set_xlabel("DEM height H (km)")
    axes[0].set_ylabel("catalogue IDW height H_N (km)")
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("delta = H - H_N (km)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


class Heights(Stage):
    """The seed's height comparison for the craters of a fixed image."""

    name = "heights"
    version = 1
    needs = ("detect", "identify", "resect")
    Config = HeightsConfig
    uses = ("image", "meta", "dem", "catalogue")

    @classmethod
    def preflight(cls, config: HeightsConfig, sidecar) -> None:
        """The powers ``p_min..p_max`` step ``p_step`` finite and at most
        :data:`pipeline.science.idw.MAX_POWERS`."""
        try:
            power_grid(config.p_min, config.p_max, config.p_step)
        except ValueError as exc:
            raise ConfigError(None, f"heights.p_min/p_max/p_step: {exc}") from None

    def run(self, ctx: StageContext):
        cfg: HeightsConfig = ctx.config
        fix = read_fix(ctx.inputs["resect"] / "fix.json")
        rows: list[dict] = []
        if fix.get("status") != "fixed":  # resect said no_fix: nothing to place
            write_heights(ctx.out / "heights.csv", rows)
            write_octants(ctx.out / "octants.csv", [])
            return None
        radius = ctx.settings.body.radius_km
        uv, _ = read_craters(ctx.inputs["detect"] / "craters.csv")
        matches = inlier_matches(ctx.inputs["identify"] / "matches.csv")
        points = [i for i in range(len(uv)) if i in matches or cfg.include_new]
        if points:
            cat = load_catalogue(ctx.resources["catalogue"])
            dem = open_dem(ctx.resources["dem"])
            camera = camera_from_sidecar(ctx.sidecar.camera, path=ctx.meta_path)
            o, d = rays_world(camera, Pose.from_dict(fix), uv[points])
            X = intersect_dem(o, d, dem, radius_km=radius)
            lat, lon, _ = xyz_to_latlon(X, radius_km=radius)
            # each matched point's catalogue row is left out of its own reference objects
            ids = [matches.get(i, "") for i in points]
            cat_rows = iter(cat.rows_of_ids([c for c in ids if c]).tolist())
            try:
                res = compare_points(
                    lat, lon, cat, dem, exclude_rows=[next(cat_rows) if c else -1 for c in ids],
                    radius_r=cfg.radius_r, shape=cfg.shape, power=cfg.p,
                    p_grid=power_grid(cfg.p_min, cfg.p_max, cfg.p_step), min_ref=cfg.min_ref,
                    lat_limit_deg=ctx.settings.dem.lat_limit_deg,
                    lon_limit_deg=ctx.settings.dem.lon_limit_deg, radius_km=radius,
                    progress=lambda it: ctx.progress(it, desc="heights"))
            except SelectionTooLarge as exc:  # the radius is too large
                raise ConfigError(None, f"heights.radius_r: {exc}") from None
            octants = octant(X[res["index"]])
            for n, k in enumerate(res["index"]):
                rows.append({
                    "detection": points[k], "catalogue_id": ids[k],
                    "kind": "identified" if ids[k] else "new",
                    "lat_deg": float(lat[k]), "lon_deg": float(lon[k]),
                    **{c: float(res[c][n]) for c in ("h_idw_km", "h_dem_km", "delta_km",
                                                     "sigma_km")},
                    "octant": int(octants[n]), "p": float(res["p"][n]),
                    "rms_km": float(res["rms_km"][n]), "n_ref": int(res["n_ref"][n])})
        write_heights(ctx.out / "heights.csv", rows)
        col = {k: [r[k] for r in rows] for k in ("p", "rms_km", "h_idw_km", "h_dem_km",
                                                 "delta_km")}
        write_octants(ctx.out / "octants.csv", octant_table([r["octant"] for r in rows], **col))
        _plot(ctx.out / "heights.png", rows)
        ctx.log.info("%d points placed and compared with the DEM", len(rows))
        return None
