"""Learned predictors from checkpoints or shipped weights: ``predict(image, mask=None, pose=None, camera=None)``.

The image is framed by its garment mask exactly as the training pairs were (:func:`unwarp.data.crop_to_garment`).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

import patterns

from .baselines import (
    MeanTexture,
    ProjectionBaseline,
    check_image,
    default_camera_for,
    fit_camera,
    projected_colors,
    to_uint8,
)
from .data import crop_to_garment, upsample_projection
from .dense import DensePredictor
from .errors import UnwarpError
from .folders import WEIGHTS_DIR  # noqa: F401 (re-exported: unwarp.predict.WEIGHTS_DIR)
from .models import DirectUNet, FusionConfig, HybridUnwarper, TextureUnwarper, UnwarperConfig
from .textures import ATLAS_BACKGROUND
from .train import load_checkpoint, load_inference_state

METHODS = ("dense", "dense-fill", "dense-learned", "dense-nopose", "dense-fill-nopose", "dense-ref", "unwarper", "unet",
           "hybrid", "projection", "mean")
#: the method a checkpoint's kind runs as (:func:`resolve_method`)
KIND_METHOD = {"DirectUNet": "unet", "TextureUnwarper": "unwarper", "HybridUnwarper": "hybrid",
               "DenseUnwarper": "dense"}


class LearnedPredictor:
    """A Texture Unwarper or direct U-Net checkpoint as a predictor.

    Args:
        path: Checkpoint (training) or shipped fp16 weights. device: torch device. name: Label in tables.
        unwarper_only: For a hybrid checkpoint: predict with its Texture Unwarper alone (the hybrid's unwarper is
            the staged one, frozen while the fusion trained, so one shipped file serves both methods).
        color_match: Shift the predicted atlas so its mean color over the fabric is the image's mean garment color
            (:func:`match_color`; no learning: it corrects the desaturated colors of briefly trained weights).
    """

    def __init__(self, path, *, device: str = "cpu", name: str | None = None, unwarper_only: bool = False,
                 color_match: bool = False):
        ck = load_checkpoint(path)
        self.meta = {k: v for k, v in ck.items() if k not in ("model", "optimizer", "scheduler", "history")}
        self.garment = ck["garment"]
        # the pattern draft it was trained on: the file's own record, else the manifest's for a shipped file
        self.pattern_hash = ck.get("pattern_hash")
        if self.pattern_hash is None and Path(path).resolve().parent == WEIGHTS_DIR.resolve():
            self.pattern_hash = shipped_manifest().get("files", {}).get(Path(path).name, {}).get("pattern_hash")
        self.kind = ck["kind"]
        cfg = UnwarperConfig.from_dict(ck["model_config"])
        if self.kind == "HybridUnwarper":
            fc = ck.get("fusion_config")  # files before it was recorded: the default fusion at their resolution
            self.model = HybridUnwarper(cfg, FusionConfig.from_dict(fc) if fc else FusionConfig(res=ck["fusion_res"]))
        else:
            self.model = (DirectUNet if self.kind == "DirectUNet" else TextureUnwarper)(cfg)
        load_inference_state(self.model, ck["model"], path)
        self.device = torch.device(device)
        self.model.to(self.device).eval()
        self.image_res = cfg.image.res
        self.atlas_res = cfg.texture.res
        self.name = name or {"DirectUNet": "unet", "HybridUnwarper": "hybrid"}.get(self.kind, "unwarper")
        self._projection = None
        self.color_match = color_match
        self._atlas_mask = {}
        if unwarper_only and self.kind == "HybridUnwarper":
            self.model, self.kind = self.model.unwarper, "TextureUnwarper"
            self.name = name or "unwarper"

    def model_input(self, images: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) images and (N, H, W) masks -> (N, 4, S, S) framed model input."""
        img, m = crop_to_garment(images, masks.float(), self.image_res)
        return torch.cat([img, m], 1)

    @torch.no_grad()
    def predict_batch(self, images: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) float images in [0, 1], (N, H, W) masks -> (N, 3, R, R) atlases in [0, 1]."""
        x = self.model_input(images.to(self.device), masks.to(self.device))
        return self.model(x).float()

    def predict(self, image, mask=None, pose=None, camera=None) -> np.ndarray:
        img, m = check_image(image, mask)
        t = torch.from_numpy(img).permute(2, 0, 1)[None]
        if self.kind == "HybridUnwarper":
            out = self._predict_hybrid(img, m, t, pose, fit_camera(camera, np.shape(image), img.shape))
        else:
            out = self.predict_batch(t, torch.from_numpy(m)[None])[0].permute(1, 2, 0).cpu().numpy()
        r = out.shape[0]
        if r not in self._atlas_mask:

            self._atlas_mask[r] = patterns.Atlas(patterns.load(self.garment)).mask(r)
        am = self._atlas_mask[r]
        if self.color_match:
            out = match_color(out, img[m].mean(0), am)
        out = np.where(am[..., None], out, ATLAS_BACKGROUND)  # off the panels: the textures' 0.5 grey
        return to_uint8(out)

    @torch.no_grad()
    def _predict_hybrid(self, img, m, t, pose, camera) -> np.ndarray:
        """The Texture Unwarper's atlas fused with the projection through the method's own drape of ``pose``."""
        x = self.model_input(t.to(self.device), torch.from_numpy(m)[None].to(self.device))
        if pose is None:
            warnings.warn("hybrid without a pose: falling back to the Texture Unwarper", stacklevel=3)
            return self.model.unwarper(x)[0].permute(1, 2, 0).float().cpu().numpy()
        if camera is None:  # the camera garmentsim.render.photo frames this garment and pose with
            camera = default_camera_for(self.garment, pose, img.shape)
        res = self.model.fusion.cfg.res
        # a fusion trained on gap banks saw projections on the banks' texel grid, upsampled: the same here
        grid = (self.meta.get("gap") or {}).get("res", res)
        if self._projection is None:
            self._projection = ProjectionBaseline(self.garment, grid)
        v = self._projection.own_view(pose, camera)
        col, vis = projected_colors(img, v["visible"], v["px"].astype(np.float64), v["shading"], m)
        am = torch.from_numpy(self._projection.atlas.mask(res))[None, None].float().to(self.device)
        proj = torch.from_numpy(col).permute(2, 0, 1)[None].float().to(self.device)
        visible = torch.from_numpy(vis)[None, None].float().to(self.device)
        proj, visible = upsample_projection(proj, visible, res)
        return self.model(x, proj, visible, am)[0].permute(1, 2, 0).float().cpu().numpy()


def match_color(atlas: np.ndarray, color: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Shift an (R, R, 3) float atlas in [0, 1] so that its mean over ``mask`` (R, R) is ``color`` (3,)."""
    out = atlas.astype(np.float32).copy()
    out[mask] = np.clip(out[mask] + (np.asarray(color, np.float32) - out[mask].mean(0)), 0, 1)
    return out


def shipped_manifest() -> dict:
    """``unwarp/weights/manifest.json``: every shipped file with its run, commit, device and eval numbers, and the
    methods of each garment ranked by their test SSIM (the first is :func:`load`'s default)."""
    p = WEIGHTS_DIR / "manifest.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except ValueError:
        raise UnwarpError(f"file {p}: corrupt manifest of the shipped weights") from None


def default_method(garment: str) -> str:
    """The best shipped learned method of ``garment`` (by the manifest), else ``unwarper``."""
    ranking = shipped_manifest().get("ranking", {}).get(garment) or ["unwarper"]
    return ranking[0]


def _weights_file(garment: str, method: str) -> Path:
    """Where the shipped weights of ``method`` (a dense variant: the ``dense`` file) would be; the Texture Unwarper
    ships inside the hybrid's file when it has none of its own."""
    method = "dense" if method.startswith("dense") else method
    p = WEIGHTS_DIR / f"{garment}_{method}.pt"
    if method == "unwarper" and not p.is_file() and (WEIGHTS_DIR / f"{garment}_hybrid.pt").is_file():
        p = WEIGHTS_DIR / f"{garment}_hybrid.pt"
    return p


def shipped_methods(garment: str) -> list[str]:
    """The methods of :data:`METHODS` that run on ``garment`` without a checkpoint of one's own: those whose weights
    ship, and the two that need none (``projection``, ``mean``)."""
    return [m for m in METHODS if m in ("projection", "mean") or _weights_file(garment, m).is_file()]


def shipped_weights(garment: str, method: str = "unwarper") -> Path:
    """Path of the shipped weights of a garment and method (``unwarp/weights/<garment>_<method>.pt``; the Texture
    Unwarper ships inside the hybrid's file when it has none of its own).

    Raises:
        UnwarpError: none ship; the message lists the methods that do (:func:`shipped_methods`).
    """
    p = _weights_file(garment, method)
    if not p.is_file():

        known = garment in patterns.builtin_names()
        why = (f"the {garment} ships {', '.join(shipped_methods(garment))}" if known else
               f"weights ship for the built-in garments only: {', '.join(patterns.builtin_names())}")
        raise UnwarpError(f"no shipped weights for garment '{garment}', method '{method}' ({why}); a checkpoint of "
                          "one's own can be given (--weights FILE)")
    return p


def resolve_method(garment: str, method: str | None = None, weights=None) -> str:
    """The method :func:`load` runs for these arguments, checked before any network is built: a known garment and
    method, its shipped weights (or ``weights``) at hand, and a ``weights`` file of that method and garment (read
    once: its kind names the method when ``method`` is None).

    Raises:
        PatternError: an unknown garment. UnwarpError: an unknown method, one that does not ship (listing those
            that do), or a checkpoint of another method or garment, naming the file.
    """

    patterns.check_garment(garment)
    if method is not None and method not in METHODS:
        raise UnwarpError(f"unknown method '{method}' (methods: {', '.join(METHODS)})")
    if weights is None:
        method = method or default_method(garment)
        if method not in ("projection", "mean"):
            shipped_weights(garment, method)
        return method
    if method in ("projection", "mean"):
        raise UnwarpError(f"method '{method}' takes no weights (--weights {weights})")
    ck = load_checkpoint(weights)
    kind = ck["kind"]
    ran = KIND_METHOD.get(kind)
    if ran is None:
        raise UnwarpError(f"file {weights}: a {kind} checkpoint, which no method runs")
    fits = method is None or ran == method.split("-")[0] or (method == "unwarper" and ran == "hybrid")
    if not fits:
        raise UnwarpError(f"file {weights}: weights of method '{ran}', not '{method}' (give --method {ran})")
    if ck.get("garment") != garment:
        raise UnwarpError(f"file {weights}: weights of garment '{ck.get('garment')}', not '{garment}'")
    return method or ran


def load_weights(path, *, device: str = "cpu", name: str | None = None):
    """A predictor from any checkpoint or exported file: a ``dense`` file gives a :class:`DensePredictor`, the
    others a :class:`LearnedPredictor`."""
    if load_checkpoint(path).get("kind") == "DenseUnwarper":
        return DensePredictor(path, device=device, name=name)
    return LearnedPredictor(path, device=device, name=name)


def dense_options(name: str) -> dict:
    """A dense method's ablation options from its name: ``-fill`` (no completion network), ``-learned`` (the
    completion network's own blend, no explicit copy), ``-nopose`` (no pose prior), ``-ref`` (the copied colours'
    brightness and tint set by the garment's shipped U-Net: ``colour_ref``), ``-detailS`` (the copy's detail scale
    in texels, ``detail_sigma``; ``-detail0``: the plain copy), ``-maskS`` (``mask_share``: the share of a given
    mask the reading must cover, else the mask is trusted; ``-mask0``: only when it reads no garment), ``-confS``
    (``min_confidence``: without a mask, the mean garment probability a reading needs; ``-conf0``: any), e.g.
    ``dense-fill-nopose``; the ``-ref`` option as ``colour_ref=True`` (the caller loads the U-Net)."""
    parts = name.split("-")[1:]
    numeric = {"detail": "detail_sigma", "mask": "mask_share", "conf": "min_confidence"}
    nums = [x for x in parts if any(x.startswith(k) for k in numeric)]
    parts = [x for x in parts if x not in nums]
    bad = [x for x in parts if x not in ("fill", "learned", "nopose", "ref")]
    if bad:
        raise UnwarpError(f"method '{name}': unknown dense option '{bad[0]}' (options: -fill, -learned, -nopose, "
                          "-ref, -detailS, -maskS, -confS)")
    comp = "fill" if "fill" in parts else "learned" if "learned" in parts else "net"
    out = dict(completion=comp, use_pose="nopose" not in parts, colour_ref="ref" in parts)
    for x in nums:
        key = next(k for k in numeric if x.startswith(k))
        try:
            out[numeric[key]] = float(x[len(key):])
            if not out[numeric[key]] >= 0 or (key == "conf" and not out[numeric[key]] < 1):
                raise ValueError
        except ValueError:
            what = "0 <= S < 1 (e.g. -conf0.8)" if key == "conf" else f"S >= 0 (e.g. -{key}1)"
            raise UnwarpError(f"method '{name}': '-{x}' is not -{key.upper()}S with a number {what}") from None
    return out


def dense_method(path, name: str, *, device: str = "cpu", cache_dir=None):
    """The dense predictor of a file and a method name with its options (:func:`dense_options`; ``-ref`` loads the
    garment's shipped U-Net as the colour reference)."""
    opts = dense_options(name)
    ref = opts.pop("colour_ref")
    p = DensePredictor(path, device=device, name=name, cache_dir=cache_dir, **opts)
    if ref:
        p.colour_ref = LearnedPredictor(shipped_weights(p.garment, "unet"), device=device, name="unet")
    return p


def load(garment: str = "tshirt", method: str | None = None, *, device: str = "cpu", weights=None):
    """A predictor: ``unwarp.load("tshirt").predict(image, mask=mask)`` -> (R, R, 3) uint8 atlas.

    Args:
        garment: ``"tshirt"`` or ``"pants"``.
        method: ``dense`` (read the pattern position of every pixel, copy, complete: :mod:`unwarp.dense`),
            ``dense-fill`` (the same without the completion network), ``unwarper`` (the Texture Unwarper), ``unet``
            (direct U-Net), ``hybrid``, ``projection`` or ``mean``.
        weights: A checkpoint to use instead of the shipped weights (it must be one of ``method``).
        method: None: the method of ``weights``, else the garment's best shipped method (:func:`default_method`).

    Raises:
        UnwarpError: see :func:`resolve_method` (checked before any network is built).
    """
    method = resolve_method(garment, method, weights)
    if method.startswith("dense"):
        return dense_method(weights or shipped_weights(garment, "dense"), method, device=device)
    if method == "projection":
        return ProjectionBaseline(garment)
    if method == "mean":
        return MeanTexture(garment)
    return LearnedPredictor(weights or shipped_weights(garment, method), device=device, name=method,
                            unwarper_only=method == "unwarper")
