"""Edges of pipeline.science.idw the mutation run found untested (docs/testing.md): boundary
points of the selections, empty and degenerate selections, non-finite references, the
leave-one-out with two and three objects, the power grid's count and rounding, and the
messages that name the argument at fault. Expected values are worked out by hand here."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.science.idw import (
    choose_p_loo,
    idw_height,
    idw_weights,
    loo_rms,
    power_grid,
    radius_units_to_km,
    select_reference,
)

#: reference objects on the x axis at 1, 2 and 3 km and one at (0, 2, 0): exact distances
REF = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
H = np.array([10.0, 20.0, 30.0, 40.0])


def test_selection_boundaries_are_inclusive_and_sorted_by_distance():
    origin = [0.0, 0.0, 0.0]
    assert select_reference(origin, REF, radius_km=2.0).tolist() == [0, 1, 3]
    assert select_reference(origin, REF, radius_km=2.0, shape="cube").tolist() == [0, 1, 3]
    assert select_reference(origin, REF, radius_km=0.5).tolist() == []
    # the cube reaches its corner, the sphere does not
    corner = np.array([[1.0, 1.0, 1.0]])
    assert select_reference(origin, corner, radius_km=1.0, shape="cube").tolist() == [0]
    assert select_reference(origin, corner, radius_km=1.0).tolist() == []
    # a sub-kilometre radius still selects (radius > 0, not > 1)
    assert select_reference(origin, REF, radius_km=1.0).tolist() == [0]
    assert select_reference([0.0, 0.0, 0.0], REF * 0.1, radius_km=0.25).tolist() == [0, 1, 3]


def test_selection_refuses_bad_arguments_with_messages():
    with pytest.raises(ValueError, match=r"^point_xyz must be a single point \(3,\)$"):
        select_reference(REF[:2], REF, radius_km=1.0)
    with pytest.raises(ValueError, match=r"^radius_km must be > 0, got 0.0$"):
        select_reference([0, 0, 0], REF, radius_km=0.0)
    with pytest.raises(ValueError, match=r"^shape must be 'sphere' or 'cube', got 'ball'$"):
        select_reference([0, 0, 0], REF, radius_km=1.0, shape="ball")
    with pytest.raises(ValueError, match=r"^ref_xyz must have shape \(N, 3\), got \(4, 2\)$"):
        select_reference([0, 0, 0], REF[:, :2], radius_km=1.0)
    with pytest.raises(ValueError, match=r"^point_xyz must have shape \(N, 3\), got \(2,\)$"):
        select_reference([0, 0], REF, radius_km=1.0)


def test_idw_heights_by_hand_with_a_radius_and_without():
    p0 = np.array([[0.0, 0.0, 0.0]])
    # all four: weights 1/d^2 = 1, 1/4, 1/9, 1/4
    w = np.array([1.0, 0.25, 1 / 9, 0.25])
    est = idw_height(p0, REF, H, p=2.0)
    want = w @ H / w.sum()
    assert est.h_km[0] == pytest.approx(want)
    assert est.sigma_km[0] == pytest.approx(np.sqrt(w @ (H - want) ** 2 / w.sum()))
    assert est.n_ref.tolist() == [4] and est.n_ref.dtype.kind == "i"
    # within 2 km (inclusive): objects 0, 1, 3
    est2 = idw_height(p0, REF, H, p=2.0, radius_km=2.0)
    w2 = w[[0, 1, 3]]
    assert est2.h_km[0] == pytest.approx(w2 @ H[[0, 1, 3]] / w2.sum())
    assert est2.n_ref.tolist() == [3]
    # near the cube's corner: inside the cube, outside the sphere of the same radius
    cube = idw_height(np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 0.99], [1.01, 0, 0]]),
                      np.array([5.0, 7.0]), p=1.0, radius_km=1.0, shape="cube")
    assert cube.h_km[0] == 5.0 and cube.n_ref[0] == 1


def test_idw_with_nothing_selected_or_nothing_finite_is_nan():
    far = idw_height([[100.0, 0.0, 0.0]], REF, H, p=2.0, radius_km=1.0)
    assert np.isnan(far.h_km[0]) and np.isnan(far.sigma_km[0]) and far.n_ref.tolist() == [0]
    assert far.n_ref.dtype.kind == "i"
    nan_h = idw_height([[0.0, 0.0, 0.0]], REF, np.full(4, np.nan), p=2.0)
    assert np.isnan(nan_h.h_km[0]) and np.isnan(nan_h.sigma_km[0]) and nan_h.n_ref[0] == 0
    # one non-finite reference is left out, the others stay
    ref = REF.copy()
    ref[2] = np.nan
    part = idw_height([[0.0, 0.0, 0.0]], ref, H, p=2.0)
    w = np.array([1.0, 0.25, 0.25])
    assert part.n_ref[0] == 3
    assert part.h_km[0] == pytest.approx(w @ H[[0, 1, 3]] / w.sum())
    # a point on an object: exclude_self is off by default, so it takes that object's height
    on = idw_height([[1.0, 0.0, 0.0]], REF, H, p=2.0)
    assert on.h_km[0] == 10.0
    assert idw_height([[1.0, 0.0, 0.0]], REF, H, p=2.0, exclude_self=True).n_ref[0] == 3


def test_idw_weights_edge_cases():
    np.testing.assert_allclose(idw_weights([[1.0, 2.0], [4.0, 4.0]], p=1.0),
                               [[2 / 3, 1 / 3], [0.5, 0.5]])
    np.testing.assert_array_equal(idw_weights([0.0, 1.0, 0.0], p=3.0), [0.5, 0.0, 0.5])
    assert np.isnan(idw_weights([np.inf, np.inf], p=1.0)).all()
    with pytest.raises(ValueError, match=r"^distances must be >= 0$"):
        idw_weights([-1.0, 1.0], p=1.0)
    with pytest.raises(ValueError, match=r"^p must be a power >= 0 or a 1-D array of them"):
        idw_weights([1.0], p=-1.0)


def test_leave_one_out_of_two_and_three_objects_by_hand():
    two = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    # each is estimated from the other alone: errors 10 and -10
    assert loo_rms(two, [0.0, 10.0], p=2.0) == pytest.approx(10.0)
    assert np.isnan(loo_rms(two[:1], [0.0], p=2.0))
    three = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    h = np.array([0.0, 6.0, 12.0])
    # p = 1: object 0 from (1 km: 6, 3 km: 12) -> (6 + 4) / (1 + 1/3) = 7.5; object 1 from
    # (1 km: 0, 2 km: 12) -> 6 / 1.5 = 4; object 2 from (3 km: 0, 2 km: 6) -> 3 / (5/6) = 3.6
    errs = np.array([0.0 - 7.5, 6.0 - 4.0, 12.0 - 3.6])
    assert loo_rms(three, h, p=1.0) == pytest.approx(np.sqrt(np.mean(errs**2)))


def test_choose_p_refuses_bad_grids_and_reports_no_choice():
    two = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    for bad in ([], [-0.5, 1.0]):
        with pytest.raises(ValueError, match=r"^p_grid must be a non-empty array of powers >= 0$"):
            choose_p_loo(two, [0.0, 1.0], p_grid=bad)
    one = choose_p_loo(two, [0.0, 1.0], p_grid=[0.0])  # a single power, zero allowed
    assert one.p == 0.0 and one.rms_km == pytest.approx(1.0)
    none = choose_p_loo(two[:1], [0.0], p_grid=[1.0, 2.0])
    assert np.isnan(none.p) and np.isnan(none.rms_km)
    assert none.p_grid.tolist() == [1.0, 2.0] and np.isnan(none.rms_grid_km).all()


def test_power_grid_counts_and_rounds():
    assert power_grid(0.5, 6.0, 0.25).tolist() == [0.5 + 0.25 * k for k in range(23)]
    assert power_grid(0.1, 0.3, 0.1).tolist() == [0.1, 0.2, 0.3]
    assert power_grid(2.0, 2.0, 1.0).tolist() == [2.0]
    assert power_grid(1.0, 1.0000004, 1e-7).tolist()[-1] == 1.0  # rounded to 1e-6
    assert len(power_grid(3.0, 4.0, 0.5, max_powers=3)) == 3
    with pytest.raises(ValueError, match=r"3:4:0.25 makes 5 powers, over 4"):
        power_grid(3.0, 4.0, 0.25, max_powers=4)
    with pytest.raises(ValueError, match=r"need 0 <= start <= stop"):
        power_grid(1.0, 2.0, np.inf)
    assert radius_units_to_km(0.05, unit_radius_km=1737.4) == pytest.approx(86.87)
