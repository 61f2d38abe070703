"""``selenofix batch INPUTS... [--out DIR]``: an archive through the pipeline, resumable."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pipeline.cli.commands.run import add_config_arguments, add_out_argument

#: Protocols of a Dask scheduler in another process (``inproc`` is within one process).
DASK_PROTOCOLS = ("tcp", "tls", "ws", "wss")
#: Memory of one batch worker on the sample's catalogue and DEM, MiB (docs/batch.md)
WORKER_MIB = 465


def register(add) -> None:
    p = add("batch", help="process many images (globs, directories, lists, archives) in "
            "parallel; resumable; index in OUT/index.sqlite")
    p.add_argument("inputs", nargs="+", metavar="INPUT")
    add_out_argument(p)
    add_config_arguments(p)
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="local worker processes (default 1)")
    p.add_argument("--dask", metavar="local:N|tcp://HOST:PORT", type=_dask_address,
                   help="run on a Dask LocalCluster of N workers or on a running scheduler")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-report", action="store_true", help="no HTML reports")
    p.set_defaults(func=main)


def _count(text: str) -> int:
    """``text`` as a whole number, 0 when it is not one."""
    try:
        return int(text)
    except ValueError:
        return 0


def _positive_int(text: str) -> int:
    n = _count(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return n


def _dask_address(text: str) -> str:
    """``local:N`` (N >= 1) or a scheduler address with its protocol (``tcp://HOST:PORT``)."""
    if text.startswith("local:"):
        if _count(text.split(":", 1)[1]) < 1:
            raise argparse.ArgumentTypeError(f"expected local:N with N >= 1, got {text!r}")
        return text
    protocol, sep, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if not sep or protocol not in DASK_PROTOCOLS or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(
            f"expected local:N or a scheduler address {'|'.join(DASK_PROTOCOLS)}://HOST:PORT "
            f"(a port in 1..65535), got {text!r}")
    return text


def main(args: argparse.Namespace) -> int:
    from pipeline.io.inputs import expand_inputs
    from pipeline.run.batch import run_batch

    cpus = os.cpu_count() or 1
    if args.dask is None and args.jobs > cpus:
        print(f"selenofix batch: warning: --jobs {args.jobs} is more than this machine's {cpus} "
              f"CPUs; each worker holds about {WORKER_MIB} MiB", file=sys.stderr)
    images = expand_inputs(args.inputs, unpack_dir=Path(args.out) / ".inputs")
    summary = run_batch(images, out=args.out, config_files=args.config,
                        overrides=args.overrides, jobs=args.jobs, dask=args.dask,
                        show_progress=not args.no_progress and sys.stderr.isatty(),
                        reports=not args.no_report)
    parts = ", ".join(f"{n} {s}" for s, n in sorted(summary.counts.items()))
    print(f"{len(images)} images: {parts}; {summary.skipped} already done "
          f"-> {summary.index_path}")
    return summary.exit_status
