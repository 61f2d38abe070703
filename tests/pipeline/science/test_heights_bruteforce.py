"""The heights comparison and its octant table against a brute-force computation written in
the test (issue 31: the stage's test took its expected values from the functions the stage
calls, so a flipped sign of delta passed).

A synthetic catalogue of eight clusters, one per octant, whose heights follow a smooth
function, and a DEM that is the same function raised by 0.3 km: every point's delta
``H - H_N`` is near +0.3 km (the DEM above the catalogue), so a flipped sign cannot pass.
The brute force is plain Python loops over the seed's definitions: the ball of radius
``r R`` around the point, weights ``D^-p / sum D^-p`` on the sphere, the power with the least
leave-one-out RMS (the smallest on ties), the weighted spread, the octant from the signs of
(x, y, z), and the table's medians, means and sample standard deviation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.catalogue.catalogue import Catalogue
from pipeline.geometry.selenography import latlon_to_xyz, octant
from pipeline.science.heights_comparison import compare_points, octant_table

R = 1737.4
RADIUS_R = 0.05
P_GRID = [0.5 + 0.25 * k for k in range(23)]  # 0.5 .. 6.0
DEM_OFFSET_KM = 0.3
#: one cluster per octant: (lat, lon) of its centre; octant by the signs of x, y, z
CENTRES = [(30, 45), (35, 135), (25, -135), (40, -45), (-30, 45), (-35, 135), (-25, -135),
           (-40, -45)]


def _surface_km(lat, lon):
    return 1.2 * math.sin(math.radians(3 * lat)) * math.cos(math.radians(2 * lon)) \
        + 0.4 * math.cos(math.radians(5 * lon))


class _Dem:
    """The smooth surface raised by ``DEM_OFFSET_KM`` (the interface compare_points uses)."""

    def height_km(self, lat, lon):
        return _surface_km(float(lat), float(lon)) + DEM_OFFSET_KM


def _xyz(lat, lon, h=0.0):
    la, lo = math.radians(lat), math.radians(lon)
    r = R + h
    return (r * math.cos(la) * math.cos(lo), r * math.cos(la) * math.sin(lo), r * math.sin(la))


def _dist(a, b):
    return math.sqrt(sum((p - q) ** 2 for p, q in zip(a, b, strict=True)))


def _idw(target, refs, hs, p):
    w = [_dist(target, r) ** -p for r in refs]
    s = sum(w)
    est = sum(wi * hi for wi, hi in zip(w, hs, strict=True)) / s
    spread = math.sqrt(sum(wi / s * (hi - est) ** 2 for wi, hi in zip(w, hs, strict=True)))
    return est, spread


def _brute_point(lat, lon, cat_lat, cat_lon, cat_h):
    centre = _xyz(lat, lon)
    sel = [i for i in range(len(cat_lat))
           if _dist(centre, _xyz(cat_lat[i], cat_lon[i], cat_h[i])) <= RADIUS_R * R]
    refs = [_xyz(cat_lat[i], cat_lon[i]) for i in sel]  # directions on the sphere
    hs = [cat_h[i] for i in sel]
    best_p, best_rms = None, math.inf
    for p in P_GRID:
        err2 = []
        for k in range(len(refs)):
            others = [r for j, r in enumerate(refs) if j != k]
            oh = [h for j, h in enumerate(hs) if j != k]
            err2.append((hs[k] - _idw(refs[k], others, oh, p)[0]) ** 2)
        rms = math.sqrt(sum(err2) / len(err2))
        if rms < best_rms:
            best_p, best_rms = p, rms
    h_n, spread = _idw(centre, refs, hs, best_p)
    H = _surface_km(lat, lon) + DEM_OFFSET_KM
    quad = 1 + int((lon % 360) // 90)
    return {"p": best_p, "rms_km": best_rms, "h_idw_km": h_n, "h_dem_km": H,
            "delta_km": H - h_n, "sigma_km": spread, "n_ref": len(sel),
            "octant": quad + (4 if lat < 0 else 0)}


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(31)
    lat, lon = [], []
    for c_lat, c_lon in CENTRES:
        lat += list(c_lat + rng.uniform(-3.5, 3.5, 30))
        lon += list(c_lon + rng.uniform(-3.5, 3.5, 30))
    h = [_surface_km(a, b) + float(e) for a, b, e in zip(lat, lon, rng.normal(0, 0.05, len(lat)),
                                                          strict=True)]
    cat = Catalogue.from_arrays(lat, lon, np.full(len(lat), 5.0), h_km=h)
    pts_lat = [c[0] + d for c in CENTRES for d in (-0.6, 0.0, 0.7)]
    pts_lon = [c[1] + d for c in CENTRES for d in (0.5, 0.0, -0.8)]
    brute = [_brute_point(a, b, lat, lon, h) for a, b in zip(pts_lat, pts_lon, strict=True)]
    return cat, pts_lat, pts_lon, brute


def test_compare_points_equals_the_brute_force_per_point(scene):
    cat, pts_lat, pts_lon, brute = scene
    res = compare_points(pts_lat, pts_lon, cat, _Dem(), radius_r=RADIUS_R, p_grid=P_GRID,
                         min_ref=3)
    assert res["index"].tolist() == list(range(len(pts_lat)))
    for n, want in enumerate(brute):
        assert 8 <= want["n_ref"] < 30  # the ball is a real subset of the cluster
        assert res["n_ref"][n] == want["n_ref"]
        assert res["p"][n] == want["p"]
        for col in ("rms_km", "h_idw_km", "h_dem_km", "delta_km", "sigma_km"):
            assert res[col][n] == pytest.approx(want[col], abs=1e-9), col
        assert want["delta_km"] > 0.1  # the DEM lies above the catalogue here


def test_octant_table_equals_the_brute_force_per_octant(scene):
    cat, pts_lat, pts_lon, brute = scene
    res = compare_points(pts_lat, pts_lon, cat, _Dem(), radius_r=RADIUS_R, p_grid=P_GRID)
    octs = [b["octant"] for b in brute]
    assert octant(latlon_to_xyz(np.array(pts_lat), np.array(pts_lon))).tolist() == octs
    table = octant_table(octs, **{c: res[c] for c in ("p", "rms_km", "h_idw_km", "h_dem_km",
                                                       "delta_km")})
    assert [t["octant"] for t in table] == list(range(1, 9))
    for row in table:
        mine = [b for b in brute if b["octant"] == row["octant"]]
        d = [b["delta_km"] for b in mine]
        mean_d = sum(d) / len(d)
        assert row["n_points"] == len(mine) == 3
        assert row["P"] == sorted(b["p"] for b in mine)[1]  # median of three
        assert row["RMS_km"] == pytest.approx(sorted(b["rms_km"] for b in mine)[1], abs=1e-9)
        assert row["H_N_km"] == pytest.approx(sum(b["h_idw_km"] for b in mine) / 3, abs=1e-9)
        assert row["H_km"] == pytest.approx(sum(b["h_dem_km"] for b in mine) / 3, abs=1e-9)
        assert row["delta_km"] == pytest.approx(mean_d, abs=1e-9)
        assert row["delta_km"] > 0.1
        sd = math.sqrt(sum((x - mean_d) ** 2 for x in d) / (len(d) - 1))
        assert row["sigma_km"] == pytest.approx(sd, abs=1e-9)


def test_one_point_returns_every_quantity_of_the_brute_force(scene):
    """heights_comparison's whole result for one point: the selection (rows, distances on
    the sphere, weights, heights, leave-one-out heights), the power curve, the identification
    of the point, and the fixed-power path."""
    from pipeline.science.heights_comparison import heights_comparison

    cat, pts_lat, pts_lon, brute = scene
    lat, lon = pts_lat[4], pts_lon[4]
    res = heights_comparison(lat, lon, cat, _Dem(), radius_r=RADIUS_R, p_grid=P_GRID)
    want = brute[4]
    cl, co = cat.column("lat_deg"), cat.column("lon_deg")
    hk = cat.column("h_km")
    centre = _xyz(lat, lon)
    rows = [i for i in range(len(cl))
            if _dist(centre, _xyz(float(cl[i]), float(co[i]), float(hk[i]))) <= RADIUS_R * R]
    sel = res["selection"]
    assert sel["index"].tolist() == rows
    d = [_dist(centre, _xyz(float(cl[i]), float(co[i]))) for i in rows]
    np.testing.assert_allclose(sel["distance_km"], d, rtol=1e-12)
    w = np.array(d) ** -want["p"]
    np.testing.assert_allclose(sel["weight"], w / w.sum(), rtol=1e-9)
    np.testing.assert_allclose(sel["h_km"], [float(hk[i]) for i in rows])
    refs = [_xyz(float(cl[i]), float(co[i])) for i in rows]
    loo = [_idw(refs[k], [r for j, r in enumerate(refs) if j != k],
                [float(hk[rows[j]]) for j in range(len(rows)) if j != k], want["p"])[0]
           for k in range(len(rows))]
    np.testing.assert_allclose(sel["h_loo_km"], loo, rtol=1e-9)
    assert res["p_curve"]["p"] == P_GRID and len(res["p_curve"]["rms_km"]) == len(P_GRID)
    assert min(res["p_curve"]["rms_km"]) == pytest.approx(want["rms_km"], abs=1e-12)
    assert (res["lat_deg"], res["lon_deg"], res["radius_r"], res["shape"]) == \
        (lat, lon, RADIUS_R, "sphere")
    assert res["octant"] == want["octant"] and res["n_ref"] == len(rows)
    # a fixed power: no curve, the leave-one-out RMS at that power
    fixed = heights_comparison(lat, lon, cat, _Dem(), radius_r=RADIUS_R, power=2.0)
    assert fixed["P"] == 2.0 and fixed["p_curve"] is None
    err = [float(hk[rows[k]]) - _idw(refs[k], [r for j, r in enumerate(refs) if j != k],
                                     [float(hk[rows[j]]) for j in range(len(rows)) if j != k],
                                     2.0)[0] for k in range(len(rows))]
    assert fixed["RMS_km"] == pytest.approx(math.sqrt(sum(e * e for e in err) / len(err)),
                                            abs=1e-12)
    assert fixed["H_N_km"] == pytest.approx(_idw(centre, refs, [float(hk[i]) for i in rows],
                                                 2.0)[0], abs=1e-12)
    # the default power grid when none is given: 0.5 .. 6 step 0.25
    default = heights_comparison(lat, lon, cat, _Dem(), radius_r=RADIUS_R)
    assert default["p_curve"]["p"] == P_GRID
    # the cube selects at least the sphere's objects (its corners reach further)
    cube = heights_comparison(lat, lon, cat, _Dem(), radius_r=RADIUS_R, shape="cube")
    assert cube["shape"] == "cube" and set(rows) <= set(cube["selection"]["index"].tolist())
    assert cube["n_ref"] > len(rows)


def test_selection_size_limits_are_inclusive(scene):
    from pipeline.core.errors import InputError
    from pipeline.science.heights_comparison import SelectionTooLarge, heights_comparison

    cat, pts_lat, pts_lon, brute = scene
    n = brute[0]["n_ref"]
    args = (pts_lat[0], pts_lon[0], cat, _Dem())
    assert heights_comparison(*args, radius_r=RADIUS_R, min_ref=n, max_ref=n)["n_ref"] == n
    with pytest.raises(InputError, match=f"only {n} catalogue objects"):
        heights_comparison(*args, radius_r=RADIUS_R, min_ref=n + 1)
    with pytest.raises(SelectionTooLarge, match=f"^{n} catalogue objects .* over {n - 1} "
                                                r"\(the leave-one-out holds every pair\): "
                                                "reduce the radius$"):
        heights_comparison(*args, radius_r=RADIUS_R, max_ref=n - 1)
    # the default minimum is 3: a point with exactly 3 objects gets an estimate
    three = Catalogue.from_arrays([0.0, 0.1, -0.1], [0.1, 0.0, -0.1], np.full(3, 5.0),
                                  h_km=[1.0, 2.0, 3.0])
    assert heights_comparison(0.0, 0.0, three, _Dem(), radius_r=RADIUS_R)["n_ref"] == 3


def test_compare_points_limits_exclusions_progress_and_shapes(scene):
    cat, pts_lat, pts_lon, brute = scene
    # 2-D inputs are flattened; a point with too few objects (mid-ocean) is skipped and the
    # next one still computed; limits are inclusive
    lat = np.array([[0.0, pts_lat[0]], [pts_lat[1], pts_lat[2]]])
    lon = np.array([[0.0, pts_lon[0]], [pts_lon[1], pts_lon[2]]])
    seen = []

    def progress(it):
        seen.append(list(it))
        return seen[-1]

    res = compare_points(lat, lon, cat, _Dem(), radius_r=RADIUS_R, p_grid=P_GRID,
                         progress=progress)
    assert res["index"].tolist() == [1, 2, 3] and seen == [[0, 1, 2, 3]]
    assert res["index"].dtype.kind == "i" and res["n_ref"].dtype.kind == "i"
    assert res["p"].dtype.kind == "f"
    a = abs(pts_lat[0])
    edge = compare_points([pts_lat[0]], [pts_lon[0]], cat, _Dem(), radius_r=RADIUS_R,
                          p_grid=P_GRID, lat_limit_deg=a, lon_limit_deg=abs(pts_lon[0]))
    assert edge["index"].tolist() == [0]
    out = compare_points([pts_lat[0]], [pts_lon[0]], cat, _Dem(), radius_r=RADIUS_R,
                         p_grid=P_GRID, lat_limit_deg=np.nextafter(a, 0))
    assert out["index"].tolist() == []
    # exclusion of catalogue row 0 (a row index of 0 counts), -1 for none: at row 0's own
    # place, so that it lies in the selection
    la0, lo0 = float(cat.column("lat_deg")[0]), float(cat.column("lon_deg")[0])
    ex = compare_points([la0, la0], [lo0, lo0], cat, _Dem(), radius_r=RADIUS_R,
                        p_grid=P_GRID, exclude_rows=[0, -1])
    whole = compare_points([la0], [lo0], cat, _Dem(), radius_r=RADIUS_R, p_grid=P_GRID)
    assert ex["n_ref"].tolist() == [whole["n_ref"][0] - 1, whole["n_ref"][0]]
    fixed = compare_points([pts_lat[0]], [pts_lon[0]], cat, _Dem(), radius_r=RADIUS_R,
                           power=2.0, shape="cube")
    assert fixed["p"].tolist() == [2.0] and fixed["n_ref"][0] > brute[0]["n_ref"]


def test_octant_table_of_two_points_uses_the_sample_deviation():
    table = octant_table([2, 2], p=[1.0, 3.0], rms_km=[0.1, 0.3], h_idw_km=[1.0, 2.0],
                         h_dem_km=[1.5, 2.0], delta_km=[0.5, 0.0])
    (row,) = table
    assert row["P"] == 2.0 and row["RMS_km"] == pytest.approx(0.2)
    assert row["delta_km"] == pytest.approx(0.25)
    assert row["sigma_km"] == pytest.approx(math.sqrt(0.125))  # (0.25^2 * 2) / (2 - 1)
    nested = octant_table([[2], [2]], p=[[1.0], [3.0]], rms_km=[[0.1], [0.3]],
                          h_idw_km=[[1.0], [2.0]], h_dem_km=[[1.5], [2.0]],
                          delta_km=[[0.5], [0.0]])
    assert nested == table
