"""The runner: takes one image through the stages, reusing what is already computed.

For each stage in order it computes the key (stage version + resolved config section + keys of
every earlier stage + digests of the input files it uses), reuses a complete directory with
that key, or else computes the stage under a lock into a temporary directory that is renamed
into place with its manifest. Nothing is written for an image before its inputs are validated.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pipeline import __version__
from pipeline.core.config import Settings, dump_settings, resolve_resource
from pipeline.core.errors import InputError, StageError
from pipeline.io.atomic import atomic_write
from pipeline.io.imageio import image_size, read_image
from pipeline.io.sidecar import FRAME, Sidecar, load_sidecar, sidecar_path_for, write_json_atomic
from pipeline.io.stagefiles import FIX_SCHEMA
from pipeline.run.registry import available_stages
from pipeline.run.stage import Outcome, Stage, StageContext
from pipeline.run.store import (
    StageStore,
    changed_outputs,
    output_digests,
    read_manifest,
    resource_digest,
    stage_key,
)

log = logging.getLogger("selenofix")


@dataclass
class StageReport:
    """What happened to one stage in a run."""

    name: str
    key: str
    action: str  # "computed" | "reused" | "skipped"
    elapsed_s: float
    outcome: str = "ok"
    reason: str = ""
    directory: Path | None = None


@dataclass
class ImageResult:
    """How one image ended: ``fixed``, ``no_fix`` or ``partial`` (stopped by ``--to``)."""

    image_id: str
    status: str
    reason: str = ""
    stages: list[StageReport] = field(default_factory=list)
    image_dir: Path | None = None


@dataclass(frozen=True)
class PreparedImage:
    """A validated input image: its paths, sidecar and the digests of what the stages read."""

    image_path: Path
    meta_path: Path
    sidecar: Sidecar
    digests: dict[str, str]
    resources: dict[str, Path]


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def prepare_image(image_path: str | Path, *, meta_path: str | Path | None,
                  settings: Settings, stages: Sequence[type[Stage]],
                  read_pixels: bool = True) -> PreparedImage:
    """Validate an image, its sidecar and the resources its stages use; write nothing.

    The image's size is read from its header first and an image over
    ``correct.max_megapixels`` (when the configuration has that section) is refused before
    any pixel is decoded; then, with ``read_pixels``, the whole image is read (a missing,
    unreadable or truncated one fails here); without it (``selenofix status``) only the
    header.

    Raises
    ------
    InputError
        Naming the file at fault.
    """
    image_path = Path(image_path)
    limit = getattr(settings.sections.get("correct"), "max_megapixels", None)
    height, width, _ = image_size(image_path)
    if limit is not None and width * height / 1e6 > limit:
        read_image(image_path, max_megapixels=limit, limit_name="correct.max_megapixels")
    if read_pixels:
        shape = read_image(image_path)[0].shape
    else:
        shape = (height, width)
    meta = Path(meta_path) if meta_path is not None else sidecar_path_for(image_path)
    sidecar = load_sidecar(meta)
    check_image_size(shape, sidecar, image_path)
    used = {r for s in stages for r in s.uses}
    resources: dict[str, Path] = {"image": image_path, "meta": meta}
    if "dem" in used:
        resources["dem"] = resolve_resource(settings.dem.path)
    if "catalogue" in used:
        resources["catalogue"] = resolve_resource(settings.catalogue.path)
    digests = {}
    for name, path in resources.items():
        if not path.is_file():
            raise InputError(path, f"{name} file not found (configured in section '{name}')")
        digests[name] = resource_digest(path)
    return PreparedImage(image_path=image_path, meta_path=meta, sidecar=sidecar,
                         digests=digests, resources=resources)


def check_image_size(shape, sidecar: Sidecar, image_path: Path) -> None:
    """The image's (H, W) must be the sidecar camera's (height, width); InputError naming the
    image otherwise (a camera block the camera model refuses names the sidecar)."""
    from pipeline.geometry.camera import camera_from_sidecar

    cam = camera_from_sidecar(sidecar.camera, path=sidecar.path)
    if tuple(shape) != (cam.height, cam.width):
        raise InputError(image_path, f"image is {shape[1]} x {shape[0]} px, "
                                     f"the sidecar's camera {cam.width} x {cam.height}")


def plan_keys(stages: Sequence[type[Stage]], settings: Settings,
              digests: dict[str, str]) -> dict[str, str]:
    """The key of every stage for these inputs and this configuration, in order."""
    keys: dict[str, str] = {}
    for stage in stages:
        upstream = dict(keys)
        inputs = {r: digests[r] for r in stage.uses}
        keys[stage.name] = stage_key(stage.name, stage.version, settings.section_dict(stage.name),
                                     upstream, inputs)
    return keys


def _check_order(stages: Sequence[type[Stage]]) -> None:
    seen: set[str] = set()
    for stage in stages:
        for need in stage.needs:
            if need not in seen:
                raise StageError(f"stage {stage.name!r} needs {need!r}, which does not run before")
        seen.add(stage.name)


def _selected(stages: Sequence[type[Stage]], from_stage: str | None,
              to_stage: str | None) -> tuple[int, int]:
    names = [s.name for s in stages]
    for opt, value in (("--from", from_stage), ("--to", to_stage)):
        if value is not None and value not in names:
            raise InputError(None, f"{opt} {value}: no such stage (stages: {', '.join(names)})")
    if not names:
        return 0, -1
    first = names.index(from_stage) if from_stage else 0
    last = names.index(to_stage) if to_stage else len(names) - 1
    if first > last:
        raise InputError(None, f"--from {from_stage} comes after --to {to_stage}")
    return first, last


def run_image(
    image_path: str | Path,
    *,
    settings: Settings,
    out_dir: str | Path,
    meta_path: str | Path | None = None,
    from_stage: str | None = None,
    to_stage: str | None = None,
    force: bool = False,
    stages: Sequence[type[Stage]] | None = None,
    show_progress: bool = False,
) -> ImageResult:
    """Take one image through the pipeline.

    Parameters
    ----------
    image_path : path
        The raw image.
    settings : Settings
        The resolved configuration.
    out_dir : path
        ``OUT``; the image's results go to ``OUT/<image_id>/``.
    meta_path : path, optional
        The sidecar (default: beside the image).
    from_stage, to_stage : str, optional
        First and last (inclusive) stage to run; the stages before ``from_stage`` must already
        have current results.
    force : bool
        Recompute the selected stages even when a current result exists.
    stages : sequence of Stage classes, optional
        Default: the stages of this installation.
    show_progress : bool
        Draw progress bars for long stages.

    Returns
    -------
    ImageResult

    Raises
    ------
    InputError
        For bad input (nothing is written) or a ``--from`` whose earlier stages are missing.
    """
    if stages is None:
        stages = available_stages()
    stages = list(stages)
    _check_order(stages)
    first, last = _selected(stages, from_stage, to_stage)
    prep = prepare_image(image_path, meta_path=meta_path, settings=settings, stages=stages)
    image_id = prep.sidecar.image_id
    image_dir = Path(out_dir) / image_id
    keys = plan_keys(stages, settings, prep.digests)
    stores = [StageStore(image_dir, i + 1, s.name) for i, s in enumerate(stages)]

    for stage, store in zip(stages[:first], stores[:first], strict=True):
        done = store.find_complete(stage.version, keys[stage.name])
        if done is None:
            raise InputError(
                store.root, f"--from {from_stage}: stage '{stage.name}' has no current result "
                f"(key {keys[stage.name]}); run without --from to compute it")
        changed = changed_outputs(done, read_manifest(done))
        if changed:
            raise InputError(
                done, f"--from {from_stage}: stage '{stage.name}' has files changed since it "
                f"wrote them ({', '.join(changed)}); run without --from to recompute it")

    checked: set[str] = set()
    for stage, store in zip(stages[first:last + 1], stores[first:last + 1], strict=True):
        # the stages to compute: what this machine or the data cannot do, before any output
        if force or store.find_complete(stage.version, keys[stage.name]) is None:
            stage.preflight(settings.section(stage.name), prep.sidecar)
            for name in set(stage.uses) - checked:
                _check_resource(name, prep.resources[name], prep.digests[name])
                checked.add(name)

    image_dir.mkdir(parents=True, exist_ok=True)
    _write_unless_same(image_dir / "config.yaml", dump_settings(settings))
    result = ImageResult(image_id=image_id, status="partial", image_dir=image_dir)
    inputs: dict[str, Path] = {}
    outcome = Outcome.ok()
    for i, (stage, store) in enumerate(zip(stages, stores, strict=True)):
        if i > last:
            break
        key = keys[stage.name]
        report = _run_stage(stage, store, key, prep=prep, settings=settings, inputs=dict(inputs),
                            keys=keys, force=force and i >= first, show_progress=show_progress)
        result.stages.append(report)
        inputs[stage.name] = report.directory
        outcome = Outcome(report.outcome, report.reason)
        if not outcome:
            break

    stage_keys = {r.name: f"v{stages[j].version}-{r.key}" for j, r in enumerate(result.stages)}
    run_doc = {"schema": "selenofix.run/1", "image_id": image_id,
               "image": str(prep.image_path.resolve()), "meta": str(prep.meta_path.resolve()),
               "selenofix_version": __version__, "finished_utc": _utc_now(),
               "config_sources": list(settings.sources), "stages": stage_keys}
    _write_unless_same(image_dir / "run.json", run_doc, ignore=("finished_utc",))

    if not outcome:
        result.status, result.reason = "no_fix", outcome.reason
        # the stopping stage's own fix.json keeps what it found (resect: the counts, the
        # failed checks with their values and limits, the rejected estimate)
        last = result.stages[-1].directory if result.stages else None
        kept = (_read_json(last / "fix.json")
                if last is not None and (last / "fix.json").is_file() else {})
        _write_fix(image_dir, {**kept, "schema": FIX_SCHEMA, "image_id": image_id,
                               "status": "no_fix", "reason": outcome.reason, "frame": FRAME,
                               "stages": stage_keys}, None)
    elif len(result.stages) == len(stages) or _fix_in(result):
        fix_dir = _fix_in(result)
        if fix_dir is None:
            result.status = "partial"
            result.reason = "this version has no stage that writes fix.json"
        else:
            fix = _read_json(fix_dir / "fix.json")
            fix["stages"] = stage_keys
            _write_fix(image_dir, fix, fix_dir)
            result.status = fix.get("status", "no_fix")
            result.reason = fix.get("reason", "")
    return result


def _check_resource(name: str, path: Path, digest: str) -> None:
    """A DEM or catalogue a stage to compute will read, refused now if unreadable (the image
    and sidecar are read by :func:`prepare_image`); once per file content and process."""
    if (name, digest) in _RESOURCES_CHECKED:
        return
    if name == "dem":
        from pipeline.geometry.dem import check_dem

        check_dem(path)
    elif name == "catalogue":
        from pipeline.catalogue.catalogue import load_catalogue

        load_catalogue(path)  # kept in memory for the stage
    _RESOURCES_CHECKED.add((name, digest))


_RESOURCES_CHECKED: set[tuple[str, str]] = set()  # (resource, SHA-256) found readable


def _fix_in(result: ImageResult) -> Path | None:
    for report in reversed(result.stages):
        if report.directory is not None and (report.directory / "fix.json").is_file():
            return report.directory
    return None


def _read_json(path: Path) -> dict[str, Any]:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _write_fix(image_dir: Path, fix: dict[str, Any], fix_dir: Path | None) -> None:
    """``OUT/<image_id>/fix.json``, and beside it a copy of the fixed camera's ``camera.tsai``
    (the ASP pinhole model of stage ``resect``) or none: a fix that is not ``fixed`` leaves
    no camera from an earlier run behind."""
    tsai = None if fix_dir is None or fix.get("status") != "fixed" else fix_dir / "camera.tsai"
    if tsai is not None and tsai.is_file():
        _write_unless_same(image_dir / "camera.tsai", tsai.read_text(encoding="utf-8"))
    elif (image_dir / "camera.tsai").exists():
        (image_dir / "camera.tsai").unlink()
    _write_unless_same(image_dir / "fix.json", fix)


def _write_text_atomic(path: Path, text: str) -> None:
    with atomic_write(path) as fh:
        fh.write(text)


def _write_unless_same(path: Path, content: str | dict[str, Any], *,
                       ignore: tuple[str, ...] = ()) -> None:
    """Write a text or JSON file atomically; where it cannot be written (a read-only or full
    ``OUT``) and already holds this content (JSON: but for the keys ``ignore``), keep it, so
    a finished result is reused from a folder that cannot be written."""
    try:
        if isinstance(content, str):
            _write_text_atomic(path, content)
        else:
            write_json_atomic(path, content)
    except OSError:
        if not _holds(path, content, ignore):
            raise


def _holds(path: Path, content: str | dict[str, Any], ignore: tuple[str, ...]) -> bool:
    try:
        if isinstance(content, str):
            return path.read_text(encoding="utf-8") == content
        old = _read_json(path)
    except (OSError, ValueError, RecursionError):
        return False
    new = json.loads(json.dumps(content, default=str))
    return ({k: v for k, v in old.items() if k not in ignore}
            == {k: v for k, v in new.items() if k not in ignore})


def _run_stage(stage: type[Stage], store: StageStore, key: str, *, prep: PreparedImage,
               settings: Settings, inputs: dict[str, Path], keys: dict[str, str], force: bool,
               show_progress: bool) -> StageReport:
    t0 = time.perf_counter()
    found = None if force else store.find_complete(stage.version, key)
    manifest = _intact(stage, found)
    if manifest is not None:
        return _reused(stage, store, key, found, manifest, t0)
    with store.lock():
        if not force and found is None:  # another process may have computed it meanwhile
            found = store.find_complete(stage.version, key)
            manifest = _intact(stage, found)
            if manifest is not None:
                return _reused(stage, store, key, found, manifest, t0)
        store.clean_stale()
        tmp = store.new_tmp()
        started = _utc_now()
        ctx = StageContext(image_id=prep.sidecar.image_id, image_path=prep.image_path,
                           meta_path=prep.meta_path, sidecar=prep.sidecar,
                           config=settings.section(stage.name), settings=settings,
                           inputs=inputs, out=tmp,
                           resources={r: prep.resources[r] for r in stage.uses},
                           log=log.getChild(stage.name), show_progress=show_progress)
        try:
            outcome = stage().run(ctx)
            if outcome is None:
                outcome = Outcome.ok()
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        elapsed = time.perf_counter() - t0
        upstream = {name: keys[name] for name in inputs}
        manifest = {
            "schema": "selenofix.manifest/1", "stage": stage.name, "version": stage.version,
            "key": key, "config": settings.section_dict(stage.name), "upstream": upstream,
            "inputs": {r: {"path": str(prep.resources[r].resolve()), "sha256": prep.digests[r]}
                       for r in stage.uses},
            "package_version": __version__, "started_utc": started, "finished_utc": _utc_now(),
            "elapsed_s": round(elapsed, 6),
            "outcome": {"status": outcome.status, "reason": outcome.reason},
            "files": sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file()),
            "file_sha256": output_digests(tmp),
        }
        final = store.commit(tmp, stage.version, key, manifest)
    log.info("%s: computed in %.2f s (%s)", stage.name, elapsed, final.name)
    return StageReport(stage.name, key, "computed", elapsed, outcome.status, outcome.reason, final)


def _intact(stage: type[Stage], done: Path | None) -> dict[str, Any] | None:
    """The manifest of ``done`` when its files are as it recorded them; None (recompute) when
    there is none or a file was edited, damaged or removed since (a warning names it)."""
    if done is None:
        return None
    manifest = read_manifest(done)
    changed = changed_outputs(done, manifest)
    if not changed:
        return manifest
    shown = ", ".join(changed[:3]) + (f" and {len(changed) - 3} more" if len(changed) > 3 else "")
    log.warning("%s: %s in %s changed since the stage wrote it; recomputing", stage.name,
                shown, done)
    return None


def _reused(stage: type[Stage], store: StageStore, key: str, done: Path,
            manifest: dict[str, Any], t0: float) -> StageReport:
    if store.latest() != done.resolve():
        store.set_latest(done)
    outcome = manifest.get("outcome", {})
    log.info("%s: reused %s", stage.name, done.name)
    return StageReport(stage.name, key, "reused", time.perf_counter() - t0,
                       outcome.get("status", "ok"), outcome.get("reason", ""), done)
