"""Probe (not a method): does registering the method's own drape to the image's garment mask improve the projection?

    python benchmarks/silhouette_probe.py --garment tshirt --per-pose 2

For the first ``per-pose`` procedural test pairs of every test pose (the evaluator's fixed inputs), the projection
baseline's own drape of the known pose is seen from the known camera; a smooth displacement field (an 8x8 grid,
bicubically upsampled) is fitted by Adam so that the image's garment mask, displaced, matches the drape's rendered
silhouette (blurred masks at 64², three scales); every texel's image position is then moved by the field before
the projection. Prints the projection's SSIM (all, visible texels) and L1 with and without the registration.
Result in docs/results.md (fourth round): not adopted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F


def blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of (1, 1, H, W), replicate padding."""
    r = int(3 * sigma)
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1) / sigma) ** 2)
    k = k / k.sum()
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1))


def register(ours: np.ndarray, theirs: np.ndarray, *, grid: int = 8, iters=(60, 60, 60), sigmas=(4.0, 2.0, 1.0),
             smooth: float = 1e-4, work: int = 64) -> np.ndarray:
    """(H, W) silhouettes -> (H, W, 2) displacement d [px] with ``theirs(x + d(x)) ~ ours(x)``."""
    h0, w0 = ours.shape
    a = F.adaptive_avg_pool2d(torch.from_numpy(ours).float()[None, None], work)
    b = F.adaptive_avg_pool2d(torch.from_numpy(theirs).float()[None, None], work)
    d = torch.zeros(1, 2, grid, grid, requires_grad=True)
    opt = torch.optim.Adam([d], lr=0.5)
    ys, xs = torch.meshgrid(torch.arange(work).float(), torch.arange(work).float(), indexing="ij")
    for n, s in zip(iters, sigmas, strict=True):
        ab, bb = blur(a, s), blur(b, s)
        for _ in range(n):
            disp = F.interpolate(d, size=(work, work), mode="bicubic", align_corners=True)
            g = torch.stack([(xs + disp[0, 0]) / (work - 1) * 2 - 1, (ys + disp[0, 1]) / (work - 1) * 2 - 1], -1)
            bw = F.grid_sample(bb, g[None], align_corners=True, padding_mode="border")
            rough = ((d[..., 1:, :] - d[..., :-1, :]) ** 2).mean() + ((d[..., 1:] - d[..., :-1]) ** 2).mean()
            loss = ((bw - ab) ** 2).mean() + smooth * rough
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        disp = F.interpolate(d, size=(h0, w0), mode="bicubic", align_corners=True)[0].permute(1, 2, 0).numpy()
    return disp * (w0 / work)


def main():
    from unwarp.baselines import ProjectionBaseline, check_image, project_to_atlas
    from unwarp.eval import Evaluator
    from unwarp.metrics import image_metrics

    ap = argparse.ArgumentParser()
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--testset", default=None, help="default data/test_<garment>")
    ap.add_argument("--per-pose", type=int, default=2)
    a = ap.parse_args()
    ev = Evaluator(a.testset or f"data/test_{a.garment}", res=128, textures_per_pose=21)
    proj = ProjectionBaseline(a.garment, 128)
    am = torch.from_numpy(ev.atlas_mask)[None]
    scores, seen, t_reg = {"projection": [], "registered": []}, {}, 0.0
    for c in ev.cases("procedural"):
        if seen.get(c.case, 0) >= a.per_pose:
            continue
        seen[c.case] = seen.get(c.case, 0) + 1
        img, mask = check_image(c.input.image, c.input.mask)
        v = proj.own_view(c.input.pose, c.input.camera)
        px = v["px"].astype(np.float64)
        t0 = time.perf_counter()
        disp = register(v["coverage"] >= 0.5, mask)
        t_reg += time.perf_counter() - t0
        h, w = disp.shape[:2]
        r = np.clip(np.round(np.nan_to_num(px[..., 1])), 0, h - 1).astype(int)
        col = np.clip(np.round(np.nan_to_num(px[..., 0])), 0, w - 1).astype(int)
        true = torch.from_numpy(c.texture).permute(2, 0, 1)[None].float()
        vis = torch.from_numpy(c.visible)[None]
        for name, p in (("projection", px), ("registered", px + disp[r, col])):
            out = project_to_atlas(img, v["visible"], p, v["shading"], proj.regions, mask)
            m = image_metrics(torch.from_numpy(out).float().permute(2, 0, 1)[None], true,
                              {"all": am, "visible": am & vis})
            scores[name].append((float(m["ssim_all"][0]), float(m["ssim_visible"][0]), float(m["l1_all"][0])))
    n = len(scores["projection"])
    print(f"{a.garment}: {n} pairs, registration {t_reg / n:.2f} s a pair")
    for name, v in scores.items():
        s_all, s_vis, l1 = np.mean(v, 0)
        print(f"{name:>11}: SSIM all {s_all:.3f}, visible {s_vis:.3f}, L1 {l1:.3f}")


if __name__ == "__main__":
    main()
