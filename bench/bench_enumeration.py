"""Benchmark: full enumeration of polynomial term subsets (the seed's "floating" model).

Usage::

    python bench/bench_enumeration.py --out bench/results/enumeration.json [--quick]

Data: the real Head et al. 2010 -> Salamuniccar pairs of the unified catalogue (4916 matched
craters, weights 1 / sigma^2 from the diameters) when ``data/catalogue/unified.parquet`` is
there, else a seeded synthetic pair of the same size. For the degree-2 (T = 10 terms, 1024
subsets) and degree-3 (T = 20 terms, 1,048,576 subsets) pools of monomials, three responses
(dx, dy, dz):

* ``tree``: :func:`pipeline.science.subset_enumeration.enumerate_subsets` (Gram matrix once,
  then one rank-1 Schur update per subset, batched with numpy), all 2^T subsets;
* ``naive``: one weighted ``numpy.linalg.lstsq`` on the N x k design per subset
  (:func:`pipeline.science.subset_enumeration.naive_subset_rss`), timed on a random sample of
  subsets and extrapolated to 2^T;
* ``gram_solve``: a smarter loop, ``numpy.linalg.solve`` on the k x k Gram sub-matrix per
  subset (Python loop), sampled and extrapolated likewise.

The ratios are baseline time / tree time for all 2^T subsets; the RSS of the sampled subsets
are compared (largest relative difference among non-collinear subsets).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.geometry.selenography import R_MOON_KM, latlon_to_xyz  # noqa: E402
from pipeline.science.subset_enumeration import enumerate_subsets, naive_subset_rss  # noqa: E402
from pipeline.science.transform import poly_features, prior_weights  # noqa: E402


def load_pairs(seed: int):
    """(y, x, w, description): real Head -> Salamuniccar pairs, or a synthetic stand-in."""
    cat_path = REPO / "data" / "catalogue" / "unified.parquet"
    if cat_path.is_file():
        from pipeline.catalogue.catalogue import load_catalogue
        from pipeline.cli.commands.catalogue_transform import load_positions, match_pairs

        cat = load_catalogue(cat_path)
        src = load_positions("head2010", catalogue=cat)
        ref = load_positions("salamuniccar", catalogue=cat)
        i, j, _ = match_pairs(src, ref)
        y = latlon_to_xyz(src["lat_deg"][i], src["lon_deg"][i])
        x = latlon_to_xyz(ref["lat_deg"][j], ref["lon_deg"][j])
        w = prior_weights(src["diameter_km"][i], ref["diameter_km"][j])
        return y, x, w, "head2010 -> salamuniccar (unified catalogue)"
    rng = np.random.default_rng(seed)
    n = 4916
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    y = latlon_to_xyz(lat, rng.uniform(-180, 180, n))
    x = y + rng.normal(0, 1.5, (n, 3))
    return y, x, np.ones(n), "synthetic (seeded), 4916 pairs"


def gram_solve_rss(phi, z, masks, w):
    """Per-subset solve on the Gram sub-matrix (a Python loop)."""
    aug = np.concatenate([phi, z], axis=1)
    g = (aug * w[:, None]).T @ aug
    t = phi.shape[1]
    gzz = np.diag(g)[t:]
    out = np.empty((len(masks), z.shape[1]))
    for i, m in enumerate(masks):
        cols = [j for j in range(t) if int(m) >> j & 1]
        if not cols:
            out[i] = gzz
            continue
        b = g[np.ix_(cols, range(t, t + z.shape[1]))]
        try:
            beta = np.linalg.solve(g[np.ix_(cols, cols)], b)
        except np.linalg.LinAlgError:  # exactly collinear subset
            beta = np.linalg.lstsq(g[np.ix_(cols, cols)], b, rcond=None)[0]
        out[i] = gzz - np.sum(b * beta, axis=0)
    return out


def run_case(phi, z, w, *, n_sample: int, repeats: int, seed: int) -> dict:
    t = phi.shape[1]
    n_sub = 2**t
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sc = enumerate_subsets(phi, z, weights=w)
        times.append(time.perf_counter() - t0)
    tree_s = min(times)
    rng = np.random.default_rng(seed)
    idx = rng.choice(n_sub, size=min(n_sample, n_sub), replace=False)
    t0 = time.perf_counter()
    naive = naive_subset_rss(phi, z, sc.masks[idx], weights=w)
    naive_per = (time.perf_counter() - t0) / len(idx)
    t0 = time.perf_counter()
    gram = gram_solve_rss(phi, z, sc.masks[idx], w)
    gram_per = (time.perf_counter() - t0) / len(idx)
    ok = ~sc.collinear[idx]
    rel = np.abs(sc.rss[idx][ok] - naive[ok]) / naive[ok]
    rel_g = np.abs(gram[ok] - naive[ok]) / naive[ok]
    return {
        "n_terms": t, "n_subsets": n_sub, "n_points": int(len(phi)),
        "n_collinear": int(sc.collinear.sum()),
        "tree_s": tree_s, "tree_subsets_per_s": n_sub / tree_s,
        "naive_lstsq_s_per_subset": naive_per, "naive_lstsq_s_extrapolated": naive_per * n_sub,
        "gram_solve_s_per_subset": gram_per, "gram_solve_s_extrapolated": gram_per * n_sub,
        "ratio_naive_over_tree": naive_per * n_sub / tree_s,
        "ratio_gram_solve_over_tree": gram_per * n_sub / tree_s,
        "n_sampled": int(len(idx)),
        "max_rel_rss_diff_vs_naive": float(rel.max()) if rel.size else None,
        "max_rel_rss_diff_gram_vs_naive": float(rel_g.max()) if rel_g.size else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "enumeration.json"))
    ap.add_argument("--quick", action="store_true", help="fewer samples and repeats (< 60 s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    y, x, w, desc = load_pairs(args.seed)
    z = x - y
    u = y / R_MOON_KM
    n_sample = 200 if args.quick else 2000
    repeats = 1 if args.quick else 3
    cases = {}
    for deg in (2, 3):
        phi = poly_features(u, degree=deg)
        cases[f"degree{deg}"] = run_case(phi, z, w, n_sample=n_sample, repeats=repeats,
                                         seed=args.seed)
        c = cases[f"degree{deg}"]
        print(f"degree {deg}: {c['n_subsets']} subsets in {c['tree_s']:.3f} s "
              f"({c['tree_subsets_per_s']:.3g}/s); naive lstsq "
              f"{c['naive_lstsq_s_extrapolated']:.1f} s (x{c['ratio_naive_over_tree']:.0f}), "
              f"gram solve "
              f"{c['gram_solve_s_extrapolated']:.1f} s (x{c['ratio_gram_solve_over_tree']:.0f}); "
              f"max rel RSS diff {c['max_rel_rss_diff_vs_naive']:.1e}")
    result = {
        "benchmark": "enumeration", "data": desc, "quick": args.quick, "seed": args.seed,
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpu_count": os.cpu_count(), "platform": platform.platform()},
        "cases": cases,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
