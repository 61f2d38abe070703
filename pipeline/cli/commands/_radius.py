"""The ``--radius`` and ``--unit`` options of the commands that select around a point.

One convention for every command: ``--radius`` is in km unless ``--unit`` says otherwise
(``R``: the Moon's radius, ``body.radius_km``; ``seed``: the seed paper's unit radius,
1738.1 km). Not a sub-command (no ``register``).
"""

from __future__ import annotations

import argparse

#: The units ``--unit`` takes; km is the default of every command.
UNITS = ("km", "R", "seed")


def add_radius_arguments(p: argparse.ArgumentParser, *, required: bool,
                         default_text: str = "") -> None:
    """Add ``--radius`` (a number, in ``--unit``) and ``--unit`` (default km) to ``p``."""
    p.add_argument("--radius", type=float, required=required, default=None,
                   help="sphere radius or cube half-side, in --unit (km unless --unit says "
                        f"otherwise){default_text}")
    p.add_argument("--unit", choices=UNITS, default="km",
                   help="unit of --radius: km, R (the Moon's radius, body.radius_km) or seed "
                        "(the seed paper's unit radius) (default: %(default)s)")


def radius_km(radius: float, unit: str) -> float:
    """``radius`` in ``unit`` (one of :data:`UNITS`) as km."""
    from pipeline.core.config import R_MOON_KM
    from pipeline.geometry.selenography import SEED_UNIT_RADIUS_KM

    return radius * {"km": 1.0, "R": R_MOON_KM, "seed": SEED_UNIT_RADIUS_KM}[unit]
