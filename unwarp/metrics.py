"""Masked image metrics (SSIM, PSNR, L1) in torch; no network weights."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def box_filter(x: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over a ``window`` x ``window`` square around every pixel of (N, C, H, W), reflection at the borders
    (running sums: the cost does not grow with the window)."""
    p = window // 2
    x = F.pad(x, (p, p, p, p), mode="reflect")
    c = F.pad(x.cumsum(-1), (1, 0))
    x = c[..., window:] - c[..., :-window]
    c = F.pad(x.cumsum(-2), (0, 0, 1, 0))
    return (c[..., window:, :] - c[..., :-window, :]) / (window * window)


def ssim_map(a: torch.Tensor, b: torch.Tensor, *, window: int = 7) -> torch.Tensor:
    """Per-pixel SSIM (Wang et al. 2004) of (N, C, H, W) images in [0, 1] with a ``window`` x ``window`` uniform
    window (scikit-image's default: 7, K1 0.01, K2 0.03, data range 1, sample covariances), averaged over channels:
    (N, H, W). Borders use reflection padding."""
    n_px = window * window
    cov_norm = n_px / (n_px - 1)
    mu_a, mu_b = box_filter(a, window), box_filter(b, window)
    saa = cov_norm * (box_filter(a * a, window) - mu_a**2)
    sbb = cov_norm * (box_filter(b * b, window) - mu_b**2)
    sab = cov_norm * (box_filter(a * b, window) - mu_a * mu_b)
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a**2 + mu_b**2 + c1) * (saa + sbb + c2))
    return s.mean(1)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of (N, H, W) ``x`` over a (N or 1, H, W) mask per image: (N,) (NaN for an empty mask)."""
    m = mask.to(x.dtype).expand_as(x)
    return (x * m).flatten(1).sum(1) / m.flatten(1).sum(1)


def image_metrics(pred: torch.Tensor, true: torch.Tensor, masks: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """SSIM, PSNR [dB] and L1 of (N, 3, H, W) predictions over each named mask (N or 1, H, W).

    Outside the union of the masks both images are set to 0.5 before SSIM, so the background cannot help or hurt.

    Returns:
        ``{f"{metric}_{mask name}": (N,) tensor}``.
    """
    union = torch.zeros_like(next(iter(masks.values())), dtype=torch.bool)
    for m in masks.values():
        union = union | m.bool()
    u = union[:, None]
    pa = torch.where(u, pred, torch.full_like(pred, 0.5))
    ta = torch.where(u, true, torch.full_like(true, 0.5))
    s = ssim_map(pa, ta)
    se = ((pred - true) ** 2).mean(1)
    ae = (pred - true).abs().mean(1)
    out = {}
    for name, m in masks.items():
        out[f"ssim_{name}"] = masked_mean(s, m)
        mse = masked_mean(se, m)
        out[f"psnr_{name}"] = 10 * torch.log10(1.0 / mse.clamp(min=1e-10))
        out[f"l1_{name}"] = masked_mean(ae, m)
    return out
