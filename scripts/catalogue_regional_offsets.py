"""Regional offsets between the catalogue's sources; the LROC correction and its checks.

For every crater of ``data/catalogue/unified.parquet`` that merges an LROC 5-20 km member
with a member of another source (IAU 2015, Salamuniccar, Head 2010, Wang 2022), the other
member's position minus the LROC member's (the members keep the source files' own
positions, before the catalogue's regional correction), east and north along the surface
(km), is summarised:

* over the whole catalogue and by 30 deg band of longitude (median, and the mean with its
  standard error);
* inside the region of the four Apollo 15 sample frames (their WAC-reference footprints,
  grown by 3 deg).

Then three checks of the correction that ``catalogue build`` applies to the LROC positions
(``pipeline.catalogue.regional_offsets``):

1. *held-out sources*: the field fitted from one set of reference sources (IAU alone;
   Salamuniccar and Wang) and applied to the LROC members, against the other set: the
   offsets by band and their weighted RMS, before and after;
2. *detections*: the detections of stage ``detect`` on the four frames, matched to the
   catalogue craters projected with the WAC-reference pose
   (``sample_images/*.wac_reference.json``), the offsets (detected minus projected, px)
   split by the source of the crater's position, along and across the direction towards the
   Sun, with the shipped (corrected) catalogue and with the LROC rows put back at the LROC
   file's positions;
3. *fixes*: the four frames' fixes (sidecar priors, sigma cap lifted) with both catalogues,
   against the WAC reference, in the orbit's axes.

Writes ``bench/results/catalogue_regional_offsets.json`` and the figure
``docs/img/lroc_regional_correction.png``; docs/catalogue.md and
docs/real-frames.md, "The shared offset". About 2 min.

    python scripts/catalogue_regional_offsets.py [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_detect import project_craters  # noqa: E402
from bench_fix import _latest  # noqa: E402
from bench_real_reference import sample_pose as pose_of  # noqa: E402

from pipeline.catalogue.catalogue import load_catalogue  # noqa: E402
from pipeline.detect.crater_detection import match_craters  # noqa: E402
from pipeline.geometry.camera import camera_from_sidecar, intersect_sphere, rays_world  # noqa: E402
from pipeline.geometry.selenography import xyz_to_latlon  # noqa: E402

FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
OTHERS = ("iau2015", "salamuniccar", "head2010", "wang2022")


def member_offsets(cat) -> dict[str, np.ndarray]:
    """Per other source: rows (lat, lon, east km, north km) of its member minus the LROC one."""
    from pipeline.catalogue.regional_offsets import east_north_km

    pairs = {s: [] for s in OTHERS}  # (LROC lat, lon, other lat, lon)
    for members in cat.column("members"):
        by = {m["source"]: m for m in members}
        ref = by.get("lroc")
        if ref is None:
            continue
        for s in OTHERS:
            if s in by:
                pairs[s].append((ref["lat_deg"], ref["lon_deg"], by[s]["lat_deg"],
                                 by[s]["lon_deg"]))
    out = {}
    for s, v in pairs.items():
        a = np.array(v, dtype=float).reshape(-1, 4)
        out[s] = np.c_[a[:, :2], east_north_km(*a.T)]
    return out


def summary(rows: np.ndarray) -> dict:
    if len(rows) == 0:
        return {"n": 0}
    e, n = rows[:, 2], rows[:, 3]
    se = np.sqrt(len(rows))
    return {"n": int(len(rows)), "east_median_km": float(np.median(e)),
            "north_median_km": float(np.median(n)), "east_mean_km": float(e.mean()),
            "east_mean_se_km": float(e.std() / se), "north_mean_km": float(n.mean()),
            "north_mean_se_km": float(n.std() / se)}


def frames_region(pad_deg: float = 3.0) -> tuple[float, float, float, float]:
    """(lat_lo, lat_hi, lon_lo, lon_hi) of the sample frames' footprints, grown."""
    lat, lon = [], []
    for iid in FRAMES:
        side = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
        cam = camera_from_sidecar(side["camera"])
        uv = np.array([[0.0, 0.0], [cam.width, 0.0], [0.0, cam.height], [cam.width, cam.height]])
        la, lo, _ = xyz_to_latlon(intersect_sphere(*rays_world(cam, pose_of(iid, "wac_reference"),
                                                              uv)))
        lat += list(la)
        lon += list(lo)
    return min(lat) - pad_deg, max(lat) + pad_deg, min(lon) - pad_deg, max(lon) + pad_deg


def detection_offsets(cat, tmp: Path) -> dict:
    """Detected minus WAC-reference-projected centres on the sample frames, by source (px)."""
    import csv

    from pipeline.cli.main import main as cli_main

    src = np.asarray(cat.column("source"), dtype=object)
    rows = {}
    for iid in FRAMES:
        cli_main(["run", str(REPO / "sample_images" / f"{iid}.png"), "--out", str(tmp),
                  "--to", "detect", "--no-report", "--quiet"])
        cor, det = _latest(tmp / iid / "01_correct"), _latest(tmp / iid / "02_detect")
        az = np.radians(json.loads((cor / "mapping.json").read_text())["sun_azimuth_deg"])
        with open(det / "craters.csv") as fh:
            dr = list(csv.DictReader(fh))
        uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in dr]).reshape(-1, 2)
        dpx = np.array([float(r["diameter_px"]) for r in dr])
        side = json.loads((REPO / "sample_images" / f"{iid}.json").read_text())
        cam, pose = camera_from_sidecar(side["camera"]), pose_of(iid, "wac_reference")
        idx = cat.within_footprint(camera=cam, pose=pose)
        pr = project_craters(cam, pose, cat.xyz_km[idx], cat.column("diameter_km")[idx])
        t_uv, t_d = np.c_[pr["u_px"], pr["v_px"]], pr["diameter_px"]
        p = match_craters(uv, dpx, t_uv, t_d)
        s = np.array([np.cos(az), np.sin(az)])
        off = uv[p[:, 0]] - t_uv[p[:, 1]]
        for k in range(len(p)):
            rows.setdefault(str(src[idx][p[k, 1]]), []).append(
                (float(off[k] @ s), float(off[k] @ np.array([-s[1], s[0]]))))
    out = {}
    for s, v in rows.items():
        a = np.array(v)
        out[s] = {"n": int(len(a)), "along_sun_median_px": float(np.median(a[:, 0])),
                  "along_sun_mean_px": float(a[:, 0].mean()),
                  "along_sun_mean_se_px": float(a[:, 0].std() / np.sqrt(len(a))),
                  "across_median_px": float(np.median(a[:, 1]))}
    return out


def uncorrected_catalogue(cat_path: Path, out: Path) -> tuple[Path, int]:
    """Write the catalogue with the rows whose position comes from LROC put back at the LROC
    file's own position (their LROC member); return the file and the number of rows moved."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pipeline.geometry.selenography import latlon_to_xyz

    t = pq.read_table(cat_path)
    src = np.array(t.column("source").to_pylist(), dtype=object)
    lat = t.column("lat_deg").to_numpy().copy()
    lon = t.column("lon_deg").to_numpy().copy()
    members = t.column("members").to_pylist()
    idx = np.flatnonzero(src == "lroc")
    for i in idx:
        m = next(m for m in members[i] if m["source"] == "lroc")
        lat[i], lon[i] = m["lat_deg"], m["lon_deg"]
    X = latlon_to_xyz(lat, lon, t.column("h_km").to_numpy().astype(float))
    cols = {n: t.column(n) for n in t.column_names}
    zero = pa.array(np.zeros(len(lat), np.float32))
    cols.update(lat_deg=pa.array(lat), lon_deg=pa.array(lon), shift_east_km=zero,
                shift_north_km=zero,
                **{n: pa.array(X[:, k].astype(np.float32))
                   for k, n in enumerate(("x_km", "y_km", "z_km"))})
    pq.write_table(pa.table(cols, schema=t.schema), out)
    return out, int(idx.size)


def fixes(catalogues: dict[str, Path], tmp: Path) -> dict:
    """The four frames' fixes (sidecar priors, sigma cap lifted) with each catalogue, against
    the WAC reference, in the orbit's axes (along-track: the SPICE baseline 0297 -> 0298)."""
    from scipy.spatial.transform import Rotation

    from pipeline.cli.main import main as cli_main

    base = pose_of("AS15-M-0298", "truth").center_km - pose_of("AS15-M-0297", "truth").center_km
    out = {}
    for variant, path in catalogues.items():
        for iid in FRAMES:
            cli_main(["run", str(REPO / "sample_images" / f"{iid}.png"), "--out",
                      str(tmp / variant), "--to", "resect", "--no-report", "--quiet", "--set",
                      "resect.max_position_sigma_gsd=1000", "--set", f"catalogue.path={path}"])
            f = json.loads((_latest(tmp / variant / iid / "04_resect") / "fix.json").read_text())
            ref = pose_of(iid, "wac_reference")
            up = ref.center_km / np.linalg.norm(ref.center_km)
            al = base - (base @ up) * up
            al /= np.linalg.norm(al)
            dC = np.array(f["position_km"]) - ref.center_km
            cov = np.array(f["position_cov_km2"])
            att = Rotation.from_matrix(np.array(f["cam_from_world_rotation"]) @ ref.R.T)
            out.setdefault(iid, {})[variant] = {
                "n_inliers": f["n_inliers"], "km": float(np.linalg.norm(dC)),
                "deg": float(np.degrees(np.linalg.norm(att.as_rotvec()))),
                "mahalanobis": float(np.sqrt(dC @ np.linalg.solve(cov, dC))),
                "along_cross_radial_km": [float(dC @ al), float(dC @ np.cross(up, al)),
                                          float(dC @ up)]}
    return out


def held_out_sources(cat) -> dict:
    """The LROC field fitted from some reference sources, checked against the others."""
    from pipeline.catalogue import build as cb

    ent = {"lat_deg": [], "lon_deg": [], "diameter_km": []}
    src, labels = [], []
    for g, members in enumerate(cat.column("members")):
        if not any(m["source"] == "lroc" for m in members):
            continue
        for m in members:
            for k in ent:
                ent[k].append(m[k])
            src.append(m["source"])
            labels.append(g)
    ent = {k: np.array(v, dtype=float) for k, v in ent.items()}
    src, labels = np.array(src), np.unique(np.array(labels), return_inverse=True)[1]
    out = {}
    for fit_refs, test_refs in ((("iau2015",), ("salamuniccar", "wang2022")),
                                (("salamuniccar", "wang2022"), ("iau2015",))):
        fld, info = cb.source_offset_field(ent, src, labels, "lroc", list(fit_refs))
        res = {"fit": list(fit_refs), "model": info["model"], "test": {}}
        for r in test_refs:
            t, _, y, dmean = cb.shared_offsets(ent, src, labels, "lroc", r)
            f, _ = fld(ent["lat_deg"][t], ent["lon_deg"][t])
            sig = cb.pair_sigma_rel(y, dmean) * dmean
            good = np.sum((y / sig[:, None]) ** 2, axis=1) < 13.8  # chi2(2) at 1e-3
            lon = ent["lon_deg"][t]
            bands = {}
            for b in range(-180, 180, 30):
                m = good & (lon >= b) & (lon < b + 30)
                if m.sum() >= 10:
                    bands[f"{b}..{b + 30}"] = {
                        "n": int(m.sum()),
                        "east_median_before_km": float(np.median(y[m, 0])),
                        "east_median_after_km": float(np.median(y[m, 0] - f[m, 0])),
                        "north_median_before_km": float(np.median(y[m, 1])),
                        "north_median_after_km": float(np.median(y[m, 1] - f[m, 1]))}
            w = 1.0 / sig[good] ** 2
            res["test"][r] = {
                "n": int(good.sum()),
                "weighted_rms_before_km": float(np.sqrt(np.sum(w[:, None] * y[good] ** 2)
                                                        / (2 * w.sum()))),
                "weighted_rms_after_km": float(np.sqrt(
                    np.sum(w[:, None] * (y[good] - f[good]) ** 2) / (2 * w.sum()))),
                "by_longitude": bands}
        out["fit_" + "+".join(fit_refs)] = res
    return out


def iau_minus_lroc(cat):
    """For the rows whose position comes from LROC and that have an IAU 2015 member: the row
    indices (M,), and the IAU member's position minus the LROC file's and minus the row's
    (corrected) one, (M, 2) km east and north each."""
    from pipeline.catalogue.regional_offsets import east_north_km

    mt = cat.members_table()
    row = mt.column("row").to_numpy()
    ms = np.asarray(mt.column("source").to_pylist(), dtype=object)
    mlat, mlon = mt.column("lat_deg").to_numpy(), mt.column("lon_deg").to_numpy()
    lroc_rows = cat.column("source") == "lroc"
    own = (ms == "lroc") & lroc_rows[row]
    iau = (ms == "iau2015") & lroc_rows[row]
    both, i_own, i_iau = np.intersect1d(row[own], row[iau], return_indices=True)
    ia_lat, ia_lon = mlat[iau][i_iau], mlon[iau][i_iau]
    before = east_north_km(mlat[own][i_own], mlon[own][i_own], ia_lat, ia_lon)
    after = east_north_km(cat.column("lat_deg")[both], cat.column("lon_deg")[both], ia_lat,
                          ia_lon)
    return both, before, after


def plot_correction(cat, region, path: Path) -> Path:
    """Figure: the LROC shift east over the Moon, and IAU minus LROC by band before/after."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    src = cat.column("source")
    m = src == "lroc"
    lat, lon = cat.column("lat_deg"), cat.column("lon_deg")
    shift = cat.column("shift_east_km")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    sc = a1.scatter(lon[m], lat[m], c=shift[m], s=1.5, cmap="RdBu_r", vmin=-0.4, vmax=0.4,
                    rasterized=True)
    la0, la1, lo0, lo1 = region
    a1.add_patch(plt.Rectangle((lo0, la0), lo1 - lo0, la1 - la0, fill=False, color="k", lw=1))
    a1.annotate("Apollo 15 frames", (lo0, la1 + 1), fontsize=7, ha="right")
    a1.set_xlim(-180, 180)
    a1.set_ylim(-62, 62)
    a1.set_xlabel("longitude, deg E")
    a1.set_ylabel("latitude, deg")
    a1.set_title("shift applied to each LROC 5-20 km crater, east (km)", fontsize=9)
    fig.colorbar(sc, ax=a1, shrink=0.85)
    row, before, after = iau_minus_lroc(cat)
    before, after = np.c_[lon[row], before], np.c_[lon[row], after]
    centres = np.arange(-175, 180, 10)
    for rows, name, mk in ((np.array(before), "LROC file", "o-"),
                           (np.array(after), "corrected", "s-")):
        med = [np.median(rows[(rows[:, 0] >= c - 5) & (rows[:, 0] < c + 5), 1])
               if np.sum((rows[:, 0] >= c - 5) & (rows[:, 0] < c + 5)) >= 8 else np.nan
               for c in centres]
        a2.plot(centres, med, mk, ms=3, label=name)
    a2.axhline(0, color="0.5", lw=0.8)
    a2.set_xlabel("longitude, deg E (10 deg bands, >= 8 craters)")
    a2.set_ylabel("IAU 2015 minus LROC, east (km, median)")
    a2.set_title(f"against the IAU gazetteer ({len(before)} shared craters)", fontsize=9)
    a2.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path,
                    default=REPO / "bench/results/catalogue_regional_offsets.json")
    ap.add_argument("--figure", type=Path,
                    default=REPO / "docs/img/lroc_regional_correction.png")
    a = ap.parse_args(argv)
    cat = load_catalogue()
    offs = member_offsets(cat)
    la0, la1, lo0, lo1 = frames_region()
    res = {"frames_region_deg": [la0, la1, lo0, lo1], "sources": {}}
    for s, rows in offs.items():
        bands = {}
        for b in range(-180, 180, 30):
            m = (rows[:, 1] >= b) & (rows[:, 1] < b + 30)
            bands[f"{b}..{b + 30}"] = summary(rows[m])
        inside = ((rows[:, 0] >= la0) & (rows[:, 0] <= la1) & (rows[:, 1] >= lo0)
                  & (rows[:, 1] <= lo1))
        res["sources"][s] = {"all": summary(rows), "by_longitude": bands,
                             "frames_region": summary(rows[inside])}
    res["correction"] = cat.metadata.get("regional_correction", {})
    shift = np.column_stack([cat.column("shift_east_km"), cat.column("shift_north_km")])
    rows = cat.column("source") == "lroc"
    la, lo = cat.column("lat_deg"), cat.column("lon_deg")
    inside = rows & (la >= la0) & (la <= la1) & (lo >= lo0) & (lo <= lo1)
    res["correction_in_frames_region"] = {
        "n_rows": int(inside.sum()), "east_mean_km": float(shift[inside, 0].mean()),
        "north_mean_km": float(shift[inside, 1].mean())}
    res["held_out_sources"] = held_out_sources(cat)
    with tempfile.TemporaryDirectory(prefix="cat_offsets_") as tmp:
        tmp = Path(tmp)
        raw_path, n_moved = uncorrected_catalogue(REPO / "data/catalogue/unified.parquet",
                                                  tmp / "uncorrected.parquet")
        res["detections_vs_wac_reference"] = {
            "corrected": detection_offsets(cat, tmp / "det"),
            "uncorrected": detection_offsets(load_catalogue(raw_path), tmp / "det")}
        res["fixes"] = {"n_lroc_rows_uncorrected": n_moved, "frames": fixes(
            {"uncorrected": raw_path, "corrected": REPO / "data/catalogue/unified.parquet"},
            tmp)}
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    plot_correction(cat, (la0, la1, lo0, lo1), a.figure)
    print(f"frames' region: lat {la0:.1f}..{la1:.1f}, lon {lo0:.1f}..{lo1:.1f}")
    for s, r in res["sources"].items():
        f, g = r["frames_region"], r["all"]
        if g["n"] == 0:
            continue
        txt = (f"{s} - lroc: all n {g['n']}, east {g['east_median_km']:+.3f} km, north "
               f"{g['north_median_km']:+.3f} km (medians)")
        if f["n"]:
            txt += (f"; frames' region n {f['n']}, east {f['east_mean_km']:+.2f} +- "
                    f"{f['east_mean_se_km']:.2f} km, north {f['north_mean_km']:+.2f} +- "
                    f"{f['north_mean_se_km']:.2f} km (means)")
        print(txt)
        for band, v in r["by_longitude"].items():
            if v["n"] >= 20:
                print(f"   lon {band:>10s}: n {v['n']:5d}, east {v['east_median_km']:+.3f} km, "
                      f"north {v['north_median_km']:+.3f} km")
    c = res["correction_in_frames_region"]
    print(f"correction of the {c['n_rows']} LROC rows of the frames' region: "
          f"{c['east_mean_km']:+.2f} km east, {c['north_mean_km']:+.2f} km north (mean)")
    for name, h in res["held_out_sources"].items():
        for r, v in h["test"].items():
            print(f"{name} -> {r}: n {v['n']}, weighted RMS {v['weighted_rms_before_km']:.3f} "
                  f"-> {v['weighted_rms_after_km']:.3f} km")
            for band, b in v["by_longitude"].items():
                print(f"   lon {band:>10s}: n {b['n']:4d}, east {b['east_median_before_km']:+.3f}"
                      f" -> {b['east_median_after_km']:+.3f}, north "
                      f"{b['north_median_before_km']:+.3f} -> {b['north_median_after_km']:+.3f}")
    for variant, d in res["detections_vs_wac_reference"].items():
        for s, v in d.items():
            print(f"detections ({variant}), position from {s}: n {v['n']}, along the Sun "
                  f"{v['along_sun_mean_px']:+.2f} +- {v['along_sun_mean_se_px']:.2f} px (mean), "
                  f"across {v['across_median_px']:+.2f} px (median)")
    print("fixes (sidecar priors, cap lifted) from the WAC reference, uncorrected -> corrected:")
    for iid, v in res["fixes"]["frames"].items():
        a, b = v["uncorrected"], v["corrected"]
        print(f"  {iid}: {a['km']:.2f} km, {a['deg']:.3f} deg (m {a['mahalanobis']:.1f}, along "
              f"{a['along_cross_radial_km'][0]:+.2f}) -> {b['km']:.2f} km, {b['deg']:.3f} deg "
              f"(m {b['mahalanobis']:.1f}, along {b['along_cross_radial_km'][0]:+.2f}, across "
              f"{b['along_cross_radial_km'][1]:+.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
