"""Training of the ``dense`` method, one readable loop in two stages.

1. ``corr``: the correspondence network (:mod:`unwarp.correspondence`) on synthesized pairs with the renderer's
   framed correspondences as targets (:meth:`unwarp.data.PairSynthesizer.dense_batch`);
2. ``completion``: the correspondence network frozen; each training image is read by it, splatted through its
   *predicted* UVs (:func:`unwarp.splat.splat`), and the completion network (:mod:`unwarp.completion`) learns the
   true atlas from that splat (L1 + (1 - SSIM) + gradient + chroma, :func:`unwarp.train.texture_loss`).

Batches are a pure function of ``(seed, stage, step)``, so a run killed at any point resumes from its last
checkpoint (written atomically every ``ckpt_every_s``) to the same weights. Checkpoints describe themselves (kind,
stage, step, config, metrics, commit, garment, pattern hash, device). ``--minutes corr=M,completion=M`` plans each
stage's step count from its timed step on this device (kept in ``plan.json``, reused on resume).

    python -m unwarp.train_dense --garment tshirt --data data/tshirt_gpu --config gpu --out runs/tshirt_dense \\
        --minutes corr=6,completion=3
    python -m unwarp.train_dense --export runs/tshirt_dense --to unwarp/weights/tshirt_dense.pt

Data-parallel under ``torchrun`` (DDP; gloo on the CPU, NCCL on GPUs): each rank draws its own pairs.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tqdm.auto import tqdm

import patterns
from patterns.io_utils import atomic_write_text, check_output

from .completion import CompletionConfig, CompletionNet
from .correspondence import (
    POSE_CH,
    Correspondence2D,
    CorrespondenceConfig,
    CorrespondenceNet,
    correspondence_loss,
    decode,
    layout_of_atlas,
)
from .data import BARE_SHARE, PairSynthesizer, ViewBank
from .errors import UnwarpError
from .splat import coverage_mask, pixel_correspondences, splat
from .textures import SEED_RANGES, TextureSampler
from .train import (
    DistInfo,
    code_version,
    init_distributed,
    load_checkpoint,
    load_unet_prior,
    run_cli,
    save_checkpoint,
    texture_loss,
)

STAGES = ("corr", "completion")
KIND = {"corr": "DenseCorrespondence", "completion": "DenseCompletion"}


@dataclass
class DenseConfig:
    """A recipe of the ``dense`` method.

    Attributes:
        image_res: Correspondence network input S. atlas_res: Splat and completion resolution R.
        corr_widths, comp_widths: The two U-Nets' channels per level. batch: Pairs per step. lr: AdamW rate (cosine
        decay to 5 %). steps: Steps per stage. texture_pool: Textures generated once and recoloured per draw
        (:class:`unwarp.data.PairSynthesizer`). pool_refresh: Pool textures replaced by fresh seeds every 100 steps
        (on the device, a small part of a step's cost). amp: bf16 autocast on CUDA. chroma_weight: The completion
        loss' colour term. augment: Camera corruption strength. ckpt_every_s: Checkpoint interval.
        pose_drop: With known-pose maps (``--pose-maps``): the share of pairs given no pose, so the network reads
        an image without one too. bare_share: The share of pairs that show a body alone, every pixel a background
        target (``--bare-share``), so an image with no garment reads as none.
    """

    image_res: int = 256
    atlas_res: int = 256
    corr_widths: tuple[int, ...] = (16, 32, 64, 96, 128, 192)
    comp_widths: tuple[int, ...] = (24, 32, 64, 96, 128)
    batch: int = 32
    lr: float = 2e-3
    steps: dict = field(default_factory=lambda: {"corr": 3000, "completion": 1500})
    texture_pool: int = 2048
    pool_refresh: int = 32
    amp: bool = True
    chroma_weight: float = 4.0
    augment: float = 1.0
    ckpt_every_s: float = 60.0
    seed: int = 0
    pose_drop: float = 0.3
    bare_share: float = BARE_SHARE


CONFIGS = {
    # seconds on the CPU: the tests use it
    "smoke": DenseConfig(image_res=64, atlas_res=64, corr_widths=(8, 8, 16, 16), comp_widths=(8, 8, 16, 16),
                         batch=2, steps={"corr": 3, "completion": 3}, texture_pool=8, pool_refresh=0,
                         ckpt_every_s=0.0),
    # the 2-core CPU: the shipped models' sizes, small batches, hours
    "cpu": DenseConfig(batch=8, lr=1e-3, texture_pool=512, steps={"corr": 20000, "completion": 6000}),
    # one H100
    "gpu": DenseConfig(batch=48, texture_pool=2048),
}


def config_by_name(name: str, **over) -> DenseConfig:
    if name not in CONFIGS:
        raise UnwarpError(f"unknown dense training config '{name}' (configs: {', '.join(CONFIGS)})")
    d = asdict(CONFIGS[name])
    d.update({k: v for k, v in over.items() if v is not None})
    d["corr_widths"], d["comp_widths"] = tuple(d["corr_widths"]), tuple(d["comp_widths"])
    return DenseConfig(**d)


def read_framed(net: CorrespondenceNet, image: torch.Tensor, box: torch.Tensor, size, lo, hi,
                pose: torch.Tensor | None = None) -> Correspondence2D:
    """Run the correspondence network on framed images (N, 3, S, S) (and their known-pose input, for a network that
    takes one); ``box`` and ``size`` locate them in the full images (:func:`unwarp.data.garment_box`)."""
    logits = net(image, pose)
    d = decode(logits, lo, hi)
    return Correspondence2D(d["coverage"], d["panel"], d["uv"], d["shading"], d["confidence"], box, tuple(size),
                            logits.float())


class DenseTrainer:
    """One garment's ``dense`` training into a run folder (resumable)."""

    def __init__(self, cfg: DenseConfig, garment: str, data, out, *, device="cpu", views=None,
                 dist: DistInfo | None = None, progress: bool = True, init=None, prior=None, pose_maps=None):
        self.cfg, self.garment, self.device = cfg, garment, torch.device(device)
        self.dist = dist or DistInfo()
        self.progress = progress and self.dist.main
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        atlas = patterns.Atlas(patterns.load(garment))
        self.pattern_hash = atlas.pattern.content_hash()
        self.layout = layout_of_atlas(atlas)
        self.lo, self.hi, self.lut = self.layout.tensors(self.device)
        views = ViewBank.from_datasets(data, ("train",)) if views is None else views
        if views.garment != atlas.pattern.name:
            raise UnwarpError(f"dataset holds garment '{views.garment}', training asked for '{garment}'")
        # the known-pose input (``pose_maps``: pose-map folders, :mod:`unwarp.posemaps`)
        self.pose_info = None
        if pose_maps is not None:
            pose_maps = [pose_maps] if isinstance(pose_maps, str | Path) else list(pose_maps)
            views = views.attach_pose_maps(pose_maps)
            self.pose_info = dict(folders=[Path(f).name for f in pose_maps], views=int(views.pose_has.sum()),
                                  drop=cfg.pose_drop)
        self.n_views = len(views)
        self.textures = TextureSampler(atlas, cfg.atlas_res, device=self.device)
        self.synth = PairSynthesizer(views, self.textures, image_res=cfg.image_res, device=self.device,
                                     pool=cfg.texture_pool, augment=cfg.augment, pose_drop=cfg.pose_drop,
                                     bare_share=cfg.bare_share)
        self.ccfg = CorrespondenceConfig(self.layout.n_panels, cfg.image_res, cfg.corr_widths,
                                         pose_ch=POSE_CH if pose_maps is not None else 0)
        # the completion's prior atlas: the garment's U-Net, frozen, run on each training image (``prior``: its file)
        self.prior_net, self.prior_info = None, None
        if prior is not None:
            self.prior_net = load_unet_prior(prior, garment).to(self.device).eval()
            self.prior_net.requires_grad_(False)
            self.prior_info = dict(method="unet", file=Path(prior).name, sha=self.prior_net.sha)
        self.kcfg = CompletionConfig(self.layout.n_panels, cfg.atlas_res, cfg.comp_widths,
                                     scale=2 if cfg.atlas_res >= 128 else 1, prior_ch=3 if prior is not None else 0)
        self.init = None if init is None else Path(init)
        self.init_info = None

    def ckpt_path(self, stage: str) -> Path:
        return self.out / f"{stage}.pt"

    def done(self, stage: str) -> bool:
        p = self.ckpt_path(stage)
        return p.is_file() and (lambda ck: ck["step"] >= ck["total_steps"])(load_checkpoint(p))

    def _model(self, stage: str) -> torch.nn.Module:
        torch.manual_seed(self.cfg.seed + STAGES.index(stage))
        if stage == "corr":
            return CorrespondenceNet(self.ccfg)
        return CompletionNet(self.kcfg, self.layout)

    def warm_start(self, model: torch.nn.Module, stage: str) -> None:
        """Copy the weights of :attr:`init` (an exported dense file, or a stage checkpoint) into a fresh model:
        every tensor of the same name and shape; a convolution whose input grew (new input channels) gets the old
        channels and zeros for the new ones. Recorded in the checkpoints (``init``)."""
        ck = load_checkpoint(self.init)
        state = ck["model"]
        if ck["kind"] == "DenseUnwarper":
            pre = "corr." if stage == "corr" else "completion."
            state = {k[len(pre):]: v for k, v in state.items() if k.startswith(pre)}
        elif ck["kind"] != KIND[stage]:
            return
        own = model.state_dict()
        copied = 0
        if not any(".mlp." in k for k in state):  # weights from before the global context: mid.i is now mid.2i
            state = {re.sub(r"^net\.mid\.(\d+)\.", lambda m: f"net.mid.{2 * int(m.group(1))}.", k): v
                     for k, v in state.items()}
        for k, v in state.items():
            if k not in own:
                continue
            t = own[k]
            if t.shape == v.shape:
                own[k] = v.float().to(t.dtype)
                copied += 1
            elif t.dim() == 4 and t.shape[0] == v.shape[0] and t.shape[2:] == v.shape[2:] and t.shape[1] > v.shape[1]:
                w = torch.zeros_like(t)
                w[:, :v.shape[1]] = v.float()
                own[k] = w
                copied += 1
        model.load_state_dict(own)
        self.init_info = dict(file=str(self.init), kind=ck["kind"], steps=ck.get("steps", ck.get("step")),
                              tensors=copied)

    def frozen_corr(self) -> CorrespondenceNet:
        if not self.done("corr"):
            raise UnwarpError(f"stage 'completion' needs stage 'corr' finished first (in {self.out})")
        net = CorrespondenceNet(self.ccfg)
        net.load_state_dict({k: v.float() for k, v in load_checkpoint(self.ckpt_path("corr"))["model"].items()})
        return net.to(self.device).eval()

    # ------------------------------------------------------------------ one step
    def _loss(self, model, stage: str, step: int, corr=None):
        amp = self.cfg.amp and self.device.type == "cuda"
        seed = self.cfg.seed * 1000 + STAGES.index(stage) + 1 + 7919 * self.dist.rank
        b = self.synth.dense_batch(self.cfg.batch, step, self.lut, seed=seed)
        if stage == "corr":
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
                logits = model(b.image, b.pose)
            return correspondence_loss(logits, b.uv, b.panel, b.shading, self.lo, self.hi, self.layout.side)
        with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            c2d = read_framed(corr, b.image, b.box, b.full_image.shape[-2:], self.lo, self.hi, b.pose)
        pixels = pixel_correspondences(c2d, self.lo, self.hi)  # the full-resolution reading, made once
        colour, weight = splat(b.full_image, c2d, self.lo, self.hi, self.cfg.atlas_res, lut=self.lut, pixels=pixels)
        prior = None
        if self.prior_net is not None:  # the U-Net framed by the read coverage, as at test time without a mask
            with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
                m = coverage_mask(c2d, self.lo, self.hi, b.full_image.shape[-2:], pixels=pixels)
                few = m.flatten(1).sum(1) < 16  # read no garment (a body alone): the true silhouette instead
                prior = self.prior_net(b.full_image, torch.where(few[:, None, None], b.full_mask > 0.5, m))
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            pred = model(colour, weight, prior)
        loss, logs = texture_loss(pred.float(), b.texture, b.atlas_mask, chroma_weight=self.cfg.chroma_weight)
        seen = (weight > 1e-6).float() * b.atlas_mask
        logs["seen"] = float(seen.mean() / b.atlas_mask.mean())
        return loss, logs

    def _refresh_pool(self, step: int) -> None:
        """Replace ``pool_refresh`` pool textures with fresh training seeds (a function of the step: resumable)."""
        k = self.cfg.pool_refresh
        if not k or self.synth.pool is None or step % 100 != 0 or step == 0:
            return
        pool = self.synth.pool
        start = (step // 100 * k) % len(pool)
        lo = SEED_RANGES["train"][0] + len(pool) + step // 100 * k + 1_000_000 * self.dist.rank
        pool[start:start + k] = self.textures.sample(list(range(lo, lo + min(k, len(pool) - start)))).to(
            pool.device).half()

    # ------------------------------------------------------------------ planning
    def time_step(self, stage: str, n: int = 6, warm: int = 2) -> float:
        model = self._model(stage).to(self.device).train()
        corr = self.frozen_corr() if stage == "completion" else None
        opt = torch.optim.AdamW(model.parameters(), lr=self.cfg.lr)
        t = 0.0
        for k in range(warm + n):
            if k == warm:
                _sync(self.device)
                t = time.perf_counter()
            loss, _ = self._loss(model, stage, 10**9 + k, corr)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        _sync(self.device)
        return (time.perf_counter() - t) / n

    def plan(self, stage: str, seconds: float) -> int:
        """Steps of ``stage`` that fill ``seconds`` here (timed once, kept in ``plan.json``)."""
        path = self.out / "plan.json"
        plan = json.loads(path.read_text()) if path.is_file() else {}
        if stage not in plan:
            sec = self.time_step(stage)
            plan[stage] = dict(seconds=seconds, seconds_per_step=sec, steps=max(10, int(0.95 * seconds / sec)),
                               device=str(self.device))
            if self.dist.main:
                atomic_write_text(path, json.dumps(plan, indent=1))
        return int(plan[stage]["steps"])

    # ------------------------------------------------------------------ the loop
    def run_stage(self, stage: str, *, max_seconds: float | None = None) -> dict:
        total = self.cfg.steps[stage]
        model = self._model(stage).to(self.device)
        corr = self.frozen_corr() if stage == "completion" else None
        opt = torch.optim.AdamW(model.parameters(), lr=self.cfg.lr, weight_decay=1e-4)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: 0.05 + 0.95 * 0.5 * (1 + torch.cos(torch.tensor(torch.pi * min(s, total) / total)).item())
            if s > 50 else (s + 1) / 51)
        step, metrics, history = 0, {}, []
        path = self.ckpt_path(stage)
        if path.is_file():
            ck = load_checkpoint(path)
            if ck["config"]["steps"][stage] != total:
                raise UnwarpError(f"file {path}: made with {ck['config']['steps'][stage]} steps, asked for {total}; "
                                  "use another --out")
            if ck.get("model_config", {}).get("pose_ch", 0) != self.ccfg.pose_ch and stage == "corr":
                raise UnwarpError(f"file {path}: trained with pose_ch {ck['model_config'].get('pose_ch', 0)}, asked "
                                  f"for {self.ccfg.pose_ch} (--pose-maps); use another --out")
            if stage == "completion" and (ck.get("prior") or {}).get("sha") != (self.prior_info or {}).get("sha"):
                raise UnwarpError(f"file {path}: trained with the prior {ck.get('prior')}, asked for "
                                  f"{self.prior_info}; use another --out")
            model.load_state_dict({k: v.float() for k, v in ck["model"].items()})
            if ck.get("optimizer") is not None:
                opt.load_state_dict(ck["optimizer"])
                sched.load_state_dict(ck["scheduler"])
            step, metrics, history = ck["step"], ck["metrics"], ck.get("history", [])
            self.init_info = ck.get("init")
        elif self.init is not None:
            self.warm_start(model, stage)
        for s in range(100, step + 1, 100):  # the pool as it was at ``step``
            self._refresh_pool(s)
        ddp = model
        if self.dist.world > 1:
            ddp = torch.nn.parallel.DistributedDataParallel(
                model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        model.train()
        t0 = last = time.perf_counter()
        bar = tqdm(total=total, initial=step, desc=f"{self.garment} dense {stage}", unit="step",
                   disable=None if self.progress else True)
        run: dict = {}
        while step < total:
            loss, logs = self._loss(ddp, stage, step, corr)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            step += 1
            self._refresh_pool(step)
            for k, v in dict(logs, loss=float(loss.detach())).items():
                run[k] = v if k not in run else 0.95 * run[k] + 0.05 * v
            bar.update(1)
            bar.set_postfix({k: f"{v:.3f}" for k, v in run.items() if k in ("loss", "median_cm", "panel_acc",
                                                                            "ssim", "seen")})
            if step % 50 == 0 or step == total:
                history.append(dict(step=step, **{k: round(v, 5) for k, v in run.items()}))
            now = time.perf_counter()
            timed_out, due = self._agree(max_seconds is not None and now - t0 > max_seconds,
                                         now - last >= self.cfg.ckpt_every_s)
            if step == total or due or timed_out:
                metrics = dict(run)
                self._save(path, stage, model, opt, sched, step, total, metrics, history)
                last = now
            if timed_out:
                break
        bar.close()
        if self.dist.main:
            with open(self.out / "log.jsonl", "a") as fh:
                fh.write(json.dumps(dict(stage=stage, step=step, total=total, metrics=metrics, ranks=self.dist.world,
                                         seconds=time.perf_counter() - t0)) + "\n")
        return metrics

    def _agree(self, *flags: bool) -> list[bool]:
        if self.dist.world == 1:
            return list(flags)
        import torch.distributed as dist

        t = torch.tensor([int(f) for f in flags], dtype=torch.int64, device=self.device)
        dist.broadcast(t, 0)
        return [bool(v) for v in t.tolist()]

    def _save(self, path, stage, model, opt, sched, step, total, metrics, history) -> None:
        if self.dist.main:
            cfg = self.ccfg if stage == "corr" else self.kcfg
            save_checkpoint(path, dict(
                kind=KIND[stage], stage=stage, step=step, total_steps=total, config=asdict(self.cfg),
                model_config=cfg.to_dict(), garment=self.garment, pattern_hash=self.pattern_hash,
                atlas_res=self.cfg.atlas_res, image_res=self.cfg.image_res, metrics=metrics, history=history,
                code_version=code_version(), n_views=self.n_views, device=str(self.device), ranks=self.dist.world,
                init=self.init_info, prior=self.prior_info if stage == "completion" else None,
                pose_maps=self.pose_info,
                model=model.state_dict(), optimizer=opt.state_dict() if step < total else None,
                scheduler=sched.state_dict() if step < total else None))
        if self.dist.world > 1:
            import torch.distributed as dist

            dist.barrier()

    def run(self, stages=STAGES, *, max_seconds: float | None = None) -> dict:
        t0 = time.perf_counter()
        out = {}
        for s in stages:
            if self.done(s):
                continue
            left = None if max_seconds is None else max_seconds - (time.perf_counter() - t0)
            if left is not None and left <= 0:
                break
            out[s] = self.run_stage(s, max_seconds=left)
            if not self.done(s):
                break
        return out


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def finish_early(run_dir, stage: str) -> dict:
    """Declare a stage finished at its last checkpoint (a run that must stop before its planned steps, its
    learning rate not yet decayed): ``total_steps`` becomes the step reached, the planned count stays on record
    (``planned_steps``), and the optimizer state is dropped. Later stages then start from it."""
    path = Path(run_dir) / f"{stage}.pt"
    ck = load_checkpoint(path)
    if ck["step"] >= ck["total_steps"]:
        raise UnwarpError(f"file {path}: stage '{stage}' is already finished ({ck['step']} steps)")
    ck["planned_steps"] = ck["total_steps"]
    ck["total_steps"] = ck["step"]
    ck["config"]["steps"][stage] = ck["step"]
    ck["optimizer"] = ck["scheduler"] = None
    save_checkpoint(path, ck)
    return ck


# ------------------------------------------------------------------------------------------------ shipping
def completion_of(dense_file) -> dict:
    """The completion stage of an exported dense file, as a finished stage checkpoint (its fp16 weights, config,
    metrics, steps and provenance): what :func:`export_dense` pairs with a newer ``corr`` stage."""
    d = load_checkpoint(dense_file)
    if d["kind"] != "DenseUnwarper":
        raise UnwarpError(f"file {dense_file}: a {d['kind']} file, not an exported dense file")
    steps = d["steps"]["completion"]
    return dict(kind=KIND["completion"], stage="completion", step=steps, total_steps=steps,
                planned_steps=d.get("planned_steps", {}).get("completion", steps), model_config=d["completion_config"],
                metrics=d["metrics"]["completion"], init=dict(file=str(dense_file), of=d.get("init", {}).get(
                    "completion")), code_version=d["code_version"], device=d["device"],
                pattern_hash=d["pattern_hash"], prior=d.get("prior"),
                model={k[len("completion."):]: v for k, v in d["model"].items() if k.startswith("completion.")})


def export_dense(run_dir, out_path, *, force: bool = False, completion_from=None) -> Path:
    """The finished ``corr`` and ``completion`` checkpoints of a run folder as one fp16 inference file
    (kind ``DenseUnwarper``): both models' weights (``corr.*``, ``completion.*``), configs and metrics.

    ``completion_from`` (an exported dense file) supplies the completion stage instead of the run's own, for a
    run whose call ended inside its completion stage: the newer correspondence network is shipped with the
    completion network trained on the older one's splats (recorded in ``init.completion``)."""

    run_dir = Path(run_dir)
    cks = {}
    for s in STAGES:
        if s == "completion" and completion_from is not None:
            ck = completion_of(completion_from)
            if ck.pop("pattern_hash") != cks["corr"]["pattern_hash"]:
                raise UnwarpError(f"file {completion_from}: made for another pattern than {run_dir / 'corr.pt'}")
            cks[s] = ck
            continue
        ck = load_checkpoint(run_dir / f"{s}.pt")
        if ck["step"] < ck["total_steps"]:
            raise UnwarpError(f"file {run_dir / f'{s}.pt'}: stage '{s}' is not finished ({ck['step']} of "
                              f"{ck['total_steps']} steps)")
        cks[s] = ck
    out_path = check_output(out_path, force)
    c, k = cks["corr"], cks["completion"]
    model = {f"corr.{n}": v for n, v in c["model"].items()} | {f"completion.{n}": v for n, v in k["model"].items()}
    payload = dict(kind="DenseUnwarper", stage="completion", step=k["step"], total_steps=k["total_steps"],
                   config=c["config"], corr_config=c["model_config"], completion_config=k["model_config"],
                   model_config=c["model_config"], garment=c["garment"], pattern_hash=c["pattern_hash"],
                   atlas_res=c["atlas_res"], image_res=c["image_res"],
                   metrics={"corr": c["metrics"], "completion": k["metrics"]},
                   steps={"corr": c["step"], "completion": k["step"]}, code_version=k["code_version"],
                   planned_steps={"corr": c.get("planned_steps", c["total_steps"]),
                                  "completion": k.get("planned_steps", k["total_steps"])},
                   init={"corr": c.get("init"), "completion": k.get("init")}, prior=k.get("prior"),
                   pose_maps=c.get("pose_maps"),
                   device=k["device"], n_views=c["n_views"],
                   model={n: v.half() if v.is_floating_point() else v for n, v in model.items()})
    save_checkpoint(out_path, payload)
    return out_path


# ------------------------------------------------------------------------------------------------ CLI
def parse_minutes(s: str | None) -> dict:
    if not s:
        return {}
    out = {}
    for item in s.split(","):
        k, _, v = item.partition("=")
        try:
            out[k.strip()] = float(v)
        except ValueError:
            out[k.strip()] = -1.0
        if k.strip() not in STAGES or out[k.strip()] <= 0:
            raise UnwarpError(f"--minutes: '{item}' is not STAGE=MINUTES with a stage of {', '.join(STAGES)}")
    return out


def run_from_args(a) -> None:
    """Train, export or finish early as the command line ``a`` says (see :func:`main`)."""
    if a.finish_early:
        if not a.out:
            raise UnwarpError("--finish-early needs --out RUN")
        ck = finish_early(a.out, a.finish_early)
        print(f"{a.out}: stage {a.finish_early} finished at step {ck['step']} of {ck['planned_steps']} planned")
        return
    if a.export:
        if not a.to:
            raise UnwarpError("--export needs --to FILE.pt")
        print(export_dense(a.export, a.to, force=a.force, completion_from=a.completion_from))
        return
    if not a.data or not a.out:
        raise UnwarpError("training needs --data and --out")
    if a.threads:
        torch.set_num_threads(a.threads)
    name = a.config if a.config != "default" else ("gpu" if str(a.device).startswith("cuda") else "cpu")
    cfg = config_by_name(name, batch=a.batch, lr=a.lr, bare_share=a.bare_share)
    dist, device = init_distributed(a.device)
    stages = [s.strip() for s in a.stage.split(",")]
    for s in stages:
        if s not in STAGES:
            raise UnwarpError(f"unknown stage '{s}' (stages: {', '.join(STAGES)})")
    tr = DenseTrainer(cfg, a.garment, a.data, a.out, device=device, dist=dist, init=a.init, prior=a.prior,
                      pose_maps=a.pose_maps)
    minutes = parse_minutes(a.minutes)
    t0 = time.perf_counter()
    for s in stages:
        if tr.done(s):
            continue
        if s in minutes:
            tr.cfg.steps[s] = tr.plan(s, 60 * minutes[s])
        if dist.main:
            print(f"{a.garment} dense {s}: {tr.n_views} training views, config {name}, {tr.cfg.steps[s]} steps, "
                  f"device {device}", flush=True)
        left = None if a.max_minutes is None else 60 * a.max_minutes - (time.perf_counter() - t0)
        m = tr.run_stage(s, max_seconds=left)
        if dist.main:
            print(f"{s}: " + " ".join(f"{k} {v:.4f}" for k, v in m.items()), flush=True)
        if not tr.done(s):
            break


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m unwarp.train_dense", description=__doc__.splitlines()[0])
    p.add_argument("--garment", default="tshirt")
    p.add_argument("--data", nargs="+", help="correspondence dataset folder(s) (train split)")
    p.add_argument("--config", default="default", help=f"default (gpu on CUDA, else cpu), {', '.join(CONFIGS)}")
    p.add_argument("--out", help="run folder (resumes what is there)")
    p.add_argument("--stage", default="corr,completion")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--minutes", default=None, metavar="STAGE=M,...", help="plan each stage's steps to fill M min")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (checkpointed) after this long")
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--bare-share", type=float, default=None,
                   help=f"share of training pairs that show a body alone (default {BARE_SHARE:.4g}): more teaches the "
                        "correspondence network to read no garment on a bare body")
    p.add_argument("--export", default=None, metavar="RUN", help="export a finished run folder (with --to)")
    p.add_argument("--to", default=None, metavar="FILE.pt")
    p.add_argument("--completion-from", default=None, metavar="DENSE.pt",
                   help="with --export: the completion network of this exported dense file (the run's corr stage)")
    p.add_argument("--force", action="store_true")
    p.add_argument("--finish-early", default=None, metavar="STAGE",
                   help="declare STAGE of --out finished at its last checkpoint (its planned steps kept on record)")
    p.add_argument("--prior", default=None, metavar="UNET.pt",
                   help="the completion network takes this U-Net's atlas as an input (its sha is recorded; "
                        "inference then needs the same file, by default the garment's shipped U-Net)")
    p.add_argument("--pose-maps", nargs="+", default=None, metavar="DIR",
                   help="pose-map folder(s) (`deepiron posemaps build`): the correspondence network takes the "
                        "known-pose drape's maps as input channels")
    p.add_argument("--init", default=None, metavar="FILE.pt",
                   help="start each new stage from these weights (an exported dense file; same-shaped tensors)")
    return run_cli(run_from_args, p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
