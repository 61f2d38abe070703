"""heights_comparison on the bundled catalogue and LDEM_4: selection limits."""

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
