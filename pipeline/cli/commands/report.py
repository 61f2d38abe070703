"""``selenofix report OUT/<image_id> | OUT``: (re)write the static HTML reports.

An image's result folder gets its ``report.html``; a folder of results gets one per image,
and a batch folder (``index.sqlite``) its ``index.html`` as well.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.commands.status import image_folders


def register(add) -> None:
    p = add("report", help="write OUT/<image_id>/report.html, one per image of a folder of "
            "results, and OUT/index.html for a batch")
    p.add_argument("folder", metavar="OUT/IMAGE_ID|OUT")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.run.report import write_batch_report, write_image_report

    folder = Path(args.folder)
    if (folder / "run.json").is_file():
        print(write_image_report(folder))
        return 0
    if (folder / "index.sqlite").is_file():
        for sub in sorted(folder.iterdir()):
            if (sub / "run.json").is_file():
                write_image_report(sub)
        print(write_batch_report(folder))
        return 0
    for sub in image_folders(folder):
        print(write_image_report(sub))
    return 0
