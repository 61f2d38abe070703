"""``selenofix status OUT/<image_id>``: each stage, its key, whether current, its timings."""

from __future__ import annotations

import argparse
import json

from pipeline.run.status import image_status


def register(add) -> None:
    p = add("status", help="show each stage of an image's results: key, current or stale, time")
    p.add_argument("image_dir", metavar="OUT/IMAGE_ID")
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    rows = image_status(args.image_dir)
    if args.format == "json":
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
