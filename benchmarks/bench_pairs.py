"""Benchmark: training-pair synthesis (composite + garment crop + augmentation) and the model's inference.

Views are 256^2 test views (a test set), textures 256^2; pairs come out at ``--image-res``. The peer in the same run is
the bare ``grid_sample`` composite, so the ratio says what framing and augmentation cost.

    python benchmarks/bench_pairs.py --testset data/test_tshirt --device cpu [--batch 64] [--weights W.pt]
"""

from __future__ import annotations

import argparse
import platform
import time

import torch


def timed(fn, reps: int, device) -> float:
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t) / reps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--testset", required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--image-res", type=int, default=256)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--fp16", action="store_true")
    ap.add_argument("--weights", nargs="*", default=[], help="checkpoints whose inference is timed too")
    a = ap.parse_args()
    import patterns
    from unwarp.data import PairSynthesizer, ViewBank, composite
    from unwarp.protocol import TestSet
    from unwarp.textures import TextureSampler

    dev = torch.device(a.device)
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else \
        f"CPU ({platform.machine()}, {torch.get_num_threads()} torch threads)"
    ts = TestSet(a.testset)
    bank = ViewBank.from_correspondences([ts.reference(i).corr for i in range(len(ts))], ts.garment)
    atlas = patterns.Atlas(patterns.load(ts.garment))
    sampler = TextureSampler(atlas, 256, device=dev)
    dt = torch.float16 if a.fp16 else torch.float32
    syn = PairSynthesizer(bank, sampler, image_res=a.image_res, device=dev, dtype=dt)
    n = a.batch
    tex = sampler.sample(list(range(n))).to(dt)
    idx = torch.randint(0, len(bank), (n,), device=dev)
    skin = torch.full((n, 3), 0.7, device=dev, dtype=dt)
    bg = torch.ones(n, 3, bank.res, bank.res, device=dev, dtype=dt)
    t_bare = timed(lambda: composite(syn.views, idx, tex, skin, bg), a.reps, dev)
    orig = syn.textures.sample
    syn.textures.sample = lambda seeds: tex  # noqa: E731 (pairs without texture generation)
    t_pairs = timed(lambda: syn.make(idx, list(range(n)), 0), a.reps, dev)
    syn.textures.sample = orig
    t_full = timed(lambda: syn.make(idx, list(range(n)), 0), a.reps, dev)
    res = bank.res
    print(f"device: {name}; batch {n}; views {res}^2 -> pairs {a.image_res}^2; {'fp16' if a.fp16 else 'fp32'}")
    print(f"| bare composite | {n / t_bare:,.0f} pairs/s |")
    print(f"| pairs: composite + crop + augmentation (textures given) | {n / t_pairs:,.0f} pairs/s "
          f"({t_pairs / t_bare:.2f}x the bare composite's time) |")
    print(f"| pairs incl. generating the textures | {n / t_full:,.0f} pairs/s |")
    from unwarp.predict import LearnedPredictor

    for w in a.weights:
        p = LearnedPredictor(w, device=a.device)
        x = torch.rand(1, 4, p.image_res, p.image_res, device=dev)
        extra = []
        if p.kind == "HybridUnwarper":  # the fusion's inputs (the projection itself is timed with the baselines)
            r = p.model.fusion.cfg.res
            extra = [torch.rand(1, 3, r, r, device=dev), torch.ones(1, 1, r, r, device=dev),
                     torch.ones(1, 1, r, r, device=dev)]

        def run(b, p=p, x=x, extra=extra):
            return p.model(x.expand(b, -1, -1, -1), *[e if k == 2 else e.expand(b, -1, -1, -1)
                                                      for k, e in enumerate(extra)])

        with torch.no_grad():
            t1 = timed(lambda: run(1), max(a.reps, 10), dev)
            t32 = timed(lambda: run(32), a.reps, dev)
        print(f"| inference {w} ({p.kind}, {p.image_res}^2 -> {p.atlas_res}^2) | {1000 * t1:.1f} ms per image "
              f"(batch 1), {1000 * t32 / 32:.2f} ms per image (batch 32) |")


if __name__ == "__main__":
    main()
