"""Does the texture autoencoder learn colour? Trains ``TextureAutoencoder`` on recoloured procedural textures with
each ``--gains`` value (same seed, steps and batch), then scores held-out (validation-seed) textures: masked SSIM,
the mean-colour error inside the atlas, and the *chroma response*: how much the output moves when the input's
colour channels are permuted, over how much the input moved (1: colour fully carried; 0: the network sees grey).
The same ratio for inversion (1 - x) tells luminance apart.

    python benchmarks/colour_probe.py --garment pants --res 64 --steps 400 --gains 1,3
"""

from __future__ import annotations

import argparse
import json
import time

import torch

import patterns
from unwarp.data import recolor
from unwarp.metrics import ssim_map
from unwarp.models import AEConfig, TextureAutoencoder
from unwarp.textures import SEED_RANGES, TextureSampler
from unwarp.train import texture_loss


def probe(garment: str, res: int, steps: int, gain: float, batch: int, pool: int, seed: int = 0,
          chroma_weight: float = 0.0) -> dict:
    torch.manual_seed(seed)
    ts = TextureSampler(patterns.Atlas(patterns.load(garment)), res)
    lo = SEED_RANGES["train"][0]
    train = ts.sample(list(range(lo, lo + pool)))
    vlo = SEED_RANGES["val"][0]
    val = ts.sample(list(range(vlo, vlo + 32)))
    mask = ts.mask[None, None].float()
    ae = TextureAutoencoder(AEConfig(res=res, widths=(16, 32, 64), latent_ch=32, chroma_gain=gain))
    opt = torch.optim.AdamW(ae.parameters(), lr=2e-3, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.time()
    for _ in range(steps):
        idx = torch.randint(0, pool, (batch,), generator=gen)
        x = recolor(train[idx], gen)
        loss, _ = texture_loss(ae(x), x, mask, chroma_weight=chroma_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
    ae.eval()
    m = ts.mask.bool()
    with torch.no_grad():
        y = ae(val)
        yp = ae(val[:, [1, 2, 0]])
        yi = ae(1 - val)
        s = float((ssim_map(torch.where(m, y, 0.5), torch.where(m, val, 0.5)) * m).sum() / (m.sum() * len(val)))
        mean_err = float((y[:, :, m].mean(2) - val[:, :, m].mean(2)).abs().mean())

        def resp(a, b, xa, xb):
            return float((a[:, :, m] - b[:, :, m]).abs().mean() / (xa[:, :, m] - xb[:, :, m]).abs().mean())

        chroma = resp(y, yp, val, val[:, [1, 2, 0]])
        lum = resp(y, yi, val, 1 - val)
    return {"gain": gain, "chroma_weight": chroma_weight, "steps": steps, "ssim": round(s, 3),
            "mean_colour_err": round(mean_err, 3),
            "chroma_response": round(chroma, 3), "inversion_response": round(lum, 3),
            "seconds": round(time.time() - t0, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--garment", default="pants")
    p.add_argument("--res", type=int, default=64)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--pool", type=int, default=256)
    p.add_argument("--gains", default="1,3")
    p.add_argument("--seeds", default="0")
    p.add_argument("--chroma-weights", default="0", help="weights of the chroma loss term (texture_loss)")
    a = p.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    for g in a.gains.split(","):
        for w in a.chroma_weights.split(","):
            for seed in a.seeds.split(","):
                r = probe(a.garment, a.res, a.steps, float(g), a.batch, a.pool, seed=int(seed), chroma_weight=float(w))
                print(json.dumps({"garment": a.garment, "res": a.res, "seed": int(seed), **r}), flush=True)


if __name__ == "__main__":
    main()
