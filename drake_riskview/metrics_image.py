"""Image-quality metrics of rendered views against ground truth: PSNR, SSIM, depth MAE, LPIPS.

PSNR and SSIM come from scikit-image (data range 1 for images in [0, 1]); depth MAE is taken over
the pixels where the ground-truth depth is valid (finite and inside the camera's range) and, when
given, where the prediction is valid too. LPIPS needs the `lpips` package *and* its backbone weights
on disk; nothing is ever downloaded: when either is missing `lpips_distance` returns None with a
reason starting with "skipped: ".
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_riskview.errors import InputError


def _as_unit_rgb(img, name: str) -> np.ndarray:
    """An RGB image [H, W, 3] as float64 in [0, 1] (uint8 is divided by 255)."""
    if hasattr(img, "detach"):
        img = img.detach().cpu().numpy()
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"{name} must be an [H, W, 3] RGB image, got shape {a.shape}")
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} has non-finite values; pass colours in [0, 1]")
    return np.clip(a, 0.0, 1.0)


def _pair(pred, gt, what: str) -> tuple[np.ndarray, np.ndarray]:
    p, g = _as_unit_rgb(pred, f"{what} prediction"), _as_unit_rgb(gt, f"{what} ground truth")
    if p.shape != g.shape:
        raise InputError(f"{what}: prediction {p.shape} and ground truth {g.shape} differ in shape")
    return p, g


def psnr(pred, gt, mask=None) -> float:
    """Peak signal-to-noise ratio in dB of RGB images [H, W, 3] in [0, 1] (or uint8), over the
    pixels where `mask` [H, W] bool is set (default: all). Identical images give +inf."""
    from skimage.metrics import peak_signal_noise_ratio

    p, g = _pair(pred, gt, "psnr")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != p.shape[:2] or not mask.any():
            raise InputError(f"psnr mask must be a non-empty [H, W] = {p.shape[:2]} bool image, "
                             f"got shape {mask.shape} with {int(mask.sum())} pixels set")
        p, g = p[mask], g[mask]
    if np.array_equal(p, g):
        return float("inf")
    return float(peak_signal_noise_ratio(g, p, data_range=1.0))


def ssim(pred, gt) -> float:
    """Structural similarity of RGB images [H, W, 3] (mean over channels, Gaussian window)."""
    from skimage.metrics import structural_similarity

    p, g = _pair(pred, gt, "ssim")
    win = min(7, p.shape[0], p.shape[1])
    if win < 3:
        raise InputError(f"ssim needs images of at least 3x3 pixels, got {p.shape[:2]}")
    win -= 1 - win % 2  # odd window
    return float(
        structural_similarity(g, p, data_range=1.0, channel_axis=2, win_size=win)
    )


def valid_depth_mask(depth, near: float = 0.0, far: float = float("inf")) -> np.ndarray:
    """Pixels [H, W] with a usable depth: finite and in [near, far] metres, and > 0 (Drake writes 0
    nearer than its near plane and +inf beyond its far plane)."""
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0.0) & (d >= near) & (d <= far)


def depth_mae(pred_depth, gt_depth, *, near: float = 0.0, far: float = float("inf"),
              mask=None) -> float:
    """Mean absolute depth error in metres over the valid pixels of `gt_depth` [H, W] (and of
    `pred_depth` [H, W] where that is non-finite), restricted to `mask` [H, W] bool when given.
    NaN when no pixel is valid."""
    if hasattr(pred_depth, "detach"):
        pred_depth = pred_depth.detach().cpu().numpy()
    p = np.asarray(pred_depth, dtype=np.float64)
    g = np.asarray(gt_depth, dtype=np.float64)
    if p.shape != g.shape or p.ndim != 2:
        raise InputError(f"depth_mae: prediction {p.shape} and ground truth {g.shape} must both be [H, W]")
    ok = valid_depth_mask(g, near, far) & np.isfinite(p)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    if not ok.any():
        return float("nan")
    return float(np.mean(np.abs(p[ok] - g[ok])))


# ------------------------------------------------------------------------------------------------
# LPIPS: optional, only with local weights.
# ------------------------------------------------------------------------------------------------
_LPIPS_MODELS: dict = {}
# torchvision's AlexNet checkpoint name, the backbone of lpips' default "alex" network.
_ALEX_CHECKPOINT = "alexnet-owt-7be5be79.pth"


def lpips_status() -> tuple[bool, str]:
    """(available, reason): whether LPIPS can run here without any download."""
    try:
        import lpips  # noqa: F401
    except Exception as e:  # ImportError or a broken install
        return False, f"skipped: the 'lpips' package is not installed ({type(e).__name__})"
    try:
        import torchvision  # noqa: F401
    except Exception as e:
        return False, f"skipped: lpips needs torchvision, which does not import ({type(e).__name__}: {e})"
    import torch

    ckpt = Path(torch.hub.get_dir()) / "checkpoints" / _ALEX_CHECKPOINT
    lin = Path(lpips.__file__).resolve().parent / "weights" / "v0.1" / "alex.pth"
    if not ckpt.is_file():
        return False, f"skipped: AlexNet backbone weights not on disk ({ckpt}); never downloaded here"
    if not lin.is_file():
        return False, f"skipped: lpips linear-layer weights missing ({lin})"
    return True, "ok"


def lpips_distance(pred, gt) -> tuple[float | None, str]:
    """LPIPS (AlexNet) distance of RGB images [H, W, 3] in [0, 1]; lower is better.

    Returns (value, "ok") or (None, "skipped: <why>") when the package or its weights are not
    present locally. Never downloads (the hub is pointed offline while the model is built)."""
    p, g = _pair(pred, gt, "lpips")
    ok, reason = lpips_status()
    if not ok:
        return None, reason
    import lpips
    import torch

    if "alex" not in _LPIPS_MODELS:
        old = os.environ.get("TORCH_HUB_OFFLINE")
        os.environ["TORCH_HUB_OFFLINE"] = "1"
        try:
            _LPIPS_MODELS["alex"] = lpips.LPIPS(net="alex", verbose=False).eval()
        except Exception as e:
            return None, f"skipped: lpips model could not be built offline ({type(e).__name__}: {e})"
        finally:
            if old is None:
                os.environ.pop("TORCH_HUB_OFFLINE", None)
            else:
                os.environ["TORCH_HUB_OFFLINE"] = old
    model = _LPIPS_MODELS["alex"]

    def to_t(a):  # [H, W, 3] in [0, 1] -> [1, 3, H, W] in [-1, 1]
        return torch.as_tensor(a, dtype=torch.float32).permute(2, 0, 1)[None] * 2.0 - 1.0

    with torch.no_grad():
        return float(model(to_t(p), to_t(g)).item()), "ok"


@dataclass
class ImageMetrics:
    """Metrics of one view: psnr (dB), ssim, depth_mae (m, NaN if no valid pixel), lpips (None when
    skipped, with the reason in lpips_note)."""

    psnr: float
    ssim: float
    depth_mae: float
    lpips: float | None
    lpips_note: str


def image_metrics(pred_rgb, gt_rgb, pred_depth, gt_depth, *, near: float = 0.0,
                  far: float = float("inf"), with_lpips: bool = True) -> ImageMetrics:
    """All metrics of one rendered view (rgb [H, W, 3], depth [H, W] metres) against ground truth."""
    if with_lpips:
        lp, note = lpips_distance(pred_rgb, gt_rgb)
    else:
        lp, note = None, "skipped: not requested"
    return ImageMetrics(
        psnr=psnr(pred_rgb, gt_rgb),
        ssim=ssim(pred_rgb, gt_rgb),
        depth_mae=depth_mae(pred_depth, gt_depth, near=near, far=far),
        lpips=lp,
        lpips_note=note,
    )
