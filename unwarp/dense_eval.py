"""How well the ``dense`` method reads correspondences: UV error on the test views, in cm of fabric.

For every test view of a test set, one composited test image per view (the protocol's inputs, procedural row, first
texture of each pose) is read by a :class:`unwarp.dense.DensePredictor`; at every garment pixel of the view the image
shows (the reference drape's coverage is 1 there) and that the network read as garment, the read atlas UV is compared
with the reference drape's true UV. The error is split into pixels at a seam or the silhouette (within
``seam_px`` pixels of a pixel of another panel or of the background) and pixels inside a panel.

    python -m unwarp.dense_eval --testset data/test_tshirt --weights unwarp/weights/tshirt_dense.pt --out results/x
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .correspondence import panel_of_uv
from .dense import DensePredictor
from .errors import UnwarpError
from .eval import Evaluator
from .splat import pixel_correspondences


def seam_pixels(panel: torch.Tensor, px: int = 2) -> torch.Tensor:
    """(H, W) bool: pixels within ``px`` of a pixel of another class (panel or background) of ``panel`` (H, W)."""
    p = panel.float()[None, None]
    k = 2 * px + 1
    hi = F.max_pool2d(p, k, 1, px)
    lo = -F.max_pool2d(-p, k, 1, px)
    return (hi != lo)[0, 0]


def correspondence_errors(predictor, evaluator, *, limit: int | None = None, seam_px: int = 2) -> dict:
    """Per-pixel UV errors [cm] of ``predictor`` on the first procedural texture of each test pose.

    Returns:
        ``{"all": (M,) errors, "seam": (Ms,), "inside": (Mi,), "panel_acc": float, "coverage_iou": float}``.
    """
    lo, hi, lut = predictor.layout.tensors(predictor.device)
    side = predictor.layout.side
    errs, seams, acc, inter, union = [], [], [], 0, 0
    done = set()
    for c in evaluator.cases("procedural"):
        if c.case in done:
            continue
        done.add(c.case)
        if limit is not None and len(done) > limit:
            break
        ref = evaluator.ts.reference(c.case)
        true_uv = torch.from_numpy(np.asarray(ref.corr.uv, np.float32))
        cov = torch.from_numpy(np.asarray(ref.corr.coverage, np.float32))
        true_panel = panel_of_uv(true_uv, lut.cpu())
        garment = (cov >= 0.99) & (true_panel >= 0)
        rd = predictor.read(c.input.image, c.input.mask, c.input.pose, c.input.camera)
        h, w = true_uv.shape[:2]
        d = pixel_correspondences(rd.correspondence, lo, hi, region=(0, 0, w, h))
        pred_uv, pred_panel = d["uv"][0].cpu(), d["panel"][0].cpu()
        read = garment & (pred_panel >= 0)
        e = (pred_uv - true_uv).norm(dim=-1) * side * 100
        sm = seam_pixels(torch.where(cov >= 0.5, true_panel, torch.full_like(true_panel, -1)), seam_px)
        errs.append(e[read].numpy())
        seams.append(sm[read].numpy())
        acc.append(float((pred_panel[garment] == true_panel[garment]).float().mean()))
        inter += int(((pred_panel >= 0) & (cov >= 0.5)).sum())
        union += int(((pred_panel >= 0) | (cov >= 0.5)).sum())
    if not errs:
        raise UnwarpError("the test set has no views to score")
    e, s = np.concatenate(errs), np.concatenate(seams)
    return {"all": e, "seam": e[s], "inside": e[~s], "panel_acc": float(np.mean(acc)),
            "coverage_iou": inter / max(union, 1), "views": len(errs)}


def summarize(errs: dict) -> dict:
    out = {"views": errs["views"], "panel_acc": errs["panel_acc"], "coverage_iou": errs["coverage_iou"]}
    for k in ("all", "seam", "inside"):
        e = errs[k]
        out[k] = {"pixels": int(len(e)), "median_cm": float(np.median(e)) if len(e) else float("nan"),
                  "p90_cm": float(np.percentile(e, 90)) if len(e) else float("nan"),
                  "mean_cm": float(e.mean()) if len(e) else float("nan")}
    return out


def histogram_figure(named: dict, path) -> Path:
    """Histogram of the UV errors (log-spaced cm bins), one line per name, all / seam / inside panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from patterns.io_utils import atomic_write

    fig, axes = plt.subplots(1, len(named), figsize=(5 * len(named), 3.4), squeeze=False)
    bins = np.logspace(-2, 2.3, 60)
    for ax, (name, errs) in zip(axes[0], named.items(), strict=True):
        for k, col in (("inside", "tab:blue"), ("seam", "tab:red")):
            e = errs[k]
            ax.hist(np.clip(e, bins[0], bins[-1]), bins=bins, histtype="step", color=col, density=False,
                    label=f"{k}: median {np.median(e):.2f}, p90 {np.percentile(e, 90):.2f} cm")
        ax.set_xscale("log")
        ax.axvline(0.6, color="k", lw=0.6, ls="--")
        ax.axvline(2.0, color="k", lw=0.6, ls=":")
        ax.set_xlabel("UV error [cm of fabric]")
        ax.set_ylabel("pixels")
        ax.set_title(name)
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return Path(path)


def main(argv=None) -> int:
    from patterns.errors import DeepironError

    p = argparse.ArgumentParser(prog="python -m unwarp.dense_eval", description=__doc__.splitlines()[0])
    p.add_argument("--testset", required=True)
    p.add_argument("--weights", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--limit", type=int, default=None, help="test poses (default: all)")
    p.add_argument("--no-pose", action="store_true", help="without the known-pose prior")
    a = p.parse_args(argv)
    try:
        torch.set_num_threads(2)
        pred = DensePredictor(a.weights, use_pose=not a.no_pose, cache_dir=Path(a.testset) / "method_cache")
        ev = Evaluator(a.testset, res=128, textures_per_pose=1, rows=("procedural",))
        errs = correspondence_errors(pred, ev, limit=a.limit)
        s = summarize(errs)
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        from patterns.io_utils import atomic_write_text

        tag = "_nopose" if a.no_pose else ""
        s["pose_prior"] = not a.no_pose
        atomic_write_text(out / f"{ev.garment}_uv_error{tag}.json", json.dumps(s, indent=1))
        histogram_figure({f"{ev.garment} ({s['views']} test views{', no pose prior' if a.no_pose else ''})": errs},
                         out / f"{ev.garment}_uv_error{tag}.png")
        print(json.dumps(s, indent=1))
    except DeepironError as e:
        print(f"deepiron: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
