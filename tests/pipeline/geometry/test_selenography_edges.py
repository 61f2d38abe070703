"""Edge cases of pipeline.geometry.selenography the mutation run found untested: the
half-open longitude interval at the float just below -180, octants of zero and sub-unit
coordinates and of a batch with one non-finite point, single-point chords, and the messages
that name the argument at fault."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.selenography import (
    chord_km,
    latlon_to_xyz,
    me_to_pa,
    octant,
    pa_to_me,
    seed_to_xyz,
    wrap_lon_deg,
    xyz_to_latlon,
    xyz_to_seed,
)


def test_the_float_below_minus_180_wraps_to_minus_180_not_180():
    lon = np.nextafter(-180.0, -np.inf)  # lon + 180 = -2.8e-14: np.mod gives exactly 360
    w = float(wrap_lon_deg(lon))
    assert w == -180.0
    assert wrap_lon_deg([179.0, 180.0, 181.0, -181.0, 540.0]).tolist() == [179.0, -180.0,
                                                                          -179.0, 179.0, -180.0]


def test_octants_of_zero_and_small_coordinates():
    # a zero coordinate counts as positive; coordinates below one unit are not zero
    pts = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [-0.5, 0.5, 0.5], [-0.5, -0.5, 0.5],
                    [0.5, -0.5, 0.5], [0.5, 0.5, -0.5], [-0.5, 0.5, -0.5], [-0.5, -0.5, -0.5],
                    [0.5, -0.5, -0.5], [0.0, -1.0, 0.0], [-1.0, 0.0, -1.0]])
    got = octant(pts)
    assert got.tolist() == [1, 1, 2, 3, 4, 5, 6, 7, 8, 4, 6]
    assert got.dtype.kind == "i"
    # one non-finite point is 0, the others keep their octant
    assert octant([[1.0, 1.0, 1.0], [np.nan, 0.0, 0.0], [1.0, -1.0, -1.0]]).tolist() == [1, 0, 8]


def test_chord_of_single_points_and_of_batches():
    assert float(chord_km([1.0, 2.0, 3.0], [4.0, 6.0, 3.0])) == pytest.approx(5.0)
    np.testing.assert_allclose(chord_km([[0.0, 0.0, 0.0]] * 2, [[3.0, 4.0, 0.0], [0, 0, 2.0]]),
                               [5.0, 2.0])


@pytest.mark.parametrize("fn, name", [
    (xyz_to_latlon, "xyz"), (xyz_to_seed, "xyz"), (seed_to_xyz, "xez"), (octant, "xyz"),
    (pa_to_me, "xyz_pa"), (me_to_pa, "xyz_me")])
def test_a_wrong_shape_names_its_argument(fn, name):
    with pytest.raises(ValueError, match=rf"^{name} must have shape \(\.\.\., 3\), got \(2,\)$"):
        fn([1.0, 2.0])


def test_chord_names_the_argument_at_fault():
    with pytest.raises(ValueError, match=r"^xyz1 must have shape"):
        chord_km([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"^xyz2 must have shape"):
        chord_km([1.0, 2.0, 3.0], [1.0, 2.0])


def test_the_seed_unit_must_be_positive_and_latitudes_in_range():
    for fn in (xyz_to_seed, seed_to_xyz):
        for bad in (0.0, -1.0, np.nan):
            with pytest.raises(ValueError, match=r"^unit_radius_km must be positive$"):
                fn([1.0, 2.0, 3.0], unit_radius_km=bad)
    with pytest.raises(ValueError, match=r"^lat_deg must lie in \[-90, 90\]$"):
        latlon_to_xyz(90.5, 0.0)
