"""Build the shipped unified crater catalogue ``data/catalogue/unified.parquet``.

Usage (from the repository root)::

    python scripts/derive_catalogue.py [--shared ../shared/data] [--out FILE]

It runs ``selenofix catalogue build`` on the source catalogues of the shared reference data
(``<shared>/catalogues``) with the project's default DEM (``data/dem/LDEM_4.LBL``, copied by
``scripts/derive_dem_data.py``) and the default thresholds, then prints the summary. The
file's Parquet metadata records the command, every source's SHA-256, the DEM's digest, the
thresholds and the date.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.cli.main import main as cli_main  # noqa: E402


def main(argv=None) -> int:
    """Build the catalogue; return the exit status of the command."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shared", default="../shared/data", help="shared reference data folder")
    p.add_argument("--dem", default="data/dem/LDEM_4.LBL", help="DEM for the centre heights")
    p.add_argument("--out", default="data/catalogue/unified.parquet", help="output file")
    args = p.parse_args(argv)
    return cli_main(["catalogue", "build", "--sources", str(Path(args.shared) / "catalogues"),
                     "--dem", args.dem, "--out", args.out])


if __name__ == "__main__":
    sys.exit(main())
