"""The block report: a static HTML page (``OUT/block/report.html``).

The strip on the map (each frame's footprint at its joint fix on the sphere, its catalogue
craters and tie points, longitude and latitude axes), a table per frame (status and reason,
joint position sigma along/cross/radial, how far the block moved the single-frame fix,
crater and tie residuals), the tie points per pair, and the block's regional offset. Every
string from the data is escaped (:func:`html.escape`; the links with
:func:`urllib.parse.quote`).
"""

from __future__ import annotations

import html
from urllib.parse import quote

import numpy as np

from pipeline.geometry.camera import Pose, footprint
from pipeline.geometry.selenography import xyz_to_latlon

__all__ = ["block_report_html"]

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b",
           "#e377c2", "#7f7f7f", "#bcbd22")


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, fmt="{:.3f}") -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return "&ndash;"
    return fmt.format(v) if np.isfinite(v) else "&ndash;"


def _map_svg(outcome, width=640, height=420) -> str:
    res = outcome.result
    if res is None or res.fit is None:
        return "<p>No frame in the block.</p>"
    fit = res.fit
    polys, names = [], []
    for row, k in enumerate(res.kept):
        rec = outcome.records[outcome.usable[k]]
        latlon, _ = footprint(rec.camera, Pose.from_center(fit.R[row], fit.C[row]))
        polys.append(latlon[:, ::-1])
        names.append(rec.image_id)
    cr = outcome.craters.X
    lat_c, lon_c, _ = xyz_to_latlon(cr) if len(cr) else (np.zeros(0), np.zeros(0), None)
    ties = res.ties
    if ties is not None:
        lat_t, lon_t, _ = xyz_to_latlon(fit.tie_X)
    else:
        lat_t = lon_t = np.zeros(0)
    allp = np.concatenate(polys + [np.c_[lon_c, lat_c]])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not len(allp):
        return "<p>No footprint.</p>"
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    pad = 40
    s = min((width - 2 * pad) / span[0], (height - 2 * pad) / span[1])

    def xy(lon, lat):
        return pad + (np.asarray(lon) - lo[0]) * s, height - pad - (np.asarray(lat) - lo[1]) * s

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'style="background:#fafafa;border:1px solid #ccc">']
    for n, (poly, name) in enumerate(zip(polys, names, strict=True)):
        x, y = xy(poly[:, 0], poly[:, 1])
        path = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y, strict=True)
                        if np.isfinite(a) and np.isfinite(b))
        col = COLOURS[n % len(COLOURS)]
        out.append(f'<polygon points="{path}" fill="{col}" fill-opacity="0.08" '
                   f'stroke="{col}" stroke-width="1.5"><title>{_e(name)}</title></polygon>')
        cx, cy = np.nanmean(x), np.nanmean(y)
        out.append(f'<text x="{cx:.1f}" y="{cy:.1f}" font-size="11" fill="{col}" '
                   f'text-anchor="middle">{_e(name)}</text>')
    x, y = xy(lon_t, lat_t)
    out += [f'<circle cx="{a:.1f}" cy="{b:.1f}" r="1.2" fill="#888"/>'
            for a, b in zip(x, y, strict=True)]
    x, y = xy(lon_c, lat_c)
    out += [f'<circle cx="{a:.1f}" cy="{b:.1f}" r="3" fill="none" stroke="#000">'
            f'<title>{_e(cid)}</title></circle>'
            for a, b, cid in zip(x, y, outcome.crater_ids, strict=True)]
    out.append(f'<text x="{pad}" y="{height - 10}" font-size="11">lon {lo[0]:.2f}..{hi[0]:.2f}'
               f' deg E, lat {lo[1]:.2f}..{hi[1]:.2f} deg (equirectangular; circles: '
               f'catalogue craters, dots: tie points)</text>')
    out.append("</svg>")
    return "\n".join(out)


def block_report_html(outcome, fixes: dict, summary: dict) -> str:
    """The report's HTML text.

    Parameters
    ----------
    outcome : pipeline.block.assemble.BlockOutcome
    fixes : dict
        Image id -> its block fix record.
    summary : dict
        ``block.json``'s document.

    Returns
    -------
    str
    """
    rows = []
    for rec in outcome.records:
        f = fixes[rec.image_id]
        so = f.get("position_sigma_orbit_km") or {}
        link = f'<a href="{quote(rec.image_id + ".fix.json")}">{_e(rec.image_id)}</a>'
        rows.append(
            "<tr>" + "".join(f"<td>{c}</td>" for c in (
                link, _e(f["status"]), _e(f.get("reason") or ""),
                _e(rec.fix.get("status", "")),
                _num(so.get("along")), _num(so.get("cross")), _num(so.get("radial")),
                _num((f.get("single_frame") or {}).get("moved_km")),
                _e(f.get("n_inliers")), _num(f.get("reprojection_rms_px"), "{:.2f}"),
                _num(f.get("residuals_p_value"), "{:.2g}"), _e(f.get("n_ties", "")),
                _num(f.get("tie_rms_px"), "{:.2f}"))) + "</tr>")
    pairs = "".join(
        "<tr>" + "".join(f"<td>{_e(c)}</td>" for c in (
            p["a"], p["b"], p.get("keypoints"), p.get("ratio_matches"),
            p.get("ransac_inliers"), p.get("ties"))) + "</tr>"
        for p in summary.get("pairs", []))
    reg = summary.get("regional_offset_enu_km")
    sig = summary.get("regional_sigma_enu_km")
    reg_text = ("&ndash;" if reg is None else
                "east, north, up: " + _e(", ".join(f"{v:+.3f}" for v in reg)) + " km, sigma "
                + _e(", ".join(f"{v:.3f}" for v in sig)) + " km (what no measurement in the "
                "block observes stays at its prior)")
    cn = summary.get("control_network") or {}
    cn_text = (f'<a href="{quote(cn["file"])}">{_e(cn["file"])}</a>: {_e(cn.get("points"))} '
               f'points, {_e(cn.get("measures"))} measures' if cn.get("file")
               else "not written")
    if cn.get("frames_without_serial"):
        cn_text += (" (frames without an ISIS serial number left out: "
                    f"{_e(', '.join(cn['frames_without_serial']))})")
    head = ("<tr><th>frame</th><th>block</th><th>reason</th><th>single frame</th>"
            "<th>sigma along km</th><th>cross km</th><th>radial km</th>"
            "<th>moved km</th><th>craters</th><th>crater rms px</th><th>residual p</th>"
            "<th>ties</th><th>tie rms px</th></tr>")
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>selenofix block</title>
<style>body{{font-family:sans-serif;margin:2em}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 6px;font-size:13px}}</style></head><body>
<h1>Block of {_e(summary.get("n_frames"))} frames: {_e(summary.get("n_fixed"))} fixed</h1>
{_map_svg(outcome)}
<h2>Frames</h2>
<table>{head}{''.join(rows)}</table>
<p>Sigmas are the joint covariance's (the catalogue's regional error included), along the
orbit, across it and radial. "moved": the joint fix's distance from the single-frame fix.
Crater residuals are after the craters' block offsets.</p>
<h2>Tie points per pair</h2>
<table><tr><th>a</th><th>b</th><th>SIFT keypoints</th><th>ratio-test matches</th>
<th>RANSAC inliers</th><th>ties</th></tr>{pairs}</table>
<p>Tie sigma after estimation: {_num(summary.get("tie_sigma_px"), "{:.2f}")} px.
Variance factor: {_num(summary.get("variance_factor"), "{:.2f}")}
({_e(summary.get("dof"))} dof).</p>
<h2>Catalogue regional offset</h2><p>{reg_text}</p>
<h2>Control network</h2><p>{cn_text}</p>
</body></html>
"""
