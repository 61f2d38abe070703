"""Catalogue selection edges the mutation run found untested (docs/testing.md), on small
synthetic catalogues whose answers are worked out here: inclusive boundaries, sub-kilometre
and zero radii, the units, a centre above the sphere, footprints with three vertices, at the
pole, near the edge of the cap they may span, the diameter cut, the great-circle reach of
``catalogue_near``, and the messages naming the problem."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.catalogue.catalogue import Catalogue, catalogue_near

R = 1737.4
SEED_R = 1738.1


def _line_cat():
    """Craters on the equator at 0, 1, 2, 3 deg east (chord distances by hand below), with
    diameters 1, 2, 3, 4 km."""
    return Catalogue.from_arrays([0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 2.0, 3.0],
                                 [1.0, 2.0, 3.0, 4.0])


def _chord(deg):
    return 2 * R * np.sin(np.radians(deg) / 2)


def test_sphere_and_cube_boundaries_are_inclusive():
    cat = _line_cat()
    c = cat.xyz_km[0]
    r1 = float(np.linalg.norm(cat.xyz_km[1] - c))
    assert r1 == pytest.approx(_chord(1.0))
    assert cat.select_xyz(c, r1).tolist() == [0, 1]
    assert cat.select_xyz(c, np.nextafter(r1, 0)).tolist() == [0]
    assert cat.select_xyz(c, 0.0).tolist() == [0]  # radius 0 keeps the centre's own crater
    half = float(np.max(np.abs(cat.xyz_km[2] - c)))
    assert cat.select_xyz(c, half, shape="cube").tolist() == [0, 1, 2]
    out = cat.select_xyz(c, 0.5)
    assert out.tolist() == [0] and out.dtype == np.int64
    assert cat.select_xyz(c + [0.0, 0.2, 0.0], 0.5).tolist() == [0]  # sub-km radius


def test_select_units_and_height_of_the_centre():
    cat = _line_cat()
    r = _chord(1.5)
    assert cat.select(0.0, 0.0, r, unit="km").tolist() == [0, 1]
    assert cat.select(0.0, 0.0, r / R, unit="R").tolist() == [0, 1]
    assert cat.select(0.0, 0.0, r / R).tolist() == [0, 1]  # R is the default unit
    assert cat.select(0.0, 0.0, r / SEED_R, unit="seed").tolist() == [0, 1]
    # raised 10 km above the sphere the centre is 10 km from crater 0
    assert cat.select(0.0, 0.0, 9.9, unit="km", h_km=10.0).tolist() == []
    assert cat.select(0.0, 0.0, 10.1, unit="km", h_km=10.0).tolist() == [0]
    assert cat.select(90.0, 0.0, 1.0, unit="km").tolist() == []  # the pole is allowed


@pytest.mark.parametrize("call, message", [
    (lambda c: c.select_xyz([0.0, 0.0], 1.0), r"^center_km must be 3 finite numbers, got "
                                               r"shape \(2,\)$"),
    (lambda c: c.select_xyz([np.nan, 0.0, 0.0], 1.0), r"^center_km must be 3 finite numbers"),
    (lambda c: c.select_xyz([R, 0.0, 0.0], -1.0), r"^radius must be >= 0, got -1.0$"),
    (lambda c: c.select_xyz([R, 0.0, 0.0], 1.0, shape="ball"),
     r"^shape must be 'sphere' or 'cube', got 'ball'$"),
    (lambda c: c.select(0.0, 0.0, 1.0, unit="mi"),
     r"^unit must be 'R', 'km' or 'seed', got 'mi'$"),
    (lambda c: c.select([0.0, 1.0], 0.0, 1.0),
     r"^lat_deg, lon_deg, h_km must be scalars \(one centre\)$"),
    (lambda c: c.select(90.5, 0.0, 1.0), r"^bad centre lat=90.5 lon=0.0$"),
    (lambda c: c.select(0.0, np.inf, 1.0), r"^bad centre lat=0.0 lon=inf$"),
    (lambda c: c.select(np.nan, 0.0, 1.0), r"^bad centre lat=nan lon=0.0$"),
    (lambda c: c.within_footprint(), r"^give polygon_latlon, or camera and pose$"),
    (lambda c: c.within_footprint(camera=object()), r"^give polygon_latlon, or camera and pose$"),
    (lambda c: c.within_footprint([[0, 0], [1, 1]]),
     r"^polygon_latlon must have shape \(M>=3, 2\), got \(2, 2\)$"),
    (lambda c: c.within_footprint([[0, 0, 0], [1, 1, 1], [2, 2, 2]]),
     r"^polygon_latlon must have shape \(M>=3, 2\), got \(3, 3\)$"),
    (lambda c: c.within_footprint([[0, 0], [91, 1], [0, 2]]),
     r"^polygon_latlon must be finite with latitudes in \[-90, 90\]$"),
    (lambda c: c.within_footprint([[0, 0], [np.nan, 1], [0, 2]]),
     r"^polygon_latlon must be finite with latitudes in \[-90, 90\]$"),
    (lambda c: c.within_footprint([[0, 0], [0, 180], [0, 90], [0, -90]]),
     r"^polygon has no mean direction \(spans the sphere\)$"),
    (lambda c: c.within_footprint([[0, -85], [10, 0], [0, 85], [-10, 0]]),
     r"^polygon reaches more than 80.0 deg from its centre: too large for a footprint$"),
])
def test_bad_selections_are_refused_with_their_message(call, message):
    with pytest.raises(ValueError, match=message):
        call(_line_cat())


def test_footprint_of_three_vertices_with_a_diameter_cut():
    cat = _line_cat()
    tri = [[-1.0, 0.5], [1.0, 0.5], [0.0, 2.5]]  # holds craters 1 (1 E) and 2 (2 E)
    assert cat.within_footprint(tri).tolist() == [1, 2]
    assert cat.within_footprint(tri, min_diameter_km=3.0).tolist() == [2]  # inclusive
    assert cat.within_footprint(tri, min_diameter_km=3.5).tolist() == []
    assert cat.within_footprint(tri, min_diameter_km=0.5).tolist() == [1, 2]
    out = cat.within_footprint([[-1.0, 10.0], [1.0, 10.0], [0.0, 12.0]])
    assert out.tolist() == [] and out.dtype == np.int64


def test_footprints_at_the_pole_and_far_from_the_origin():
    pole = Catalogue.from_arrays([89.5, 89.5, 85.0], [0.0, 180.0, 0.0], [1.0, 1.0, 1.0])
    square = [[89.0, 45.0], [89.0, 135.0], [89.0, -135.0], [89.0, -45.0]]
    assert pole.within_footprint(square).tolist() == [0, 1]
    far = Catalogue.from_arrays([0.0, 0.0, 50.0], [150.0, -150.0, 150.0], [1.0, 1.0, 1.0])
    box = [[-5.0, 140.0], [5.0, 140.0], [5.0, 160.0], [-5.0, 160.0]]
    assert far.within_footprint(box).tolist() == [0]
    # a footprint up to 80 deg from its centre is accepted: everything within the cap
    wide = [[0.0, -79.0], [79.0, 0.0], [0.0, 79.0], [-79.0, 0.0]]
    cat = _line_cat()
    assert cat.within_footprint(wide).tolist() == [0, 1, 2, 3]
    # a crater on the far side of the Moon is never inside
    anti = Catalogue.from_arrays([0.0, 0.0], [1.0, -179.0], [1.0, 1.0])
    assert anti.within_footprint([[-2.0, -1.0], [2.0, -1.0], [2.0, 3.0], [-2.0, 3.0]]).tolist() \
        == [0]


def test_catalogue_near_is_a_great_circle_reach_with_a_diameter_cut():
    cat = _line_cat()
    C = np.array([R + 100.0, 0.0, 0.0])  # above 0 N 0 E
    one_deg = R * np.radians(1.0)
    assert catalogue_near(cat, C, reach_km=one_deg * 1.001).tolist() == [0, 1]
    assert catalogue_near(cat, C, reach_km=one_deg * 0.999).tolist() == [0]
    assert catalogue_near(cat, C, reach_km=one_deg * 2.5, min_diameter_km=2.0).tolist() == [1, 2]
    # the reach is an angle on the given sphere: twice the radius, half the angle
    assert catalogue_near(cat, C, reach_km=2 * one_deg * 1.001, radius_km=2 * R).tolist() \
        == [0, 1]
    assert catalogue_near(cat, C * 3.0, reach_km=1e9).tolist() == [0, 1, 2, 3]  # capped at pi


def test_small_craters_lone_candidates_poles_and_raised_craters():
    small = Catalogue.from_arrays([0.0, 0.0], [1.0, 2.0], [0.5, 3.0])
    tri = [[-1.0, 0.5], [1.0, 0.5], [0.0, 2.5]]
    assert small.within_footprint(tri).tolist() == [0, 1]  # no diameter cut by default
    assert small.within_footprint(tri, min_diameter_km=0.8).tolist() == [1]
    C = np.array([R + 100.0, 0.0, 0.0])
    assert catalogue_near(small, C, reach_km=R * np.radians(3.0)).tolist() == [0, 1]
    # a lone candidate in the ball around the polygon but outside it is not returned
    lone = Catalogue.from_arrays([0.0], [3.0], [1.0])
    assert lone.within_footprint([[-2.0, -2.0], [2.0, -2.0], [2.0, 4.0]]).tolist() == []
    # a vertex at the pole itself is allowed
    pole = Catalogue.from_arrays([88.0, 0.0], [0.0, 0.0], [1.0, 1.0])
    assert pole.within_footprint([[90.0, 0.0], [85.0, -30.0], [85.0, 30.0]]).tolist() == [0]
    # a crater 30 km above the sphere at a vertex's direction is still a candidate
    raised = Catalogue.from_arrays([0.0, 0.0, 0.0], [0.0, 0.99, 40.0], [1.0, 1.0, 1.0],
                                   h_km=[0.0, -30.0, 30.0])
    assert raised.within_footprint([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0],
                                    [-1.0, 1.0]]).tolist() == [0, 1]
