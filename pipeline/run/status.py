"""What has been computed for an image, and whether it is still current."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.core.config import read_config_file
from pipeline.core.errors import InputError
from pipeline.run.registry import available_stages, settings_from_dict
from pipeline.run.run_folders import read_json
from pipeline.run.runner import plan_keys, prepare_image
from pipeline.run.store import StageStore, changed_outputs, read_manifest


def image_status(image_dir: str | Path, *, stages=None) -> list[dict[str, Any]]:
    """One row per stage of ``OUT/<image_id>``: key, whether current, timings, outcome.

    A stage is current when its ``latest`` key equals the key that the saved configuration
    and the present input files give now (an edited image, sidecar, DEM or catalogue, or a
    changed upstream stage, makes it stale). ``modified`` lists the stage's files that differ
    from the SHA-256 its manifest recorded (edited, damaged or removed: the next run
    recomputes the stage).

    Parameters
    ----------
    image_dir : path
        ``OUT/<image_id>``.
    stages : sequence of Stage classes, optional
        Default: the stages of this installation.

    Raises
    ------
    InputError
        When the folder is not an image's result folder.
    """
    if stages is None:
        stages = available_stages()

    image_dir = Path(image_dir)
    run_file, config_file = image_dir / "run.json", image_dir / "config.yaml"
    if not run_file.is_file() or not config_file.is_file():
        raise InputError(image_dir, "not a selenofix image result folder (no run.json)")
    run = read_json(run_file)
    settings = settings_from_dict(read_config_file(config_file),
                                  source=str(config_file),
                                  stages=stages)
    try:
        prep = prepare_image(run["image"], meta_path=run["meta"], settings=settings,
                             stages=stages, read_pixels=False)
        planned = plan_keys(stages, settings, prep.digests)
        problem = ""
    except InputError as exc:
        planned, problem = {}, str(exc)
    rows = []
    for i, stage in enumerate(stages):
        store = StageStore(image_dir, i + 1, stage.name)
        latest = store.latest()
        row: dict[str, Any] = {"stage": stage.name, "key": None, "current": False,
                               "elapsed_s": None, "finished_utc": None, "outcome": None,
                               "modified": []}
        if latest is not None:
            m = read_manifest(latest)
            row.update(key=m.get("key"), version=m.get("version"), elapsed_s=m.get("elapsed_s"),
                       finished_utc=m.get("finished_utc"),
                       outcome=m.get("outcome", {}).get("status"),
                       current=planned.get(stage.name) == m.get("key"),
                       modified=changed_outputs(latest, m))
        if problem:
            row["problem"] = problem
        rows.append(row)
    return rows
