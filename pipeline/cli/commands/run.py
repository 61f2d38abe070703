"""``selenofix run IMAGE...``: take images through the pipeline."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.cli.commands._paths import output_folder
from pipeline.core.errors import InputError

if TYPE_CHECKING:
    from pipeline.run.runner import ImageResult

#: Where ``run`` and ``batch`` write when ``--out`` is not given.
DEFAULT_OUT = "runs"


class _StageNames(Sequence):
    """The stage names of :data:`pipeline.run.registry.STAGE_ORDER`, read when first used.

    ``--from`` and ``--to`` check their value against it; the registry (and the configuration
    it reads) is imported only then, not for ``selenofix --help``.
    """

    def _names(self) -> tuple[str, ...]:
        from pipeline.run.registry import STAGE_ORDER

        return STAGE_ORDER

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self) -> int:
        return len(self._names())


def register(add) -> None:
    p = add("run", help="take images through the pipeline (correct, detect, identify, resect, "
            "heights)")
    p.add_argument("images", nargs="+", metavar="IMAGE",
                   help="image files, directories of images, or .txt lists of images")
    p.add_argument("--meta", help="the sidecar (default: IMAGE.json beside the image)")
    add_config_arguments(p)
    add_out_argument(p)
    p.add_argument("--from", dest="from_stage", choices=_StageNames(), metavar="STAGE",
                   help="start at STAGE; the earlier stages must already be computed")
    p.add_argument("--to", dest="to_stage", choices=_StageNames(), metavar="STAGE",
                   help="stop after STAGE (inclusive)")
    p.add_argument("--force", action="store_true", help="recompute the selected stages")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    p.add_argument("--no-report", action="store_true", help="do not write report.html")
    p.set_defaults(func=main)


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """The ``--config`` and ``--set`` options shared by commands that read the configuration."""
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="a YAML config layered over configs/default.yaml (repeatable)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.KEY=VALUE", help="override one setting (repeatable; wins)")


def add_out_argument(p: argparse.ArgumentParser) -> None:
    """The ``--out`` option of the commands that write image results (``run``, ``batch``)."""
    p.add_argument("--out", default=DEFAULT_OUT, type=output_folder, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT})")


def main(args: argparse.Namespace) -> int:
    from pipeline.io.inputs import expand_inputs
    from pipeline.run.registry import load_settings, missing_stages
    from pipeline.run.runner import run_image

    settings = load_settings(args.config, args.overrides)
    images = expand_inputs(args.images, unpack_dir=Path(args.out) / ".inputs")
    if args.meta and len(images) != 1:
        raise InputError(args.meta, "--meta goes with exactly one image")
    if not args.meta:
        from pipeline.run.batch import check_image_ids

        check_image_ids(images)  # two images with one image_id would share one folder
    missing = missing_stages()
    if missing and not args.quiet:
        print(f"note: this version has no stage(s) {', '.join(missing)} yet; the pipeline "
              "ends before them", file=sys.stderr)
    status = 0
    counts: dict[str, int] = {}
    for image in images:
        t0 = time.perf_counter()
        try:
            try:
                result = run_image(image, settings=settings, out_dir=args.out,
                                   meta_path=args.meta, from_stage=args.from_stage,
                                   to_stage=args.to_stage, force=args.force,
                                   show_progress=not args.quiet and sys.stderr.isatty())
            except OSError as exc:  # OUT read-only or full: the folder, not the code
                raise InputError(exc.filename or args.out,
                                 f"cannot write the results ({exc.strerror or exc})") from None
        except InputError as exc:
            if len(images) == 1:
                raise
            print(f"selenofix: error: {exc}", file=sys.stderr)  # the other images go on
            status = 2
            counts["bad_input"] = counts.get("bad_input", 0) + 1
            continue
        if not args.no_report:
            from pipeline.run.report import write_image_report

            try:
                write_image_report(result.image_dir)
            except OSError as exc:  # a report is a view: the result stands without it
                print(f"selenofix: warning: {result.image_dir}: report not written "
                      f"({exc.strerror or exc})", file=sys.stderr)
        _print_result(result, time.perf_counter() - t0, quiet=args.quiet)
        counts[result.status] = counts.get(result.status, 0) + 1
        if result.status not in ("fixed", "no_fix") and args.to_stage is None and not missing:
            status = max(status, 1)
    if len(images) > 1:
        parts = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        print(f"{len(images)} images: {parts}")
    return status


def _print_result(result: ImageResult, elapsed: float, *, quiet: bool) -> None:
    if not quiet:
        for r in result.stages:
            what = r.action if r.outcome == "ok" else f"{r.action}, {r.outcome}: {r.reason}"
            print(f"  {r.name:<9} {r.key}  {what:<10} {r.elapsed_s:8.3f} s")
    tail = f" ({result.reason})" if result.reason else ""
    print(f"{result.image_id}: {result.status}{tail} in {elapsed:.2f} s -> {result.image_dir}")
