"""Archive reprocessing: many images through the pipeline, isolated, resumable, in parallel.

One code path for every way of running: the work is submitted to a
:class:`concurrent.futures.Executor`, which is a local process pool (``--jobs N``) or a Dask
cluster's executor (``--dask local:N`` starts a LocalCluster, ``--dask tcp://HOST:PORT`` uses a
running scheduler). Each image runs in a worker process; its outcome (or the reason it failed) is
written by the driver, one transaction per image, to ``OUT/index.sqlite``. A rerun after a crash
skips the images whose row is terminal for the same inputs and configuration, and the store of
intermediates makes any redone image reuse the stages it had finished.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import json
import multiprocessing
import os
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tqdm import tqdm

from pipeline.core.config import DEFAULT_CONFIG, dump_settings
from pipeline.core.errors import InputError
from pipeline.io.sidecar import sidecar_path_for
from pipeline.run.batch_index import INDEX_NAME, open_index, read_index, write_row
from pipeline.run.registry import load_settings

TERMINAL = ("fixed", "no_fix", "bad_input")


@dataclass(frozen=True)
class BatchSummary:
    """Counts of a finished batch, by status, and the exit status they give."""

    counts: dict[str, int]
    skipped: int
    exit_status: int
    index_path: Path


def input_key(image: Path, settings_text: str) -> str:
    """Digest of an image, its sidecar (when present) and the resolved configuration."""
    from pipeline.run.store import sha256_file

    h = hashlib.sha256(settings_text.encode())
    for p in (image, sidecar_path_for(image)):
        h.update(sha256_file(p).encode() if p.is_file() else b"-")
    return h.hexdigest()[:16]


def check_image_ids(images: Sequence[Path], *,
                    recorded: Sequence[dict[str, Any]] = ()) -> None:
    """Refuse inputs whose sidecars name one ``image_id``: their results share one folder.

    Parameters
    ----------
    images : sequence of Path
        The inputs of a run or batch; an image whose sidecar cannot be read is left to the
        run, which records it as bad input.
    recorded : sequence of dict
        Rows of an existing batch index (``input_path``, ``image_id``, ``status``): an
        ``image_id`` that another input still on disk holds there is a clash too.

    Raises
    ------
    InputError
        Naming both sidecars (or the sidecar and the recorded input) and the ``image_id``.
    """
    from pipeline.io.sidecar import load_sidecar

    owner: dict[str, Path] = {}
    for row in recorded:
        if row.get("status") != "bad_input" and Path(str(row["input_path"])).is_file():
            owner.setdefault(str(row["image_id"]), Path(str(row["input_path"])))
    seen: dict[str, Path] = {}
    for image in images:
        meta = sidecar_path_for(image)
        try:
            image_id = load_sidecar(meta).image_id
        except InputError:
            continue
        first = seen.get(image_id)
        if first is not None:
            raise InputError(meta, f"image_id {image_id!r} is also that of {first}: their "
                             "results would share one folder (give each image its own "
                             "image_id)")
        seen[image_id] = meta
        other = owner.get(image_id)
        if other is not None and other.resolve() != Path(image).resolve():
            raise InputError(meta, f"image_id {image_id!r} is that of {other}, already in the "
                             "batch index: their results would share one folder (give this "
                             "image another image_id, or another --out)")


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _angle_deg(r1, r2) -> float:
    import numpy as np

    c = (np.trace(np.asarray(r1) @ np.asarray(r2).T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def truth_errors(image: Path, fix: dict[str, Any]) -> dict[str, float | None]:
    """Position and attitude error of a fix against ``<stem>.truth.json`` beside the image.

    The truth file holds ``position_km`` (ME) and ``cam_from_world_rotation`` of the exposure.
    """
    import numpy as np

    truth_path = image.with_name(image.stem + ".truth.json")
    if fix.get("status") != "fixed" or not truth_path.is_file():
        return {"position_error_km": None, "attitude_error_deg": None}
    truth = json.loads(truth_path.read_text())
    pos = truth.get("position_km") or truth.get("pose", {}).get("position_km")
    rot = truth.get("cam_from_world_rotation") or truth.get("pose", {}).get(
        "cam_from_world_rotation")
    out: dict[str, float | None] = {"position_error_km": None, "attitude_error_deg": None}
    if pos is not None:
        out["position_error_km"] = float(np.linalg.norm(np.subtract(fix["position_km"], pos)))
    if rot is not None:
        out["attitude_error_deg"] = _angle_deg(fix["cam_from_world_rotation"], rot)
    return out


def load_stage_list(ref: str | None) -> list | None:
    """The stages named by ``"package.module:ATTRIBUTE"`` (None: this installation's stages)."""
    if ref is None:
        return None
    import importlib

    module, _, attr = ref.partition(":")
    return list(getattr(importlib.import_module(module), attr))


def process_image(image: str, out: str, config_files: Sequence[str],
                  overrides: Sequence[str], stages_ref: str | None = None,
                  report: bool = True) -> dict[str, Any]:
    """Run one image (in a worker process); never raises for a bad image.

    ``stages_ref`` names another list of stages (``"module:ATTRIBUTE"``), e.g. for tests.

    Returns
    -------
    dict
        A row of the index (without ``attempts``).
    """
    from pipeline.run.runner import run_image

    t0 = time.perf_counter()
    path = Path(image)
    row: dict[str, Any] = {"input_path": str(path.resolve()), "image_id": path.stem}
    try:
        stages = load_stage_list(stages_ref)
        settings = load_settings(config_files, overrides, stages=stages,
                                 default_file=None if stages is not None else DEFAULT_CONFIG)
        row["input_key"] = input_key(path, dump_settings(settings))
        result = run_image(path, settings=settings, out_dir=out, stages=stages)
        row.update(image_id=result.image_id, status=result.status, reason=result.reason,
                   stages=json.dumps({r.name: r.key for r in result.stages}))
        fix_path = Path(out) / result.image_id / "fix.json"
        if fix_path.is_file():
            fix = json.loads(fix_path.read_text())
            for k in ("latitude_deg", "longitude_deg", "altitude_km", "n_detected",
                      "n_inliers", "reprojection_rms_px"):
                row[k] = fix.get(k)
            row.update(truth_errors(path, fix))
        try:
            if report:
                from pipeline.run.report import write_image_report

                write_image_report(Path(out) / result.image_id)
        except Exception as exc:  # a report is a view: its failure does not fail the image
            row["reason"] = (row.get("reason") or "") + f" [report not written: {exc}]"
    except InputError as exc:
        row.update(status="bad_input", reason=str(exc))
    except Exception as exc:  # isolated: the batch goes on, the reason is recorded
        last = traceback.extract_tb(exc.__traceback__)[-1]
        row.update(status="failed", reason=f"{type(exc).__name__}: {exc} "
                   f"({Path(last.filename).name}:{last.lineno})")
    row["elapsed_s"] = round(time.perf_counter() - t0, 3)
    row["finished_utc"] = _utc_now()
    return row


def _die_with_driver(driver_pid: int, period_s: float = 0.5) -> None:
    """Initializer of a local worker: a daemon thread ends the worker (``os._exit``) once its
    driver is gone, so a batch killed with SIGKILL leaves no worker computing on (the worker
    is re-parented then, and its parent's pid changes)."""
    import threading

    def watch() -> None:
        while os.getppid() == driver_pid:
            time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-driver", daemon=True).start()


@contextlib.contextmanager
def make_executor(jobs: int, dask: str | None) -> Iterator[cf.Executor]:
    """The executor for a batch: a process pool, or a Dask cluster's executor.

    Parameters
    ----------
    jobs : int
        Worker processes of the local pool (ignored with ``dask``).
    dask : str or None
        ``local:N`` (start a LocalCluster of N single-threaded worker processes) or the address
        of a running scheduler (``tcp://HOST:PORT``).
    """
    if dask is None:
        with cf.ProcessPoolExecutor(max_workers=max(1, jobs),
                                    mp_context=multiprocessing.get_context("spawn"),
                                    initializer=_die_with_driver,
                                    initargs=(os.getpid(),)) as pool:
            yield pool
        return
    from distributed import Client, LocalCluster

    if dask.startswith("local:"):
        try:
            n = int(dask.split(":", 1)[1])
        except ValueError:
            raise InputError(None, f"--dask {dask}: expected local:N") from None
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
            cluster.close()
    else:
        try:
            client = Client(dask, timeout=30)
        except (OSError, ValueError, TypeError) as exc:  # no answer; an address it cannot use
            raise InputError(None, f"--dask {dask}: no scheduler answers ({exc})") from None
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()


def run_batch(
    images: Sequence[Path],
    *,
    out: str | Path,
    config_files: Sequence[str] = (),
    overrides: Sequence[str] = (),
    jobs: int = 1,
    dask: str | None = None,
    max_attempts: int = 3,
    show_progress: bool = True,
    stages_ref: str | None = None,
    reports: bool = True,
) -> BatchSummary:
    """Process images, recording each outcome in ``OUT/index.sqlite``.

    Parameters
    ----------
    images : sequence of Path
        The inputs (see :func:`pipeline.io.inputs.expand_inputs`).
    out : path
        Output folder; each image in ``OUT/<image_id>/``, the index in ``OUT/index.sqlite``.
    config_files, overrides
        As for ``selenofix run``; resolved once here (a bad config stops the batch at once).
    jobs : int
        Local worker processes.
    dask : str, optional
        ``local:N`` or ``tcp://HOST:PORT``.
    max_attempts : int
        How often an image is retried when its worker died (a killed process, a lost Dask
        worker) before it is recorded as failed.
    show_progress : bool
        Draw a progress bar.
    stages_ref : str, optional
        ``"module:ATTRIBUTE"`` naming another list of stages (default: this installation's).
    reports : bool
        Write ``OUT/<image_id>/report.html`` per image and ``OUT/index.html``.

    Returns
    -------
    BatchSummary
    """
    out = Path(out)
    stages = load_stage_list(stages_ref)
    settings_text = dump_settings(load_settings(
        config_files, overrides, stages=stages,
        default_file=None if stages is not None else DEFAULT_CONFIG))
    recorded = read_index(out / INDEX_NAME) if (out / INDEX_NAME).is_file() else []
    check_image_ids(images, recorded=recorded)  # before anything is written
    if dask is not None and not dask.startswith("local:"):
        with make_executor(jobs, dask):  # a scheduler that does not answer: nothing written
            pass
    con = open_index(out / INDEX_NAME)
    done = {r[0]: r[1] for r in con.execute(
        "SELECT input_path, input_key FROM images WHERE status IN (?, ?, ?)", TERMINAL)}
    # an image whose report was not written (a full disk) is redone: its stages are reused
    unreported = {r[0] for r in con.execute(
        "SELECT input_path, image_id FROM images WHERE status IN (?, ?)", TERMINAL[:2])
        if reports and not (out / str(r[1]) / "report.html").is_file()}
    todo, skipped = [], 0
    for image in images:
        key_path = str(Path(image).resolve())
        try:
            key = input_key(Path(image), settings_text)
        except OSError:
            key = None
        if key is not None and done.get(key_path) == key and key_path not in unreported:
            skipped += 1
        else:
            todo.append(Path(image))
    attempts = {str(p.resolve()): 0 for p in todo}
    bar = tqdm(total=len(todo), disable=not show_progress, unit="image", desc="batch")
    pending = list(todo)
    while pending:  # a local pool broken by a dead worker is replaced; Dask reschedules itself
        # no more local workers than images: each holds the catalogue and the DEM
        with make_executor(min(jobs, len(pending)), dask) as executor:
            futures = {executor.submit(process_image, str(p), str(out), list(config_files),
                                       list(overrides), stages_ref, reports): p
                       for p in pending}
            pending = []
            for fut in cf.as_completed(futures):
                image = futures[fut]
                key_path = str(image.resolve())
                attempts[key_path] += 1
                try:
                    row = fut.result()
                except Exception as exc:  # the worker died (killed process, lost Dask worker)
                    if attempts[key_path] < max_attempts:
                        pending.append(image)
                        continue
                    row = {"input_path": key_path, "image_id": image.stem, "status": "failed",
                           "reason": f"worker died {attempts[key_path]} times ({exc})",
                           "finished_utc": _utc_now()}
                row["attempts"] = attempts[key_path]
                write_row(con, row)
                bar.update(1)
    bar.close()
    if reports:
        from pipeline.run.report import write_batch_report

        write_batch_report(out)
    counts: dict[str, int] = {}
    wanted = {str(Path(p).resolve()) for p in images}
    for path, status in con.execute("SELECT input_path, status FROM images"):
        if path in wanted:
            counts[status] = counts.get(status, 0) + 1
    con.close()
    if counts.get("bad_input"):
        code = 2
    elif any(s not in ("fixed", "no_fix") for s in counts):
        code = 1
    else:
        code = 0
    return BatchSummary(counts=counts, skipped=skipped, exit_status=code,
                        index_path=out / INDEX_NAME)
