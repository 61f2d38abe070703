"""The noise model of crater measurements: detections (px) and catalogue positions (km).

One model for both stages that weigh craters: ``identify`` gates and scores its hypotheses with
it, ``resect`` weights its adjustment with it.
"""

from __future__ import annotations

import numpy as np


def sigma_model(diameter_px: np.ndarray, *, sigma_px: float, sigma_rel: float,
                uv_px: np.ndarray | None = None, width: float = 0.0, height: float = 0.0,
                border_rel: float = 0.0, border_radii: float = 0.0) -> np.ndarray:
    """Centre noise per coordinate of each detection, px: ``hypot(sigma_px, rel * D_px)``,
    times ``1 + border_rel * max(0, border_radii - m)^2`` near the image border, ``m`` the
    distance of the detected centre ``uv_px`` (raw pixels, shape (N, 2)) from the nearest
    edge of the ``width`` x ``height`` image in detected radii (a rim cut by or close to the
    border is fitted on part of its rays: measured, docs/resect.md)."""
    d = np.asarray(diameter_px, dtype=float)
    sig = np.hypot(sigma_px, sigma_rel * d)
    if uv_px is None or border_rel <= 0 or border_radii <= 0:
        return sig
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    if len(uv) != len(d):
        raise ValueError(f"uv_px must be ({len(d)}, 2), got {uv.shape}")
    edge = np.min(np.c_[uv[:, 0], uv[:, 1], width - uv[:, 0], height - uv[:, 1]], axis=1)
    m = edge / np.maximum(d / 2, 1e-6)
    return sig * (1.0 + border_rel * np.maximum(0.0, border_radii - m) ** 2)
