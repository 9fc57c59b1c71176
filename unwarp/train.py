"""Staged training of the Texture Unwarper (and its ablations), one readable loop.

Stages (``--stage all`` runs the first four in order, skipping finished ones):

1. ``texture``: the texture autoencoder (E_t, D_t) on generated atlas textures;
2. ``image``: the image autoencoder (E_i, D_i) on synthesized input images;
3. ``mapper``: E_i and D_t frozen, the latent mapper M with a latent loss (E_t of the true texture) plus the decoded
   texture loss;
4. ``finetune``: everything end to end (the ablation decides whether it helps);

and, for the ablation table, ``e2e`` (the Texture Unwarper trained end to end from scratch, same budget) and
``unet`` (the direct U-Net baseline, same budget).

Losses: L1 + (1 - SSIM) + an edge (image-gradient) term, masked to the atlas. Batches are a pure function of
``(seed, step)``, so a run killed at any point resumes from its last checkpoint to the same weights as a run that was
never interrupted. Checkpoints describe themselves (config, stage, step, metrics, code version, garment, atlas
resolution) and are written atomically.

    python -m unwarp.train --garment tshirt --data data/tshirt_gpu --stage all --config cpu --out runs/tshirt

Data-parallel on N processes or GPUs (PyTorch's ``torchrun``; gloo on the CPU, NCCL on GPUs): each rank draws its own
pairs, gradients are averaged every step, rank 0 writes checkpoints and logs, every rank resumes from them:

    torchrun --nproc_per_node=2 -m unwarp.train --garment tshirt --data data/tshirt --config gpu --out runs/tshirt
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

import patterns
from patterns.errors import DeepironError
from patterns.io_utils import atomic_write, atomic_write_text, check_output

from .completion import UNetPrior
from .data import PairSynthesizer, ViewBank
from .errors import UnwarpError
from .metrics import ssim_map
from .models import DirectUNet, FusionConfig, HybridUnwarper, TextureUnwarper, UnwarperConfig, unwarper_config
from .textures import TextureSampler

STAGES = ("texture", "image", "mapper", "finetune")
ABLATIONS = ("e2e", "unet")
HYBRID = "hybrid"  # after the staged unwarper: the atlas-space fusion with the pose-aware projection
# each stage's share of a planned chunk of device time (``--budget-minutes``)
# (the texture autoencoder gets the most: chroma arrives last, between ~1,000 and ~2,000 steps of the gpu recipe)
STAGE_SHARE = {"texture": 0.38, "image": 0.10, "mapper": 0.29, "finetune": 0.08, HYBRID: 0.15}


@dataclass
class TrainConfig:
    """A training recipe.

    Attributes:
        image_res, atlas_res: Model input and output sizes. widths, latent_ch, flat_dim, mapper_*: the models
            (:func:`unwarp.models.unwarper_config`).
        batch: Pairs per step. lr: AdamW learning rate (cosine decay to 10 % per stage).
        steps: Steps per stage (``texture``, ``image``, ``mapper``, ``finetune``; ``e2e`` and ``unet`` get the sum
            of the first four, the same budget as the whole staged recipe).
        latent_weight: Weight of the latent loss of stage 3. ckpt_every_s: Checkpoint interval [s].
        hybrid_steps: Steps of the ``hybrid`` stage (the unwarper frozen, the atlas-space fusion trained).
        texture_pool: Textures generated once and reused (0: a new texture for every pair); see
            :class:`unwarp.data.PairSynthesizer`.
        amp: bf16 autocast of the models' forward passes on CUDA (the losses stay fp32); ignored on the CPU.
        fusion_global_color: The hybrid's fusion also sees the seen texels' colour statistics
            (:class:`unwarp.models.FusionConfig`).
        finetune_lr_factor: Stage 4's learning rate is ``lr`` times this (at ``lr`` itself, 1e-3, end-to-end
            fine-tuning diverged on both garments: docs/results.md).
        chroma_weight: Weight of the colour term of every stage's loss (:func:`texture_loss`; 0: none, as in the
            recipes before 2026-12-15). Without it the texture autoencoder decoded greys for its first ~1,000-2,000
            steps (``benchmarks/colour_probe.py``: chroma response 0.08 at weight 0, 0.59 at weight 4).
    """

    image_res: int = 128
    atlas_res: int = 128
    widths: tuple[int, ...] = (16, 32, 64, 128)
    latent_ch: int = 32
    flat_dim: int = 0
    mapper_width: int = 256
    mapper_depth: int = 4
    batch: int = 16
    lr: float = 2e-3
    steps: dict = field(default_factory=lambda: {"texture": 600, "image": 300, "mapper": 900, "finetune": 200})
    latent_weight: float = 1.0
    ckpt_every_s: float = 60.0
    seed: int = 0
    hybrid_steps: int = 400
    texture_pool: int = 0
    amp: bool = False
    finetune_lr_factor: float = 0.1
    fusion_global_color: bool = True
    chroma_weight: float = 0.0

    def model_config(self) -> UnwarperConfig:
        return unwarper_config(self.image_res, self.atlas_res, widths=self.widths, latent_ch=self.latent_ch,
                               flat_dim=self.flat_dim, mapper_width=self.mapper_width, mapper_depth=self.mapper_depth)

    def stage_steps(self, stage: str) -> int:
        if stage == HYBRID:
            return self.hybrid_steps
        return sum(self.steps[s] for s in STAGES) if stage in ABLATIONS else self.steps[stage]


CONFIGS = {
    # a minute on the CPU: the tests use it
    "smoke": TrainConfig(image_res=64, atlas_res=64, widths=(8, 16, 32), latent_ch=8, mapper_width=32,
                         mapper_depth=1, batch=4, steps={"texture": 6, "image": 6, "mapper": 6, "finetune": 4},
                         ckpt_every_s=0.0, hybrid_steps=4),
    # the 2-core CPU (128^2 images and atlas, narrow, 16 x 16 latents, a recoloured texture pool: generating every
    # texture costs 4x the rest of a step here)
    "cpu": TrainConfig(widths=(16, 32, 64), texture_pool=1024, chroma_weight=4.0),
    # one H100: wider, a 256^2 atlas, bf16 autocast, a recoloured texture pool (generation would bound the GPU);
    # inference weights stay under 10 MB in fp16. Step counts are planned per device chunk (--budget-minutes).
    "gpu": TrainConfig(image_res=128, atlas_res=256, widths=(24, 48, 96, 128), latent_ch=48, mapper_width=192,
                       mapper_depth=4, batch=64, lr=1e-3, amp=True, texture_pool=2048,
                       steps={"texture": 3000, "image": 1200, "mapper": 3000, "finetune": 1000}, hybrid_steps=1500,
                       chroma_weight=4.0),
    # the flat-latent ablation of "gpu": one 512-vector per image and per texture instead of spatial maps
    "gpu-flat": TrainConfig(image_res=128, atlas_res=256, widths=(24, 48, 96, 128), latent_ch=16, flat_dim=512,
                            mapper_width=192, mapper_depth=4, batch=64, lr=1e-3, amp=True, texture_pool=2048,
                            steps={"texture": 3000, "image": 1200, "mapper": 3000, "finetune": 1000},
                            hybrid_steps=1500, chroma_weight=4.0),
    # the flat-latent ablation of "cpu"
    "cpu-flat": TrainConfig(widths=(16, 32, 64), texture_pool=1024, flat_dim=512, chroma_weight=4.0),
}


def resolve_config_name(name: str, device) -> str:
    """``"default"`` is the recipe for ``device``: ``"gpu"`` on CUDA, ``"cpu"`` elsewhere; other names pass."""
    if name == "default":
        return "gpu" if torch.device(device).type == "cuda" else "cpu"
    return name


def config_by_name(name: str, **over) -> TrainConfig:
    if name not in CONFIGS:
        raise UnwarpError(f"unknown training config '{name}' (configs: {', '.join(CONFIGS)})")
    d = asdict(CONFIGS[name])
    d.update({k: v for k, v in over.items() if v is not None})
    d["widths"] = tuple(d["widths"])
    return TrainConfig(**d)


def code_version() -> str:
    """The git commit of the code (``+`` when the tree has changes), or ``$DEEPIRON_COMMIT`` off a checkout."""
    if os.environ.get("DEEPIRON_COMMIT"):
        return os.environ["DEEPIRON_COMMIT"]
    try:
        here = Path(__file__).parent
        c = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                           timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return (c + ("+" if dirty else "")) if c else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


# ------------------------------------------------------------------------------------------------ losses
CHROMA_POOL = 4  # texels: the colour term compares chroma averaged over blocks of this size


def chroma_of(x: torch.Tensor, pool: int = CHROMA_POOL) -> torch.Tensor:
    """The chroma of ``x`` (N, 3, H, W): its deviation from the per-pixel channel mean, averaged over
    ``pool`` x ``pool`` texels (a fabric's colour lives in its low frequencies)."""
    c = x - x.mean(1, keepdim=True)
    return F.avg_pool2d(c, pool) if pool > 1 else c


def texture_loss(pred: torch.Tensor, true: torch.Tensor, mask: torch.Tensor, *,
                 chroma_weight: float = 0.0) -> tuple[torch.Tensor, dict]:
    """L1 + (1 - SSIM) + 0.5 * gradient L1 (+ ``chroma_weight`` * chroma L1), each averaged over ``mask``
    (N or 1, 1, H, W). The chroma term (:func:`chroma_of`, :data:`CHROMA_POOL` pooled) weighs the colour error on
    its own: in plain RGB it is a small part of the error, and the autoencoders learn it last. It counts the blocks
    that lie wholly where ``mask`` is 1 (with a soft mask, the fully weighted ones)."""
    m = mask.expand(pred.shape[0], 1, *pred.shape[-2:])
    den = m.sum().clamp(min=1)
    l1 = ((pred - true).abs().mean(1, keepdim=True) * m).sum() / den
    pm = torch.where(m > 0.5, pred, torch.full_like(pred, 0.5))
    tm = torch.where(m > 0.5, true, torch.full_like(true, 0.5))
    ss = (ssim_map(pm, tm)[:, None] * m).sum() / den

    def grads(x):
        return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]

    (px, py), (tx, ty) = grads(pred), grads(true)
    mx, my = m[..., :, 1:] * m[..., :, :-1], m[..., 1:, :] * m[..., :-1, :]
    g = (((px - tx).abs().mean(1, keepdim=True) * mx).sum() / mx.sum().clamp(min=1)
         + ((py - ty).abs().mean(1, keepdim=True) * my).sum() / my.sum().clamp(min=1))
    loss = l1 + (1 - ss) + 0.5 * g
    out = {"l1": float(l1.detach()), "ssim": float(ss.detach()), "grad": float(g.detach())}
    if chroma_weight > 0:
        cw = (F.avg_pool2d(m, CHROMA_POOL) > 0.99).float()
        ch = ((chroma_of(pred) - chroma_of(true)).abs().mean(1, keepdim=True) * cw).sum() / cw.sum().clamp(min=1)
        loss = loss + chroma_weight * ch
        out["chroma"] = float(ch.detach())
    return loss, out


# ------------------------------------------------------------------------------------------------ checkpoints
def save_checkpoint(path: Path, payload: dict) -> None:
    atomic_write(path, lambda tmp: torch.save(payload, tmp))


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load a checkpoint; a missing, truncated or foreign file raises :class:`UnwarpError` naming it."""
    p = Path(path)
    if not p.is_file():
        raise UnwarpError(f"file {p}: no such checkpoint")
    try:
        ck = torch.load(p, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 (torch raises many types for a corrupt file)
        raise UnwarpError(f"file {p}: corrupt or unreadable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or "model" not in ck or "config" not in ck or "kind" not in ck:
        raise UnwarpError(f"file {p}: not a deepiron checkpoint")
    return ck


# ------------------------------------------------------------------------------------------------ data parallel
@dataclass(frozen=True)
class DistInfo:
    """This process's place in a data-parallel run (``torchrun``): rank 0 of 1 when run alone."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str = "cpu") -> tuple[DistInfo, str]:
    """Join the process group ``torchrun`` describes (``WORLD_SIZE`` > 1): gloo on the CPU, NCCL on CUDA (one GPU per
    local rank). Returns ``(DistInfo, device)``; alone, ``(DistInfo(), device)`` and nothing is initialized."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo(), device
    import torch.distributed as dist

    cuda = str(device).startswith("cuda")
    if cuda:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size()), device


# ------------------------------------------------------------------------------------------------ training
class Trainer:
    """Runs stages of one garment's training into ``out`` (resumable).

    Args:
        cfg: The recipe. garment: Garment name. data: Dataset folder(s) of correspondences (train split).
        out: Run folder. device: torch device.
        dist: This process's rank in a data-parallel run (:func:`init_distributed`): every rank draws its own
            pairs (its rank salts the batch seeds), gradients are averaged over the ranks after every step, rank 0
            alone writes checkpoints and logs, and every rank resumes from them.
    """

    def __init__(self, cfg: TrainConfig, garment: str, data, out, *, device="cpu", progress: bool = True,
                 views=None, dist: DistInfo | None = None, gap=None, hybrid_from=None):
        self.cfg, self.garment, self.device = cfg, garment, torch.device(device)
        self.dist = dist or DistInfo()
        self.progress = progress and self.dist.main
        self.atlas = patterns.Atlas(patterns.load(garment))
        self.pattern_hash = self.atlas.pattern.content_hash()  # the draft whose atlas the weights learn
        views = ViewBank.from_datasets(data, ("train",)) if views is None else views
        if views.garment != self.atlas.pattern.name:
            raise UnwarpError(f"dataset holds garment '{views.garment}', training asked for '{garment}'")
        self.out = Path(out)  # made once the garment and the data are known good
        self.out.mkdir(parents=True, exist_ok=True)
        self.hybrid_from = None if hybrid_from is None else Path(hybrid_from)
        # the hybrid's projections: through its own drapes of the known poses (gap banks), else a simulated gap
        self.gap = None
        if gap:
            gap = [gap] if isinstance(gap, str | os.PathLike) else list(gap)
            views = views.attach_gap(gap)
            self.gap = dict(banks=[Path(g).name for g in gap], res=int(views.gap_px.shape[1]),
                            covered=int(views.gap_visible.flatten(1).any(1).sum()))
        self.textures = TextureSampler(self.atlas, cfg.atlas_res, device=self.device)
        self.synth = PairSynthesizer(views, self.textures, image_res=cfg.image_res, device=self.device,
                                     pool=cfg.texture_pool)
        self.n_views = len(views)
        self.mcfg = cfg.model_config()

    # --------------------------------------------------------------- state
    def fusion_config(self):
        return FusionConfig(res=self.cfg.atlas_res, global_color=self.cfg.fusion_global_color)

    def ckpt_path(self, stage: str) -> Path:
        return self.out / f"{stage}.pt"

    def done(self, stage: str) -> bool:
        p = self.ckpt_path(stage)
        if not p.is_file():
            return False
        ck = load_checkpoint(p)
        return ck["step"] >= ck["total_steps"]

    def _model_for(self, stage: str) -> torch.nn.Module:
        torch.manual_seed(self.cfg.seed + STAGES.index(stage) if stage in STAGES else self.cfg.seed + 17)
        if stage == "unet":
            return DirectUNet(self.mcfg)
        if stage == HYBRID:
            h = HybridUnwarper(self.mcfg, self.fusion_config())
            if self.hybrid_from is not None:  # a trained unwarper from elsewhere (e.g. shipped fp16 weights)
                ck = load_checkpoint(self.hybrid_from)
                if ck["kind"] != "TextureUnwarper" or ck["model_config"] != self.mcfg.to_dict():
                    raise UnwarpError(f"file {self.hybrid_from}: not a Texture Unwarper of this recipe's models "
                                      f"(kind {ck['kind']})")
                load_inference_state(h.unwarper, ck["model"], self.hybrid_from)
                self.hybrid_base = str(self.hybrid_from)
                return h
            done = [s for s in ("finetune", "mapper") if self.ckpt_path(s).is_file() and self.done(s)]
            if not done:
                raise UnwarpError(f"stage 'hybrid' needs the staged unwarper finished first (in {self.out})")
            cks = {s: load_checkpoint(self.ckpt_path(s)) for s in done}
            # the ablation decides: the fine-tuned unwarper only if its final training SSIM is not below the
            # mapper's (at lr 1e-3 fine-tuning diverged on the GPU runs of docs/results.md)
            src = max(done, key=lambda s: (cks[s]["metrics"].get("ssim", 0.0), s == "finetune"))
            ck = cks[src]
            self.hybrid_base = src
            h.unwarper.load_state_dict({k: v.float() for k, v in ck["model"].items()})
            return h
        m = TextureUnwarper(self.mcfg)
        # staged stages start from the previous stage's weights
        prev = {"image": "texture", "mapper": "image", "finetune": "mapper"}.get(stage)
        if prev is not None:
            ck = load_checkpoint(self.ckpt_path(prev))
            if ck["step"] < ck["total_steps"]:
                raise UnwarpError(f"stage '{stage}' needs stage '{prev}' finished first ({self.ckpt_path(prev)})")
            m.load_state_dict({k: v.float() for k, v in ck["model"].items()})
        return m

    def _trainable(self, model, stage):
        if stage == "texture":
            return list(model.texture_ae.parameters())
        if stage == "image":
            return list(model.image_ae.parameters())
        if stage == "mapper":
            return list(model.mapper.parameters())
        if stage == HYBRID:
            return list(model.fusion.parameters())
        return list(model.parameters())

    # --------------------------------------------------------------- one step
    def batch_seed(self, stage: str) -> int:
        """The seed of this rank's batch stream of ``stage`` (rank 0's is the single-process stream)."""
        return self.cfg.seed * 1000 + _stage_salt(stage) + 7919 * self.dist.rank

    def _allreduce_grads(self, params) -> None:
        """Average the gradients over the ranks (one flat all-reduce)."""
        import torch.distributed as dist

        grads = [p.grad for p in params if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.dist.world
        k = 0
        for g in grads:
            g.copy_(flat[k:k + g.numel()].view_as(g))
            k += g.numel()

    def _agree(self, *flags: bool) -> list[bool]:
        """Rank 0's decisions (stop, checkpoint), so every rank takes the same branch."""
        if self.dist.world == 1:
            return list(flags)
        import torch.distributed as dist

        t = torch.tensor([int(f) for f in flags], dtype=torch.int64, device=self.device)
        dist.broadcast(t, 0)
        return [bool(v) for v in t.tolist()]

    def _barrier(self) -> None:
        if self.dist.world > 1:
            import torch.distributed as dist

            dist.barrier()

    def _loss(self, model, stage: str, step: int):
        amp = self.cfg.amp and self.device.type == "cuda"
        if stage == "texture":  # textures only: the same ones batch() would composite
            tex = self.synth.texture_batch(self.cfg.batch, step, seed=self.batch_seed(stage))
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
                pred = model.texture_ae(tex)
            return texture_loss(pred.float(), tex, self.synth.atlas_mask, chroma_weight=self.cfg.chroma_weight)
        b = self.synth.batch(self.cfg.batch, step, seed=self.batch_seed(stage), projection=stage == HYBRID)
        am = b.atlas_mask
        x = torch.cat([b.image, b.mask], 1)
        target, weight, lat = b.texture, am, None
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            if stage == HYBRID:
                pred = model(x, b.projected, b.visible, am)
            elif stage == "image":
                pred, target, weight = model.image_ae(x), b.image, 0.1 + 0.9 * b.mask
            elif stage == "mapper":
                with torch.no_grad():
                    zi = model.image_ae.encoder(x)
                    zt = model.texture_ae.encoder(b.texture)
                zm = model.mapper(zi)
                lat = F.mse_loss(zm.float(), zt.float())
                pred = model.texture_ae.decoder(zm)
            else:  # finetune, e2e, unet
                pred = model(x)
        loss, logs = texture_loss(pred.float(), target, weight, chroma_weight=self.cfg.chroma_weight)
        if lat is not None:
            logs["latent"] = float(lat.detach())
            loss = loss + self.cfg.latent_weight * lat
        return loss, logs

    # --------------------------------------------------------------- a stage
    def run_stage(self, stage: str, *, max_seconds: float | None = None) -> dict:
        """Train (or resume) one stage; returns its final metrics. Stops early after ``max_seconds`` (a chunk of
        work on a machine that can be taken back), checkpointing first."""
        total = self.cfg.stage_steps(stage)
        path = self.ckpt_path(stage)
        model = self._model_for(stage).to(self.device)
        if stage in ("image", "mapper", HYBRID):
            for p in model.parameters():
                p.requires_grad_(False)
        params = self._trainable(model, stage)
        for p in params:
            p.requires_grad_(True)
        lr = self.cfg.lr * (self.cfg.finetune_lr_factor if stage == "finetune" else 1.0)
        opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: 0.1 + 0.9 * 0.5 * (1 + torch.cos(torch.tensor(min(s / max(total, 1), 1.0) * 3.14159))))
        step, metrics, history = 0, {}, []
        if path.is_file():
            ck = load_checkpoint(path, self.device)
            if _config_differs(ck["config"], asdict(self.cfg)) or ck["garment"] != self.garment:
                raise UnwarpError(f"file {path}: a checkpoint of another config or garment; use another --out")
            if ck.get("pattern_hash", self.pattern_hash) != self.pattern_hash:
                raise UnwarpError(f"file {path}: a checkpoint of another draft of the '{self.garment}' pattern "
                                  f"(pattern hash {ck['pattern_hash']}, installed {self.pattern_hash}); use another "
                                  "--out")
            if stage == HYBRID and (ck.get("gap") or {}).get("banks") != (self.gap or {}).get("banks"):
                raise UnwarpError(f"file {path}: a hybrid trained on other projections ({ck.get('gap')}); use "
                                  "another --out")
            model.load_state_dict({k: v.float() for k, v in ck["model"].items()})
            if ck.get("optimizer") is not None:
                opt.load_state_dict(ck["optimizer"])
                sched.load_state_dict(ck["scheduler"])
            step, metrics, history = ck["step"], ck["metrics"], ck.get("history", [])
        model.train()
        self.last_model = model  # the weights in memory (on every rank; only rank 0 writes them)
        t_start = last = time.perf_counter()
        bar = tqdm(total=total, initial=step, desc=f"{self.garment} {stage}", disable=None if self.progress else True,
                   unit="step")
        run = {}
        while step < total:
            loss, logs = self._loss(model, stage, step)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if self.dist.world > 1:
                self._allreduce_grads(params)
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            sched.step()
            step += 1
            for k, v in dict(logs, loss=float(loss.detach())).items():
                run[k] = v if k not in run else 0.95 * run[k] + 0.05 * v
            bar.update(1)
            bar.set_postfix({k: f"{v:.3f}" for k, v in run.items()})
            if step % 50 == 0 or step == total:
                history.append(dict(step=step, **{k: round(v, 5) for k, v in run.items()}))
            now = time.perf_counter()
            timed_out, due = self._agree(max_seconds is not None and now - t_start > max_seconds,
                                         now - last >= self.cfg.ckpt_every_s)
            if step == total or due or timed_out:
                metrics = dict(run)
                self._save(path, stage, model, opt, sched, step, total, metrics, history)
                last = now
            if timed_out:
                break
        bar.close()
        if step >= total and not path.is_file():
            self._save(path, stage, model, opt, sched, step, total, metrics, history)
        if self.dist.main:
            with open(self.out / "log.jsonl", "a") as fh:
                fh.write(json.dumps(dict(stage=stage, step=step, total=total, metrics=metrics, ranks=self.dist.world,
                                         seconds=time.perf_counter() - t_start)) + "\n")
        self._barrier()
        return metrics

    def _save(self, path, stage, model, opt, sched, step, total, metrics, history):
        if not self.dist.main:  # rank 0 writes; the others wait for it
            self._barrier()
            return
        kind = {"unet": "DirectUNet", HYBRID: "HybridUnwarper"}.get(stage, "TextureUnwarper")
        payload = dict(kind=kind, stage=stage, step=step, fusion_res=self.cfg.atlas_res,
                       total_steps=total, config=asdict(self.cfg), model_config=self.mcfg.to_dict(),
                       garment=self.garment, pattern_hash=self.pattern_hash, atlas_res=self.cfg.atlas_res,
                       image_res=self.cfg.image_res,
                       metrics=metrics, history=history, code_version=code_version(), n_views=self.n_views,
                       device=str(self.device), model=model.state_dict(),
                       optimizer=opt.state_dict() if step < total else None,
                       scheduler=sched.state_dict() if step < total else None, ranks=self.dist.world)
        if stage == HYBRID:
            payload["hybrid_base"] = getattr(self, "hybrid_base", None)  # which unwarper stage it fuses
            payload["gap"] = self.gap  # the projections it was trained on (None: the simulated gap)
            payload["fusion_config"] = asdict(self.fusion_config())
        save_checkpoint(path, payload)
        self._barrier()

    # --------------------------------------------------------------- planning a chunk of device time
    def time_step(self, stage: str, n: int = 12, warm: int = 3) -> float:
        """Seconds per training step of ``stage`` on this device (fresh random weights, nothing saved)."""
        if stage == "unet":
            model = DirectUNet(self.mcfg)
        elif stage == HYBRID:
            model = HybridUnwarper(self.mcfg, self.fusion_config())
        else:
            model = TextureUnwarper(self.mcfg)
        model = model.to(self.device).train()
        for p in model.parameters():
            p.requires_grad_(False)
        params = self._trainable(model, stage)
        for p in params:
            p.requires_grad_(True)
        opt = torch.optim.AdamW(params, lr=self.cfg.lr)
        t = 0.0
        for k in range(warm + n):
            if k == warm:
                _sync(self.device)
                t = time.perf_counter()
            loss, _ = self._loss(model, stage, 10**9 + k)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        _sync(self.device)
        return (time.perf_counter() - t) / n

    def plan(self, stages, seconds: float) -> TrainConfig:
        """A recipe whose step counts fill ``seconds`` of this device: each stage's share of the time
        (:data:`STAGE_SHARE`, renormalized over ``stages``) divided by its measured step time. The plan is written
        to ``plan.json`` in the run folder and reused on resume, so a resumed run keeps its step counts."""
        path = self.out / "plan.json"
        if not self._agree(path.is_file())[0]:  # rank 0 times and writes the plan; every rank reads it
            if self.dist.main:
                self._write_plan(path, stages, seconds)
            self._barrier()
        d = json.loads(path.read_text())["config"]
        d["widths"] = tuple(d["widths"])
        return TrainConfig(**d)

    def _write_plan(self, path: Path, stages, seconds: float) -> None:
        secs = {s: self.time_step(s) for s in stages}
        share = {s: STAGE_SHARE.get(s, 1.0) for s in stages}
        tot = sum(share.values())
        steps = {s: max(10, int(seconds * share[s] / tot / secs[s])) for s in stages}
        d = asdict(self.cfg)
        for s, n in steps.items():
            if s == HYBRID:
                d["hybrid_steps"] = n
            elif s in STAGES:
                d["steps"][s] = n
            else:  # e2e / unet take the sum of the staged steps: give the staged slots the same total
                d["steps"] = {k: max(1, round(n * v / sum(d["steps"].values()))) for k, v in d["steps"].items()}
                d["steps"]["texture"] += n - sum(d["steps"].values())

        atomic_write_text(path, json.dumps(dict(seconds=seconds, seconds_per_step=secs, device=str(self.device),
                                                config=d), indent=1))

    def run(self, stages, *, max_seconds: float | None = None) -> dict:
        """Run stages in order, skipping finished ones; stops after ``max_seconds`` in all."""
        t0 = time.perf_counter()
        out = {}
        for s in stages:
            if self.done(s):
                continue
            left = None if max_seconds is None else max_seconds - (time.perf_counter() - t0)
            if self._agree(left is not None and left <= 0)[0]:
                break
            out[s] = self.run_stage(s, max_seconds=left)
            if not self.done(s):
                break
        return out


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def _config_differs(old: dict, new: dict) -> list[str]:
    """Keys whose values differ; a key missing on one side (a field added to the code later) counts as its
    default."""
    d = asdict(TrainConfig())
    return [k for k in set(old) | set(new) if old.get(k, d.get(k)) != new.get(k, d.get(k))]


def _stage_salt(stage: str) -> int:
    return (STAGES + ABLATIONS + (HYBRID,)).index(stage) + 1


def load_inference_state(model: torch.nn.Module, state: dict, path) -> None:
    """Load a checkpoint's or exported file's weights (as fp32) into ``model``: exported files lack the modules
    inference does not need (:func:`export_weights`), anything else missing or extra is an error naming ``path``."""
    missing, unexpected = model.load_state_dict({k: v.float() for k, v in state.items()}, strict=False)
    unused = tuple(p + k for p in ("", "unwarper.") for k in ("image_ae.decoder.", "texture_ae.encoder."))
    needed = [k for k in missing if not k.startswith(unused)]
    if needed or unexpected:
        raise UnwarpError(f"file {path}: weights do not match their config (missing {needed[:2]}, unexpected "
                          f"{unexpected[:2]})")


def file_sha(path) -> str:
    """The first 16 hex digits of a file's sha256."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def load_unet_prior(path, garment: str | None = None) -> UNetPrior:
    """A U-Net file (checkpoint or shipped fp16) as the ``dense`` completion's prior (:class:`UNetPrior`, with the
    file's sha). ``garment``: the garment it must be of."""
    ck = load_checkpoint(path)
    if ck["kind"] != "DirectUNet":
        raise UnwarpError(f"file {path}: a {ck['kind']} file, not a U-Net (the dense completion's prior)")
    if garment is not None and ck["garment"] != garment:
        raise UnwarpError(f"file {path}: a U-Net of garment '{ck['garment']}', not '{garment}'")
    model = DirectUNet(UnwarperConfig.from_dict(ck["model_config"]))
    load_inference_state(model, ck["model"], path)
    return UNetPrior(model, ck["garment"], path, file_sha(path))


def export_weights(ckpt_path, out_path, *, force: bool = False) -> Path:
    """Ship a finished checkpoint: fp16 weights of the modules inference needs, with the config and metrics."""

    ck = load_checkpoint(ckpt_path)
    out_path = check_output(out_path, force)
    state = ck["model"]
    if ck["kind"] in ("TextureUnwarper", "HybridUnwarper"):  # inference needs E_i, M and D_t (and the fusion) only
        pre = "unwarper." if ck["kind"] == "HybridUnwarper" else ""
        keep = tuple(pre + k for k in ("image_ae.encoder.", "mapper.", "texture_ae.decoder.")) + ("fusion.",)
        state = {k: v for k, v in state.items() if k.startswith(keep)}
    payload = {k: v for k, v in ck.items() if k not in ("optimizer", "scheduler", "model")}
    payload["model"] = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    save_checkpoint(out_path, payload)
    return out_path


def parse_steps(s: str | None, base: str) -> dict:
    """``"texture=8000,hybrid=3000"`` -> config overrides (``steps`` merged into the recipe's, ``hybrid_steps``)."""
    if not s:
        return {}
    steps, out = dict(CONFIGS.get(base, TrainConfig()).steps), {}
    for item in s.split(","):
        k, _, v = item.partition("=")
        k = k.strip()
        if k not in STAGES + (HYBRID,) or not v.strip().isdigit() or int(v) < 1:
            raise UnwarpError(f"--steps: '{item}' is not STAGE=N with a stage of {', '.join(STAGES + (HYBRID,))}")
        if k == HYBRID:
            out["hybrid_steps"] = int(v)
        else:
            steps[k] = int(v)
    out["steps"] = steps
    return out


def parse_stages(s: str) -> list[str]:
    if s == "all":
        return list(STAGES)
    out = [x.strip() for x in s.split(",")]
    for x in out:
        if x not in STAGES + ABLATIONS + (HYBRID,):
            raise UnwarpError(f"unknown stage '{x}' (stages: all, {', '.join(STAGES + ABLATIONS + (HYBRID,))})")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--garment", default="tshirt")
    p.add_argument("--data", nargs="+", required=True, help="correspondence dataset folder(s) (train split)")
    p.add_argument("--stage", default="all",
                   help="all | texture,image,mapper,finetune | hybrid | e2e | unet (comma list)")
    p.add_argument("--config", default="default",
                   help=f"training recipe: default (gpu on CUDA, else cpu), {', '.join(CONFIGS)}")
    p.add_argument("--smoke", action="store_true", help="the 'smoke' recipe (a minute on the CPU)")
    p.add_argument("--out", required=True, help="run folder (resumes what is there)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (checkpointed) after this long")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--steps", default=None, metavar="STAGE=N,...",
                   help="override the recipe's steps per stage, e.g. texture=8000,mapper=9000,hybrid=3000")
    p.add_argument("--batch", type=int, default=None, help="override the recipe's pairs per step")
    p.add_argument("--budget-minutes", type=float, default=None,
                   help="plan the step counts to fill this much device time (timed here; kept in plan.json)")
    p.add_argument("--pool", type=int, default=None, help="override the recipe's texture pool (0: fresh textures)")
    p.add_argument("--hybrid-from", default=None, metavar="FILE.pt",
                   help="the hybrid stage fuses this trained Texture Unwarper (a checkpoint or exported weights of "
                        "the same recipe) instead of the run's own")
    p.add_argument("--gap", nargs="+", default=None, metavar="FOLDER",
                   help="gap bank(s) of the datasets (`deepiron gapbank build`): the hybrid stage trains on the "
                        "projections through its own drapes of the known poses instead of a simulated gap")


def run_from_args(a) -> None:
    if a.threads:
        torch.set_num_threads(a.threads)
    name = "smoke" if a.smoke else resolve_config_name(a.config, a.device)
    cfg = config_by_name(name, seed=a.seed, batch=a.batch, texture_pool=a.pool, **parse_steps(a.steps, name))
    dist, device = init_distributed(a.device)
    tr = Trainer(cfg, a.garment, a.data, a.out, device=device, dist=dist, gap=a.gap,
                 hybrid_from=a.hybrid_from)
    if a.budget_minutes:
        tr.cfg = cfg = tr.plan(parse_stages(a.stage), 60 * a.budget_minutes)
        if dist.main:
            print("planned steps:", cfg.steps, "hybrid", cfg.hybrid_steps)
    if dist.main:
        print(f"{a.garment}: {tr.n_views} training views, config {name}, device "
              f"{device}" + (f", {dist.world} ranks (global batch {cfg.batch * dist.world})" if dist.world > 1 else "")
              + (f", gap views for {tr.gap['covered']} of them ({', '.join(tr.gap['banks'])})" if tr.gap else ""))
    tr.run(parse_stages(a.stage), max_seconds=None if a.max_minutes is None else 60 * a.max_minutes)
    if not dist.main:
        return
    for s in parse_stages(a.stage):
        p = tr.ckpt_path(s)
        if p.is_file():
            ck = load_checkpoint(p)
            print(f"{s}: step {ck['step']}/{ck['total_steps']} " +
                  " ".join(f"{k} {v:.4f}" for k, v in ck["metrics"].items()))


def run_cli(run, a) -> int:
    """A training entry point's ``run(a)``: exit status 0, or a :class:`DeepironError` printed on one line and 2;
    the process group (``torchrun``) torn down either way."""
    try:
        run(a)
    except DeepironError as e:
        print(f"deepiron: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    finally:
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            dist.destroy_process_group()
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m unwarp.train", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_cli(run_from_args, p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
