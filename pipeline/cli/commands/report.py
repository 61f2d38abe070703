"""``selenofix report OUT/<image_id> | OUT``: (re)write the static HTML reports."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.core.errors import InputError


def register(add) -> None:
    p = add("report", help="write OUT/<image_id>/report.html, or OUT/index.html for a batch")
    p.add_argument("folder", metavar="OUT/IMAGE_ID|OUT")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.run.report import write_batch_report, write_image_report

    folder = Path(args.folder)
    if (folder / "run.json").is_file():
        print(write_image_report(folder))
    elif (folder / "index.sqlite").is_file():
        for sub in sorted(folder.iterdir()):
            if (sub / "run.json").is_file():
                write_image_report(sub)
        print(write_batch_report(folder))
    else:
        raise InputError(folder, "neither an image result folder (run.json) nor a batch "
                         "folder (index.sqlite)")
    return 0
