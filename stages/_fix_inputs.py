"""Stage helpers shared by ``identify``, ``resect`` and ``heights``: the camera of the sidecar,
the detections of stage ``detect`` as ideal pinhole pixels, the prior."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import InputError, StageError
from pipeline.geometry.camera import camera_from_sidecar, ideal_intrinsics, ideal_pixels
from pipeline.io.stagefiles import read_craters


@dataclass
class Detections:
    """Detections of one image: raw pixels, ideal pinhole pixels, diameters (px)."""

    uv_raw: np.ndarray
    uv: np.ndarray
    diameter_px: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)


def camera_of(ctx):
    """The camera model of the image's sidecar."""
    return camera_from_sidecar(ctx.sidecar.camera, path=ctx.meta_path)


def intrinsics_of(camera) -> np.ndarray:
    """The ideal pinhole ``K`` of the camera (:func:`pipeline.geometry.camera.ideal_intrinsics`),
    a camera without one a stage error."""
    try:
        return ideal_intrinsics(camera)
    except ValueError as exc:
        raise StageError(str(exc)) from None


def detections_of(ctx, camera, K) -> Detections:
    """Detections of the upstream ``detect`` stage, undistorted to ideal pixels of ``K``."""
    uv_raw, d = read_craters(ctx.inputs["detect"] / "craters.csv")
    return Detections(uv_raw, ideal_pixels(camera, K, uv_raw), d)


def require_prior(ctx):
    """The sidecar's prior, refused when its frame is not MOON_ME."""
    prior = ctx.sidecar.prior
    if prior.frame != "MOON_ME":
        raise InputError(ctx.meta_path, f"prior.frame is {prior.frame!r}, expected MOON_ME")
    return prior
