"""Static HTML reports: one per image (``OUT/<image_id>/report.html``) and one per batch.

Everything is in the one file (pictures embedded as PNG data URIs, no script, no server), so a
report can be mailed or archived. The per-image report shows the image with its detections,
matches and residual vectors, the footprint on a map of the Moon, the fix with its uncertainty
and the heights table; the batch report a table of images, a map of all footprints and
histograms of the errors against truth.
"""

from __future__ import annotations

import base64
import functools
import html
import io
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.config import resource_path
from pipeline.core.errors import InputError
from pipeline.io.atomic import atomic_write
from pipeline.io.sidecar import write_json_atomic
from pipeline.io.stagefiles import parse_flag, read_rows
from pipeline.run.run_folders import read_json, stage_dir

MOSAIC = resource_path("data/albedo/wac_global_2560.jpg")
_STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em;max-width:1200px;color:#222}
h1{font-size:1.4em} h2{font-size:1.1em;border-bottom:1px solid #ccc;margin-top:1.5em}
table{border-collapse:collapse;font-size:.9em} td,th{border:1px solid #ccc;padding:.2em .5em}
th{background:#f3f3f3} .fixed{color:#176d2c;font-weight:bold}
.no_fix,.bad_input,.failed{color:#a31515;font-weight:bold}
img{max-width:100%;height:auto;border:1px solid #ddd} .row{display:flex;gap:1em;flex-wrap:wrap}
.row>div{flex:1 1 480px}
"""


def _figure(**kwargs):
    """A matplotlib figure of its own, without pyplot (no global state, no GUI backend, and
    none of pyplot's 0.4-0.6 s import); ``kwargs`` go to :class:`matplotlib.figure.Figure`."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _figure_png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _residual_figure(residuals: list[dict[str, str]], craters: list[dict[str, str]],
                     resect_config: dict) -> str | None:
    """The fix's inliers: residual in px and in the noise model's sigmas against the crater's
    detected diameter, with the chi2 (2 dof) test resect admits and drops inliers by
    (``readmit_alpha``, else ``snoop_alpha``, of ``resect_config``) drawn in the same units
    (None when ``residuals.csv`` has no ``normalised`` column)."""
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    from pipeline.core.chisquare import chi2_isf

    if "normalised" not in residuals[0]:
        return None
    alpha = resect_config.get("readmit_alpha") or resect_config.get("snoop_alpha") or 1e-3
    k = float(np.sqrt(chi2_isf(alpha, 2)))
    d = np.array([float(craters[int(r["detection"])]["diameter_px"]) for r in residuals])
    px = np.array([np.hypot(float(r["du_px"]), float(r["dv_px"])) for r in residuals])
    nrm = np.array([float(r["normalised"]) for r in residuals])
    sig = np.array([float(r["sigma_px"]) for r in residuals])
    fig = _figure(figsize=(9, 3.2))
    a1, a2 = fig.subplots(1, 2)
    a1.scatter(d, px, s=14, c="k", label="inlier")
    a1.scatter(d, k * sig, s=30, c="r", marker="_",
               label=f"its {k:.1f} sigma (the admission test, p = {alpha:g})")
    a1.set(xlabel="crater diameter (px)", ylabel="|residual| (px)", xscale="log")
    a1.legend(fontsize=7)
    a2.scatter(d, nrm, s=14, c="k")
    a2.axhline(k, color="r", ls="--", lw=0.8)
    a2.set(xlabel="crater diameter (px)", ylabel="residual / its sigma", xscale="log")
    for a in (a1, a2):  # 20, 30, 50, 100 px: plain labels, none crowded on the minor ticks
        a.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 3.0, 5.0)))
        a.xaxis.set_major_formatter(ScalarFormatter())
        a.xaxis.set_minor_formatter(NullFormatter())
    fig.subplots_adjust(wspace=0.3)  # savefig crops the margins (bbox_inches="tight")
    return _figure_png(fig)


def _shown_stages(run: dict, fix: dict) -> tuple[dict, str | None]:
    """The stage folders (``{stage: "v<version>-<key>"}``) a report shows, and why the fix is
    not shown (None when it is).

    The last run's stages (``run.json``), completed by those of ``fix.json`` when the fix
    agrees with every stage that run computed (a run stopped at detect with the same
    settings keeps the fix); when it does not, the fix is an earlier run's and is not shown.
    Not the stages' ``latest`` folders, which may be an earlier run's.
    """
    run_stages = run.get("stages") or {}
    fix_stages = fix.get("stages") or {}
    differ = [k for k, v in run_stages.items() if k in fix_stages and fix_stages[k] != v]
    if differ:
        k = differ[0]
        return dict(run_stages), (f"fix.json is an earlier run's (its {k} {fix_stages[k]}, this "
                                  f"run's {run_stages[k]}): run the image through resect")
    return {**fix_stages, **run_stages}, None


def _href(*segments: str) -> str:
    """A relative URL of path segments, each percent-encoded (``urllib.parse.quote`` with no
    safe character: a ``:`` or ``/`` of an ``image_id`` cannot make a scheme or another
    folder), escaped for a double-quoted attribute."""
    url = "/".join(urllib.parse.quote(str(s), safe="") for s in segments)
    return html.escape(_allowed_url(url), quote=True)


#: URL schemes a report may link to (a relative URL has none).
URL_SCHEMES = ("", "http", "https", "data")


def _allowed_url(url: str) -> str:
    """``url`` when its scheme is in :data:`URL_SCHEMES`, else ``"#"`` (no live link)."""
    scheme = urllib.parse.urlsplit(url).scheme.lower()
    return url if scheme in URL_SCHEMES else "#"


def _table(rows: list[dict[str, Any]], columns: list[str] | None = None, *,
           links: dict[str, str] | None = None) -> str:
    """An HTML table; every cell's text and the ``status`` class escaped; ``links`` maps a
    column to the key of each row holding that cell's link (made with :func:`_href`)."""
    links = links or {}
    if not rows:
        return "<p>(none)</p>"
    columns = columns or list(rows[0])
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c, "")
            if v is None:
                v = ""
            elif isinstance(v, float):
                v = f"{v:.4g}"
            cls = f' class="{html.escape(str(v), quote=True)}"' if c == "status" else ""
            text = html.escape(str(v))
            if r.get(links.get(c, "")):
                text = f'<a href="{r[links[c]]}">{text}</a>'
            cells.append(f"<td{cls}>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


@functools.lru_cache(maxsize=1)
def _mosaic() -> np.ndarray:
    """The WAC mosaic (equirectangular, rows from 90 N, columns from 180 W), float32."""
    from pipeline.io.imageio import read_image

    return read_image(MOSAIC)[0].astype(np.float32)


def _moon_map(ax, *, extent=(-180, 180, -90, 90), max_px: int = 1024) -> None:
    """The WAC mosaic under ``extent`` (lon0, lon1, lat0, lat1, deg): only the part inside
    it (and a pixel more), reduced to at most ``max_px`` columns by area averaging, in the
    whole mosaic's grey range; drawing all 3 Mpx of it costs matplotlib 0.2 s a map."""
    if MOSAIC.is_file():
        import cv2

        img = _mosaic()
        h, w = img.shape
        c0 = max(0, int(np.floor((extent[0] + 180.0) / 360.0 * w)) - 1)
        c1 = min(w, int(np.ceil((extent[1] + 180.0) / 360.0 * w)) + 1)
        r0 = max(0, int(np.floor((90.0 - extent[3]) / 180.0 * h)) - 1)
        r1 = min(h, int(np.ceil((90.0 - extent[2]) / 180.0 * h)) + 1)
        if c1 > c0 and r1 > r0:
            part = img[r0:r1, c0:c1]
            if part.shape[1] > max_px:
                f = max_px / part.shape[1]
                part = cv2.resize(part, (max_px, max(1, round(part.shape[0] * f))),
                                  interpolation=cv2.INTER_AREA)
            ax.imshow(part, cmap="gray", vmin=float(img.min()), vmax=float(img.max()),
                      extent=(c0 / w * 360.0 - 180.0, c1 / w * 360.0 - 180.0,
                              90.0 - r1 / h * 180.0, 90.0 - r0 / h * 180.0), origin="upper")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg)")


def image_footprint(image_dir: Path) -> list[list[float]] | None:
    """The footprint polygon ``[[lat, lon], ...]`` of an image, from its fix or its prior."""
    from pipeline.geometry.camera import Pose, camera_from_sidecar, footprint
    from pipeline.io.sidecar import load_sidecar

    run = read_json(image_dir / "run.json")
    try:
        sidecar = load_sidecar(run["meta"])
    except Exception:
        return None
    fix_path = image_dir / "fix.json"
    fix = read_json(fix_path) if fix_path.is_file() else {}
    source = fix if fix.get("status") == "fixed" else sidecar.raw["prior"]
    try:
        cam = camera_from_sidecar(sidecar.camera, path=sidecar.path)
        latlon, _ = footprint(cam, Pose.from_dict(source), n_edge=8)
    except (ValueError, KeyError):
        return None
    return latlon.tolist()


def ortho_overlay(ax, image_dir: Path, img: np.ndarray, fix: dict) -> bool:
    """The image orthorectified with the fix (on the sphere, about 300 cells across) drawn
    over the mosaic of ``ax`` (lon/lat axes), so a misregistration shows; False when it
    cannot be drawn (no fix, the footprint across 180 E, a camera the sidecar lacks)."""
    from pipeline.geometry.camera import Pose, camera_from_sidecar
    from pipeline.geometry.ortho import map_grid_for, orthorectify
    from pipeline.geometry.selenography import R_MOON_KM
    from pipeline.io.sidecar import load_sidecar

    if fix.get("status") != "fixed" or img.ndim != 2:
        return False
    try:
        run = read_json(image_dir / "run.json")
        cam = camera_from_sidecar(load_sidecar(run["meta"]).camera)
        pose = Pose.from_dict(fix)
        grid = map_grid_for(cam, pose, cell_m=1.0)
        width_m = grid.shape[1] * grid.cell_m
        grid = map_grid_for(cam, pose, cell_m=max(width_m / 300.0,
                                                  float(fix["gsd_nadir_km"]) * 1000.0))
    except (OSError, KeyError, ValueError, InputError):
        return False
    r = R_MOON_KM * 1000.0
    k = np.degrees(1.0 / (r * np.cos(np.radians(grid.lat_ts_deg))))
    lon0 = grid.lon0_deg + grid.x0_m * k
    lon1 = lon0 + grid.shape[1] * grid.cell_m * k
    if lon0 < -180.0 or lon1 > 180.0:
        return False
    ortho = orthorectify(img.astype(np.float32), cam, pose, grid)
    finite = ortho[np.isfinite(ortho)]
    if not finite.size:
        return False
    lo, hi = np.percentile(finite, [1, 99])
    lat1 = np.degrees(grid.y0_m / r)
    lat0 = lat1 - np.degrees(grid.shape[0] * grid.cell_m / r)
    ax.imshow(np.ma.masked_invalid(ortho), cmap="gray", vmin=lo, vmax=hi, alpha=0.85,
              extent=(lon0, lon1, lat0, lat1), origin="upper", interpolation="nearest")
    return True


def write_image_report(image_dir: str | Path) -> Path:
    """Write ``OUT/<image_id>/report.html`` from what the stages wrote; return its path."""
    from matplotlib.collections import EllipseCollection

    from pipeline.io.imageio import read_image

    image_dir = Path(image_dir)
    run = read_json(image_dir / "run.json")
    fix_path = image_dir / "fix.json"
    fix = read_json(fix_path) if fix_path.is_file() else {}
    stages, stale = _shown_stages(run, fix)
    if stale:
        fix = {"reason": stale}
    image_id = run["image_id"]
    parts = [f"<h1>selenofix report: {html.escape(image_id)}</h1>"]
    status = fix.get("status", "partial")
    reason = f" ({html.escape(fix['reason'])})" if fix.get("reason") else ""
    parts.append(f'<p>Status: <span class="{html.escape(str(status), quote=True)}">'
                 f"{html.escape(str(status))}</span>{reason}. "
                 f"Image <code>{html.escape(run['image'])}</code>.</p>")

    # the image with detections, matches and residuals
    img, _ = read_image(run["image"])
    detect = stage_dir(image_dir, "detect", stages.get("detect"))
    identify = stage_dir(image_dir, "identify", stages.get("identify"))
    resect = stage_dir(image_dir, "resect", stages.get("resect"))
    craters = read_rows(detect / "craters.csv") if detect else []
    matches = read_rows(identify / "matches.csv") if identify else []
    residuals = read_rows(resect / "residuals.csv") if resect else []
    fig = _figure(figsize=(7, 7 * img.shape[0] / img.shape[1]))
    ax = fig.subplots()
    finite = img[np.isfinite(img)]
    lo, hi = (np.percentile(finite, [1, 99]) if finite.size else (0, 1))
    ax.imshow(img, cmap="gray", vmin=lo, vmax=hi, extent=(0, img.shape[1], img.shape[0], 0))
    # inliers: the fix's (resect re-admits matches outside identify's RANSAC threshold)
    inlier = ({int(r["detection"]) for r in residuals} if residuals else
              {int(m["detection"]) for m in matches if parse_flag(m.get("inlier"))})
    matched = {int(m["detection"]) for m in matches}
    if craters:  # one collection: 400 separate patches cost 0.6 s
        col = {"u_px": [], "v_px": [], "a_px": [], "b_px": [], "angle_deg": []}
        for c in craters:
            for k, v in col.items():
                v.append(float(c[k]))
        colors = ["lime" if i in inlier else ("orange" if i in matched else "deepskyblue")
                  for i in range(len(craters))]
        ax.add_collection(EllipseCollection(
            2 * np.array(col["a_px"]), 2 * np.array(col["b_px"]), np.array(col["angle_deg"]),
            units="xy", offsets=np.column_stack([col["u_px"], col["v_px"]]),
            offset_transform=ax.transData, facecolors="none", edgecolors=colors,
            linewidths=0.8))
    if residuals:
        u = np.array([float(r["u_px"]) for r in residuals])
        v = np.array([float(r["v_px"]) for r in residuals])
        du = np.array([float(r["du_px"]) for r in residuals])
        dv = np.array([float(r["dv_px"]) for r in residuals])
        ax.quiver(u, v, du, dv, color="red", angles="xy", scale_units="xy",
                  scale=max(1e-9, np.hypot(du, dv).max() / (0.05 * img.shape[1])))
    ax.set_title(f"{len(craters)} detections (blue), {len(matched)} matched (orange), "
                 f"{len(inlier)} inliers (green); residuals red, exaggerated", fontsize=8)
    ax.set_axis_off()
    image_png = _figure_png(fig)
    resid_png = (_residual_figure(residuals, craters, fix.get("config") or {})
                 if residuals else None)

    # footprint on the Moon
    poly = image_footprint(image_dir)
    fig = _figure(figsize=(7, 7.5))
    ax, zoom = fig.subplots(2, 1, gridspec_kw={"height_ratios": [1, 1.1], "hspace": 0.35})
    _moon_map(ax)
    ax.set_title("footprint (from the fix, else the prior)", fontsize=9)
    if poly:
        p = np.array(poly + poly[:1])
        lat0, lon0 = p[:, 0].mean(), p[:, 1].mean()
        half = max(np.ptp(p[:, 0]), np.ptp(p[:, 1]), 2.0) * 1.5
        _moon_map(zoom, extent=(lon0 - half, lon0 + half, lat0 - half / 2, lat0 + half / 2))
        drawn = ortho_overlay(zoom, image_dir, img, fix)
        for a, ms in ((ax, 12), (zoom, 0)):
            a.plot(p[:, 1], p[:, 0], "r-", lw=1.5)
            if ms:
                a.plot(lon0, lat0, "r+", ms=ms)
        zoom.set_title("close-up on the WAC mosaic" + (", the image orthorectified with the "
                       "fix over it" if drawn else ""), fontsize=9)
    else:
        zoom.set_axis_off()
    map_png = _figure_png(fig)
    write_json_atomic(image_dir / "footprint.json", {"image_id": image_id, "latlon_deg": poly})

    parts.append(f'<div class="row"><div><h2>Image</h2><img alt="image" src="{image_png}">'
                 f'</div><div><h2>Footprint</h2><img alt="footprint" src="{map_png}"></div>'
                 "</div>")
    if resid_png:
        parts.append(f'<h2>Residuals against the noise model</h2><img alt="residuals" '
                     f'src="{resid_png}">')

    # the fix
    parts.append("<h2>Fix</h2>")
    if status == "fixed":
        cov = np.array(fix.get("position_cov_km2") or np.full((3, 3), np.nan), dtype=float)
        sig = np.sqrt(np.clip(np.diag(cov), 0, None)) * 1000

        def fmt(key, spec=".4f"):
            v = fix.get(key)
            if v is None:
                return ""
            return ", ".join(format(x, spec) for x in np.atleast_1d(v))

        rows = [
            {"quantity": "position (ME, km)", "value": fmt("position_km"),
             "1-sigma": ", ".join(f"{s:.1f} m" for s in sig)},
            {"quantity": "latitude, longitude (deg)",
             "value": fmt("latitude_deg", ".5f") + "; " + fmt("longitude_deg", ".5f"),
             "1-sigma": ""},
            {"quantity": "altitude (km)", "value": fmt("altitude_km", ".3f"), "1-sigma": ""},
            {"quantity": "precision along / across the track, radial",
             "value": " / ".join(f"{v:.3f} km" for v in (fix.get("precision") or {})
                                 .get("sigma_km", {}).values()),
             "1-sigma": " / ".join(f"{v:.2f} GSD" for v in (fix.get("precision") or {})
                                   .get("sigma_gsd", {}).values())},
            {"quantity": "seed xi, eta, zeta", "value": fmt("seed_xi_eta_zeta", ".6f"),
             "1-sigma": ""},
            {"quantity": "detected / candidates / inliers",
             "value": " / ".join(str(fix.get(k, "")) for k in
                                 ("n_detected", "n_candidates", "n_inliers")), "1-sigma": ""},
            {"quantity": "reprojection RMS (px)", "value": fmt("reprojection_rms_px", ".3f"),
             "1-sigma": ""},
            {"quantity": "reprojection RMS (noise-model sigmas)",
             "value": fmt("reprojection_rms_normalised", ".2f"), "1-sigma": ""},
        ]
        parts.append(_table(rows))
        if (image_dir / "camera.tsai").is_file():
            parts.append('<p>The fixed camera for Ames Stereo Pipeline: <a href="camera.tsai">'
                         "<code>camera.tsai</code></a> (MOON_ME, metres); for "
                         "ISIS <code>jigsaw</code>, <code>selenofix export-isis</code> writes "
                         "the identified craters as a control network.</p>")
    else:
        parts.append(f"<p>No position is claimed{reason}.</p>")
        if fix.get("failed_checks"):  # each failed check with its value and limit
            parts.append(_table([{"failed check": f.get("check"), "value": f.get("value"),
                                  "limit": f.get("limit"), "what": f.get("text", "")}
                                 for f in fix["failed_checks"]]))
        rej = fix.get("rejected_estimate") or {}
        if rej.get("position_km"):
            cov = np.array(rej.get("position_cov_km2") or np.full((3, 3), np.nan), dtype=float)
            sig = np.sqrt(np.clip(np.diag(cov), 0, None)) * 1000
            prec = rej.get("precision") or {}
            parts.append("<p>The rejected estimate (not a fix), "
                         f"{fix.get('n_detected', '')} detected / "
                         f"{fix.get('n_candidates', '')} candidates / "
                         f"{fix.get('n_inliers', '')} inliers:</p>")
            parts.append(_table([
                {"quantity": "position (ME, km)",
                 "value": ", ".join(f"{x:.4f}" for x in rej["position_km"]),
                 "1-sigma": ", ".join(f"{s:.1f} m" for s in sig)},
                {"quantity": "latitude, longitude (deg)",
                 "value": f"{rej.get('latitude_deg', np.nan):.5f}; "
                          f"{rej.get('longitude_deg', np.nan):.5f}", "1-sigma": ""},
                {"quantity": "largest position sigma",
                 "value": f"{prec.get('sigma_max_km', np.nan):.3f} km, "
                          f"{prec.get('sigma_max_gsd', np.nan):.2f} GSD", "1-sigma": ""}]))

    # heights
    heights = stage_dir(image_dir, "heights", stages.get("heights"))
    octants = read_rows(heights / "octants.csv") if heights else []
    points = read_rows(heights / "heights.csv") if heights else []
    parts.append("<h2>Heights (seed Table 2, per octant)</h2>")
    parts.append(_table(octants))
    if points:
        h_idw = np.array([float(p["h_idw_km"]) for p in points])
        h_dem = np.array([float(p["h_dem_km"]) for p in points])
        fig = _figure(figsize=(4.5, 4))
        ax = fig.subplots()
        ax.plot(h_dem, h_idw, ".", ms=4)
        lim = [np.nanmin([h_dem, h_idw]), np.nanmax([h_dem, h_idw])]
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set_xlabel("DEM height H (km)")
        ax.set_ylabel("IDW height H_N (km)")
        parts.append(f'<img alt="heights" src="{_figure_png(fig)}">')

    parts.append("<h2>Stages</h2>" + _table(
        [{"stage": k, "version-key": v} for k, v in run.get("stages", {}).items()]))
    out = image_dir / "report.html"
    _write_html(out, f"selenofix {image_id}", "".join(parts))
    return out


def write_batch_report(out_dir: str | Path) -> Path:
    """Write ``OUT/index.html`` from ``OUT/index.sqlite`` and the images' footprints."""
    from pipeline.run.batch_index import read_index

    out_dir = Path(out_dir)
    rows = read_index(out_dir / "index.sqlite")
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    parts = ["<h1>selenofix batch report</h1>",
             "<p>" + ", ".join(f'{n} <span class="{html.escape(str(s), quote=True)}">'
                               f"{html.escape(str(s))}</span>"
                               for s, n in sorted(counts.items(), key=lambda c: str(c[0])))
             + "</p>"]

    polys = []
    for r in rows:
        fp = out_dir / str(r["image_id"]) / "footprint.json"
        if fp.is_file():
            try:
                poly = read_json(fp).get("latlon_deg")
            except InputError:  # a damaged footprint: that image is left off the map
                poly = None
            if poly:
                polys.append((np.array(poly + poly[:1]), r["status"] == "fixed"))
    every = np.concatenate([p for p, _ in polys]) if polys else np.zeros((0, 2))
    close = len(every) and max(np.ptp(every[:, 0]), np.ptp(every[:, 1])) < 60
    fig = _figure(figsize=(13 if close else 9, 4.6))
    axes = fig.subplots(1, 2 if close else 1, squeeze=False)
    ax = axes[0, 0]
    _moon_map(ax)
    if close:
        lat0, lon0 = every[:, 0].mean(), every[:, 1].mean()
        half = max(np.ptp(every[:, 0]), np.ptp(every[:, 1]), 2.0) * 0.75 + 2
        _moon_map(axes[0, 1], extent=(lon0 - half, lon0 + half, lat0 - half, lat0 + half))
        axes[0, 1].set_title("close-up", fontsize=9)
    for p, fixed in polys:
        for a in axes[0]:
            a.plot(p[:, 1], p[:, 0], "-", color="lime" if fixed else "red", lw=1)
    ax.set_title("footprints (green fixed, red not)", fontsize=9)
    parts.append(f'<h2>Footprints</h2><img alt="footprints" src="{_figure_png(fig)}">')

    errs = [r["position_error_km"] for r in rows if r.get("position_error_km") is not None]
    att = [r["attitude_error_deg"] for r in rows if r.get("attitude_error_deg") is not None]
    if errs or att:
        fig = _figure(figsize=(9, 3))
        axes = fig.subplots(1, 2)
        axes[0].hist(np.array(errs) * 1000, bins=30)
        axes[0].set_xlabel("position error (m)")
        axes[1].hist(att, bins=30)
        axes[1].set_xlabel("attitude error (deg)")
        parts.append(f'<h2>Errors against truth</h2><img alt="errors" src="{_figure_png(fig)}">')

    table_rows = []
    for r in rows:
        link = out_dir / str(r["image_id"]) / "report.html"
        table_rows.append({
            "image_id": r["image_id"], "status": r["status"], "reason": r["reason"] or "",
            "lat": r["latitude_deg"], "lon": r["longitude_deg"], "alt_km": r["altitude_km"],
            "inliers": r["n_inliers"], "rms_px": r["reprojection_rms_px"],
            "pos_err_m": None if r["position_error_km"] is None else
            r["position_error_km"] * 1000, "report": "report.html" if link.is_file() else "",
            "_href": _href(str(r["image_id"]), "report.html") if link.is_file() else ""})
    columns = [c for c in table_rows[0] if c != "_href"] if table_rows else None
    table = _table(table_rows, columns, links={"image_id": "_href"})
    parts.append("<h2>Images</h2>" + table)
    out = out_dir / "index.html"
    _write_html(out, "selenofix batch", "".join(parts))
    return out


def _write_html(path: Path, title: str, body: str) -> None:
    doc = (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>"
           f"{html.escape(title)}</title><style>{_STYLE}</style></head><body>{body}</body></html>")
    with atomic_write(path) as fh:
        fh.write(doc)
