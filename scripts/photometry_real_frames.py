"""How much of a real frame's brightness the photometric models explain.

Two real data sets, each with the angles of every pixel known independently of our pipeline:

* the four Apollo 15 Metric sample frames (``sample_images/``), with incidence, emission and
  phase per pixel from their WAC-registered reference pose and the Sun
  (``pipeline.correct.correction.view_angles`` on the sphere), the frame cut into 64 px blocks and
  the median DN of each block taken;
* the LRO WAC colour framelets of ``../shared/data/images/lro_wac`` (EDR DN, 32 x 32 reduced,
  5 bands), with ISIS ``phocube``'s per-pixel phase and local (DEM-slope) emission and
  incidence angles; the flat field is not in the DN, so each column is divided by its median.

For each photometric model of :func:`pipeline.correct.photometry.reflectance` it fits
``log DN = a + k log r(i, e, g)`` and reports the correlation, the slope ``k`` (1 when the
DN are proportional to the model), the spread of ``log r`` the geometry predicts, and the
coefficient of variation of ``DN / r`` against that of the DN: a model that explains the
brightness lowers it. Writes ``bench/results/photometry_real.json`` and prints a table
(``docs/correct.md``, "The photometric models on real frames").

    python scripts/photometry_real_frames.py [--shared ../shared/data] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.correct import correction as corr  # noqa: E402
from pipeline.correct import photometry as ph  # noqa: E402
from pipeline.geometry.camera import camera_from_sidecar  # noqa: E402
from pipeline.io.imageio import read_image  # noqa: E402
from pipeline.io.sidecar import load_sidecar  # noqa: E402

MODELS = ("lambert", "lommel_seeliger", "lunar_lambert", "hapke")
FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
BLOCK_PX = 64
WAC_BANDS_NM = (415, 566, 604, 643, 689)


def explained(dn: np.ndarray, cos_i: np.ndarray, cos_e: np.ndarray, phase: np.ndarray, *,
              band_nm: int = 604) -> dict:
    """The fit of ``log dn`` on ``log r`` for each model (1-D arrays of the same length)."""
    out = {"n": int(dn.size), "cv_dn": float(np.std(dn) / np.mean(dn))}
    for model in MODELS:
        params = ph.wac_hapke_params(band_nm=band_nm) if model == "hapke" else None
        r = ph.reflectance(model, cos_i, cos_e, phase, hapke_params=params)
        x, y = np.log(r), np.log(dn)
        ratio = dn / r
        out[model] = {"corr": float(np.corrcoef(x, y)[0, 1]),
                      "slope": float(np.polyfit(x, y, 1)[0]),
                      "sd_log_r": float(np.std(x)),
                      "cv_dn_over_r": float(np.std(ratio) / np.mean(ratio))}
    return out


def apollo_frame(image_id: str) -> dict:
    sc = load_sidecar(REPO / "sample_images" / f"{image_id}.json")
    raw, _ = read_image(REPO / "sample_images" / f"{image_id}.png")
    ref = json.loads((REPO / "sample_images" / f"{image_id}.wac_reference.json").read_text())
    cam = camera_from_sidecar(sc.camera, path=sc.path)
    sun = np.asarray(sc.raw["sun"]["direction"], float)
    inc, emi, pha = corr.view_angles(raw.shape, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                                     rotation=ref["cam_from_world_rotation"],
                                     center_km=ref["position_km"],
                                     sun_direction=sun / np.linalg.norm(sun))
    h, w = raw.shape
    rows = []
    for i in range(BLOCK_PX // 2, h - BLOCK_PX, BLOCK_PX):
        for j in range(BLOCK_PX // 2, w - BLOCK_PX, BLOCK_PX):
            c = (i + BLOCK_PX // 2, j + BLOCK_PX // 2)
            rows.append((float(np.median(raw[i:i + BLOCK_PX, j:j + BLOCK_PX])),
                         inc[c], emi[c], pha[c]))
    a = np.array(rows)
    res = explained(a[:, 0], np.cos(np.radians(a[:, 1])), np.cos(np.radians(a[:, 2])), a[:, 3])
    res.update(incidence_deg=[float(a[:, 1].min()), float(a[:, 1].max())],
               emission_deg=[float(a[:, 2].min()), float(a[:, 2].max())],
               phase_deg=[float(a[:, 3].min()), float(a[:, 3].max())])
    return res


def wac_framelets(shared: Path) -> list[dict] | None:
    import rasterio

    folder = shared / "images" / "lro_wac"
    cube, back = folder / "M1181493219CE.vis.odd.reduced.cub", folder / "back.reduced.cub"
    if not cube.is_file() or not back.is_file():
        return None

    def read(path):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # no geotransform: a camera cube
            with rasterio.open(path) as src:
                a = src.read().astype(float)
        a[a < -1e30] = np.nan  # ISIS special pixels
        return a

    img, (phase, emission, incidence, _, _) = read(cube), read(back)
    out = []
    for band, nm in zip(img, WAC_BANDS_NM, strict=True):
        flat = band / np.nanmedian(band, axis=0)[None, :]
        ok = np.isfinite(flat)
        res = explained(flat[ok], np.cos(np.radians(incidence[ok])),
                        np.cos(np.radians(emission[ok])), phase[ok], band_nm=nm)
        res["band_nm"] = nm
        out.append(res)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" /
                    "photometry_real.json")
    args = ap.parse_args(argv)
    doc = {"apollo": {f: apollo_frame(f) for f in FRAMES}, "wac": wac_framelets(args.shared),
           "block_px": BLOCK_PX}
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{'data':<14} {'model':<16} {'corr':>6} {'slope':>6} {'sd log r':>8} "
          f"{'cv DN':>6} {'cv DN/r':>8}")
    sets = list(doc["apollo"].items()) + [(f"WAC {w['band_nm']} nm", w)
                                          for w in (doc["wac"] or [])]
    for name, res in sets:
        for model in MODELS:
            m = res[model]
            print(f"{name:<14} {model:<16} {m['corr']:6.2f} {m['slope']:6.2f} "
                  f"{m['sd_log_r']:8.3f} {res['cv_dn']:6.3f} {m['cv_dn_over_r']:8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
