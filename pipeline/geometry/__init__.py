"""Geometry: frames, coordinates, cameras, DEMs and projections.

Owns: selenographic frames and the seed's xi/eta/zeta (``selenography``), frame cameras and
poses (``camera``), the Apollo Metric camera, line-scan cameras (``linescan``), DEMs
(``dem``), orthorectification (``ortho``).
May import: ``core``.
"""
