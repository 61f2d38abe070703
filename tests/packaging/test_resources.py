"""Where the configuration's files are found: the bundled resources, SELENOFIX_DATA, the
current directory (``pipeline.core.config.resource_root`` and ``resolve_resource``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.core.config import (
    DATA_ENV,
    DEFAULT_CATALOGUE,
    DEFAULT_CONFIG,
    DEFAULT_DEM,
    CatalogueConfig,
    DemConfig,
    resolve_resource,
    resource_path,
    resource_root,
)

REPO = Path(__file__).resolve().parents[2]


def test_in_the_checkout_the_resources_are_its_top_level_folders():
    # the checkout has no pipeline/_resources (setup.py writes it only into a wheel's build)
    assert not (REPO / "pipeline" / "_resources").exists()
    assert resource_root() == REPO
    assert DEFAULT_CONFIG == REPO / "configs" / "default.yaml" and DEFAULT_CONFIG.is_file()
    assert DEFAULT_DEM == REPO / "data" / "dem" / "LDEM_4.LBL" and DEFAULT_DEM.is_file()
    assert DEFAULT_CATALOGUE == REPO / "data" / "catalogue" / "unified.parquet"
    assert DEFAULT_CATALOGUE.is_file()
    assert resource_path("configs/suites.yaml") == REPO / "configs" / "suites.yaml"


def test_a_relative_path_falls_back_to_the_bundled_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing here
    assert resolve_resource(DemConfig.path, environ={}) == REPO / "data/dem/LDEM_4.LBL"
    assert resolve_resource(CatalogueConfig.path, environ={}) == DEFAULT_CATALOGUE
    # what exists nowhere is named at its bundled place, for the caller's error
    assert resolve_resource("data/dem/none.tif", environ={}) == REPO / "data/dem/none.tif"


def test_an_absolute_path_is_kept(tmp_path):
    f = tmp_path / "my_dem.tif"
    assert resolve_resource(f, environ={DATA_ENV: str(tmp_path / "elsewhere")}) == f
    assert resolve_resource(str(f), environ={}) == f


def test_the_current_directory_comes_before_the_bundled_file(tmp_path, monkeypatch):
    (tmp_path / "data" / "dem").mkdir(parents=True)
    mine = tmp_path / "data" / "dem" / "LDEM_4.LBL"
    mine.write_text("a user's label")
    monkeypatch.chdir(tmp_path)
    assert resolve_resource("data/dem/LDEM_4.LBL", environ={}) == mine


def test_selenofix_data_comes_first_and_drops_the_leading_data(tmp_path, monkeypatch):
    big = tmp_path / "big"
    (big / "dem").mkdir(parents=True)
    (big / "dem" / "LDEM_4.LBL").write_text("a larger DEM")
    (big / "dem" / "SLDEM.tif").write_text("another")
    here = tmp_path / "here"
    (here / "data" / "dem").mkdir(parents=True)
    (here / "data" / "dem" / "LDEM_4.LBL").write_text("the current directory's")
    monkeypatch.chdir(here)
    env = {DATA_ENV: str(big)}
    assert resolve_resource("data/dem/LDEM_4.LBL", environ=env) == big / "dem" / "LDEM_4.LBL"
    assert resolve_resource("data/dem/SLDEM.tif", environ=env) == big / "dem" / "SLDEM.tif"
    assert resolve_resource("dem/SLDEM.tif", environ=env) == big / "dem" / "SLDEM.tif"
    # a file the folder lacks comes from the current directory, then the bundled data
    assert resolve_resource(CatalogueConfig.path, environ=env) == DEFAULT_CATALOGUE
    (big / "dem" / "LDEM_4.LBL").unlink()
    assert resolve_resource("data/dem/LDEM_4.LBL", environ=env) == (
        here / "data" / "dem" / "LDEM_4.LBL")


def test_selenofix_data_is_read_from_the_environment(tmp_path, monkeypatch):
    (tmp_path / "catalogue").mkdir()
    (tmp_path / "catalogue" / "unified.parquet").write_bytes(b"PAR1")
    monkeypatch.setenv(DATA_ENV, str(tmp_path))
    assert resolve_resource(CatalogueConfig.path) == tmp_path / "catalogue" / "unified.parquet"
    monkeypatch.delenv(DATA_ENV)
    assert resolve_resource(CatalogueConfig.path) == DEFAULT_CATALOGUE


@pytest.mark.parametrize("value", ["", None])
def test_an_empty_selenofix_data_is_no_folder(value, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = {} if value is None else {DATA_ENV: value}
    assert resolve_resource(DemConfig.path, environ=env) == DEFAULT_DEM
