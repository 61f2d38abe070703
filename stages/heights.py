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

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from pipeline.catalogue.catalogue import load_catalogue
from pipeline.core.errors import ConfigError, InputError
from pipeline.geometry.camera import Pose, camera_from_sidecar, intersect_dem, rays_world
from pipeline.geometry.dem import open_dem
from pipeline.geometry.selenography import octant, xyz_to_latlon
from pipeline.io.atomic import atomic_write
from pipeline.io.stagefiles import inlier_matches, read_craters
from pipeline.run.stage import Stage, StageContext
from pipeline.science.heights_comparison import SelectionTooLarge, heights_comparison
from pipeline.science.idw import power_grid

HEIGHT_COLUMNS = ("detection", "catalogue_id", "kind", "lat_deg", "lon_deg", "h_idw_km",
                  "h_dem_km", "delta_km", "sigma_km", "octant", "p", "rms_km", "n_ref")
OCTANT_COLUMNS = ("octant", "n_points", "P", "RMS_km", "H_N_km", "H_km", "delta_km",
                  "sigma_km")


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


def octant_table(rows: list[dict]) -> list[dict]:
    """The seed's Table 2 columns per octant from per-point rows.

    ``P`` is the median chosen power, ``RMS_km`` the median leave-one-out RMS, ``H_N_km`` and
    ``H_km`` the mean IDW and DEM heights, ``delta_km`` the mean of ``H - H_N`` and
    ``sigma_km`` the standard deviation of ``H - H_N`` over the octant's points.
    """
    out = []
    for o in sorted({int(r["octant"]) for r in rows}):
        sel = [r for r in rows if int(r["octant"]) == o]
        delta = np.array([r["delta_km"] for r in sel], dtype=float)
        out.append({
            "octant": o, "n_points": len(sel),
            "P": float(np.median([r["p"] for r in sel])),
            "RMS_km": float(np.median([r["rms_km"] for r in sel])),
            "H_N_km": float(np.mean([r["h_idw_km"] for r in sel])),
            "H_km": float(np.mean([r["h_dem_km"] for r in sel])),
            "delta_km": float(np.mean(delta)),
            "sigma_km": float(np.std(delta, ddof=1)) if len(sel) > 1 else 0.0,
        })
    return out


def _write_csv(path: Path, columns, rows) -> None:
    with atomic_write(path, newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(columns))
        wr.writeheader()
        for r in rows:
            wr.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})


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
        fix = json.loads((ctx.inputs["resect"] / "fix.json").read_text())
        if fix.get("status") != "fixed":  # resect said no_fix: nothing to place
            _write_csv(ctx.out / "heights.csv", HEIGHT_COLUMNS, [])
            _write_csv(ctx.out / "octants.csv", OCTANT_COLUMNS, [])
            return None
        uv, _ = read_craters(ctx.inputs["detect"] / "craters.csv")
        matches = inlier_matches(ctx.inputs["identify"] / "matches.csv")
        cat = load_catalogue(ctx.resources["catalogue"])
        dem = open_dem(ctx.resources["dem"])
        matched = list(matches)  # the catalogue row of each matched detection (-1: none)
        row_of = dict(zip(matched, cat.rows_of_ids([matches[i] for i in matched]).tolist(),
                          strict=True))
        camera = camera_from_sidecar(ctx.sidecar.camera, path=ctx.meta_path)
        pose = Pose.from_dict(fix)
        points = [i for i in range(len(uv)) if i in matches or cfg.include_new]
        rows: list[dict] = []
        if points:
            o, d = rays_world(camera, pose, uv[points])
            X = intersect_dem(o, d, dem)
            lat, lon, _ = xyz_to_latlon(X)
            grid = power_grid(cfg.p_min, cfg.p_max, cfg.p_step)
            limits = ctx.settings.dem
            for k, i in enumerate(ctx.progress(points, desc="heights")):
                if not np.isfinite(lat[k]) or abs(lat[k]) > limits.lat_limit_deg or \
                        abs(lon[k]) > limits.lon_limit_deg:
                    continue
                cid = matches.get(i, "")
                exclude = [row_of[i]] if row_of.get(i, -1) >= 0 else []
                try:
                    res = heights_comparison(float(lat[k]), float(lon[k]), cat, dem,
                                             radius_r=cfg.radius_r, shape=cfg.shape,
                                             power=cfg.p, p_grid=grid, min_ref=cfg.min_ref,
                                             exclude=exclude)
                except InputError:  # too few reference objects around this point
                    continue
                except SelectionTooLarge as exc:  # the radius is too large
                    raise ConfigError(None, f"heights.radius_r: {exc}") from None
                if not np.isfinite(res["H_km"]):
                    continue
                rows.append({
                    "detection": i, "catalogue_id": cid,
                    "kind": "identified" if cid else "new",
                    "lat_deg": float(lat[k]), "lon_deg": float(lon[k]),
                    "h_idw_km": res["H_N_km"], "h_dem_km": res["H_km"],
                    "delta_km": res["delta_km"], "sigma_km": res["sigma_km"],
                    "octant": int(octant(X[k])), "p": float(res["P"]),
                    "rms_km": float(res["RMS_km"]), "n_ref": res["n_ref"]})
        _write_csv(ctx.out / "heights.csv", HEIGHT_COLUMNS, rows)
        _write_csv(ctx.out / "octants.csv", OCTANT_COLUMNS, octant_table(rows))
        _plot(ctx.out / "heights.png", rows)
        ctx.log.info("%d points placed and compared with the DEM", len(rows))
        return None
