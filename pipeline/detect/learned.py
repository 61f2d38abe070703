"""A learned crater detector: a small fully-convolutional network run without torch.

The network (a U-Net of about 0.12 M parameters, trained by
:mod:`pipeline.evaluate.detector_training`) maps a locally normalised image to two maps of
the same size: a **centre heatmap** (0..1, a Gaussian of ``0.8-1.6`` px at each crater centre)
and the **log radius** (px) of the crater centred there. It is trained for one band of sizes,
diameters :data:`BAND_PX` = 8-40 px; larger craters are found on an area-averaging pyramid
(level ``k`` is the image reduced by ``2**k``), so one network covers any scale and its
receptive field (about +-60 px) stays small. The levels run are chosen from the diameter range
asked for (:func:`pyramid_levels`): a caller that knows the GSD and the catalogue's diameters
skips the levels that cannot hold a wanted crater.

Inference uses the ONNX export (``data/models/crater_unet.onnx``) through OpenCV's ``dnn``
module (a core dependency; ``onnxruntime`` is used instead when asked for and installed), in
tiles of at most :data:`TILE_PX` px with a margin of :data:`MARGIN_PX` px of context on each
side, so memory is bounded whatever the image size; the margin covers the receptive field and
tile origins fall on the network's 8 px pooling grid, so tiles give the maps of the whole
image. Post-processing (pure numpy/OpenCV): heatmap peaks (3 x 3 local maxima above a
threshold) with a parabolic sub-pixel centre, the radius read at the peak, back to the
image's pixels, and duplicates across levels suppressed. Rims are circles (``a = b``,
``angle = 0``): the network does not estimate ellipticity.

Conventions: CONVENTIONS pixels (the centre of pixel [0, 0] is (0.5, 0.5)).
"""

from __future__ import annotations

import json
import math
import time
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from pipeline.core.config import resource_path
from pipeline.detect.crater_detection import Craters

__all__ = ["MODEL_PATH", "BAND_PX", "TILE_PX", "MARGIN_PX", "ALIGN_PX", "normalise_image",
           "reduce_level", "pyramid_levels", "CraterNet", "load_net", "infer_tiled",
           "heatmap_peaks", "suppress_duplicates", "detect_craters_learned", "model_info"]

#: the shipped network (ONNX) and its card (threshold, training record) beside it
MODEL_PATH = resource_path("data/models/crater_unet.onnx")
#: crater diameters (px) the network finds at one pyramid level
BAND_PX = (8.0, 40.0)
#: diameters kept at one level (px): the band with a tolerance at both ends
LEVEL_KEEP_PX = (6.0, 56.0)
#: sigma (px) of the local mean and contrast of the input normalisation
NORM_SIGMA_PX = 12.0
#: side of a tile's core (px) and the context added on each side
TILE_PX = 512
MARGIN_PX = 64
#: the network's total down-sampling: tile origins are multiples of it
ALIGN_PX = 8
#: the smallest side (px) of a pyramid level that is still run
MIN_LEVEL_SIDE_PX = 32


def normalise_image(image, mask=None, *, sigma_px: float = NORM_SIGMA_PX) -> np.ndarray:
    """Local contrast normalisation, the network's input.

    ``(I - mean) / std`` with the mean and the standard deviation over a Gaussian window of
    ``sigma_px`` (over valid pixels only), clipped to +-5; invalid pixels are 0.

    Parameters
    ----------
    image : array_like, shape (H, W)
        Brightness, any scale (NaN = invalid).
    mask : array_like of bool, shape (H, W), optional
        Valid pixels (default: the finite ones).
    sigma_px : float, optional

    Returns
    -------
    ndarray of float32, shape (H, W)
    """
    img = np.asarray(image, np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {img.shape}")
    valid = np.isfinite(img) if mask is None else (np.asarray(mask, bool) & np.isfinite(img))
    m = valid.astype(np.float32)
    x = np.where(valid, img, 0.0).astype(np.float32)

    def blur(a):
        return cv2.GaussianBlur(a, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)

    w = np.maximum(blur(m), 1e-3)
    mean = blur(x) / w
    d = np.where(valid, x - mean, 0.0).astype(np.float32)
    std = np.sqrt(blur(d * d) / w)
    floor = max(float(np.median(std[valid])) * 0.05, 1e-6) if valid.any() else 1.0
    out = np.clip(d / np.maximum(std, floor), -5.0, 5.0)
    return np.where(valid, out, 0.0).astype(np.float32)


def reduce_level(image, mask, level: int) -> tuple[np.ndarray, np.ndarray]:
    """The image reduced by ``2**level`` (area averaging over valid pixels) and its mask.

    Parameters
    ----------
    image : array_like, shape (H, W)
    mask : array_like of bool, shape (H, W)
    level : int
        0 returns the input.

    Returns
    -------
    image_k : ndarray of float32, shape (ceil(H / 2**level), ceil(W / 2**level))
    mask_k : ndarray of bool, same shape (at least half the pixels below valid)
    """
    img = np.asarray(image, np.float32)
    m = np.asarray(mask, bool) & np.isfinite(img)
    x = np.where(m, img, 0.0).astype(np.float32)
    w = m.astype(np.float32)
    for _ in range(int(level)):
        h, wd = x.shape
        ph, pw = h % 2, wd % 2
        if ph or pw:
            x = np.pad(x, ((0, ph), (0, pw)))
            w = np.pad(w, ((0, ph), (0, pw)))
        xs = x.reshape(x.shape[0] // 2, 2, x.shape[1] // 2, 2).sum(axis=(1, 3))
        ws = w.reshape(w.shape[0] // 2, 2, w.shape[1] // 2, 2).sum(axis=(1, 3))
        x = np.where(ws > 0, xs / np.maximum(ws, 1e-6), 0.0).astype(np.float32)
        w = (ws / 4.0).astype(np.float32)
    return x, w >= 0.5


def pyramid_levels(min_diameter_px: float, max_diameter_px: float, *,
                   shape: tuple[int, int]) -> list[int]:
    """The pyramid levels that can hold craters of ``min..max_diameter_px``.

    Level ``k`` finds diameters ``2**k * BAND_PX``; a level whose smaller side is below
    :data:`MIN_LEVEL_SIDE_PX` is not run.

    Parameters
    ----------
    min_diameter_px, max_diameter_px : float
        Diameters wanted, px of the full image.
    shape : tuple of int
        (H, W) of the full image.

    Returns
    -------
    list of int
    """
    lo = max(float(min_diameter_px), 1e-6)
    hi = max(float(max_diameter_px), lo)
    k0 = max(0, math.floor(math.log2(max(lo / BAND_PX[0], 1.0))))
    k1 = max(k0, math.ceil(math.log2(max(hi / BAND_PX[1], 1.0))))
    side = min(shape)
    return [k for k in range(k0, k1 + 1) if side / 2**k >= MIN_LEVEL_SIDE_PX]


class CraterNet:
    """The ONNX network, run by OpenCV's ``dnn`` module or by ``onnxruntime``.

    Parameters
    ----------
    path : str or Path
        The ``.onnx`` file: input ``image`` (1, 1, H, W) float32 (H, W multiples of
        :data:`ALIGN_PX`), output ``maps`` (1, 2, H, W): centre heatmap and log radius (px).
    backend : {"opencv", "onnxruntime"}
    """

    def __init__(self, path=MODEL_PATH, *, backend: str = "opencv"):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such model file")
        self.backend = backend
        if backend == "opencv":
            self._net = cv2.dnn.readNetFromONNX(str(self.path))
        elif backend == "onnxruntime":
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = 1
            opts.inter_op_num_threads = 1
            self._net = ort.InferenceSession(str(self.path), opts,
                                             providers=["CPUExecutionProvider"])
        else:
            raise ValueError(f"backend must be opencv or onnxruntime, got {backend!r}")

    def __call__(self, x) -> np.ndarray:
        """Maps of one input.

        Parameters
        ----------
        x : array_like, shape (H, W)
            Normalised image (:func:`normalise_image`); H, W multiples of :data:`ALIGN_PX`.

        Returns
        -------
        ndarray of float32, shape (2, H, W)
            Centre heatmap (0..1) and log radius (px).
        """
        a = np.ascontiguousarray(np.asarray(x, np.float32)[None, None])
        if a.shape[2] % ALIGN_PX or a.shape[3] % ALIGN_PX:
            raise ValueError(f"input sides must be multiples of {ALIGN_PX}, got {a.shape[2:]}")
        if self.backend == "opencv":
            self._net.setInput(a)
            y = self._net.forward()
        else:
            y = self._net.run(None, {"image": a})[0]
        return np.asarray(y, np.float32)[0]


@lru_cache(maxsize=4)
def load_net(path: str = str(MODEL_PATH), backend: str = "opencv") -> CraterNet:
    """A cached :class:`CraterNet` (one per process, path and backend)."""
    return CraterNet(path, backend=backend)


def model_info(path=MODEL_PATH) -> dict:
    """The model card's numbers (``<model>.json`` beside the ``.onnx``): threshold, training."""
    card = Path(path).with_suffix(".json")
    return json.loads(card.read_text()) if card.is_file() else {}


def infer_tiled(net, x, *, tile_px: int = TILE_PX, margin_px: int = MARGIN_PX) -> np.ndarray:
    """The network's maps of an image of any size, computed in tiles.

    The image is padded with zeros (the normalised image's "no data") by ``margin_px`` on each
    side and up to a multiple of :data:`ALIGN_PX`; tiles of ``tile_px`` (core) +
    ``2 margin_px`` (context) are run one at a time and their cores pasted. With a margin at
    least the network's receptive radius the result is that of the whole padded image.

    Parameters
    ----------
    net : callable
        ``net(x (h, w)) -> (2, h, w)``, e.g. :class:`CraterNet`.
    x : array_like, shape (H, W)
        Normalised image.
    tile_px, margin_px : int, optional
        Multiples of :data:`ALIGN_PX`.

    Returns
    -------
    ndarray of float32, shape (2, H, W)
    """
    x = np.asarray(x, np.float32)
    if tile_px % ALIGN_PX or margin_px % ALIGN_PX or tile_px <= 0 or margin_px < 0:
        raise ValueError(f"tile_px and margin_px must be multiples of {ALIGN_PX}")
    H, W = x.shape
    Hp = -(-H // ALIGN_PX) * ALIGN_PX
    Wp = -(-W // ALIGN_PX) * ALIGN_PX
    pad = np.zeros((Hp + 2 * margin_px, Wp + 2 * margin_px), np.float32)
    pad[margin_px:margin_px + H, margin_px:margin_px + W] = x
    out = np.zeros((2, Hp, Wp), np.float32)
    for y0 in range(0, Hp, tile_px):
        for x0 in range(0, Wp, tile_px):
            y1, x1 = min(y0 + tile_px, Hp), min(x0 + tile_px, Wp)
            win = pad[y0:y1 + 2 * margin_px, x0:x1 + 2 * margin_px]
            y = net(win)
            out[:, y0:y1, x0:x1] = y[:, margin_px:margin_px + y1 - y0,
                                     margin_px:margin_px + x1 - x0]
    return out[:, :H, :W]


def heatmap_peaks(heat, log_radius, *, threshold: float, valid=None):
    """Craters from the network's maps: local maxima of the heatmap with their radius.

    Parameters
    ----------
    heat : array_like, shape (H, W)
        Centre heatmap, 0..1.
    log_radius : array_like, shape (H, W)
        Natural log of the radius, px.
    threshold : float
        Lowest peak value kept.
    valid : array_like of bool, shape (H, W), optional
        Pixels where a centre may lie.

    Returns
    -------
    u_px, v_px : ndarray, shape (N,)
        Sub-pixel centres (a parabola through the peak and its 4-neighbours), CONVENTIONS.
    radius_px : ndarray, shape (N,)
        Radius at the centre (the log-radius map bilinearly interpolated).
    score : ndarray, shape (N,)
        Peak heat.
    """
    h = np.asarray(heat, np.float32)
    lr = np.asarray(log_radius, np.float32)
    if h.ndim != 2 or h.shape != lr.shape:
        raise ValueError(f"heat and log_radius must be 2-D of one shape, got {h.shape}, "
                         f"{lr.shape}")
    peak = (h >= threshold) & (h >= cv2.dilate(h, np.ones((3, 3), np.uint8)))
    if valid is not None:
        peak &= np.asarray(valid, bool)
    peak[0, :] = peak[-1, :] = False
    peak[:, 0] = peak[:, -1] = False
    r, c = np.nonzero(peak)
    if len(r) == 0:
        z = np.zeros(0)
        return z, z.copy(), z.copy(), z.copy()
    # (a plateau's equal maxima are several peaks: suppress_duplicates merges them)
    s0 = h[r, c]

    def vertex(a, b, cc):
        den = a - 2.0 * b + cc
        off = np.where(den < 0, 0.5 * (a - cc) / np.where(den < 0, den, -1.0), 0.0)
        return np.clip(off, -0.5, 0.5)

    du = vertex(h[r, c - 1], s0, h[r, c + 1])
    dv = vertex(h[r - 1, c], s0, h[r + 1, c])
    u = c + 0.5 + du
    v = r + 0.5 + dv
    # bilinear log radius at the sub-pixel centre (pixel centres at +0.5)
    fx, fy = u - 0.5, v - 0.5
    x0 = np.clip(np.floor(fx).astype(int), 0, h.shape[1] - 2)
    y0 = np.clip(np.floor(fy).astype(int), 0, h.shape[0] - 2)
    ax, ay = np.clip(fx - x0, 0, 1), np.clip(fy - y0, 0, 1)
    lrr = ((1 - ax) * (1 - ay) * lr[y0, x0] + ax * (1 - ay) * lr[y0, x0 + 1]
           + (1 - ax) * ay * lr[y0 + 1, x0] + ax * ay * lr[y0 + 1, x0 + 1])
    return u.astype(float), v.astype(float), np.exp(lrr).astype(float), s0.astype(float)


def suppress_duplicates(u, v, radius, score, *, max_dist_frac: float = 0.5,
                        max_radius_ratio: float = 1.8) -> np.ndarray:
    """Greedy suppression of duplicate detections (the same crater at two levels or twice).

    A detection is dropped when a higher-scoring kept one lies within ``max_dist_frac`` times
    the smaller radius and the radii are within ``max_radius_ratio``.

    Parameters
    ----------
    u, v, radius, score : array_like, shape (N,)

    Returns
    -------
    ndarray of int
        Indices kept, best score first.
    """
    u, v, r, s = (np.asarray(a, float).reshape(-1) for a in (u, v, radius, score))
    order = np.argsort(-s, kind="stable")
    kept: list[int] = []
    alive = np.ones(len(u), bool)
    for i in order:
        if not alive[i]:
            continue
        kept.append(int(i))
        d = np.hypot(u - u[i], v - v[i])
        rr = np.maximum(r, r[i]) / np.maximum(np.minimum(r, r[i]), 1e-9)
        dup = (d < max_dist_frac * np.minimum(r, r[i])) & (rr < max_radius_ratio)
        alive &= ~dup
    return np.asarray(kept, int)


def detect_craters_learned(image, *, mask=None, min_diameter_px: float = 6.0,
                           max_diameter_px: float | None = None,
                           threshold: float | None = None, gsd_km: float | None = None,
                           model_path=MODEL_PATH, backend: str = "opencv", net=None,
                           tile_px: int = TILE_PX, margin_px: int = MARGIN_PX) -> Craters:
    """Craters in an image found by the learned network on the levels of a pyramid.

    Parameters
    ----------
    image : array_like, shape (H, W)
        Brightness (NaN = invalid).
    mask : array_like of bool, shape (H, W), optional
        Valid pixels.
    min_diameter_px, max_diameter_px : float, optional
        Diameters wanted, px (default largest: 0.8 of the smaller side).
    threshold : float, optional
        Lowest confidence (peak heat) kept; default the model card's tuned threshold.
    gsd_km : float, optional
        Ground sample distance, km/px, for ``diameter_km`` (NaN when None).
    model_path : str or Path, optional
    backend : {"opencv", "onnxruntime"}, optional
    net : callable, optional
        The network (``net(x (h, w)) -> (2, h, w)``) instead of ``model_path`` run by
        ``backend``.
    tile_px, margin_px : int, optional
        Tiling of :func:`infer_tiled`.

    Returns
    -------
    Craters
        Best first; ``a_px = b_px`` = the radius, ``angle_deg`` = 0; ``stats``: the levels run
        and the time of each (s).
    """
    img = np.asarray(image, np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {img.shape}")
    valid = np.isfinite(img) if mask is None else (np.asarray(mask, bool) & np.isfinite(img))
    if not valid.any():
        return Craters.empty("no valid pixel in the image")
    if max_diameter_px is None:
        max_diameter_px = 0.8 * min(img.shape)
    if threshold is None:
        threshold = float(model_info(model_path).get("threshold", 0.5))
    net = net if net is not None else load_net(str(model_path), backend)
    levels = pyramid_levels(min_diameter_px, max_diameter_px, shape=img.shape)
    cols = {k: [] for k in ("u", "v", "r", "s", "level")}
    timing = {}
    for k in levels:
        t0 = time.perf_counter()
        xk, mk = reduce_level(img, valid, k)
        maps = infer_tiled(net, normalise_image(xk, mk), tile_px=tile_px, margin_px=margin_px)
        u, v, r, s = heatmap_peaks(maps[0], maps[1], threshold=threshold, valid=mk)
        d = 2.0 * r
        ok = (d >= LEVEL_KEEP_PX[0]) & (d <= LEVEL_KEEP_PX[1])
        f = float(2**k)
        for name, a in (("u", u * f), ("v", v * f), ("r", r * f), ("s", s),
                        ("level", np.full(len(u), k, float))):
            cols[name].append(a[ok])
        timing[f"level_{k}_s"] = round(time.perf_counter() - t0, 4)
    if not levels:
        return Craters.empty(f"image too small ({img.shape[1]} x {img.shape[0]} px) for the "
                             "learned detector")
    u, v, r, s, lev = (np.concatenate(cols[k]) for k in ("u", "v", "r", "s", "level"))
    keep = suppress_duplicates(u, v, r, s)
    u, v, r, s, lev = u[keep], v[keep], r[keep], s[keep], lev[keep]
    d = 2.0 * r
    ok = (d >= min_diameter_px) & (d <= max_diameter_px)
    u, v, r, s, lev = u[ok], v[ok], r[ok], s[ok], lev[ok]
    n = len(u)
    dkm = d[ok] * gsd_km if gsd_km is not None else np.full(n, np.nan)
    warnings = [] if n else ["no craters detected by the learned detector"]
    return Craters(u, v, r.copy(), r.copy(), np.zeros(n), 2.0 * r, np.asarray(dkm, float), s,
                   warnings=warnings, extra={"level": lev},
                   stats={"levels": levels, "threshold": threshold, **timing})
