"""Regional offsets between the catalogue's sources, and the LROC offset under the Apollo frames.

For every crater of ``data/catalogue/unified.parquet`` that merges an LROC 5-20 km member
with a member of another source (IAU 2015, Salamuniccar, Head 2010, Wang 2022), the other
member's position minus the LROC member's, east and north along the surface (km), is
summarised:

* over the whole catalogue and by 30 deg band of longitude (median, and the mean with its
  standard error);
* inside the region of the four Apollo 15 sample frames (their WAC-reference footprints,
  grown by 3 deg).

Then, for the same frames, the detections of stage ``detect`` are matched to the catalogue
craters projected with the WAC-reference pose (``sample_images/*.wac_reference.json``) and
the offsets (detected minus projected, px) are split by the source of the crater's position:
along and across the direction towards the Sun in the image. Last, the four fixes (sidecar
priors, sigma cap lifted) are rerun with the catalogue rows whose position comes from LROC,
inside that region, moved by the IAU 2015 minus LROC offset measured there. Writes
``bench/results/catalogue_regional_offsets.json``; docs/real-frames.md, "The shared offset".
About 1 min.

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

from pipeline.camera import camera_from_sidecar, intersect_sphere, rays_world  # noqa: E402
from pipeline.catalogue import load_catalogue  # noqa: E402
from pipeline.crater_detection import match_craters  # noqa: E402
from pipeline.selenography import R_MOON_KM, xyz_to_latlon  # noqa: E402

FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
OTHERS = ("iau2015", "salamuniccar", "head2010", "wang2022")


def member_offsets(cat) -> dict[str, np.ndarray]:
    """Per other source: rows (lat, lon, east km, north km) of its member minus the LROC one."""
    out = {s: [] for s in OTHERS}
    for members in cat.column("members"):
        by = {m["source"]: m for m in members}
        ref = by.get("lroc")
        if ref is None:
            continue
        for s in OTHERS:
            m = by.get(s)
            if m is None:
                continue
            dlon = (m["lon_deg"] - ref["lon_deg"] + 180.0) % 360.0 - 180.0
            east = np.radians(dlon) * np.cos(np.radians(ref["lat_deg"])) * R_MOON_KM
            north = np.radians(m["lat_deg"] - ref["lat_deg"]) * R_MOON_KM
            out[s].append((ref["lat_deg"], ref["lon_deg"], east, north))
    return {s: np.array(v).reshape(-1, 4) for s, v in out.items()}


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

    from pipeline.cli import main as cli_main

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


def shifted_fixes(cat_path: Path, east_km: float, north_km: float, region, tmp: Path) -> dict:
    """The four frames' fixes (sidecar priors, sigma cap lifted) with the catalogue rows whose
    position comes from LROC, inside ``region``, moved by (east, north) km; against the WAC
    reference, in the orbit's axes (along-track: the SPICE baseline 0297 -> 0298)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from scipy.spatial.transform import Rotation

    from pipeline.cli import main as cli_main
    from pipeline.selenography import latlon_to_xyz

    t = pq.read_table(cat_path)
    src = np.array(t.column("source").to_pylist(), dtype=object)
    lat = t.column("lat_deg").to_numpy().copy()
    lon = t.column("lon_deg").to_numpy().copy()
    la0, la1, lo0, lo1 = region
    m = (src == "lroc") & (lat >= la0) & (lat <= la1) & (lon >= lo0) & (lon <= lo1)
    lat[m] += np.degrees(north_km / R_MOON_KM)
    lon[m] += np.degrees(east_km / (R_MOON_KM * np.cos(np.radians(lat[m]))))
    X = latlon_to_xyz(lat, lon, t.column("h_km").to_numpy().astype(float))
    cols = {n: t.column(n) for n in t.column_names}
    cols.update(lat_deg=pa.array(lat), lon_deg=pa.array(lon),
                **{n: pa.array(X[:, k].astype(np.float32))
                   for k, n in enumerate(("x_km", "y_km", "z_km"))})
    path = tmp / "shifted.parquet"
    pq.write_table(pa.table(cols, schema=t.schema), path)
    base = pose_of("AS15-M-0298", "truth").center_km - pose_of("AS15-M-0297", "truth").center_km
    out = {"n_rows_moved": int(m.sum()), "east_km": east_km, "north_km": north_km, "frames": {}}
    for variant, extra in {"catalogue": [], "lroc_moved": ["--set", f"catalogue.path={path}"]
                           }.items():
        for iid in FRAMES:
            cli_main(["run", str(REPO / "sample_images" / f"{iid}.png"), "--out",
                      str(tmp / variant), "--to", "resect", "--no-report", "--quiet", "--set",
                      "resect.max_position_sigma_gsd=1000", *extra])
            f = json.loads((_latest(tmp / variant / iid / "04_resect") / "fix.json").read_text())
            ref = pose_of(iid, "wac_reference")
            up = ref.center_km / np.linalg.norm(ref.center_km)
            al = base - (base @ up) * up
            al /= np.linalg.norm(al)
            dC = np.array(f["position_km"]) - ref.center_km
            cov = np.array(f["position_cov_km2"])
            att = Rotation.from_matrix(np.array(f["cam_from_world_rotation"]) @ ref.R.T)
            out["frames"].setdefault(iid, {})[variant] = {
                "n_inliers": f["n_inliers"], "km": float(np.linalg.norm(dC)),
                "deg": float(np.degrees(np.linalg.norm(att.as_rotvec()))),
                "mahalanobis": float(np.sqrt(dC @ np.linalg.solve(cov, dC))),
                "along_cross_radial_km": [float(dC @ al), float(dC @ np.cross(up, al)),
                                          float(dC @ up)]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path,
                    default=REPO / "bench/results/catalogue_regional_offsets.json")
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
    with tempfile.TemporaryDirectory(prefix="cat_offsets_") as tmp:
        res["detections_vs_wac_reference"] = detection_offsets(cat, Path(tmp))
        iau = res["sources"]["iau2015"]["frames_region"]
        res["fixes_with_lroc_moved"] = shifted_fixes(
            REPO / "data/catalogue/unified.parquet", iau["east_mean_km"], iau["north_mean_km"],
            (la0, la1, lo0, lo1), Path(tmp))
    a.out.write_text(json.dumps(res, indent=1) + "\n")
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
    for s, v in res["detections_vs_wac_reference"].items():
        print(f"detections on the frames, position from {s}: n {v['n']}, along the Sun "
              f"{v['along_sun_mean_px']:+.2f} +- {v['along_sun_mean_se_px']:.2f} px (mean), "
              f"across {v['across_median_px']:+.2f} px (median)")
    sh = res["fixes_with_lroc_moved"]
    print(f"fixes with the {sh['n_rows_moved']} LROC rows of the region moved by "
          f"{sh['east_km']:+.2f} km east, {sh['north_km']:+.2f} km north (IAU - LROC there):")
    for iid, v in sh["frames"].items():
        a, b = v["catalogue"], v["lroc_moved"]
        print(f"  {iid}: {a['km']:.2f} km, {a['deg']:.3f} deg (m {a['mahalanobis']:.1f}, along "
              f"{a['along_cross_radial_km'][0]:+.2f}) -> {b['km']:.2f} km, {b['deg']:.3f} deg "
              f"(m {b['mahalanobis']:.1f}, along {b['along_cross_radial_km'][0]:+.2f}, across "
              f"{b['along_cross_radial_km'][1]:+.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
