"""The block adjustment measured: simulated strips with a known regional catalogue error, and
the four real Apollo 15 sample frames against their WAC-registered references.

Simulated (``pipeline.block.synthetic``): strips of 3, 4, 6 and 10 frames, ``--seeds`` each
(seeds 1000 + n: none was used while the model was made), the catalogue error independent per
crater plus one regional offset drawn per strip (0.25 km east and north, 0.05 km up). Per
frame: the single-frame fix (the crater offsets marginalised, no regional part: stage
``resect``'s model) and the block's joint fix, each against the truth: error (km), NEES
(3 dof), wrong (Mahalanobis > 5). Then the same strips with one foreign frame (its image 8 km
across the track, its time in the strip): isolated or not, and how far the others' fixes
lie from those of the block without it.

Real: ``selenofix run`` on AS15-M-0295..0298 with the sigma cap lifted, ``selenofix block``,
each frame's single-frame and joint fix against the WAC reference (distance, attitude,
Mahalanobis under the fix's covariance, along/cross/radial), and the orthos of consecutive
frames (``pipeline.geometry.ortho``, LDEM_4, 176 m cells) with the joint fixes, shift in
their overlap by phase correlation (``overlap_shift``), as docs/real-frames.md does for the
single-frame fixes.

    python bench/bench_block.py --out bench/results/block.json        # about 10 min
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.block.outputs import orbit_axes  # noqa: E402
from pipeline.block.solve import solve_block, subset_ties  # noqa: E402
from pipeline.block.synthetic import synthetic_strip  # noqa: E402
from pipeline.cli.main import main as cli  # noqa: E402

FRAMES = ("AS15-M-0295", "AS15-M-0296", "AS15-M-0297", "AS15-M-0298")
CELL_M = 176.0


def _nees(e, P) -> float:
    return float(e @ np.linalg.solve(P, e))


def simulated(sizes, seeds: int) -> dict:
    """NEES, errors and wrong fixes on simulated strips, clean and with a foreign frame."""
    out = {}
    for F in sizes:
        rows = {"single_err_km": [], "block_err_km": [], "single_nees": [], "block_nees": [],
                "block_sigma_km": [], "regional_true_km": []}
        foreign = {"isolated_right": 0, "isolated_wrong": 0, "strips": 0,
                   "others_moved_km": [], "others_nees": []}
        t0 = time.perf_counter()
        for n in range(seeds):
            seed = 1000 + 17 * F + n
            s = synthetic_strip(seed, n_frames=F)
            r = solve_block(s.frames, s.craters, P_single=s.single_cov, ties=s.ties)
            for i in range(F):
                row = r.row_of(i)
                e1 = s.frames[i].C0 - s.C_true[i]
                rows["single_err_km"].append(float(np.linalg.norm(e1)))
                rows["single_nees"].append(_nees(e1, s.single_cov[i]))
                if row is None:
                    rows["block_err_km"].append(float("nan"))
                    rows["block_nees"].append(float("nan"))
                    continue
                e = r.fit.C[row] - s.C_true[i]
                rows["block_err_km"].append(float(np.linalg.norm(e)))
                rows["block_nees"].append(_nees(e, r.fit.position_cov(row)))
                rows["block_sigma_km"].append(float(np.sqrt(np.max(np.diag(
                    r.fit.position_cov(row))))))
            rows["regional_true_km"].append(float(np.linalg.norm(s.regional_true_km)))
            rows.setdefault("isolated_clean", 0)
            rows["isolated_clean"] += len(r.isolated)
            # the same strip with a foreign frame in the middle
            k = F // 2
            sf = synthetic_strip(seed, n_frames=F, foreign=k)
            rf = solve_block(sf.frames, sf.craters, P_single=sf.single_cov, ties=sf.ties)
            foreign["strips"] += 1
            iso = {v.index for v in rf.isolated}
            if rf.fit is None:
                foreign["all_left_out"] = foreign.get("all_left_out", 0) + 1
            else:
                foreign["isolated_right"] += int(k in iso)
                foreign["isolated_wrong"] += len(iso - {k})
            # another image (300 km across): the overlap test
            so = synthetic_strip(seed, n_frames=F, foreign=k, foreign_km=300.0)
            ro = solve_block(so.frames, so.craters, P_single=so.single_cov, ties=so.ties)
            foreign["other_image_isolated"] = (foreign.get("other_image_isolated", 0)
                                               + int([v.index for v in ro.isolated] == [k]))
            rest = [i for i in range(F) if i != k]
            sub = [sf.frames[i] for i in rest]
            alone = solve_block(sub, sf.craters, P_single=sf.single_cov[rest],
                                ties=subset_ties(sf.ties, rest))
            for n_i, i in enumerate(rest):
                row = rf.row_of(i) if rf.fit is not None else None
                a_row = alone.row_of(n_i) if alone.fit is not None else None
                if row is None or a_row is None:
                    continue
                foreign["others_moved_km"].append(float(np.linalg.norm(
                    rf.fit.C[row] - alone.fit.C[a_row])))
                e = rf.fit.C[row] - sf.C_true[i]
                foreign["others_nees"].append(_nees(e, rf.fit.position_cov(row)))
        be = np.array(rows["block_err_km"])
        bn = np.array(rows["block_nees"])
        res = {
            "frames": F, "strips": seeds, "time_s": time.perf_counter() - t0,
            "single_err_km_mean": float(np.mean(rows["single_err_km"])),
            "block_err_km_mean": float(np.nanmean(be)),
            "single_nees_mean": float(np.mean(rows["single_nees"])),
            "block_nees_mean": float(np.nanmean(bn)),
            "block_nees_median": float(np.nanmedian(bn)),
            "block_wrong_5sigma": int(np.sum(np.sqrt(bn[np.isfinite(bn)]) > 5)),
            "single_wrong_5sigma": int(np.sum(np.sqrt(rows["single_nees"]) > 5)),
            "block_sigma_km_median": float(np.median(rows["block_sigma_km"])),
            "block_better_than_single": float(np.mean(be < np.array(rows["single_err_km"]))),
            "isolated_in_clean_strips": rows["isolated_clean"],
            "foreign": {"strips": foreign["strips"],
                        "isolated": foreign["isolated_right"],
                        "good_frames_isolated": foreign["isolated_wrong"],
                        "all_left_out": foreign.get("all_left_out", 0),
                        "other_image_isolated": foreign.get("other_image_isolated", 0),
                        "others_moved_km_max": float(np.max(foreign["others_moved_km"]))
                        if foreign["others_moved_km"] else None,
                        "others_nees_mean": float(np.mean(foreign["others_nees"]))
                        if foreign["others_nees"] else None}}
        print(f"F={F}: single {res['single_err_km_mean']:.3f} km (NEES "
              f"{res['single_nees_mean']:.1f}), block {res['block_err_km_mean']:.3f} km (NEES "
              f"{res['block_nees_mean']:.2f}), wrong {res['block_wrong_5sigma']}; foreign "
              f"isolated {foreign['isolated_right']}/{foreign['strips']}, good isolated "
              f"{foreign['isolated_wrong']}, all left out {foreign.get('all_left_out', 0)}, "
              f"others moved <= {res['foreign']['others_moved_km_max']} km; another image "
              f"isolated {foreign.get('other_image_isolated', 0)}; {res['time_s']:.0f} s")
        out[str(F)] = res
    return out


def _score(doc: dict, ref: dict, axes) -> dict:
    from pipeline.resect.resection import rotation_angle_deg

    C, R = np.array(doc["position_km"]), np.array(doc["cam_from_world_rotation"])
    P = np.array(doc["position_cov_km2"])
    Cr, Rr = np.array(ref["position_km"]), np.array(ref["cam_from_world_rotation"])
    e = C - Cr
    return {"err_km": float(np.linalg.norm(e)), "att_deg": rotation_angle_deg(R, Rr),
            "mahalanobis": float(np.sqrt(e @ np.linalg.solve(P, e))),
            "along_cross_radial_km": (axes @ e).tolist(),
            "sigma_along_cross_radial_km": np.sqrt(np.diag(axes @ P @ axes.T)).tolist()}


def real(runs: Path) -> dict:
    """The sample strip: single-frame and block fixes against the WAC references; orthos."""
    from pipeline.core.config import DEFAULT_DEM
    from pipeline.geometry.camera import Pose, camera_from_sidecar
    from pipeline.geometry.dem import open_dem
    from pipeline.geometry.ortho import map_grid_for, orthorectify, overlap_shift
    from pipeline.io.imageio import read_image

    images = [str(ROOT / "sample_images" / f"{i}.png") for i in FRAMES]
    t0 = time.perf_counter()
    assert cli(["run", *images, "--out", str(runs), "--to", "resect", "--no-report", "--quiet",
                "--set", "resect.max_position_sigma_gsd=.inf"]) == 0
    t_run = time.perf_counter() - t0
    t0 = time.perf_counter()
    assert cli(["block", str(runs)]) == 0
    t_block = time.perf_counter() - t0
    res = {"run_s": t_run, "block_s": t_block, "frames": {}, "ortho_pairs": {}}
    docs = {}
    for iid in FRAMES:
        ref = json.loads((ROOT / "sample_images" / f"{iid}.wac_reference.json").read_text())
        single = json.loads((runs / iid / "fix.json").read_text())
        block = json.loads((runs / "block" / f"{iid}.fix.json").read_text())
        docs[iid] = {"single": single, "block": block}
        res["frames"][iid] = {"status": block["status"], "reason": block.get("reason")}
    for n, iid in enumerate(FRAMES):
        nxt = FRAMES[n + 1] if n + 1 < len(FRAMES) else FRAMES[n - 1]
        a, b = (iid, nxt) if n + 1 < len(FRAMES) else (nxt, iid)
        axes = orbit_axes(docs[a]["single"]["position_km"], docs[b]["single"]["position_km"])
        ref = json.loads((ROOT / "sample_images" / f"{iid}.wac_reference.json").read_text())
        for which in ("single", "block"):
            if docs[iid][which].get("status") == "fixed":
                res["frames"][iid][which] = _score(docs[iid][which], ref, axes)
        s = res["frames"][iid]
        if "block" in s:
            print(f"{iid}: single {s['single']['err_km']:.3f} km {s['single']['att_deg']:.3f} "
                  f"deg m {s['single']['mahalanobis']:.2f}; block {s['block']['err_km']:.3f} km "
                  f"{s['block']['att_deg']:.3f} deg m {s['block']['mahalanobis']:.2f} "
                  f"(along/cross/radial {np.round(s['block']['along_cross_radial_km'], 2)}, "
                  f"sigma {np.round(s['block']['sigma_along_cross_radial_km'], 2)})")
    summary = json.loads((runs / "block" / "block.json").read_text())
    res["block"] = {k: summary.get(k) for k in ("n_ties", "n_shared_craters", "tie_sigma_px",
                                                "variance_factor", "regional_offset_km",
                                                "regional_cov_km2", "pairs", "dof")}
    dem = open_dem(DEFAULT_DEM)
    for first, second in zip(FRAMES[:-1], FRAMES[1:], strict=True):
        key = f"{first[-4:]}-{second[-4:]}"
        res["ortho_pairs"][key] = {}
        for which in ("single", "block"):
            orthos = []
            for iid in (first, second):
                side = json.loads((ROOT / "sample_images" / f"{iid}.json").read_text())
                cam = camera_from_sidecar(side["camera"])
                img, _ = read_image(ROOT / "sample_images" / f"{iid}.png")
                d = docs[iid][which]
                pose = Pose.from_center(np.array(d["cam_from_world_rotation"], float),
                                        np.array(d["position_km"], float))
                if iid == first:
                    grid = map_grid_for(cam, pose, cell_m=CELL_M)
                orthos.append(orthorectify(img.astype(np.float32), cam, pose, grid,
                                           height_km=dem.height_km))
            dx, dy, resp = overlap_shift(*orthos)
            shift = float(np.hypot(dx, dy)) * CELL_M / 1000.0
            res["ortho_pairs"][key][which] = {"dx_cells": dx, "dy_cells": dy, "shift_km": shift,
                                              "response": resp}
            print(f"ortho {key} {which:6s}: {np.hypot(dx, dy):.2f} cells = {shift:.3f} km "
                  f"(response {resp:.2f})")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "block.json"))
    ap.add_argument("--seeds", type=int, default=10, help="simulated strips per size")
    ap.add_argument("--sizes", default="3,4,6,10", help="frames per simulated strip")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-sim", action="store_true")
    args = ap.parse_args(argv)
    res = {}
    if not args.no_sim:
        res["simulated"] = simulated([int(x) for x in args.sizes.split(",")], args.seeds)
    if not args.no_real:
        with tempfile.TemporaryDirectory() as tmp:
            res["real"] = real(Path(tmp))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
