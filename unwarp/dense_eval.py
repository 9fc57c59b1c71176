"""How well the ``dense`` method reads correspondences: UV error on the test views, in cm of fabric.

For every test view of a test set, one composited test image per view (the protocol's inputs, procedural row, first
texture of each pose) is read by a :class:`unwarp.dense.DensePredictor`; at every garment pixel of the view the image
shows (the reference drape's coverage is 1 there) and that the network read as garment, the read atlas UV is compared
with the reference drape's true UV. The error is split into pixels at a seam or the silhouette (within
``seam_px`` pixels of a pixel of another panel or of the background) and pixels inside a panel. ``--row`` reads
another row's images of the same views (``held-out family``, ``photo`` with ``--textures``, ``rendered``).

``--views DATA`` measures the same on composited pairs of a dataset's validation views instead: drapes made like
the training data's (the pipeline's material and mesh), not the test set's perturbed reference drapes. The two
side by side tell how much of the error is the reality gap.

    python -m unwarp.dense_eval --testset data/test_tshirt --weights unwarp/weights/tshirt_dense.pt --out results/x
    python -m unwarp.dense_eval --views data/tshirt_val --weights unwarp/weights/tshirt_dense.pt --out results/x
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

import patterns
from patterns.errors import DeepironError
from patterns.io_utils import atomic_write, atomic_write_text

from .correspondence import panel_of_uv
from .data import PairSynthesizer, ViewBank
from .dense import DensePredictor
from .errors import UnwarpError
from .eval import Evaluator
from .photos import PhotoBank
from .splat import pixel_correspondences
from .textures import TextureSampler


def seam_pixels(panel: torch.Tensor, px: int = 2) -> torch.Tensor:
    """(H, W) bool: pixels within ``px`` of a pixel of another class (panel or background) of ``panel`` (H, W)."""
    p = panel.float()[None, None]
    k = 2 * px + 1
    hi = F.max_pool2d(p, k, 1, px)
    lo = -F.max_pool2d(-p, k, 1, px)
    return (hi != lo)[0, 0]


def correspondence_errors(predictor, evaluator, *, limit: int | None = None, seam_px: int = 2,
                          row: str = "procedural") -> dict:
    """Per-pixel UV errors [cm] of ``predictor`` on the first texture of each test pose in ``row`` (one of the
    evaluator's rows: the same poses and true UV, another texture or renderer).

    Returns:
        ``{"all": (M,) errors, "seam": (Ms,), "inside": (Mi,), "panel_acc": float (mean over views),
        "coverage_iou": float, "read_as_background", "wrong_panel": float (shares of the shown garment pixels
        read as background / on another panel), "view_panel_acc": list (each view's), "views": int}``.
    """
    acc = _Tally(predictor, seam_px)
    if row not in evaluator.rows:
        raise UnwarpError(f"row '{row}' is not one of the evaluator's rows ({', '.join(evaluator.rows)})")
    done = set()
    for c in evaluator.cases(row):
        if c.case in done:
            continue
        done.add(c.case)
        if limit is not None and len(done) > limit:
            break
        ref = evaluator.ts.reference(c.case)
        true_uv = torch.from_numpy(np.asarray(ref.corr.uv, np.float32))
        cov = torch.from_numpy(np.asarray(ref.corr.coverage, np.float32))
        acc.add(predictor.read(c.input.image, c.input.mask, c.input.pose, c.input.camera), true_uv, cov)
    return acc.result()


def pair_errors(predictor, views, n: int, *, seed: int = 99, seam_px: int = 2) -> dict:
    """Per-pixel UV errors [cm] of ``predictor`` on ``n`` composited pairs of a :class:`unwarp.data.ViewBank` (the
    training augmentation of validation textures, :meth:`unwarp.data.PairSynthesizer.dense_batch` unframed, read
    with the true mask and no pose; its pairs painted with no garment are skipped): the same measure as
    :func:`correspondence_errors`, on drapes made like the training data's (the pipeline's material and mesh)
    instead of the test set's perturbed reference drapes.

    Returns:
        As :func:`correspondence_errors`.
    """
    _, _, lut = predictor.layout.tensors("cpu")
    atlas = patterns.Atlas(patterns.load(predictor.garment))
    synth = PairSynthesizer(views, TextureSampler(atlas, predictor.atlas_res), image_res=predictor.image_res,
                            pool=0)
    acc = _Tally(predictor, seam_px)
    done = 0
    while done < n:
        b = synth.dense_batch(min(8, n - done), 10_000 + done, lut, seed=seed, texture_split="val", reframe=False)
        for i in range(len(b.image)):
            if not bool((b.panel[i] > 0).any()):  # a pair painted with no garment (a body alone): nothing to read
                continue
            v = int(b.view_idx[i])
            cov = views.coverage[v].float() / 255
            img = (b.full_image[i].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
            acc.add(predictor.read(img, mask=(cov >= 0.5).numpy()), views.uv[v].float(), cov)
            done += 1
    return acc.result()


class _Tally:
    """UV errors, seam flags, panel accuracy and coverage IoU of read views against their true UV."""

    def __init__(self, predictor, seam_px: int):
        self.lo, self.hi, lut = predictor.layout.tensors(predictor.device)
        self.lut = lut.cpu()
        self.side = predictor.layout.side
        self.seam_px = seam_px
        self.errs, self.seams, self.acc, self.inter, self.union = [], [], [], 0, 0
        self.n_garment = self.n_background = self.n_wrong = 0

    def add(self, rd, true_uv: torch.Tensor, cov: torch.Tensor) -> None:
        """One read view: ``rd`` a :class:`unwarp.dense.DenseReading`, ``true_uv`` (H, W, 2), ``cov`` (H, W) in
        [0, 1]."""
        true_panel = panel_of_uv(true_uv, self.lut)
        garment = (cov >= 0.99) & (true_panel >= 0)
        h, w = true_uv.shape[:2]
        d = pixel_correspondences(rd.correspondence, self.lo, self.hi, region=(0, 0, w, h))
        pred_uv, pred_panel = d["uv"][0].cpu(), d["panel"][0].cpu()
        read = garment & (pred_panel >= 0)
        e = (pred_uv - true_uv).norm(dim=-1) * self.side * 100
        sm = seam_pixels(torch.where(cov >= 0.5, true_panel, torch.full_like(true_panel, -1)), self.seam_px)
        self.errs.append(e[read].numpy())
        self.seams.append(sm[read].numpy())
        self.acc.append(float((pred_panel[garment] == true_panel[garment]).float().mean()))
        self.n_garment += int(garment.sum())
        self.n_background += int((garment & (pred_panel < 0)).sum())
        self.n_wrong += int((read & (pred_panel != true_panel)).sum())
        self.inter += int(((pred_panel >= 0) & (cov >= 0.5)).sum())
        self.union += int(((pred_panel >= 0) | (cov >= 0.5)).sum())

    def result(self) -> dict:
        if not self.errs:
            raise UnwarpError("the test set has no views to score")
        e, s = np.concatenate(self.errs), np.concatenate(self.seams)
        g = max(self.n_garment, 1)
        return {"all": e, "seam": e[s], "inside": e[~s], "panel_acc": float(np.mean(self.acc)),
                "coverage_iou": self.inter / max(self.union, 1), "views": len(self.errs),
                "read_as_background": self.n_background / g, "wrong_panel": self.n_wrong / g,
                "view_panel_acc": [round(a, 4) for a in self.acc]}


def summarize(errs: dict) -> dict:
    out = {k: errs[k] for k in ("views", "panel_acc", "coverage_iou", "read_as_background", "wrong_panel",
                                "view_panel_acc")}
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
    p = argparse.ArgumentParser(prog="python -m unwarp.dense_eval", description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--testset", help="a test set folder (deepiron testset build): its test views")
    src.add_argument("--views", nargs="+", metavar="DATA",
                     help="dataset folder(s) (deepiron dataset generate): composited pairs of their --split views, "
                          "read with the true mask and no pose (drapes made like the training data's)")
    p.add_argument("--split", default="val", help="with --views: the split read (default val)")
    p.add_argument("--n", type=int, default=64, help="with --views: pairs read (default 64)")
    p.add_argument("--view-ids", default=None,
                   help="with --views: only these view numbers of each pose (comma-separated; a dataset of --views "
                        "4 has 0 front, 1 and 3 the sides, 2 the back)")
    p.add_argument("--weights", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--limit", type=int, default=None, help="test poses (default: all)")
    p.add_argument("--no-pose", action="store_true", help="without the known-pose prior")
    p.add_argument("--mask-share", type=float, default=None,
                   help="the predictor's mask_share (default: its default; 0: the network's own reading of the "
                        "garment, a given mask never trusted over it)")
    p.add_argument("--row", default="procedural",
                   help="which test row's images are read (as deepiron eval's --rows; 'photo' needs --textures)")
    p.add_argument("--textures", default=None, help="photo folder (deepiron photos) for the photo row")
    a = p.parse_args(argv)
    try:
        torch.set_num_threads(2)
        cache = None if a.testset is None else Path(a.testset) / "method_cache"
        kw = {} if a.mask_share is None else {"mask_share": a.mask_share}
        pred = DensePredictor(a.weights, use_pose=not a.no_pose, cache_dir=cache, **kw)
        if a.views is not None:
            views = ViewBank.from_datasets(a.views, (a.split,))
            if views.garment != pred.garment:
                raise UnwarpError(f"folder {a.views[0]}: views of '{views.garment}', weights for '{pred.garment}'")
            what, tag = f"{a.n} {a.split} pairs", f"_{a.split}-pairs"
            if a.view_ids is not None:
                try:
                    ids = sorted({int(x) for x in a.view_ids.split(",")})
                except ValueError:
                    raise UnwarpError(f"--view-ids: '{a.view_ids}' is not comma-separated view numbers") from None
                keep = torch.isin(views.view_ids, torch.tensor(ids))
                if not bool(keep.any()):
                    raise UnwarpError(f"folder {a.views[0]}: no {a.split} views numbered {a.view_ids}")
                views = views.select(keep)
                what, tag = f"{what} of views {a.view_ids}", f"{tag}_views{'-'.join(map(str, ids))}"
            errs = pair_errors(pred, views, a.n)
        else:
            photos = None
            if a.row == "photo":
                if a.textures is None:
                    raise UnwarpError("--row photo needs --textures (a photo folder)")
                photos = PhotoBank(a.textures)
            ev = Evaluator(a.testset, res=128, textures_per_pose=1, rows=(a.row,), photos=photos)
            errs = correspondence_errors(pred, ev, limit=a.limit, row=a.row)
            what = f"{errs['views']} test views" + (f", {a.row}" if a.row != "procedural" else "")
            tag = ("" if a.row == "procedural" else "_" + a.row.replace(" ", "-")) + ("_nopose" if a.no_pose else "")
        s = summarize(errs)
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)

        s["pose_prior"] = not a.no_pose and a.views is None
        s["mask_share"] = pred.mask_share
        s["source"] = what
        atomic_write_text(out / f"{pred.garment}_uv_error{tag}.json", json.dumps(s, indent=1))
        histogram_figure({f"{pred.garment} ({what}{', no pose prior' if a.no_pose else ''})": errs},
                         out / f"{pred.garment}_uv_error{tag}.png")
        print(json.dumps(s, indent=1))
    except DeepironError as e:
        print(f"deepiron: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
