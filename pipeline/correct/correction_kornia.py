"""kornia backend of the correction (batched, on a GPU when there is one).

The same resampling (:func:`pipeline.correct.correction.remap_image`), photometric factor and
contrast normalisation (:func:`pipeline.correct.correction.contrast_normalise`, methods ``local``,
``global`` and ``none``) as the OpenCV/NumPy backend, done with torch tensors for a batch of
images of equal size. torch and kornia are imported when a function here is called, so the
rest of the package works without them (``pip install selenofix[gpu]``).

Agreement with the OpenCV backend is tested (tests/pipeline/correct/test_correction.py): bilinear
resampling to 1e-3 of the image's range and local contrast normalisation to 1e-3 (float32).
"""

from __future__ import annotations

import numpy as np

__all__ = ["available", "cuda_available", "device_for", "correct_batch"]


def available() -> bool:
    """Whether torch and kornia can be imported."""
    try:
        import kornia  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def cuda_available() -> bool:
    """Whether torch (imported) finds a CUDA device."""
    import torch

    return bool(torch.cuda.is_available())


def device_for(name: str = "auto"):
    """``torch.device`` for ``auto`` (CUDA when present, else CPU), ``cpu`` or ``cuda``."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def correct_batch(images, map_u, map_v, *, factor=None, valid=None, contrast: str = "local",
                  sigma_px: float = 32.0, device: str = "auto",
                  eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Resample, photometrically scale and contrast-normalise a batch of images.

    Parameters
    ----------
    images : ndarray, shape (B, H0, W0) or (H0, W0)
        Raw images (NaN = invalid).
    map_u, map_v : ndarray, shape (H, W)
        Raw (u, v) per corrected pixel (CONVENTIONS), as from
        :func:`pipeline.correct.correction.correction_maps`; shared by the batch.
    factor : ndarray, shape (H, W) or (B, H, W), optional
        Photometric factor per corrected pixel (NaN = invalid), e.g.
        :func:`pipeline.correct.photometry.normalization_factor`.
    valid : ndarray, shape (H, W) or (B, H, W), bool, optional
        Validity mask of the corrected image(s).
    contrast : {"local", "global", "none"}
    sigma_px : float, optional
        Scale of the local normalisation, px.
    device : str, optional
        ``auto``, ``cpu`` or ``cuda``.
    eps : float, optional

    Returns
    -------
    resampled : ndarray, shape (B, H, W), float32
        Resampled (and photometrically scaled) images, NaN outside.
    normalised : ndarray, shape (B, H, W), float32
        After contrast normalisation (0 where invalid).
    """
    import kornia
    import torch

    imgs = np.asarray(images, np.float32)
    if imgs.ndim == 2:
        imgs = imgs[None]
    if imgs.ndim != 3:
        raise ValueError(f"images must have shape (B, H, W) or (H, W), got {imgs.shape}")
    mu, mv = np.asarray(map_u, np.float32), np.asarray(map_v, np.float32)
    if mu.shape != mv.shape or mu.ndim != 2:
        raise ValueError(f"map_u {mu.shape} and map_v {mv.shape} must be equal (H, W)")
    dev = device_for(device)
    b, h0, w0 = imgs.shape
    h, w = mu.shape
    x = torch.from_numpy(imgs).to(dev)[:, None]
    nan_in = torch.isnan(x)
    x0 = torch.where(nan_in, torch.zeros_like(x), x)
    # kornia's remap wants array-index coordinates (pixel centre at integers)
    mx = torch.from_numpy(mu - 0.5).to(dev)[None].expand(b, h, w)
    my = torch.from_numpy(mv - 0.5).to(dev)[None].expand(b, h, w)
    out = kornia.geometry.transform.remap(x0, mx, my, mode="bilinear", padding_mode="zeros",
                                          align_corners=True)
    # NaN where a bilinear footprint touches a NaN or leaves the image (as cv2.remap does)
    bad = kornia.geometry.transform.remap(nan_in.float(), mx, my, mode="bilinear",
                                          padding_mode="zeros", align_corners=True)
    inside = ((mx >= 0) & (my >= 0) & (mx <= w0 - 1) & (my <= h0 - 1))[:, None]
    out = torch.where((bad > 0) | ~inside, torch.full_like(out, float("nan")), out)
    if factor is not None:
        f = torch.from_numpy(np.asarray(factor, np.float32)).to(dev)
        f = f.reshape(-1, 1, h, w) if f.ndim == 3 else f[None, None]
        out = out * f
    ok = torch.isfinite(out)
    if valid is not None:
        vm = torch.from_numpy(np.asarray(valid, bool)).to(dev)
        vm = vm.reshape(-1, 1, h, w) if vm.ndim == 3 else vm[None, None]
        ok = ok & vm
    xv = torch.where(ok, out, torch.zeros_like(out))
    wv = ok.float()
    if contrast == "none":
        norm = xv
    elif contrast == "global":
        n = wv.sum((2, 3), keepdim=True).clamp_min(1.0)
        mean = xv.sum((2, 3), keepdim=True) / n
        var = (xv * xv).sum((2, 3), keepdim=True) / n - mean**2
        norm = torch.where(ok, (xv - mean) / (var.clamp_min(0).sqrt() + eps), 0.0)
    elif contrast == "local":
        ks = int(round(sigma_px * 8 + 1)) | 1  # OpenCV's kernel size for float images

        def blur(a):
            return kornia.filters.gaussian_blur2d(a, (ks, ks), (sigma_px, sigma_px),
                                                  border_type="reflect")

        sw = blur(wv).clamp_min(eps)
        mean = blur(xv) / sw
        var = blur(xv * xv) / sw - mean**2
        sd = var.clamp_min(0).sqrt()
        norm = torch.empty_like(xv)
        for i in range(b):
            sdi = sd[i][ok[i]]
            floor = max(float(sdi.median()) * 0.05 if sdi.numel() else 0.0, eps)
            norm[i] = torch.where(ok[i], (xv[i] - mean[i]) / sd[i].clamp_min(floor), 0.0)
    else:
        raise ValueError(f"contrast {contrast!r} has no kornia version (use local, global, "
                         f"none)")
    return (out[:, 0].cpu().numpy().astype(np.float32),
            norm[:, 0].cpu().numpy().astype(np.float32))
