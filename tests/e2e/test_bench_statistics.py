"""Statistics of the benchmarks: the fix-rate intervals of bench_fix and the orbit axes of
scripts/real_fix_diagnostics.py."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def test_rate_ci_of_fix_counts():
    from bench.bench_fix import rate_ci

    none_wrong = rate_ci(0, 200)
    # exact one-sided 95 % bound of 0 in n: 1 - 0.05^(1/n), about 3/n ("rule of three")
    assert none_wrong["upper95"] == pytest.approx(1 - 0.05 ** (1 / 200), rel=1e-6)
    assert none_wrong["ci95"][0] == 0.0
    lo, hi = rate_ci(196, 200)["ci95"]
    assert lo < 0.98 < hi and lo == pytest.approx(0.9497, abs=1e-3)
    assert rate_ci(0, 0) == {"ci95": [None, None], "upper95": None}


def test_orbit_axes():
    spec = importlib.util.spec_from_file_location(
        "real_fix_diagnostics", REPO / "scripts" / "real_fix_diagnostics.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    c0 = np.array([1838.0, 0.0, 0.0])
    c1 = np.array([1838.0, 30.0, 5.0])  # 30 km east, 5 km north, same radius at first order
    A = mod.orbit_axes(c0, c1)
    np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(A[2], [1.0, 0.0, 0.0])  # radial
    np.testing.assert_allclose(A[0], np.array([0.0, 30.0, 5.0]) / np.hypot(30, 5), atol=1e-12)
    assert np.linalg.det(A) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        mod.orbit_axes(c0, c1[:2])
