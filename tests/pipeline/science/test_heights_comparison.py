"""heights_comparison, compare_points and octant_table: the bundled catalogue and LDEM_4."""

from __future__ import annotations

import pytest

from pipeline.catalogue.catalogue import DEFAULT_CATALOGUE, load_catalogue
from pipeline.core.config import DEFAULT_DEM
from pipeline.core.errors import InputError
from pipeline.geometry.dem import open_dem
from pipeline.science.heights_comparison import SelectionTooLarge, heights_comparison


@pytest.fixture(scope="module")
def cat_dem():
    return load_catalogue(DEFAULT_CATALOGUE), open_dem(DEFAULT_DEM)


def test_a_selection_too_small_or_too_large_is_refused(cat_dem):
    cat, dem = cat_dem
    res = heights_comparison(10.0, 20.0, cat, dem, radius_r=0.05)
    assert res["n_ref"] >= 3 and 0 < res["P"] <= 6
    with pytest.raises(InputError, match="need 500; enlarge --radius"):
        heights_comparison(10.0, 20.0, cat, dem, radius_r=0.05, min_ref=500)
    # refused before the leave-one-out's N^2 x 3 array (51,012 objects: 58 GiB) is made
    with pytest.raises(SelectionTooLarge, match="51012 catalogue objects within inf R .* 4000"):
        heights_comparison(10.0, 20.0, cat, dem, radius_r=float("inf"))
    with pytest.raises(SelectionTooLarge, match="over 100"):
        heights_comparison(10.0, 20.0, cat, dem, radius_r=0.3, max_ref=100)


def test_the_radius_of_the_sphere_is_the_unit_of_the_selection(cat_dem):
    """IDW weights and the leave-one-out depend on distance ratios only: on a sphere twice
    as large, half the radius in R selects the same objects (the same km) and gives the same
    heights; were ``radius_km`` ignored, a quarter of the volume would be selected."""
    from pipeline.core.config import R_MOON_KM

    cat, dem = cat_dem
    ref = heights_comparison(10.0, 20.0, cat, dem, radius_r=0.05)
    big = heights_comparison(10.0, 20.0, cat, dem, radius_r=0.025, radius_km=2 * R_MOON_KM)
    assert big["n_ref"] == ref["n_ref"] > len(cat.select(10.0, 20.0, 0.025))
    assert big["P"] == ref["P"]
    assert big["H_N_km"] == pytest.approx(ref["H_N_km"], abs=1e-9)
    assert big["RMS_km"] == pytest.approx(ref["RMS_km"], abs=1e-9)


def test_compare_points_keeps_the_points_with_an_estimate(cat_dem):
    import numpy as np

    from pipeline.science.heights_comparison import compare_points

    cat, dem = cat_dem
    row = int(cat.select(10.0, 20.0, 0.05)[0])
    lat = [10.0, np.nan, 10.0, 50.0, 10.0]
    lon = [20.0, 20.0, 20.0, 20.0, 170.0]
    res = compare_points(lat, lon, cat, dem, exclude_rows=[-1, -1, row, -1, -1],
                         min_ref=3, lat_limit_deg=40.0, lon_limit_deg=160.0)
    # the NaN point, the one north of 40 and the one east of 160 are left out
    assert res["index"].tolist() == [0, 2]
    whole = heights_comparison(10.0, 20.0, cat, dem)
    without = heights_comparison(10.0, 20.0, cat, dem, exclude=[row])
    assert res["n_ref"].tolist() == [whole["n_ref"], whole["n_ref"] - 1]
    assert res["h_idw_km"].tolist() == [whole["H_N_km"], without["H_N_km"]]
    assert res["delta_km"][1] == without["H_km"] - without["H_N_km"]
    none = compare_points([10.0], [20.0], cat, dem, min_ref=10**6)
    assert none["index"].size == 0 and none["p"].shape == (0,)


def test_octant_table_against_hand_computed_columns():
    from pipeline.science.heights_comparison import octant_table

    table = octant_table([6, 1, 6, 6], p=[1.0, 2.0, 3.0, 5.0], rms_km=[0.1, 0.2, 0.3, 0.5],
                         h_idw_km=[1.0, 2.0, 2.0, 3.0], h_dem_km=[1.5, 2.0, 2.0, 4.0],
                         delta_km=[0.5, 0.0, 0.0, 1.0])
    assert [t["octant"] for t in table] == [1, 6]
    one, six = table
    assert one == {"octant": 1, "n_points": 1, "P": 2.0, "RMS_km": 0.2, "H_N_km": 2.0,
                   "H_km": 2.0, "delta_km": 0.0, "sigma_km": 0.0}
    assert six["n_points"] == 3 and six["P"] == 3.0 and six["RMS_km"] == pytest.approx(0.3)
    assert six["H_N_km"] == pytest.approx(2.0) and six["H_km"] == pytest.approx(2.5)
    assert six["delta_km"] == pytest.approx(0.5)
    assert six["sigma_km"] == pytest.approx(0.5)  # deltas 0.5, 0, 1: sample sd 0.5
    assert octant_table([], p=[], rms_km=[], h_idw_km=[], h_dem_km=[], delta_km=[]) == []
