"""Speed of the ``dense`` predictor per image (without the pose prior), against the shipped U-Net in the same run.

One composited 256^2 test image of a test set (or a synthetic one with ``--synthetic``), ``predict`` timed end to end
(framing, correspondence network, full-resolution splat, completion), with and without a mask (without: two
readings, the whole image then the garment's box). Medians of ``--runs`` after two warm-up calls. Also, in the same
run, the networks as trained (their BatchNorms not folded into the convolutions) and, on CUDA, with the networks'
forwards as CUDA graphs, each with the largest difference between the two atlases.

    python benchmarks/bench_dense.py --testset data/test_tshirt --weights unwarp/weights/tshirt_dense.pt \\
        --unet unwarp/weights/tshirt_unet.pt --threads 2
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch


def median_ms(fn, runs: int, sync) -> float:
    for _ in range(2):
        fn()
    sync()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        sync()
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def main() -> None:
    from unwarp.dense import DensePredictor
    from unwarp.predict import LearnedPredictor

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--testset", default=None, help="a test set: its first procedural test image")
    p.add_argument("--image", default=None, help="or an image PNG (with --mask PNG)")
    p.add_argument("--mask", default=None)
    p.add_argument("--weights", required=True)
    p.add_argument("--unet", default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=20)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    sync = (lambda: torch.cuda.synchronize()) if a.device.startswith("cuda") else (lambda: None)
    if a.image:
        from PIL import Image

        img = np.asarray(Image.open(a.image).convert("RGB"))
        mask = np.asarray(Image.open(a.mask).convert("L")) > 127
    else:
        from unwarp.eval import Evaluator

        ev = Evaluator(a.testset, res=128, textures_per_pose=1, rows=("procedural",))
        case = next(ev.cases("procedural"))
        img, mask = case.input.image, case.input.mask
    dense = DensePredictor(a.weights, device=a.device, use_pose=False, cuda_graphs=False)
    out = {"device": a.device if a.device != "cpu" else f"cpu ({a.threads} threads, {platform.processor() or 'x86'})",
           "image": list(img.shape), "torch": torch.__version__}
    out["dense_ms_with_mask"] = median_ms(lambda: dense.predict(img, mask=mask), a.runs, sync)
    out["dense_ms_no_mask"] = median_ms(lambda: dense.predict(img), a.runs, sync)
    # the networks as trained (each BatchNorm its own pass and launch), in the same run
    plain = DensePredictor(a.weights, device=a.device, use_pose=False, fold_norms=False, cuda_graphs=False)
    out["dense_ms_with_mask_unfolded"] = median_ms(lambda: plain.predict(img, mask=mask), a.runs, sync)
    out["dense_ms_no_mask_unfolded"] = median_ms(lambda: plain.predict(img), a.runs, sync)
    out["fold_speedup_with_mask"] = out["dense_ms_with_mask_unfolded"] / out["dense_ms_with_mask"]
    out["fold_max_abs_diff_u8"] = int(np.abs(plain.predict(img, mask=mask).astype(int)
                                             - dense.predict(img, mask=mask)).max())
    if a.device.startswith("cuda"):  # the networks' forwards as CUDA graphs, in the same run
        g = DensePredictor(a.weights, device=a.device, use_pose=False, cuda_graphs=True)
        out["dense_ms_with_mask_cuda_graphs"] = median_ms(lambda: g.predict(img, mask=mask), a.runs, sync)
        out["dense_ms_no_mask_cuda_graphs"] = median_ms(lambda: g.predict(img), a.runs, sync)
        out["cuda_graphs_max_abs_diff_u8"] = int(np.abs(g.predict(img, mask=mask).astype(int)
                                                        - dense.predict(img, mask=mask)).max())
    x = torch.rand(1, 3, dense.image_res, dense.image_res, device=a.device)
    with torch.no_grad():
        out["corr_net_ms"] = median_ms(lambda: dense.corr(x), a.runs, sync)
        c = torch.rand(1, 3, dense.atlas_res, dense.atlas_res, device=a.device)
        w = torch.rand(1, 1, dense.atlas_res, dense.atlas_res, device=a.device)
        out["completion_net_ms"] = median_ms(lambda: dense.comp(c, w), a.runs, sync)
    if a.unet:
        unet = LearnedPredictor(a.unet, device=a.device)
        out["unet_ms"] = median_ms(lambda: unet.predict(img, mask=mask), a.runs, sync)
        out["dense_over_unet"] = out["dense_ms_with_mask"] / out["unet_ms"]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
