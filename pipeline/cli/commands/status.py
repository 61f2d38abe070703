"""``selenofix status OUT/<image_id> | OUT``: each stage, its key, whether current, its timings.

Given an image's result folder, one row per stage; given a folder of results (the ``--out``
of ``run`` or of ``batch``), one row per image: its fix status and how many of its stages
are current.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pipeline.core.errors import InputError


def register(add) -> None:
    p = add("status", help="show each stage of an image's results (key, current or stale, "
            "time), or one line per image of a folder of results")
    p.add_argument("image_dir", metavar="OUT/IMAGE_ID|OUT")
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.set_defaults(func=main)


def image_folders(folder: Path) -> list[Path]:
    """The image result folders (``run.json`` in them) directly under ``folder``, sorted."""
    if not folder.is_dir():
        raise InputError(folder, "no such folder")
    found = sorted(d for d in folder.iterdir() if (d / "run.json").is_file())
    if not found:
        raise InputError(folder, "not a selenofix image result folder (no run.json) nor a "
                                 "folder of them (the --out of selenofix run or batch)")
    return found


def main(args: argparse.Namespace) -> int:
    folder = Path(args.image_dir)
    if (folder / "run.json").is_file():
        return _one_image(folder, args.format)
    if (folder / "index.sqlite").is_file():
        return _batch(folder, args.format)
    return _many_images(image_folders(folder), args.format)


def _batch(folder: Path, fmt: str) -> int:
    """A batch folder: every image of its index (those that failed before writing a
    ``run.json`` too), with the index's status and reason."""
    from pipeline.run.batch_index import read_index

    index = read_index(folder / "index.sqlite")
    if not index:
        raise InputError(folder / "index.sqlite", "the batch index has no image yet")
    return _many_images([folder / str(r["image_id"] or Path(r["input_path"]).stem)
                         for r in index], fmt,
                        known={str(r["image_id"]): r for r in index})


def _fix_status(image_dir: Path) -> str:
    """``fixed`` or ``no_fix`` (its fix.json), ``partial`` (no fix.json: the run stopped
    before resect), ``unreadable`` (a fix.json that cannot be read)."""
    path = image_dir / "fix.json"
    if not path.is_file():
        return "partial"
    try:
        return str(json.loads(path.read_text(encoding="utf-8"))["status"])
    except (OSError, ValueError, KeyError, TypeError):
        return "unreadable"


def _many_images(dirs: list[Path], fmt: str, *, known: dict | None = None) -> int:
    """One row per image folder; ``known``: the batch index's rows by image_id."""
    from pipeline.run.status import image_status

    rows = []
    for d in dirs:
        entry = (known or {}).get(d.name)
        try:
            stages = image_status(d)
            problem = next((r["problem"] for r in stages if r.get("problem")), "")
        except InputError as exc:
            stages, problem = [], str(exc)
        status = _fix_status(d)
        if entry is not None:  # the index knows why an image ended as it did
            status, problem = str(entry["status"]), str(entry["reason"] or problem)
        rows.append({"image_id": d.name, "folder": str(d), "status": status,
                     "stages": len(stages),
                     "current": sum(bool(r["current"]) for r in stages),
                     "stale": sum(r["key"] is not None and not r["current"] for r in stages),
                     "missing": sum(r["key"] is None for r in stages), "problem": problem})
    if fmt == "json":
        print(json.dumps(rows, indent=2))
        return 0
    width = max(8, *(len(r["image_id"]) for r in rows))
    print(f"{'image_id':<{width}} {'status':<10} {'current':>7} {'stale':>5} {'missing':>7}")
    for r in rows:
        tail = f"  ({r['problem']})" if r["problem"] else ""
        print(f"{r['image_id']:<{width}} {r['status']:<10} {r['current']:>7} {r['stale']:>5} "
              f"{r['missing']:>7}{tail}")
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    print(f"{len(rows)} images: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return 0


def _one_image(image_dir: Path, fmt: str) -> int:
    from pipeline.run.status import image_status

    rows = image_status(image_dir)
    if fmt == "json":
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'stage':<9} {'key':<12} {'state':<8} {'outcome':<8} {'time_s':>8}  finished (UTC)")
    for r in rows:
        if r["key"] is None:
            print(f"{r['stage']:<9} {'-':<12} {'missing':<8}")
            continue
        state = "modified" if r["modified"] else "current" if r["current"] else "stale"
        print(f"{r['stage']:<9} {r['key']:<12} {state:<8} {r['outcome'] or '':<8} "
              f"{r['elapsed_s']:8.3f}  {r['finished_utc']}")
    for r in rows:
        if r["modified"]:
            print(f"note: {r['stage']}: {', '.join(r['modified'])} changed since written; "
                  "the next run recomputes it")
    problem = next((r["problem"] for r in rows if r.get("problem")), None)
    if problem:
        print(f"note: inputs cannot be checked now: {problem}")
    return 0
