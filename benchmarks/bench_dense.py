"""Speed of the ``dense`` predictor per image (without the pose prior), against the shipped U-Net in the same run.

One composited 256^2 test image of a test set (or a synthetic one with ``--synthetic``), ``predict`` timed end to end
(framing, correspondence network, full-resolution splat, completion), with and without a mask (without: two
readings, the whole image then the garment's box). Every variant is timed in the same rounds (:func:`interleaved_ms`:
medians of ``--runs`` rounds after two warm-up rounds): the networks as trained (their BatchNorms not folded into the
convolutions), the plain copy of the seen texels (no detail split), on the CPU with channels-first tensors, on CUDA
with the networks' forwards as CUDA graphs, each with the largest difference of its atlas from the default's and the
default's speed-up over it.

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


def interleaved_ms(fns: dict, runs: int, sync) -> dict:
    """Median milliseconds of each named call, timed round by round (each round calls every variant once, in an
    order that alternates), so a machine whose speed drifts slows every variant alike; two warm-up rounds first."""
    names = list(fns)
    for _ in range(2):
        for n in names:
            fns[n]()
    sync()
    ts = {n: [] for n in names}
    for r in range(runs):
        for n in (names if r % 2 == 0 else names[::-1]):
            t = time.perf_counter()
            fns[n]()
            sync()
            ts[n].append(time.perf_counter() - t)
    return {n: 1000 * float(np.median(v)) for n, v in ts.items()}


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
    p.add_argument("--profile", action="store_true", help="on CUDA, a torch.profiler table of 5 graphed predictions")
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
    variants = {"": dense}  # the default path (on CUDA without graphs: they are a variant)
    # the networks as trained (each BatchNorm its own pass and launch)
    variants["_unfolded"] = DensePredictor(a.weights, device=a.device, use_pose=False, fold_norms=False,
                                           cuda_graphs=False)
    if a.device == "cpu":  # channels-first tensors (the CPU default is channels-last)
        variants["_channels_first"] = DensePredictor(a.weights, device=a.device, use_pose=False, channels_last=False)
    # the plain copy of the seen texels (no detail split: DensePredictor(detail_sigma=0))
    variants["_plain_copy"] = DensePredictor(a.weights, device=a.device, use_pose=False, cuda_graphs=False,
                                             detail_sigma=0.0)
    if a.device.startswith("cuda"):  # the networks' forwards as CUDA graphs
        variants["_cuda_graphs"] = DensePredictor(a.weights, device=a.device, use_pose=False, cuda_graphs=True)
        variants["_cuda_graphs_bf16"] = DensePredictor(a.weights, device=a.device, use_pose=False, cuda_graphs=True,
                                                       half=True)
    fns = {}
    for tag, p in variants.items():
        fns[f"dense_ms_with_mask{tag}"] = lambda p=p: p.predict(img, mask=mask)
        fns[f"dense_ms_no_mask{tag}"] = lambda p=p: p.predict(img)
    unet = LearnedPredictor(a.unet, device=a.device) if a.unet else None
    if unet is not None:
        fns["unet_ms"] = lambda: unet.predict(img, mask=mask)
    x = torch.rand(1, 3, dense.image_res, dense.image_res, device=a.device).contiguous(
        memory_format=dense.memory_format)
    c = torch.rand(1, 3, dense.atlas_res, dense.atlas_res, device=a.device).contiguous(
        memory_format=dense.memory_format)
    w = torch.rand(1, 1, dense.atlas_res, dense.atlas_res, device=a.device).contiguous(
        memory_format=dense.memory_format)
    pr = None
    if dense.prior_net is not None:  # the completion's prior atlas (the U-Net's) and the prior U-Net alone
        pr = torch.rand(1, 3, dense.atlas_res, dense.atlas_res, device=a.device).contiguous(
            memory_format=dense.memory_format)
        xp = torch.rand(1, 4, dense.prior_net.image_res, dense.prior_net.image_res, device=a.device).contiguous(
            memory_format=dense.memory_format)
        fns["prior_unet_net_ms"] = lambda: dense._prior_fn(xp)
    with torch.no_grad():
        fns["corr_net_ms"] = lambda: dense.corr(x)
        fns["completion_net_ms"] = lambda: dense.comp(c, w, pr)
        out.update(interleaved_ms(fns, a.runs, sync))
    ref = dense.predict(img, mask=mask).astype(int)
    for tag, p in variants.items():
        if tag:
            diff = np.abs(p.predict(img, mask=mask).astype(int) - ref)
            out[f"max_abs_diff_u8{tag}"] = int(diff.max())
            out[f"mean_abs_diff_u8{tag}"] = float(diff.mean())
            out[f"speedup_over{tag}"] = out[f"dense_ms_with_mask{tag}"] / out["dense_ms_with_mask"]
    if unet is not None:
        out["dense_over_unet"] = out["dense_ms_with_mask"] / out["unet_ms"]
    # the garment small in a large frame (a whole-body photo; no mask: the search of windows), default path only
    c = 4 * max(img.shape[:2])
    big = np.empty((c, c, 3), np.uint8)
    big[:] = img[0, 0]
    big[c // 2:c // 2 + img.shape[0], c // 4:c // 4 + img.shape[1]] = img
    fast = variants.get("_cuda_graphs", dense)
    out.update({f"{k}_small_in_frame": v for k, v in interleaved_ms({"dense_ms_no_mask": lambda: fast.predict(big)},
                                                                      max(3, a.runs // 5), sync).items()})
    diff = np.abs(fast.predict(big).astype(int) - ref)
    out["max_abs_diff_u8_small_in_frame_against_masked"] = int(diff.max())
    out["mean_abs_diff_u8_small_in_frame_against_masked"] = float(diff.mean())
    if a.device.startswith("cuda"):  # graphs captured by the default path (one per stage, input size and framing)
        out["cuda_graph_captures"] = variants["_cuda_graphs"].graphs.captures
        if a.profile:  # where the graphed prediction's time goes
            from torch.profiler import ProfilerActivity, profile

            g = variants["_cuda_graphs"]
            with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
                for _ in range(5):
                    g.predict(img, mask=mask)
                sync()
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
