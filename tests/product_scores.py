"""The checked product scores: the shipped weights re-scored on one small fixed case per garment.

The case is made by the package itself, seeded, in a few seconds of CPU: a test set of one test pose
(:func:`unwarp.protocol.build_testset`: the first test pose of seed 0, its reference drape at 5 cm with the coarse
test gates, its test view rendered at 256²), scored by ``deepiron eval``'s own path (:class:`unwarp.eval.Evaluator`,
128² atlas, 3 textures per row, the procedural and held-out-family rows) for each shipped learned method of the
manifest (``unet``; ``dense`` without its pose prior, whose 2 cm drape would cost more than the rest together).

``tests/test_product.py`` compares the scores, and the shipped files' sha256, with ``tests/data/product_scores.json``
(within :data:`TOLERANCE`). After new weights ship, or a deliberate change to the scoring or to what makes the case
(the drape, the renderer, the texture sampler), refresh the file and say in the commit why the numbers moved::

    python tests/product_scores.py            # the scores now against the stored ones
    python tests/product_scores.py --update   # rewrite tests/data/product_scores.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "product_scores.json"
GARMENTS = ("tshirt", "pants")
# float noise across CPUs and thread counts is far below this; a changed weight file or scoring path is not
TOLERANCE = 0.002
CASE = dict(n_poses=1, image_res=256, reference_resolution=0.05, atlas_res=128, textures_per_pose=3,
            rows=["procedural", "held-out family"], dense_pose_prior=False)
METRICS = ("ssim_all", "ssim_visible", "ssim_occluded")


def _predictors(garment: str) -> dict:
    """The manifest's shipped learned methods of ``garment``, as ``deepiron eval`` builds them."""
    from unwarp.dense import DensePredictor
    from unwarp.predict import LearnedPredictor, shipped_manifest, shipped_weights

    out = {}
    for method in shipped_manifest()["ranking"][garment]:
        path = shipped_weights(garment, method)
        if method == "dense":
            out[method] = DensePredictor(path, name=method, use_pose=CASE["dense_pose_prior"])
        else:
            out[method] = LearnedPredictor(path, name=method, unwarper_only=method == "unwarper")
    return out


def score_garment(garment: str, folder) -> dict:
    """Build the fixed case of ``garment`` in ``folder`` and score every shipped method on it."""
    import numpy as np
    import torch

    from tests.conftest import coarse_gates
    from unwarp.eval import Evaluator
    from unwarp.predict import WEIGHTS_DIR, shipped_manifest
    from unwarp.protocol import build_testset

    torch.manual_seed(0)
    ts = build_testset(garment, Path(folder) / f"test_{garment}", n_poses=CASE["n_poses"], res=CASE["image_res"],
                       reference_resolution=CASE["reference_resolution"], progress=False, gates=coarse_gates())
    ev = Evaluator(ts, res=CASE["atlas_res"], textures_per_pose=CASE["textures_per_pose"], rows=tuple(CASE["rows"]))
    if len(ev.ts) != CASE["n_poses"]:
        raise RuntimeError(f"{garment}: the case's reference drape failed the gates in every try "
                           f"({ts / 'left_out.jsonl'})")
    ref, row = ev.ts.reference(0), ev.ts.cases[0]
    files = {m: info["file"] for m, info in shipped_manifest()["methods"][garment].items()}
    out = {"input": {"pose_id": ref.pose_id, "attempt": row["attempt"],
                     "garment_pixels": int((np.asarray(ref.corr.coverage) >= 0.5).sum()),
                     "visible_texels": int(ev.visible[0].sum())},
           "weights": {}, "scores": {}}
    for method, p in _predictors(garment).items():
        out["weights"][method] = hashlib.sha256((WEIGHTS_DIR / files[method]).read_bytes()).hexdigest()
        summary, _, _ = ev.run(p, progress=False)
        out["scores"][method] = {r: {k: round(summary[r][k], 6) for k in METRICS} for r in CASE["rows"]}
    return out


def differences(garment: str, now: dict, ref: dict, tol: float = TOLERANCE) -> list[str]:
    """What differs between the scores of the case now and the stored ones (empty: all within ``tol``)."""
    diff = []
    if sorted(now["scores"]) != sorted(ref["scores"]):
        diff.append(f"{garment}: methods scored {sorted(now['scores'])}, stored {sorted(ref['scores'])}")
    for method in sorted(set(now["weights"]) & set(ref["weights"])):
        if now["weights"][method] != ref["weights"][method]:
            diff.append(f"{garment} {method}: the shipped file changed (sha256 {now['weights'][method][:12]}, "
                        f"stored {ref['weights'][method][:12]})")
    for method in sorted(set(now["scores"]) & set(ref["scores"])):
        for r, ms in ref["scores"][method].items():
            for k, v in ms.items():
                got = now["scores"][method].get(r, {}).get(k)
                if got is None or abs(got - v) > tol:
                    diff.append(f"{garment} {method} {r} {k}: {got} now, {v} stored (tolerance {tol})")
    if diff and now["input"] != ref["input"]:
        diff.append(f"{garment}: the case's input changed too: {now['input']} now, {ref['input']} stored")
    return diff


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--update", action="store_true", help=f"rewrite {REFERENCE.relative_to(ROOT)}")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        now = {g: score_garment(g, tmp) for g in GARMENTS}
    stored = json.loads(REFERENCE.read_text()) if REFERENCE.is_file() else {"garments": {}}
    diff = [d for g in GARMENTS if g in stored["garments"] for d in differences(g, now[g], stored["garments"][g])]
    for g in GARMENTS:
        for method, rows in now[g]["scores"].items():
            print(g, method, {r: ms["ssim_all"] for r, ms in rows.items()})
    print("\n".join(diff) if diff else "within tolerance of the stored scores" if stored["garments"] else "")
    if a.update:
        REFERENCE.parent.mkdir(parents=True, exist_ok=True)
        doc = {"note": "the shipped weights re-scored on one small fixed case per garment; made and checked by "
                       "tests/product_scores.py (its docstring); refresh with `python tests/product_scores.py "
                       "--update` after new weights ship",
               "tolerance": TOLERANCE, "case": CASE, "garments": now}
        REFERENCE.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {REFERENCE.relative_to(ROOT)}")
        return 0
    return 1 if diff or not stored["garments"] else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))  # `tests` and the packages of this checkout, when run as a script
    sys.exit(main())
