"""pipeline.simulate.crater_profile: shape, depth laws (against the Wu et al. depths), SFD."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.simulate import crater_profile as cp


@pytest.mark.parametrize("diameter", [3.0, 40.0])
def test_profile_shape(diameter):
    depth = float(cp.crater_depth_km([diameter], mode="fresh")[0])
    r = np.linspace(0, 4, 4001)
    z = cp.crater_profile(r, diameter_km=diameter, depth_km=depth)
    rim = cp.RIM_FRACTION * depth
    i1 = np.searchsorted(r, 1.0)
    assert z[i1] == pytest.approx(rim, rel=1e-3)           # rim crest at r = 1
    assert np.max(np.abs(np.diff(z))) < 0.01 * depth        # continuous
    assert z[-1] == 0.0 and z[np.searchsorted(r, cp.EJECTA_END)] == 0.0
    floor = z[: i1 // 4].min()
    assert rim - floor == pytest.approx(depth, rel=0.25 if diameter > 15 else 1e-6)


def test_fresh_and_population_depths():
    d = np.array([2.0, 10.0, 50.0, 200.0])
    fresh = cp.fresh_depth_km(d)
    assert fresh[0] / d[0] == pytest.approx(0.196 * 2.0**0.01, rel=1e-6)   # ~0.2 simple
    assert np.all(np.diff(fresh[1:] / d[1:]) < 0)          # d/D falls for complex craters
    assert fresh[1] / d[1] == pytest.approx(fresh[0] / d[0], rel=0.03)
    pop = cp.crater_depth_km(d, mode="median")
    assert np.all(pop <= fresh)
    a = cp.crater_depth_km(d, crater_ids=["a", "b", "c", "d"], mode="population")
    b = cp.crater_depth_km(d, crater_ids=["a", "b", "c", "d"], mode="population")
    np.testing.assert_array_equal(a, b)                      # seeded by the id
    with pytest.raises(ValueError):
        cp.crater_depth_km(d, mode="nonsense")


def test_smoothed_profile_keeps_volume_and_tends_to_the_profile():
    r = np.linspace(0, 6, 6001)
    kw = dict(diameter_km=40.0, depth_km=2.0)
    z = cp.crater_profile(r, **kw)
    zs = cp.smoothed_profile(r, sigma_km=4.0, **kw)
    vol = np.trapezoid(z * r, r)
    assert np.trapezoid(zs * r, r) == pytest.approx(vol, abs=0.01 * np.trapezoid(abs(z) * r, r))
    assert zs.min() > z.min()                                 # blurred bowl is shallower
    tight = cp.smoothed_profile(r, sigma_km=0.05, n=1600, **kw)
    assert np.max(np.abs(tight - z)) < 0.05 * 2.0


def test_sfd_counts_and_slope():
    rng = np.random.default_rng(1)
    d = cp.sample_sfd(1e5, d_min_km=0.5, d_max_km=50.0, n1_per_km2=0.01, slope=-2.0, rng=rng)
    expected = 1e5 * 0.01 * (0.5**-2 - 50.0**-2)
    assert abs(d.size - expected) < 5 * np.sqrt(expected)
    assert d.min() >= 0.5 and d.max() <= 50.0
    n1, n2 = (d >= 1.0).sum(), (d >= 2.0).sum()
    assert n1 / n2 == pytest.approx(4.0, rel=0.15)            # N(>D) ~ D^-2
    with pytest.raises(ValueError):
        cp.sample_sfd(1.0, d_min_km=2.0, d_max_km=1.0, rng=rng)


def test_population_law_against_the_catalogue_depths():
    """Project data: the unified catalogue carries the Wu et al. (2022) depths."""
    from pipeline.catalogue.catalogue import load_catalogue

    cat = load_catalogue()
    dep = cat.column("depth_km").astype(float)
    dia = cat.column("diameter_km").astype(float)
    ok = np.isfinite(dep) & (dep > 0)
    for lo, hi in ((1.0, 5.0), (5.0, 15.0), (20.0, 60.0)):
        m = ok & (dia >= lo) & (dia < hi)
        measured = np.median(dep[m] / dia[m])
        model = np.median(cp.population_depth_ratio(dia[m]))
        assert model == pytest.approx(measured, rel=0.25), (lo, hi, measured, model)
