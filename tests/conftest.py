"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root."""
    return REPO


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The project's reference data folder beside the checkout (``../shared/data``).

    It exists beside a developer's checkout and in CI, not in a user's fresh clone: tests that
    need it are skipped there, with this reason.
    """
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data (full reference data) is not beside this checkout")
    return SHARED_DATA
