"""How often ``dense`` refuses an image of a body alone, and how often it reads a garment that is there.

The issue asks that an image with no garment (blank, or a body alone) get a clear ``UnwarpError`` from the read
coverage. One fixed image in the tests says little; this reads many, made from a dataset's validation views (never
the test sets): each view's body as the renderer draws it behind the garment (its own coverage and shading), in a
skin tone of the training palette (``--tones skin``) or any colour (``--tones any``), on the training backgrounds,
with no garment; and, as the other side of the line, the same views with their garment (validation-seed
textures, the training compositor), which must not be refused. No mask and no pose are given: the coverage decides.

    deepiron dataset generate --garment tshirt --poses 200 --views 4 --res 256 --resolution 0.03 --splits val \\
        --out data/tshirt_val4
    python benchmarks/bare_bodies.py --garment tshirt --data data/tshirt_val4 --weights unwarp/weights/tshirt_dense.pt

Prints, per file, the bodies refused and the dressed views accepted, with the range of the readings' mean garment
probability (``unwarp.dense.garment_confidence``, what a file's gate, ``min_confidence``, decides on; a refused
image's is that of the reading the gate refused, 0 where no reading found a garment); ``--out`` writes every image's
reading as JSON. ``--min-confidence 0``: the gate off, so that the confidences say where a gate would fall;
``--gates``: then the counts each of those gates would give, per file, the table a gate is chosen from (the bodies
refused, the dressed views accepted: validation views only). ``--testset``: the test rows' images too, as a report
of how many images with a garment the gate refuses, never to choose it on:

    python benchmarks/bare_bodies.py --garment tshirt --data data/tshirt_val4 --weights unwarp/weights/tshirt_dense.pt \
        --min-confidence 0 --gates 0.8,0.83,0.85,0.88,0.9,0.92,0.93,0.94 --testset data/test_tshirt \
        --photos data/photos --out results/bare_gate0_tshirt.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import patterns
from patterns.io_utils import atomic_write_text
from unwarp.correspondence import layout_of_atlas
from unwarp.data import SKIN_TONES, PairSynthesizer, ViewBank, random_backgrounds
from unwarp.dense import DensePredictor, garment_confidence
from unwarp.errors import UnwarpError
from unwarp.eval import Evaluator
from unwarp.photos import PhotoBank
from unwarp.textures import TextureSampler


def bare_images(views: ViewBank, n: int, tones: str, seed: int = 5) -> list[np.ndarray]:
    """``n`` images (H, W, 3) uint8 of the views' bodies alone (no garment) on random backgrounds."""
    gen = torch.Generator().manual_seed(seed)
    n = min(n, views.body_only.shape[0])
    idx = torch.randperm(views.body_only.shape[0], generator=gen)[:n]
    bgs = random_backgrounds(n, views.res, views.res, gen, "cpu")
    if tones == "skin":
        tone = SKIN_TONES[torch.randint(0, len(SKIN_TONES), (n,), generator=gen)]
    else:
        tone = 0.35 + 0.5 * torch.rand(n, 3, generator=gen)
    out = []
    for k, i in enumerate(idx.tolist()):
        bo = views.body_only[i].float()[None] / 255
        bsh = views.body_shading[i].float().permute(2, 0, 1)
        im = (bo * tone[k][:, None, None] * bsh + (1 - bo) * bgs[k]).clamp(0, 1)
        out.append((im.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8))
    return out


def dressed_images(views: ViewBank, garment: str, n: int, seed: int = 5) -> list[np.ndarray]:
    """``n`` composited validation pairs (H, W, 3) uint8 that show the garment (validation-seed textures)."""
    atlas = patterns.Atlas(patterns.load(garment))
    synth = PairSynthesizer(views, TextureSampler(atlas, 256), image_res=256, pool=0)
    _, _, lut = layout_of_atlas(atlas).tensors("cpu")
    out = []
    step = 0
    while len(out) < n:
        b = synth.dense_batch(8, step, lut, seed=seed, texture_split="val", reframe=False)
        for i in range(b.full_image.shape[0]):
            if bool((b.panel[i] > 0).any()):  # a pair drawn with no garment (a body alone) is not a dressed view
                out.append((b.full_image[i].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8))
        step += 1
    return out[:n]


def readings(pred: DensePredictor, images: list[np.ndarray]) -> list[dict]:
    """Per image, ``refused`` (an ``UnwarpError`` "no garment") with its ``reason`` (``"none read"``: no reading found
    ``MIN_COVERAGE_PX`` garment pixels; ``"confidence"``: the gate; ``"other"``: none copied onto the pattern) and,
    where the search found a reading, its garment pixels ``px`` (of the framed 256² reading) and mean garment
    probability ``confidence`` (:func:`unwarp.dense.garment_confidence`, what ``min_confidence`` decides on;
    without a pose, the network's own reading), whether the gate passed it or not; 0 and 0 where none was found."""
    rows: list[dict] = []
    frame = pred._frame_from_coverage
    seen: list[dict] = []

    def counted(img, add):
        out = frame(img, add)
        seen.append(dict(px=int(out[2]), confidence=float(garment_confidence(out[0], pred.layout.n_panels)[0])))
        return out

    pred._frame_from_coverage = counted
    try:
        for im in images:
            seen.clear()
            reason = None
            try:
                pred.read(im)
            except UnwarpError as e:
                if "no garment" not in str(e):
                    raise
                reason = "confidence" if "mean confidence" in str(e) else "none read" if not seen else "other"
            rows.append(dict(refused=reason is not None, reason=reason,
                             **(seen[-1] if seen else dict(px=0, confidence=0.0))))
    finally:
        pred._frame_from_coverage = frame
    return rows


def testset_images(testset: str, photos: str | None, per_pose: int) -> dict[str, list[np.ndarray]]:
    """The test rows' composited images (``per_pose`` textures a test pose), as ``deepiron eval`` makes them: a
    report of how many images with a garment the gate refuses, never a set to choose it on."""
    rows = ("procedural", "held-out family", "photo", "rendered") if photos else ("procedural", "held-out family",
                                                                                 "rendered")
    ev = Evaluator(testset, res=128, textures_per_pose=per_pose, photos=PhotoBank(photos) if photos else None,
                   rows=rows)
    return {f"test {r}": [c.input.image for c in ev.cases(r)] for r in ev.rows}


def passes(row: dict, gate: float) -> bool:
    """Whether a reading of :func:`readings` is accepted at ``gate``: it read a garment (refused, if at all, by a
    gate alone) at a mean garment probability of at least ``gate``."""
    return row["reason"] in (None, "confidence") and row["confidence"] >= gate


def summary(rows: list[dict], gate: float) -> dict:
    """Counts of a set of :func:`readings`; ``accepted_at_gate``: those :func:`passes` at ``gate`` (the file's own,
    whatever gate the readings were made at); the confidences' range counts 0 for an image where no reading found a
    garment."""
    conf = [r["confidence"] for r in rows] or [0.0]
    return dict(refused=sum(r["refused"] for r in rows), of=len(rows), accepted=sum(not r["refused"] for r in rows),
                gate=gate, accepted_at_gate=sum(passes(r, gate) for r in rows),
                refused_for={k: sum(r["reason"] == k for r in rows) for k in ("none read", "confidence", "other")},
                confidence_min=min(conf), confidence_max=max(conf), confidence_p10=float(np.percentile(conf, 10)),
                images=rows)


def gate_table(result: dict[str, dict], gates: list[float]) -> dict[str, dict[str, int]]:
    """For each gate, the count each set of ``result`` (:func:`summary` by set name) would have: bodies refused,
    images with a garment accepted. Meaningful for readings made with the gate off (``min_confidence=0``)."""
    table = {}
    for g in gates:
        table[f"{g:g}"] = {k: (sum(not passes(r, g) for r in v["images"]) if k.startswith("bodies")
                               else sum(passes(r, g) for r in v["images"])) for k, v in result.items()}
    return table


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--data", nargs="+", required=True, help="dataset folder(s) with a validation split")
    ap.add_argument("--split", default="val")
    ap.add_argument("--weights", nargs="+", required=True, help="dense files, read on the same images")
    ap.add_argument("--n", type=int, default=48, help="images of each kind")
    ap.add_argument("--tones", default="skin,any", help="skin tones of the bodies: skin (the palette), any")
    ap.add_argument("--seed", type=int, default=5, help="which bodies, tones, backgrounds and textures")
    ap.add_argument("--min-confidence", type=float, default=None,
                    help="DensePredictor(min_confidence=...): default the file's own (the shipped files': "
                         "unwarp.dense.MIN_CONFIDENCE); 0: no gate")
    ap.add_argument("--gates", default="", help="comma list of gates: the counts each would give (with "
                                                "--min-confidence 0)")
    ap.add_argument("--testset", default=None, help="also read the test rows' images (a report: the gate is not "
                                                     "chosen on them)")
    ap.add_argument("--photos", default=None, help="the photo folder for the test set's photo row")
    ap.add_argument("--test-per-pose", type=int, default=2, help="textures a test pose and row")
    ap.add_argument("--out", default=None, help="JSON of the shares and of every image's reading")
    a = ap.parse_args()
    gates = [float(g) for g in a.gates.split(",") if g]
    if gates and a.min_confidence != 0:
        ap.error("--gates needs --min-confidence 0 (readings made with the gate off)")
    views = ViewBank.from_datasets(a.data, (a.split,))
    sets = {f"bodies {t}": bare_images(views, a.n, t, a.seed) for t in a.tones.split(",") if t}  # --tones '': none
    sets["dressed"] = dressed_images(views, a.garment, a.n, a.seed)
    if a.testset:
        sets.update(testset_images(a.testset, a.photos, a.test_per_pose))
    gate = {} if a.min_confidence is None else dict(min_confidence=a.min_confidence)
    res, tables, read_at = {}, {}, {}
    for f in a.weights:
        pred = DensePredictor(f, **gate)
        own = float(pred.meta.get("min_confidence", 0.0))  # the file's own gate, whatever it was read at
        r = {k: summary(readings(pred, ims), own) for k, ims in sets.items()}
        res[f], read_at[f] = r, pred.min_confidence
        parts = []
        for k, v in r.items():
            what = "refused" if k.startswith("bodies") else "accepted"
            at = v["accepted_at_gate"]
            parts.append(f"{k} {what} {v[what]}/{v['of']} ({v['of'] - at if what == 'refused' else at} at the "
                         f"file's gate {own:g}; confidence {v['confidence_min']:.3f}-{v['confidence_max']:.3f})")
        print(f"{f} (read at min_confidence {pred.min_confidence:g}): " + "; ".join(parts), flush=True)
        if gates:
            tables[f] = gate_table(r, gates)
            print("  gate  " + "  ".join(f"{k:>22}" for k in r), flush=True)
            for g, row in tables[f].items():
                print(f"  {g:<5} " + "  ".join(f"{row[k]:>19}/{r[k]['of']:<2}" for k in r), flush=True)
    if a.out:
        atomic_write_text(a.out, json.dumps(dict(garment=a.garment, data=a.data, n=a.n, seed=a.seed,
                                                 read_at=read_at, gates=tables, results=res),
                                            indent=1))


if __name__ == "__main__":
    main()
