"""What a block writes: each frame's joint fix, the joint control network, the summary.

Under ``OUT/block/``:

* ``<image_id>.fix.json``: the ``selenofix.fix/1`` record of the frame's joint fix, with
  ``"source": "block"``; a frame left out is ``no_fix`` with its reason;
* ``block_cnet.pvl``: an ISIS control network (:mod:`pipeline.io.isis_cnet`) of the block's
  catalogue craters (``Constrained`` by their catalogue error, the regional part included)
  and tie points (``Constrained`` by the DEM's height error, ``TIE_HORIZONTAL_SIGMA_KM``
  across the surface), for ``jigsaw``;
* ``block.json``: the block's summary (frames, isolated frames with their reasons, crater
  and tie counts, the regional offset, per pair the matches);
* ``report.html`` (:mod:`pipeline.block.report`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.block.adjust import enu_axes
from pipeline.geometry.selenography import xyz_to_latlon, xyz_to_seed
from pipeline.io.stagefiles import FIX_SCHEMA

__all__ = ["BLOCK_SCHEMA", "TIE_HORIZONTAL_SIGMA_KM", "orbit_axes", "block_fix",
           "block_summary", "control_points"]

BLOCK_SCHEMA = "selenofix.block/1"
#: a tie point's a-priori sigma along the surface in the control network, km (where image
#: matching alone puts it: loose)
TIE_HORIZONTAL_SIGMA_KM = 1.0


def _m(a) -> list:
    return np.asarray(a, float).round(12).tolist()


def _finite(x) -> float | None:
    """A number for JSON: None where it is not finite."""
    x = float(x)
    return x if np.isfinite(x) else None


def orbit_axes(C, C_other) -> np.ndarray:
    """Rows: along-track (towards ``C_other``, made horizontal), cross-track, radial.

    Parameters
    ----------
    C, C_other : array_like, shape (3,)
        Two centres of one orbit, ME km (``C_other`` later in time).

    Returns
    -------
    ndarray, shape (3, 3)
    """
    c0, c1 = np.asarray(C, float), np.asarray(C_other, float)
    up = c0 / np.linalg.norm(c0)
    cross = np.cross(up, c1 - c0)
    cross /= np.linalg.norm(cross)
    return np.array([np.cross(cross, up), cross, up])


def _axes_of(outcome, record_index):
    """Orbit axes of a frame in the block: towards its next frame in time (or from its
    previous one), None alone."""
    fit = outcome.result.fit
    rows = [(outcome.records[outcome.usable[k]].time_s, row)
            for row, k in enumerate(outcome.result.kept)]
    rows.sort()
    me = outcome.record_row(record_index)
    pos = [r for _, r in rows].index(me)
    if len(rows) < 2:
        return None
    if pos + 1 < len(rows):
        return orbit_axes(fit.C[me], fit.C[rows[pos + 1][1]])
    A = orbit_axes(fit.C[rows[pos - 1][1]], fit.C[me])
    return A


def block_fix(outcome, record_index: int) -> dict:
    """The joint fix record of one frame of the block.

    Parameters
    ----------
    outcome : pipeline.block.assemble.BlockOutcome
    record_index : int

    Returns
    -------
    dict
        A ``selenofix.fix/1`` record with ``"source": "block"``.
    """
    rec = outcome.records[record_index]
    fix = rec.fix
    base = {"schema": FIX_SCHEMA, "image_id": rec.image_id, "source": "block",
            "frame": "MOON_ME", "n_detected": rec.n_detected,
            "n_candidates": fix.get("n_candidates"), "n_inliers": int(len(rec.ids)),
            "stages": fix.get("stages", {}), "single_frame_status": fix.get("status"),
            "single_frame_estimate": rec.estimate}
    row = outcome.record_row(record_index)
    if row is None:
        v = outcome.verdict(record_index)
        reason = v.reason if v is not None else "not in the block"
        base.update({"status": "no_fix", "reason": f"block: {reason}",
                     "isolation": None if v is None else {
                         "test": v.test, "statistic": _finite(v.statistic),
                         "p_value": _finite(v.p_value), "distance_km": _finite(v.distance_km),
                         "alpha": outcome.alpha}})
        return base
    res = outcome.result
    fit = res.fit
    R, C, P = fit.R[row], fit.C[row], fit.position_cov(row)
    lat, lon, h = xyz_to_latlon(C)
    unit = float(fix.get("seed_unit_radius_km") or rec.cat_config.get("seed_unit_radius_km")
                 or 1738.1)
    A = _axes_of(outcome, record_index)
    k = res.kept[row]
    n_ties = int(np.sum(res.ties.frame == row)) if res.ties is not None else 0
    tie_rms = (float(np.sqrt(np.mean(np.sum(fit.tie_residual_px[res.ties.frame == row] ** 2,
                                            axis=1)))) if n_ties else None)
    gsd = fix.get("gsd_nadir_km")
    sig = np.sqrt(np.diag(P))
    base.update({
        "status": "fixed", "position_km": _m(C), "position_cov_km2": _m(P),
        "cam_from_world_rotation": _m(R), "latitude_deg": float(lat),
        "longitude_deg": float(lon), "altitude_km": float(h),
        "seed_xi_eta_zeta": _m(xyz_to_seed(C, unit_radius_km=unit)),
        "reprojection_rms_px": float(fit.rms_px[row]),
        "reprojection_note": "the craters' residuals after their block offsets, px",
        "attitude_cov_rad2": _m(fit.attitude_cov(row)),
        "attitude_parameterisation": "R = Exp(phi) R_est, phi in the camera frame (rad)",
        "position_sigma_km": _m(sig),
        "gsd_nadir_km": gsd,
        "n_ties": n_ties, "tie_rms_px": tie_rms,
        "residuals_p_value": res.residual_p.get(k),
        "single_frame": {"position_km": _m(rec.C0), "position_cov_km2": _m(rec.P0),
                         "moved_km": float(np.linalg.norm(C - rec.C0))},
        "block": {"frames": [outcome.records[outcome.usable[j]].image_id for j in res.kept],
                  "n_craters": int(sum(len(f) for f in fit.crater_normalised)),
                  "n_shared_craters": fit.n_shared, "variance_factor": fit.variance_factor,
                  "regional_offset_km": _m(fit.regional_km),
                  "regional_cov_km2": _m(fit.regional_cov_km2)}})
    if A is not None:
        s_orbit = np.sqrt(np.diag(A @ P @ A.T))
        base["position_sigma_orbit_km"] = {"along": float(s_orbit[0]),
                                           "cross": float(s_orbit[1]),
                                           "radial": float(s_orbit[2])}
        if gsd:
            base["position_sigma_orbit_gsd"] = {k2: v / float(gsd) for k2, v in
                                                base["position_sigma_orbit_km"].items()}
    return base


def _regional_enu(X, fit) -> dict:
    """The regional offset and its sigmas on the east, north and up of the craters' centroid."""
    if not len(X):
        return {}
    E = enu_axes(np.mean(X, axis=0, keepdims=True))[0]
    return {"regional_offset_enu_km": _m(E @ fit.regional_km),
            "regional_sigma_enu_km": _m(np.sqrt(np.maximum(np.diag(
                E @ fit.regional_cov_km2 @ E.T), 0.0)))}


def block_summary(outcome, fixes: dict) -> dict:
    """The ``block.json`` document."""
    res = outcome.result
    fit = res.fit if res is not None else None
    frames = []
    for rec in outcome.records:
        f = fixes[rec.image_id]
        frames.append({"image_id": rec.image_id, "time_s": rec.time_s,
                       "status": f["status"], "reason": f.get("reason"),
                       "single_frame_status": rec.fix.get("status"),
                       "position_sigma_km": f.get("position_sigma_km"),
                       "moved_km": (f.get("single_frame") or {}).get("moved_km"),
                       "n_inliers": f.get("n_inliers"), "n_ties": f.get("n_ties")})
    doc = {"schema": BLOCK_SCHEMA, "n_frames": len(outcome.records),
           "n_fixed": sum(f["status"] == "fixed" for f in fixes.values()),
           "frames": frames, "n_craters": int(len(outcome.crater_ids)),
           "pairs": [dict(s, a=outcome.records[s["a"]].image_id,
                          b=outcome.records[s["b"]].image_id) for s in outcome.tie_summary],
           "alpha": outcome.alpha,
           "options": {k: getattr(outcome.options, k) for k in
                       outcome.options.__dataclass_fields__},
           "tie_options": {k: getattr(outcome.tie_options, k) for k in
                           outcome.tie_options.__dataclass_fields__}}
    if fit is not None:
        doc.update({"n_shared_craters": fit.n_shared,
                    "n_ties": int(len(res.ties)) if res.ties is not None else 0,
                    "tie_sigma_px": _finite(res.tie_sigma_px), "chi2": fit.chi2,
                    "dof": fit.dof,
                    "variance_factor": fit.variance_factor,
                    "regional_offset_km": _m(fit.regional_km),
                    "regional_cov_km2": _m(fit.regional_cov_km2),
                    **_regional_enu(outcome.craters.X, fit),
                    "orbit_residual_km": _m(fit.orbit_residual_km), "success": fit.success})
    return doc


def control_points(outcome):
    """The block's control network points: craters and tie points.

    Returns
    -------
    points : list of pipeline.io.isis_cnet.ControlPoint
    missing : list of str
        Image ids in the block without an ISIS serial number (their measures are left out).
    """
    from pipeline.io.isis_cnet import ControlPoint, Measure

    res = outcome.result
    if res is None or res.fit is None:
        return [], []
    fit = res.fit
    tab = outcome.craters
    E = enu_axes(tab.X) if len(tab.X) else np.zeros((0, 3, 3))
    reg = fit.regional_cov_km2
    points: dict[str, ControlPoint] = {}
    missing = []
    for row, k in enumerate(res.kept):
        rec = outcome.records[outcome.usable[k]]
        if not rec.serial:
            missing.append(rec.image_id)
            continue
        crow = outcome.crater_rows[k]
        for n, c in enumerate(crow):
            cid = str(outcome.crater_ids[c])
            if cid not in points:
                s = np.array([tab.sigma_xy_km[c], tab.sigma_xy_km[c], tab.sigma_h_km[c]])
                cov = (E[c].T * s ** 2) @ E[c] + reg
                points[cid] = ControlPoint(cid, tab.X[c] * 1000.0, (cov + cov.T) / 2 * 1e6)
            u, v = rec.uv[n] + 0.5
            points[cid].measures.append(Measure(rec.serial, float(u), float(v),
                                                float(rec.sigma_px[n]),
                                                float(rec.sigma_px[n]), rec.stamp))
        if res.ties is not None:
            for j in np.flatnonzero(res.ties.frame == row):
                p = int(res.ties.point[j])
                pid = f"tie_{p:05d}"
                if pid not in points:
                    X0 = res.ties.X0[p]
                    up = X0 / np.linalg.norm(X0)
                    cov = (TIE_HORIZONTAL_SIGMA_KM ** 2 * (np.eye(3) - np.outer(up, up))
                           + res.ties.sigma_h_km ** 2 * np.outer(up, up))
                    points[pid] = ControlPoint(pid, X0 * 1000.0, cov * 1e6)
                u, v = res.ties.uv[j] + 0.5
                s = float(res.ties.sigma_px[j])
                points[pid].measures.append(Measure(rec.serial, float(u), float(v), s, s,
                                                    rec.stamp))
    return [p for p in points.values() if p.measures], missing


def write_block(out: Path, outcome) -> dict:
    """Write ``OUT/block/``: the fixes, ``block.json``, ``block_cnet.pvl``, ``report.html``.

    Returns
    -------
    dict
        ``block.json``'s document.
    """
    from pipeline import __version__
    from pipeline.block.report import block_report_html
    from pipeline.io.atomic import atomic_write
    from pipeline.io.isis_cnet import control_network_pvl
    from pipeline.io.sidecar import write_json_atomic
    from pipeline.io.stagefiles import write_fix

    fixes = {r.image_id: block_fix(outcome, i) for i, r in enumerate(outcome.records)}
    doc = block_summary(outcome, fixes)
    points, missing = control_points(outcome)
    text = None
    if points:
        created = max(m.date_time for p in points for m in p.measures) or "2000-01-01T00:00:00"
        text = control_network_pvl(
            points, network_id="selenofix_block", created=created,
            chooser=f"selenofix {__version__}", source_file="catalogue",
            description=f"block of {doc['n_fixed']} frame(s): catalogue craters and tie points")
        doc["control_network"] = {"file": "block_cnet.pvl", "points": len(points),
                                  "measures": sum(len(p.measures) for p in points),
                                  "frames_without_serial": missing}
    else:
        doc["control_network"] = {"file": None, "frames_without_serial": missing}
    report = block_report_html(outcome, fixes, doc)
    # everything is computed before the first file is written: no partial block
    out.mkdir(parents=True, exist_ok=True)
    if text is not None:
        with atomic_write(out / "block_cnet.pvl") as fh:
            fh.write(text)
    for image_id, fix in fixes.items():
        write_fix(out / f"{image_id}.fix.json", fix)
    write_json_atomic(out / "block.json", doc)
    with atomic_write(out / "report.html") as fh:
        fh.write(report)
    return doc
