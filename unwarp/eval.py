"""``deepiron eval``: every texture predictor on the same fixed test inputs, with the protocol's reality gap.

Rows (each on the same test poses, ``textures_per_pose`` textures per pose, fixed seeds):

* ``procedural``: the training families, test seeds (never a training seed);
* ``held-out family``: :data:`unwarp.textures.HELD_OUT_FAMILY`, never trained on;
* ``photo``: prints of test photos of a photo folder (never a training photo), when one is given;
* ``rendered`` (asked for by name): the procedural row's inputs drawn by ``garmentsim.render.render_textured``
  instead of the pair compositor (another rendering than training's).

Metrics over the atlas mask: SSIM, PSNR, L1 for all / visible / occluded texels (visibility from the reference
view), and the **novel-pose re-render**: the predicted atlas and the true one on the reference garments of two other
test poses, rendered and compared (masked SSIM, PSNR over the garment pixels).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image, ImageDraw
from tqdm.auto import tqdm

import patterns
from patterns.io_utils import atomic_write, atomic_write_text, check_output
from patterns.progress import announce

from . import geometry as G
from .baselines import OracleProjection
from .data import SKIN_TONES, ViewBank, augment, composite, random_backgrounds
from .errors import UnwarpError
from .metrics import image_metrics
from .protocol import TestInput, TestSet
from .textures import HELD_OUT_FAMILY, TRAIN_FAMILIES, TextureSampler, texture_seed

ROWS = ("procedural", "held-out family", "photo")
# the robustness row: the procedural row's test poses and textures, drawn by the package's own textured renderer
# (garmentsim.render.render_textured: the body drawn and lit in one colour, a white background, no camera
# corruption) instead of the pair compositor
ROBUST_ROW = "rendered"
ALL_ROWS = ROWS + (ROBUST_ROW,)


@dataclass
class EvalCase:
    """One test pair: what the method gets (``input``), and what only the evaluator sees."""

    input: TestInput
    texture: np.ndarray  # (R, R, 3) float true atlas
    case: int  # index into the test set
    row: str
    texture_seed: int
    visible: np.ndarray  # (R, R) bool


class Evaluator:
    """Builds the fixed test inputs of a test set and scores predictors on them.

    Args:
        testset: A :class:`TestSet` folder. res: Atlas resolution of the scores (predictions are resized to it).
        textures_per_pose: Textures per test pose and row (21 x 24 poses = 504 pairs per row).
        photos: A :class:`unwarp.textures.PhotoBank` for the photo row (its test files only).
        rows: Which rows to build.
    """

    def __init__(self, testset, *, res: int = 256, textures_per_pose: int = 21, photos=None, rows=ROWS, seed: int = 0):
        self.ts = testset if isinstance(testset, TestSet) else TestSet(testset)
        self.garment = self.ts.garment
        self.res = res
        self.atlas = patterns.Atlas(patterns.load(self.garment))
        self.atlas_mask = self.atlas.mask(res)
        self.k = textures_per_pose
        bad = [r for r in rows if r not in ALL_ROWS]
        if bad:
            raise UnwarpError(f"unknown row '{bad[0]}' (rows: {', '.join(ALL_ROWS)})")
        self.rows = [r for r in rows if r != "photo" or photos is not None]
        self.seed = seed
        self.samplers = {"procedural": TextureSampler(self.atlas, res, families=TRAIN_FAMILIES),
                         "held-out family": TextureSampler(self.atlas, res, families=(HELD_OUT_FAMILY,))}
        self.samplers[ROBUST_ROW] = self.samplers["procedural"]
        if photos is not None:
            self.samplers["photo"] = TextureSampler(self.atlas, res, families=("photo_print", "photo_tile"),
                                                    photos=photos, photo_split="test")
        announce(f"reading the test set: {len(self.ts)} reference drapes and their visible texels")
        refs = [self.ts.reference(i) for i in range(len(self.ts))]
        self.bank = ViewBank.from_correspondences([r.corr for r in refs], self.garment,
                                                  [r.pose_id for r in refs])
        self._corrs = [r.corr for r in refs]
        self.visible = []
        uvg = G.texel_uv_grid(res)
        for r in refs:
            face, bary = G.texel_surface(r.uv, r.faces, res)
            pts = G.texel_points(r.vertices, r.faces, face, bary)
            self.visible.append(G.texel_visibility(pts, uvg, r.camera, r.corr.uv, r.corr.coverage,
                                                   self.atlas.side)[0] & self.atlas_mask)

    def texture_seed(self, row: str, case: int, j: int) -> int:
        row = "procedural" if row == ROBUST_ROW else row  # the same textures
        return texture_seed("test", (ROWS.index(row) * 10_000 + case) * 100 + j)

    def cases(self, row: str, *, limit: int | None = None):
        """Yield the :class:`EvalCase` s of a row, in a fixed order (same for every method)."""
        n = len(self.ts)
        count = 0
        for i in range(n):
            seeds = [self.texture_seed(row, i, j) for j in range(self.k)]
            tex = self.samplers[row].sample(seeds)
            imgs, masks = self._images(i, tex, row)
            pose, cam = self.ts.known(i)
            for j in range(self.k):
                if limit is not None and count >= limit:
                    return
                count += 1
                yield EvalCase(TestInput(imgs[j], masks[j], self.garment, pose, cam),
                               tex[j].permute(1, 2, 0).numpy(), i, row, seeds[j], self.visible[i])

    def _images(self, i: int, tex: torch.Tensor, row: str) -> tuple[np.ndarray, np.ndarray]:
        n = tex.shape[0]
        if row == ROBUST_ROW:
            from garmentsim.render import render_textured

            c = self._corrs[i]
            imgs = [render_textured(c, tex[j].permute(1, 2, 0).numpy()) for j in range(n)]
            return np.stack(imgs), np.stack([np.asarray(c.coverage) >= 0.5] * n)
        gen = torch.Generator().manual_seed(1_000_003 * (ROWS.index(row) + 1) + i)
        skin = SKIN_TONES[torch.randint(0, len(SKIN_TONES), (n,), generator=gen)]
        h = w = self.bank.res
        bg = random_backgrounds(n, h, w, gen, "cpu")
        img, cov = composite(self.bank, torch.full((n,), i), tex, skin, bg)
        img = augment(img, gen, 1.0)
        u8 = (img.permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8)
        return u8, (cov >= 0.5).numpy()

    # ------------------------------------------------------------------------------ scoring
    def score(self, preds: np.ndarray, cases: list[EvalCase]) -> dict[str, np.ndarray]:
        """Metrics of (N, R, R, 3) uint8 predictions for ``cases``: ``{metric: (N,) array}``."""
        pred = torch.from_numpy(preds).float().permute(0, 3, 1, 2) / 255
        if pred.shape[-1] != self.res:
            pred = torch.nn.functional.interpolate(pred, size=(self.res, self.res), mode="bilinear",
                                                   align_corners=False, antialias=True)
        true = torch.from_numpy(np.stack([c.texture for c in cases])).permute(0, 3, 1, 2).float()
        am = torch.from_numpy(self.atlas_mask)[None].expand(len(cases), -1, -1)
        vis = torch.from_numpy(np.stack([c.visible for c in cases]))
        out = image_metrics(pred, true, {"all": am, "visible": am & vis, "occluded": am & ~vis})
        # novel-pose re-render: the two next test poses' reference garments, both textures, same body and lights;
        # rendered at the test views' size, scored at the atlas' size (area-averaged down when smaller)
        n = len(self.ts)
        k = max(self.bank.res // self.res, 1)
        ss, ps = [], []
        for shift in (1, 2):
            idx = torch.tensor([(c.case + shift) % n for c in cases])
            skin = torch.full((len(cases), 3), 0.8)
            bg = torch.ones(len(cases), 3, self.bank.res, self.bank.res)
            a, cov = composite(self.bank, idx, pred, skin, bg)
            b, _ = composite(self.bank, idx, true, skin, bg)
            if k > 1:
                a, b, cov = F.avg_pool2d(a, k), F.avg_pool2d(b, k), F.avg_pool2d(cov[:, None], k)[:, 0]
            m = image_metrics(a, b, {"garment": cov >= 0.5})
            ss.append(m["ssim_garment"])
            ps.append(m["psnr_garment"])
        out["ssim_novel"] = torch.stack(ss).mean(0)
        out["psnr_novel"] = torch.stack(ps).mean(0)
        return {k: v.numpy() for k, v in out.items()}

    def run(self, method, *, rows=None, limit: int | None = None, progress: bool = True, keep: int = 0):
        """Score one predictor on every row. ``method`` is a predictor, or ``"oracle"`` (built per case from the
        reference: an upper bound, labelled as such).

        Returns:
            ``(summary {row: {metric: mean}}, per-pair {row: {metric: list}}, kept {row: [(case, pred)]})``;
            ``keep`` predictions of each row are returned for figures.
        """
        summary, per, kept = {}, {}, {}
        oracles: dict[int, OracleProjection] = {}
        for row in rows or self.rows:
            preds, cs = [], []
            total = len(self.ts) * self.k if limit is None else min(limit, len(self.ts) * self.k)
            name = method if isinstance(method, str) else method.name
            t0 = time.perf_counter()
            for c in tqdm(self.cases(row, limit=limit), total=total, desc=f"{self.garment} {row} {name}",
                          disable=None if progress else True, leave=False):
                if method == "oracle":
                    if c.case not in oracles:
                        oracles = {c.case: OracleProjection(self.ts.reference(c.case), self.atlas, self.res)}
                    p = oracles[c.case].predict(c.input.image, c.input.mask)
                else:
                    p = method.predict(c.input.image, mask=c.input.mask, pose=c.input.pose, camera=c.input.camera)
                if p.shape[:2] != (self.res, self.res):
                    p = _resize_u8(p, self.res)
                preds.append(p)
                cs.append(c)
            secs = time.perf_counter() - t0
            if progress:
                announce(f"{self.garment} {row} {name}: {len(cs)} pairs predicted in {secs:.0f} s; scoring them and "
                         "their novel-pose re-renders")
            m = self.score(np.stack(preds), cs)
            per[row] = {k: v.tolist() for k, v in m.items()}
            summary[row] = {k: float(np.nanmean(v)) for k, v in m.items()}
            summary[row]["n"] = len(cs)
            summary[row]["seconds_per_image"] = secs / max(len(cs), 1)
            # figure examples spread over the test poses (the same ones for every method)
            pick = np.linspace(0, len(cs) - 1, keep).round().astype(int) if keep else []
            kept[row] = [(cs[j], preds[j]) for j in pick]
        return summary, per, kept


def _resize_u8(img: np.ndarray, res: int) -> np.ndarray:
    return np.asarray(Image.fromarray(img).resize((res, res), Image.BILINEAR))


# ---------------------------------------------------------------------------------- tables and figures
COLUMNS = [("ssim_all", "SSIM all"), ("ssim_visible", "SSIM vis."), ("ssim_occluded", "SSIM occ."),
           ("psnr_all", "PSNR all"), ("psnr_visible", "PSNR vis."), ("psnr_occluded", "PSNR occ."),
           ("l1_all", "L1 all"), ("ssim_novel", "novel-pose SSIM"), ("psnr_novel", "novel-pose PSNR")]


def markdown_table(results: dict, garment: str) -> str:
    """``results[method][row][metric]`` -> one markdown table per row."""
    lines = []
    rows = [r for r in ALL_ROWS if any(r in v for v in results.values())]
    for row in rows:
        n = next(v[row]["n"] for v in results.values() if row in v)
        lines += [f"**{garment}, {row}** ({n} test pairs)", "",
                  "| method | " + " | ".join(c for _, c in COLUMNS) + " | s/image |",
                  "|---" * (len(COLUMNS) + 2) + "|"]
        for meth, v in results.items():
            if row not in v:
                continue
            s = v[row]
            cells = [f"{s[k]:.3f}" if k.startswith(("ssim", "l1")) else f"{s[k]:.2f}" for k, _ in COLUMNS]
            lines.append(f"| {meth} | " + " | ".join(cells) + f" | {s['seconds_per_image']:.3f} |")
        lines.append("")
    return "\n".join(lines)


def figure(evaluator: Evaluator, kept: dict, path, *, force: bool = False) -> Path:
    """Grid: per example, input | each method's atlas | ground truth | visible (green) / occluded (red) overlay."""

    path = check_output(path, force)
    methods = list(kept)
    first = kept[methods[0]]
    s = evaluator.res // 2 if evaluator.res > 192 else evaluator.res
    labels = ["input"] + methods + ["ground truth", "visibility"]
    head = 16
    rows_img = []
    for k, (case, _) in enumerate(first):
        tiles = [case.input.image]
        tiles += [kept[m][k][1] for m in methods]
        t = (case.texture * 255 + 0.5).astype(np.uint8)
        tiles.append(t)
        ov = (t * 0.5).astype(np.uint8)
        ov[case.visible] = (ov[case.visible] * 0.6 + np.array([0, 100, 0])).astype(np.uint8)
        occ = evaluator.atlas_mask & ~case.visible
        ov[occ] = (ov[occ] * 0.6 + np.array([100, 0, 0])).astype(np.uint8)
        tiles.append(ov)
        rows_img.append(np.concatenate([np.asarray(Image.fromarray(x).resize((s, s), Image.BILINEAR)) for x in tiles],
                                       1))
    grid = np.concatenate(rows_img, 0)
    canvas = Image.new("RGB", (grid.shape[1], grid.shape[0] + head), "white")
    canvas.paste(Image.fromarray(grid), (0, head))
    d = ImageDraw.Draw(canvas)
    for i, lab in enumerate(labels):
        d.text((i * s + 3, 2), lab, fill=(0, 0, 0))
    atomic_write(path, lambda tmp: canvas.save(tmp))
    return path


def novel_pose_figure(evaluator: Evaluator, kept: dict, path, *, force: bool = False, shift: int = 1) -> Path:
    """Grid: per example, every method's atlas (and the true one) on the reference garment of another test pose."""

    path = check_output(path, force)
    methods = list(kept)
    first = kept[methods[0]]
    n = len(evaluator.ts)
    rows = []
    for k, (case, _) in enumerate(first):
        atl = [kept[m][k][1] for m in methods] + [(case.texture * 255 + 0.5).astype(np.uint8)]
        t = torch.from_numpy(np.stack(atl)).permute(0, 3, 1, 2).float() / 255
        idx = torch.full((len(atl),), (case.case + shift) % n)
        img, _ = composite(evaluator.bank, idx, t, torch.full((len(atl), 3), 0.8), torch.ones(len(atl), 3,
                                                                                           evaluator.bank.res,
                                                                                           evaluator.bank.res))
        u8 = (img.permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8)
        rows.append(np.concatenate([case.input.image] + list(u8), 1))
    grid = np.concatenate(rows, 0)
    s = evaluator.bank.res
    head = 16
    canvas = Image.new("RGB", (grid.shape[1], grid.shape[0] + head), "white")
    canvas.paste(Image.fromarray(grid), (0, head))
    d = ImageDraw.Draw(canvas)
    for i, lab in enumerate(["input (test pose)"] + [f"{m}, another pose" for m in methods] + ["truth, another pose"]):
        d.text((i * s + 3, 2), lab, fill=(0, 0, 0))
    atomic_write(path, lambda tmp: canvas.save(tmp))
    return path


def save_results(results: dict, out, garment: str, command: str, *, force: bool = False) -> dict[str, Path]:
    """Write ``results.json`` (every number) and ``results.md`` (the tables and the command)."""

    out = Path(out)
    j = check_output(out / f"{garment}_results.json", force)
    md = check_output(out / f"{garment}_results.md", force)
    atomic_write_text(j, json.dumps({"garment": garment, "command": command, "results": results}, indent=1))
    atomic_write_text(md, f"`{command}`\n\n" + markdown_table(results, garment))
    return {"json": j, "markdown": md}


def check_method_names(names, available) -> None:
    bad = [n for n in names if n not in available]
    if bad:
        raise UnwarpError(f"unknown method '{bad[0]}' (methods: {', '.join(available)})")
