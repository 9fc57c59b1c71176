"""The ``dense`` method: read where each pixel sits on the pattern, copy what is seen, complete what is hidden.

``predict(image, mask=None, pose=None, camera=None)``:

1. frame the garment: by the given mask, else by the correspondence network's own coverage of the whole image
   (a first reading of the image letterboxed into a square, then a second of the garment's box);
2. read the framed image (:mod:`unwarp.correspondence`): coverage, panel, UV, shading, confidence;
3. splat the image's own pixels, at its full resolution, de-shaded, into the atlas (:mod:`unwarp.splat`);
4. complete the atlas (:mod:`unwarp.completion`).

:meth:`DensePredictor.read` returns every intermediate (:class:`DenseReading`) for pictures. A known pose (and
camera) is used when given: the method's own drape of that pose, seen from that camera, is a soft prior on which
panel each pixel shows (:class:`PosePrior`); everything else is read from the image.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

import patterns
from patterns.io_utils import atomic_write
from patterns.progress import announce

from .baselines import check_rgb, default_camera_for, fit_camera, to_uint8
from .completion import CompletionConfig, CompletionNet, UNetPrior
from .correspondence import (
    Correspondence2D,
    CorrespondenceConfig,
    CorrespondenceNet,
    decode,
    fold_batchnorms,
    panel_layout,
    panel_of_uv,
    pose_input,
)
from .data import CROP_MARGIN, crop_boxes, crop_grid, frame_params, garment_box, mask_box
from .errors import UnwarpError
from .folders import WEIGHTS_DIR
from .posemaps import pack_maps, render_pose_maps, unpack_maps
from .splat import box_region, push_pull_fill, resample_correspondences, splat_pixels
from .textures import ATLAS_BACKGROUND
from .train import load_checkpoint, load_unet_prior

COPY_WEIGHT = 1.0  # splat weight (about one confidently read pixel) at and above which a texel is copied as seen
HIDDEN_PRIOR = 0.0  # share of the prior U-Net's atlas in the hidden texels (benchmarks/detail_sweep.py --hidden-prior)
DETAIL_SIGMA = 1.5  # texels (256^2 atlas): the copy keeps the detail finer than this (benchmarks/detail_sweep.py)
# a given mask the reading covers less of is trusted: its pixels splatted at their most likely panels (0: only when
# it reads no garment). Chosen on validation pairs of 4 views a pose (side views, as the protocol's): +0.018 SSIM on
# both garments; on front and back views alone +0.000 / -0.001 (docs/results.md)
MASK_SHARE = 0.75
MIN_COVERAGE_PX = 48  # garment pixels (of the framed 256^2 reading) below which the image shows no garment
# no mask: the reading used must be this sure of its garment pixels (their mean garment probability, 1 - the
# background's, as the network reads them, before a pose prior). A body alone reads scraps of skin, a garment that is
# there reads surer; where the line falls depends on the network, so each shipped file carries its own gate, chosen
# on validation views (benchmarks/bare_bodies.py --min-confidence 0 --gates ...; docs/results.md) and written into it
# by benchmarks/ship_weights.py --gate. These are the shipped files' (the sixth training, 2026-12-25), on the views
# chosen on: T-shirt bodies alone read at most 0.783 (skin tones) / 0.806 (any colour), its dressed views at least
# 0.863; pants bodies at most 0.925 / 0.955 (a body painted one plain colour looks like plain pants), dressed views
# at least 0.948. A file without its own value has no gate
MIN_CONFIDENCE = {"tshirt": 0.83, "pants": 0.93}
SEARCH_LEVELS = (2, 4)  # no mask, little garment read in the whole image: windows of 1/2, then 1/4 of its longest side
ACCEPT_SHARE = 1 / 16  # no mask: a reading whose garment covers this share of it ends the search for the garment
MIN_SEARCH_PX = 48  # px: no search window smaller than this
SEARCH_BATCH = 8  # search windows read together
SEARCH_CHECKS = 3  # a search level's candidate windows (most garment first) whose garment box is read to check it
REFRAMES = 2  # no mask: how many times the box may be read again where its reading frames the garment otherwise
REFRAME_TOL = 0.05  # no mask: a box whose reading frames the garment within this share of its side is kept


def garment_confidence(logits: torch.Tensor, n_panels: int) -> torch.Tensor:
    """(N,) the mean garment probability (1 - the background class's) over the pixels a reading takes for garment
    (those of :func:`unwarp.correspondence.decode`: background probability below 0.5); 0 where it reads none.

    Args:
        logits: (N, 3P + 5, S, S) a correspondence network's output (its first P + 1 channels: background, panels).
        n_panels: P.
    """
    fg = 1 - logits[:, :n_panels + 1].float().softmax(1)[:, 0]
    garment = fg > 0.5
    return (fg * garment).flatten(1).sum(1) / garment.flatten(1).sum(1).clamp(min=1)


def window_centres(n: int, side: float) -> np.ndarray:
    """Centres along an image side of ``n`` pixels of windows of ``side`` pixels overlapping by half."""
    k = max(1, int(np.ceil((n - side) / (side / 2))) + 1)
    return np.linspace(min(side, n) / 2, n - min(side, n) / 2, k)


class PosePrior:
    """Where the panels lie in the image if the garment hangs as the pipeline drapes it in the known pose: the
    method's own drape of the pose (the pipeline's defaults, 2 cm), rendered from the known camera at the image's
    size, as known-pose maps (:mod:`unwarp.posemaps`: atlas UV, coverage, normal). Its drape is not the photo's
    (other folds, a noisy pose and camera). A correspondence network trained with known-pose input channels
    (``pose_ch``) reads the maps themselves; for one without, the panel map is a soft prior on the panels
    (:func:`prior_logits`): it settles which panel a pixel shows where the image alone is ambiguous (the front or
    the back of a leg), not where exactly on it.

    Args:
        garment: Garment name. cache_dir: Where the maps are kept between runs (keyed by garment, pose, camera).
        device: Warp device of the drape.
    """

    def __init__(self, garment: str, *, cache_dir=None, device: str = "cpu"):
        self.garment, self.device = garment, device
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self._mem: dict[str, dict] = {}
        self._body = None
        self.seconds = 0.0  # drape and render time spent (the prior's cost, reported apart)

    def maps(self, pose, camera, shape) -> dict[str, np.ndarray]:
        """The known-pose maps (:func:`unwarp.posemaps.maps_of_correspondence`, float32) of ``pose`` seen from
        ``camera``, whose size must be ``shape`` (H, W)."""
        from garmentsim.body.pose import as_pose

        if (camera.height, camera.width) != tuple(shape):
            raise UnwarpError(f"camera is {camera.width}x{camera.height} but the image is {shape[1]}x{shape[0]}")
        pose = as_pose(pose)
        key = hashlib.sha256(json.dumps([self.garment, pose.to_dict(), camera.to_dict(), "maps"],
                                        sort_keys=True).encode()).hexdigest()[:20]
        if key in self._mem:
            return self._mem[key]
        f = self.cache_dir / f"posemaps_{key}.npz" if self.cache_dir else None
        if f is not None and f.is_file():
            with np.load(f) as z:
                out = unpack_maps(z["uv"], z["coverage"], z["normal"])
        else:
            t0 = time.perf_counter()
            from garmentsim import Body, simulate

            if self._body is None:
                self._body = Body.default()
            announce(f"draping the {self.garment} in the given pose for the dense method's pose prior (2 cm, "
                     "about 5 s on a CPU; the first drape also dresses the garment)")
            drape = simulate(self.garment, self._body, pose, device=self.device, reuse_dress=True)
            packed = pack_maps(render_pose_maps(drape, camera, device=self.device))
            out = unpack_maps(packed["uv"], packed["coverage"], packed["normal"])  # as stored, cached or not
            self.seconds += time.perf_counter() - t0
            if f is not None:

                f.parent.mkdir(parents=True, exist_ok=True)
                atomic_write(f, lambda tmp: np.savez_compressed(tmp, **packed))
        self._mem[key] = out
        return out



def panel_map(maps: dict[str, np.ndarray], lut: torch.Tensor) -> np.ndarray:
    """(H, W) int16 panel index of each pixel of known-pose maps (-1: none); ``lut``: the panel look-up (CPU)."""
    pm = panel_of_uv(torch.from_numpy(maps["uv"]), lut)
    return torch.where(torch.from_numpy(maps["coverage"] >= 0.5), pm, -1).numpy().astype(np.int16)


def pose_tensor(maps: dict[str, np.ndarray], device) -> torch.Tensor:
    """Known-pose maps as one (1, 6, H, W) tensor: u, v (-1 off the drape), coverage, normal (x, y, z)."""
    x = np.concatenate([maps["uv"], maps["coverage"][..., None], maps["normal"]], -1)
    return torch.from_numpy(np.ascontiguousarray(x, np.float32)).permute(2, 0, 1)[None].to(device)


def prior_logits(panel_map: np.ndarray, box: torch.Tensor, res: int, n_panels: int, *, blur: int = 9,
                 floor: float = 0.05) -> torch.Tensor:
    """A pose prior's panel map framed like the network's input: (N, P, S, S) log-odds to add to the panel logits of
    readings of the boxes ``box`` (N, 3).

    Each panel's share of the pixels within ``blur`` framed pixels (the drape's folds are a few cm off), floored at
    ``floor`` and normalised over the panels, as ``log(P * q)``: 0 everywhere for a uniform (or absent) prior."""
    pm = torch.from_numpy(panel_map.astype(np.int64))
    h, w = pm.shape
    oh = torch.nn.functional.one_hot(pm.clamp(min=0), n_panels).permute(2, 0, 1).float() * (pm >= 0)
    g = crop_grid(box.float().cpu(), (h, w), res)
    fr = F.grid_sample(oh[None].expand(len(g), -1, -1, -1), g, mode="nearest", padding_mode="zeros",
                       align_corners=False)
    fr = F.avg_pool2d(fr, blur, 1, blur // 2, count_include_pad=False)
    tot = fr.sum(1, keepdim=True)
    q = torch.where(tot > 1e-6, fr / tot.clamp(min=1e-6), torch.full_like(fr, 1.0 / n_panels))
    q = (q + floor) / (1 + n_panels * floor)
    return torch.log(n_panels * q)


@dataclass
class DenseReading:
    """Everything the ``dense`` method made of one image.

    Attributes:
        atlas: (R, R, 3) uint8 the completed atlas. splat: (R, R, 3) uint8 the seen colours (black: unseen).
        weight: (R, R) float the splat's accumulated confidence (0: the image did not show the texel).
        correspondence: The :class:`Correspondence2D` of the framed image (N = 1).
        framed: (S, S, 3) uint8 the framed image the network read.
        mask_from: ``"mask"`` (given) or ``"coverage"`` (read).
        prior: (R, R, 3) uint8 the completion's prior atlas (the U-Net's guess), for a file that takes one.
    """

    atlas: np.ndarray
    splat: np.ndarray
    weight: np.ndarray
    correspondence: Correspondence2D
    framed: np.ndarray
    mask_from: str
    prior: np.ndarray | None = None

    def uv_picture(self) -> np.ndarray:
        """(S, S, 3) uint8: the read (u, v) as colour (:func:`unwarp.correspondence.uv_picture`)."""
        return self.correspondence.uv_image()[0]


COLOUR_REF_ROUNDS = 3  # splats of a colour reference's correction (the first undershoots where colours clip)


def colour_gain(colour: torch.Tensor, weight: torch.Tensor, ref: torch.Tensor, lo: float = 0.5,
                hi: float = 2.0) -> torch.Tensor:
    """(N, 3) per-channel factor that brings a splat's weighted mean colour to a reference atlas's there.

    Args:
        colour: (N, 3, R, R) splatted colours in [0, 1]. weight: (N, 1, R, R) their weights (0: not seen).
        ref: (N, 3, R, R) the reference atlas in [0, 1]. lo, hi: Bounds of the factor.
    """
    w = weight.float()
    num = (w * ref.float()).sum((2, 3))
    den = (w * colour.float()).sum((2, 3))
    return torch.where(den > 1e-6, num / den.clamp(min=1e-6), torch.ones_like(num)).clamp(lo, hi)


def detail_copy(colour: torch.Tensor, weight: torch.Tensor, atlas: torch.Tensor, sigma: float) -> torch.Tensor:
    """The seen texels with the photo's fine detail on the completion network's broad colours.

    The copy weight ``a = clamp(weight / COPY_WEIGHT, 0, 1)`` blends ``colour - low(colour) + low(atlas)`` over the
    network's atlas, where ``low`` is a Gaussian of ``sigma`` texels normalised by ``a`` (both low-passes average the
    same seen texels, so where the network agrees with the splat the splat is copied unchanged). What the photo shows
    finer than ``sigma`` (stripes, print edges, a weave) comes straight from it; the broad brightness, where left-over
    wrinkle shading and a misread light sit, comes from the network trained on the true colours. ``sigma <= 0``: the
    plain copy ``a * colour + (1 - a) * atlas``.

    Args:
        colour: (N, 3, R, R) de-shaded splat. weight: (N, 1, R, R) its weight. atlas: (N, 3, R, R) completion.
        sigma: Gaussian standard deviation [texels].

    Returns:
        (N, 3, R, R) atlas in [0, 1].
    """
    a = (weight / COPY_WEIGHT).clamp(0, 1)
    if sigma <= 0:
        return a * colour + (1 - a) * atlas
    r = max(1, int(3 * sigma + 0.5))
    x = torch.arange(-r, r + 1, device=colour.device, dtype=colour.dtype)
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    g = g / g.sum()
    # the three low-passes in one separable grouped convolution (zero outside the atlas): 3x faster than three
    t = torch.cat([a, a * colour, a * atlas], 1)
    c = t.shape[1]
    t = F.conv2d(t, g.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, r), groups=c)
    t = F.conv2d(t, g.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(r, 0), groups=c)
    detail = colour + (t[:, 4:7] - t[:, 1:4]) / t[:, :1].clamp(min=1e-6)
    return (a * detail + (1 - a) * atlas).clamp(0, 1)


class CudaGraphs:
    """Stages of a prediction replayed as CUDA graphs on a CUDA device: inference there is launch-bound (about 480
    kernel launches an image for 2 ms of GPU work, H100, 2026-12-24). A stage is a function of tensors (or None)
    returning a tuple of tensors, with no host synchronisation and shapes set by ``key`` (the stage's name and its
    host-side parameters) and its inputs' shapes; one graph per key and shapes, captured on its first call (the
    ``max_graphs`` most recent kept). Inputs may be on the host: they are copied into the graph's buffers. The
    outputs are the graph's own buffers, valid until its next replay (copy what is kept). Elsewhere, and with
    ``enabled=False``, a stage runs as it is on ``device``. Call under ``no_grad``."""

    def __init__(self, device: torch.device, enabled: bool = True, max_graphs: int = 16):
        self.device = torch.device(device)
        self.enabled = enabled and self.device.type == "cuda"
        self.max_graphs = max_graphs
        self.graphs: dict = {}
        self.captures = 0  # graphs captured so far (a changing input size or framing captures anew)

    def __call__(self, key, fn, *xs):
        if not self.enabled:
            return fn(*(None if x is None else x.to(self.device) for x in xs))
        full = (key, tuple(None if x is None else (tuple(x.shape), x.dtype) for x in xs))
        if full not in self.graphs:
            static = [None if x is None else x.to(self.device).contiguous().clone() for x in xs]
            side = torch.cuda.Stream(device=self.device)
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):  # warm-up outside the capture (cuDNN picks its kernels)
                for _ in range(2):
                    fn(*static)
            torch.cuda.current_stream().wait_stream(side)
            graph = torch.cuda.CUDAGraph()
            try:
                with torch.cuda.graph(graph):
                    out = fn(*static)
            except RuntimeError as e:  # an operation CUDA cannot capture here: run as it is from now on
                warnings.warn(f"dense: CUDA graph capture of stage {key[0]!r} failed ({str(e).splitlines()[0]}); "
                              "running without CUDA graphs", RuntimeWarning, stacklevel=2)
                self.enabled = False
                torch.cuda.synchronize(self.device)
                return fn(*(None if x is None else x.to(self.device) for x in xs))
            if len(self.graphs) >= self.max_graphs:
                self.graphs.pop(next(iter(self.graphs)))
            self.graphs[full] = (graph, static, out)
            self.captures += 1
        graph, static, out = self.graphs[full]
        for buf, x in zip(static, xs, strict=True):
            if buf is not None:
                buf.copy_(x, non_blocking=True)
        graph.replay()
        return out


class DensePredictor:
    """A ``dense`` file (:func:`unwarp.train_dense.export_dense`) as a predictor.

    Args:
        path: The exported file (or a file of the same kind). device: torch device. name: Label in tables.
        completion: ``"net"`` (the completion network for what the image hides; what it shows is copied from
            the splat, :data:`COPY_WEIGHT`), ``"learned"`` (the completion network's own blend of splat and colour
            everywhere: the ablation row), or ``"fill"`` (the splat with :func:`push_pull_fill`, no completion
            network: the ablation row).
        use_pose: Use a given pose (and camera) as a prior on the panels (:class:`PosePrior`; False: the ablation
            row without it). cache_dir: Where the prior's panel maps are kept.
        cuda_graphs: On CUDA, replay the two networks' forwards as CUDA graphs (:class:`CudaGraphed`, the
            default: on an H100 9.4 ms a T-shirt prediction against 17.2 ms, the atlases within 1/255;
            ``benchmarks/bench_dense.py`` times both ways). No effect on the CPU.
        colour_ref: Optional predictor with ``predict_batch`` (the garment's U-Net, :class:`unwarp.predict.
            LearnedPredictor`) whose atlas sets the copied colours' brightness and tint: the de-shaded splat is
            scaled per channel so that its mean over the texels the image shows is the reference atlas's mean
            there (:func:`colour_gain`), then splatted again. It corrects a misread light (a lit grey fabric and
            a dim white one look alike; the U-Net, trained end to end on the colours, gets the mean right).
        fold_norms: Fold each convolution's BatchNorm into it for inference (:func:`unwarp.correspondence.
            fold_batchnorms`; the same atlas up to float rounding, fewer passes and launches).
        detail_sigma: The copy of the seen texels keeps the photo's detail finer than this [atlas texels] on the
            completion network's broad colours (:func:`detail_copy`); 0: the plain copy.
        channels_last: Run the networks on channels-last tensors (None: on the CPU, where a prediction runs
            1.18-1.20x faster so, ``docs/benchmarks.md``; the same atlas up to float rounding).
        prior: For a file whose completion network takes a prior atlas (the file's ``prior``: the U-Net it was
            trained with, by its sha), that U-Net's file; None: the garment's shipped U-Net. A file of other bytes
            than the one trained with is refused (the completion learned that U-Net's errors).
        hidden_prior: The share of the prior U-Net's atlas mixed into the completion's texels the image does not
            show (fading out where it shows them, :data:`COPY_WEIGHT`); 0: the completion network's alone.
        half: On CUDA, run the three networks under bfloat16 autocast (the splat, the copy and the decisions in
            float32). Off by default: ``benchmarks/bench_dense.py`` measures its speed and its atlas difference.
        mask_share: With a given mask: when the network reads less than this share of the mask's pixels as garment
            (a view unlike its training views, a dark fabric it takes for background), the mask is trusted: every
            pixel of it is splatted at its most likely panel, the background class left out
            (:data:`MASK_SHARE`). 0: only when it reads no garment at all.
        min_confidence: Without a mask: the garment pixels of the reading used must average at least this garment
            probability (:func:`garment_confidence`, of the network's own reading, before a pose prior), else the
            image is refused as showing no garment (a body alone reads scraps of lower confidence). None: the
            file's own value (the shipped files': :data:`MIN_CONFIDENCE`), 0 for a file without one; 0: any reading
            of :data:`MIN_COVERAGE_PX` pixels is a garment, as before 2026-12-25.
    """

    def __init__(self, path, *, device: str = "cpu", name: str | None = None, completion: str = "net",
                 use_pose: bool = True, cache_dir=None, cuda_graphs: bool = True, colour_ref=None,
                 fold_norms: bool = True, channels_last: bool | None = None,
                 detail_sigma: float = DETAIL_SIGMA, prior=None, half: bool = False,
                 hidden_prior: float = HIDDEN_PRIOR, mask_share: float = MASK_SHARE,
                 min_confidence: float | None = None):
        ck = load_checkpoint(path)
        if ck["kind"] != "DenseUnwarper":
            raise UnwarpError(f"file {path}: a {ck['kind']} file, not a dense unwarper (python -m unwarp.train_dense "
                              "--export)")
        if completion not in ("net", "learned", "fill"):
            raise UnwarpError(f"completion must be 'net', 'learned' or 'fill', got '{completion}'")
        self.meta = {k: v for k, v in ck.items() if k != "model"}
        self.garment = ck["garment"]
        self.pattern_hash = ck.get("pattern_hash")
        self.kind = "DenseUnwarper"
        self.device = torch.device(device)
        self.layout = panel_layout(self.garment)
        self.lo, self.hi, self.lut = self.layout.tensors(self.device)
        self.corr = CorrespondenceNet(CorrespondenceConfig.from_dict(ck["corr_config"]))
        self.comp = CompletionNet(CompletionConfig.from_dict(ck["completion_config"]), self.layout)
        state = ck["model"]
        for pre, net in (("corr.", self.corr), ("completion.", self.comp)):
            sub = {k[len(pre):]: v.float() for k, v in state.items() if k.startswith(pre)}
            missing, unexpected = net.load_state_dict(sub, strict=False)
            if missing or unexpected:
                raise UnwarpError(f"file {path}: weights do not match their config (missing {missing[:2]}, "
                                  f"unexpected {unexpected[:2]})")
            net.to(self.device).eval()
        if fold_norms:  # inference only: each convolution's BatchNorm folded into it
            self.corr, self.comp = fold_batchnorms(self.corr), fold_batchnorms(self.comp)
        self.memory_format = (torch.channels_last if (self.device.type == "cpu" if channels_last is None
                                                       else channels_last) else torch.contiguous_format)
        self.corr.to(memory_format=self.memory_format)
        self.comp.to(memory_format=self.memory_format)
        self.image_res = self.corr.cfg.res
        self.atlas_res = self.comp.cfg.res
        self.prior_net = self._prior(path, ck.get("prior"), prior) if self.comp.cfg.prior_ch else None
        # on CUDA the prediction's stages as CUDA graphs (inference there is launch-bound)
        self.graphs = CudaGraphs(self.device, enabled=cuda_graphs)
        self._prior_fn = self.prior_net.model if self.prior_net is not None else None

        self.atlas_mask = torch.from_numpy(patterns.Atlas(patterns.load(self.garment)).mask(self.atlas_res)).to(
            self.device)
        self.completion = completion
        self.margin = float(ck.get("margin", CROP_MARGIN))  # framing: the crop's side / the garment box' side
        self.use_pose = use_pose
        self.prior = PosePrior(self.garment, cache_dir=cache_dir) if use_pose else None
        self.name = name or ("dense" if completion == "net" else "dense-fill")
        self.colour_ref = colour_ref
        self.detail_sigma = float(detail_sigma)
        self.half = bool(half)
        self.hidden_prior = float(hidden_prior)
        self.mask_share = float(mask_share)
        if min_confidence is None:
            min_confidence = float(ck.get("min_confidence", 0.0))
        if not 0 <= min_confidence < 1:
            raise UnwarpError(f"min_confidence {min_confidence}: a mean garment probability, in [0, 1)")
        self.min_confidence = float(min_confidence)
        if colour_ref is not None and getattr(colour_ref, "garment", self.garment) != self.garment:
            raise UnwarpError(f"the colour reference is a {colour_ref.garment} predictor, this one reads a "
                              f"{self.garment}")

    def _prior(self, path, info: dict | None, given) -> UNetPrior:
        """The completion's prior U-Net (see ``prior`` in the class docstring), checked against the file's record."""
        if not info or not info.get("sha"):
            raise UnwarpError(f"file {path}: its completion network takes a prior atlas, but the file does not say "
                              "which (no 'prior' record)")
        src = Path(given) if given is not None else WEIGHTS_DIR / f"{self.garment}_unet.pt"
        if not src.is_file():
            raise UnwarpError(f"file {path}: its completion network needs the U-Net {info.get('file')} (sha "
                              f"{info['sha']}) as a prior; {src} is not there (give prior=FILE)")
        net = load_unet_prior(src, self.garment)
        if net.sha != info["sha"]:
            raise UnwarpError(f"file {path}: its completion network was trained with the U-Net {info.get('file')} "
                              f"(sha {info['sha']}), and {src} is another file (sha {net.sha})")
        net = net.to(self.device).eval()
        return net.to(memory_format=self.memory_format)

    def _autocast(self):
        """The networks' precision: bfloat16 autocast on CUDA with ``half`` (else float32)."""
        return torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.half and self.device.type == "cuda")

    # ------------------------------------------------------------------ the stages (no host synchronisation)
    def _stage_read(self, img: torch.Tensor, box: torch.Tensor, add: torch.Tensor | None, pose: torch.Tensor | None,
                    *, params):
        """Read the framings ``box`` (N, 3) of ``img`` (1, 3, H, W): ``(logits (N, 3P + 5, S, S), framed (N, 3, S, S),
        garment pixel count (N,), garment bounds (N, 4) x0, x1, y0, y1 in framed pixels)``; ``add``: a pose
        prior's panel log-odds (:func:`prior_logits`); ``pose``: the known-pose maps (1, 6, H, W)
        (:func:`pose_tensor`) of a network that takes them (None: no pose given); ``params``: the framing's
        filters (:func:`frame_params`)."""
        framed = crop_boxes(img, box, self.image_res, params).clamp(0, 1)
        x = None
        if pose is not None:  # the known-pose maps framed like the image (as in training)
            n = box.shape[0]
            grid = crop_grid(box.float(), img.shape[-2:], self.image_res)
            pu = pose[:, :2].permute(0, 2, 3, 1).expand(n, -1, -1, -1)
            pn = pose[:, 3:].permute(0, 2, 3, 1).expand(n, -1, -1, -1)
            x = pose_input(pu, pose[:, 2].expand(n, -1, -1), pn, grid, self.lut)
            x = x.contiguous(memory_format=self.memory_format)
        with self._autocast():
            logits = self.corr(framed.contiguous(memory_format=self.memory_format), x).float()
        p = self.layout.n_panels
        if add is not None:
            logits = torch.cat([logits[:, :1], logits[:, 1:p + 1] + add, logits[:, p + 1:]], 1)
        garment = logits[:, :p + 1].softmax(1)[:, 0] < 0.5  # decode's garment pixels
        s = self.image_res
        ar = torch.arange(s, device=img.device)
        rows, cols = garment.any(2), garment.any(1)
        bounds = torch.stack([torch.where(cols, ar, s).min(1).values, torch.where(cols, ar, -1).max(1).values + 1,
                              torch.where(rows, ar, s).min(1).values, torch.where(rows, ar, -1).max(1).values + 1],
                             1).float()
        return logits, framed, garment.flatten(1).sum(1), bounds

    def _stage_splat(self, img: torch.Tensor, logits: torch.Tensor, box: torch.Tensor, origin: torch.Tensor,
                     mask: torch.Tensor | None, gain: torch.Tensor | None, *, size, no_background: bool,
                     coverage: bool):
        """Splat the pixels of a region of ``img`` (``origin`` (2,) its first column and row, ``size`` (h, w) its
        extent) through the reading ``logits`` of ``box``: ``(colour, weight, copied weight (1,))``, plus with
        ``coverage`` the read garment mask (1, H, W) and its framing box for the prior (1, 3)."""
        h, w = size
        dev = img.device
        yi = origin[1].long() + torch.arange(h, device=dev)
        xi = origin[0].long() + torch.arange(w, device=dev)
        d = resample_correspondences(logits, box, xi.float() + 0.5, yi.float() + 0.5, self.lo, self.hi,
                                     no_background=no_background)
        pix = img.index_select(2, yi).index_select(3, xi)
        ok = None if mask is None else mask.index_select(1, yi).index_select(2, xi) > 0.5
        colour, weight = splat_pixels(pix, d, self.atlas_res, ok=ok, lut=self.lut, gain=gain)
        out = (colour, weight, weight.flatten(1).sum(1))
        if coverage:
            hh, ww = img.shape[-2:]
            cov = torch.zeros(1, hh * ww, dtype=torch.bool, device=dev)
            cov[:, (yi[:, None] * ww + xi[None]).flatten()] = (d["panel"] >= 0).flatten(1)
            cov = cov.view(1, hh, ww)
            out = out + (cov, mask_box(cov))
        return out

    def _stage_complete(self, img: torch.Tensor, pm: torch.Tensor | None, box: torch.Tensor | None,
                        colour: torch.Tensor, weight: torch.Tensor, *, params):
        """The completed atlas (1, 3, R, R) and the prior atlas (or None) from the splat; ``pm``, ``box``,
        ``params``: the prior U-Net's garment mask (1, H, W), framing box and filters."""
        prior_atlas = None
        if self.prior_net is not None and self.completion in ("net", "learned"):
            x = crop_boxes(torch.cat([img, pm[:, None].float()], 1), box, self.prior_net.image_res, params)
            with self._autocast():
                prior_atlas = self._prior_fn(x.contiguous(memory_format=self.memory_format)).float().clamp(0, 1)
        if self.completion in ("net", "learned"):
            fmt = self.memory_format
            xs = [colour.contiguous(memory_format=fmt), weight.contiguous(memory_format=fmt)]
            if prior_atlas is not None:
                xs.append(prior_atlas.contiguous(memory_format=fmt))
            with self._autocast():
                atlas = self.comp(*xs).float()
            if self.hidden_prior > 0 and prior_atlas is not None:  # the U-Net's guess mixed into the hidden texels
                up = F.interpolate(prior_atlas, size=atlas.shape[-2:], mode="bilinear", align_corners=False)
                t = self.hidden_prior * (1 - (weight / COPY_WEIGHT).clamp(0, 1))
                atlas = (1 - t) * atlas + t * up
            if self.completion == "net":  # what the image shows, copied: explicit, not left to the network
                atlas = torch.where(self.comp.atlas_mask, detail_copy(colour, weight, atlas, self.detail_sigma),
                                    atlas)
        else:
            atlas = push_pull_fill(colour, weight, self.comp.atlas_mask)
        # off the panels: the textures' grey, on the atlas' own mask at this resolution (the layout's mask is a
        # subsample of a finer raster and can differ by a texel at the outlines)
        atlas = torch.where(self.atlas_mask, atlas, torch.full_like(atlas, ATLAS_BACKGROUND))
        return (atlas,) if prior_atlas is None else (atlas, prior_atlas)

    def _stage_masked(self, img, mask, box, origin, pbox, add, pose, *, params, size, pparams):
        """A given mask: :meth:`_stage_read`, :meth:`_stage_splat` and :meth:`_stage_complete` in one (one graph on
        CUDA): ``(logits, framed, garment pixel count, colour, weight, copied weight, atlas[, prior atlas])``."""
        logits, framed, n, _ = self._stage_read(img, box, add, pose, params=params)
        colour, weight, copied = self._stage_splat(img, logits, box, origin, mask, None, size=size,
                                                   no_background=False, coverage=False)
        return (logits, framed, n, colour, weight, copied) + self._stage_complete(img, mask, pbox, colour, weight,
                                                                                  params=pparams)

    # ------------------------------------------------------------------ reading
    def _read(self, img: torch.Tensor, box: torch.Tensor, prior: tuple):
        """:meth:`_stage_read` of the boxes ``box`` (N, 3) on the host (the framing's parameters from them), as a
        CUDA graph on CUDA; ``prior``: ``(panel log-odds or None, known-pose maps or None)`` for these boxes."""
        params = frame_params(box, self.image_res)
        return self.graphs(("read", params), partial(self._stage_read, params=params), img, box, *prior)

    def _region(self, box: torch.Tensor, size) -> tuple[torch.Tensor, tuple[int, int]]:
        """The splat's pixel region for ``box``: ``(origin (2,) x0, y0 on the host, (h, w))``, the box's pixels
        clipped to the image, its sides rounded up to multiples of 32 (fewer distinct graphs) and kept inside it."""
        hh, ww = size
        x0, y0, x1, y1 = box_region(box, size)
        w, h = min(ww, -(-(x1 - x0) // 32) * 32), min(hh, -(-(y1 - y0) // 32) * 32)
        return torch.tensor([min(x0, ww - w), min(y0, hh - h)], dtype=torch.float32), (h, w)

    def _splat(self, img, logits, box, mask, gain=None, *, no_background=False):
        origin, size = self._region(box, img.shape[-2:])  # box (1, 3) on the host
        key = ("splat", size, no_background, mask is None)
        fn = partial(self._stage_splat, size=size, no_background=no_background, coverage=mask is None)
        return self.graphs(key, fn, img, logits, box, origin, mask, gain)

    def _garment_box(self, box: torch.Tensor, bounds: torch.Tensor) -> torch.Tensor:
        """(1, 3) the framing box (margin :data:`CROP_MARGIN`) of the garment read at ``bounds`` (framed pixels
        x0, x1, y0, y1, :meth:`_stage_read`) in a reading of ``box`` (1, 3), in image pixels."""
        c0, c1, r0, r1 = (float(v) for v in bounds[0].cpu())
        cx, cy, side = (float(v) for v in box[0].cpu())
        s = self.image_res
        # framed pixel -> image pixel: x = cx + ((i + 0.5) / S - 0.5) * side
        x0, x1 = cx + (c0 / s - 0.5) * side, cx + (c1 / s - 0.5) * side
        y0, y1 = cy + (r0 / s - 0.5) * side, cy + (r1 / s - 0.5) * side
        return torch.tensor([[(x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) * CROP_MARGIN]])

    def _search(self, img: torch.Tensor, add, whole: tuple) -> tuple[torch.Tensor, int] | None:
        """The whole image read letterboxed shows little garment (a garment that small in the frame is below the
        scales the network was trained on): read overlapping windows of half, then a quarter of the image's longest
        side (:data:`SEARCH_BATCH` at a time; inside the best coarser window where that read some garment). The
        readings that read garment are candidates, most garment first: each is checked by reading the garment's box
        it reads (at most :data:`SEARCH_CHECKS` a level; a background read as garment reads none there), and the
        first whose box reads :data:`ACCEPT_SHARE` of its pixels as garment ends the search.

        Args:
            whole: ``(box, bounds, garment pixels)`` of the whole image's reading (a candidate first).

        Returns:
            ``(box (1, 3), garment pixels)`` of the checked box that read the most garment, None if none was read.
        """
        h, w = img.shape[-2:]
        accept = ACCEPT_SHARE * self.image_res ** 2
        best, region = None, None

        def check(cands):  # candidates' garment boxes read; True when one reads enough
            nonlocal best
            for _, box, bounds in sorted(cands, key=lambda c: -c[0])[:SEARCH_CHECKS]:
                tight = self._garment_box(box, bounds)
                n = int(self._read(img, tight, add(tight))[2][0])
                if best is None or n > best[1]:
                    best = (tight, n)
                if n >= accept:
                    return True
            return False

        if whole[2] >= MIN_COVERAGE_PX and check([(whole[2], whole[0], whole[1])]):
            return best
        for div in SEARCH_LEVELS:
            side = max(h, w) / div
            if side < MIN_SEARCH_PX:
                break
            boxes = torch.tensor([[float(cx), float(cy), side] for cy in window_centres(h, side)
                                  for cx in window_centres(w, side)])
            if region is not None:  # some garment read at the coarser level: search inside that window only
                bx, by, bs = (float(v) for v in region[0])
                near = ((boxes[:, 0] - bx).abs() <= bs / 2) & ((boxes[:, 1] - by).abs() <= bs / 2)
                boxes = boxes[near] if bool(near.any()) else boxes
            cands = []
            for chunk in boxes.split(SEARCH_BATCH):
                _, _, n, bounds = self._read(img, chunk, add(chunk))
                n, bounds = n.cpu(), bounds.cpu()  # (the graph's buffers: the next reading overwrites them)
                cands += [(int(n[i]), chunk[i:i + 1], bounds[i:i + 1]) for i in range(len(chunk))
                          if int(n[i]) >= MIN_COVERAGE_PX]
            if cands:
                region = max(cands, key=lambda c: c[0])[1]
                if check(cands):
                    return best
        return best

    def _frame_from_coverage(self, img: torch.Tensor, add) -> tuple:
        """No mask: read the whole image letterboxed, then the box of the garment read there (one host read of its
        bounds between): ``(logits, framed, garment pixel count, box (1, 3) on the host)`` of the reading to use.
        Where the whole image reads little garment, windows of it are searched (:meth:`_search`); where a box's reading
        frames the garment otherwise (by more than :data:`REFRAME_TOL` of its side: a first reading at a scale the
        network was not trained on), that box is read (at most :data:`REFRAMES` more times)."""
        h, w = img.shape[-2:]
        whole = torch.tensor([[w / 2, h / 2, float(max(h, w))]])
        logits, framed, n, bounds = self._read(img, whole, add(whole))
        n, bounds = int(n[0]), bounds.cpu()
        s = self.image_res
        if n < ACCEPT_SHARE * s * s:
            found = self._search(img, add, (whole, bounds, n))
            if found is None or found[1] < MIN_COVERAGE_PX:
                raise UnwarpError(f"no garment found in the image: the correspondence network reads {n} garment "
                                  f"pixels of {s * s} (at least {MIN_COVERAGE_PX} needed), in the whole image and "
                                  f"in windows of it; is a {self.garment} in it?")
            tight = found[0]  # the search's readings were only a search: the garment's box is read again
        else:
            tight = self._garment_box(whole, bounds)
            if float(tight[0, 2]) > 0.8 * float(whole[0, 2]):
                return logits, framed, n, whole
        kept = None  # the last reading that read the garment
        for _ in range(REFRAMES + 1):
            box = tight
            logits, framed, n, bounds = self._read(img, box, add(box))
            n = int(n[0])
            if n < MIN_COVERAGE_PX and kept is not None:  # a re-read lost the garment: the reading before it
                break
            copy = self.graphs.enabled  # (a graph's buffers: a next reading of the same framing overwrites them)
            kept = (logits.clone() if copy else logits, framed.clone() if copy else framed, n, box)
            if n < MIN_COVERAGE_PX:
                break
            tight = self._garment_box(box, bounds.cpu())
            # read again where this reading (at the scale the network knows) frames the garment otherwise
            if ((tight[0, :2] - box[0, :2]).abs().max() <= REFRAME_TOL * box[0, 2]
                    and abs(float(tight[0, 2] - box[0, 2])) <= REFRAME_TOL * float(box[0, 2])):
                break
        return kept

    @torch.no_grad()
    def _run(self, image, mask=None, pose=None, camera=None, pose_maps=None) -> dict:
        """One prediction's tensors: ``atlas, colour, weight, logits, framed, box, image_size, mask_from`` and
        ``prior_atlas`` (or None)."""
        f, m = check_rgb(image, mask)
        camera = fit_camera(camera, np.shape(image), f.shape)
        img = torch.from_numpy(f).permute(2, 0, 1)[None].to(self.device)
        hw = tuple(f.shape[:2])
        maps = None
        if pose_maps is not None:  # known-pose maps of the caller's own (instead of this method's drape of ``pose``)
            maps = {k: np.asarray(pose_maps[k], np.float32) for k in ("uv", "coverage", "normal")}
            if maps["coverage"].shape != hw or maps["uv"].shape != (*hw, 2) or maps["normal"].shape != (*hw, 3):
                raise UnwarpError(f"pose_maps are {maps['coverage'].shape[1]}x{maps['coverage'].shape[0]} "
                                  f"pixels (uv {maps['uv'].shape}, normal {maps['normal'].shape}) but the image is "
                                  f"{hw[1]}x{hw[0]}")
        elif pose is not None and self.prior is not None:
            if camera is None:  # the camera garmentsim.render.photo frames this garment and pose with
                camera = default_camera_for(self.garment, pose, f.shape)
            maps = self.prior.maps(pose, camera, hw)
        # a network with the pose channels reads the maps itself; for one without, their panels are a late prior
        pose_t = pose_tensor(maps, self.device) if maps is not None and self.corr.cfg.pose_ch else None
        pmap = panel_map(maps, self.lut.cpu()) if maps is not None and pose_t is None else None

        def add(box):  # ``(panel log-odds framed like a reading of box, known-pose maps)``, each None if not used
            if pmap is None:
                return None, pose_t
            return prior_logits(pmap, box, self.image_res, self.layout.n_panels).to(self.device), pose_t

        no_background = False
        out = None
        if m is not None:
            mcpu = torch.from_numpy(m)[None]
            box, pbox = garment_box(mcpu, self.margin), garment_box(mcpu)  # the reading's and the prior's framing
            mt = pm = mcpu.to(self.device)
            mask_from = "mask"
            if self.completion != "fill" and self.colour_ref is None:  # one graph: read, splat and completion
                origin, size = self._region(box, hw)
                params = frame_params(box, self.image_res)
                pparams = frame_params(pbox, self.prior_net.image_res) if self.prior_net is not None else None
                fn = partial(self._stage_masked, params=params, size=size, pparams=pparams)
                logits, framed, n, colour, weight, copied, *out = self.graphs(
                    ("masked", params, size, pparams), fn, img, mt, box, origin, pbox, *add(box))
            else:
                logits, framed, n, _ = self._read(img, box, add(box))
                colour, weight, copied = self._splat(img, logits, box, mt)
            n = int(n[0])  # the reading's garment pixels (the host waits for the prediction here)
            framed_px = float(m.sum()) * (self.image_res / float(box[0, 2])) ** 2  # the mask's pixels, framed
            share = n / max(framed_px, 1.0)
            if n < MIN_COVERAGE_PX or n < self.mask_share * framed_px:
                # the given mask says the garment is there, the network sees little or none of it (an unusual
                # rendering, a dark fabric): read every pixel's most likely panel, the background class left out;
                # the splat keeps the mask's pixels only
                no_background, out = True, None
                colour, weight, copied = self._splat(img, logits, box, mt, no_background=True)
                read = "no" if n < MIN_COVERAGE_PX else f"{share:.0%} of the"
                mask_from = f"mask (the network read {read} garment; its panels used inside the mask)"
                n = self.image_res ** 2
        else:
            mt = None
            logits, framed, n, box = self._frame_from_coverage(img, add)
            mask_from = "coverage"
            if self.min_confidence > 0 and n >= MIN_COVERAGE_PX:
                own = logits
                if pmap is not None:  # the network's own reading: the pose prior's panel log-odds taken off again
                    p = self.layout.n_panels
                    own = torch.cat([logits[:, :1], logits[:, 1:p + 1] - add(box)[0], logits[:, p + 1:]], 1)
                conf = float(garment_confidence(own, self.layout.n_panels)[0])
                if conf < self.min_confidence:
                    raise UnwarpError(f"no garment found in the image: the correspondence network reads {n} garment "
                                      f"pixels, at a mean confidence of {conf:.3f} (at least "
                                      f"{self.min_confidence:.3f} needed; a body alone reads so); is a {self.garment} "
                                      "in it? pass the garment's mask to skip this check")
            colour, weight, copied, pm, pbox = self._splat(img, logits, box, None)
        if n < MIN_COVERAGE_PX:
            raise UnwarpError(f"no garment found in the image: the correspondence network reads {n} garment pixels "
                              f"{'inside the mask' if m is not None else 'in the reading used'} (at least "
                              f"{MIN_COVERAGE_PX} needed)")
        if float(copied[0]) <= 0:
            raise UnwarpError("no garment found in the image: no pixel could be copied onto the pattern")
        if self.colour_ref is not None:
            ref_mask = mt if mt is not None else pm
            ref = self.colour_ref.predict_batch(img, ref_mask.float())
            ref = F.interpolate(ref.float().to(colour.device), size=colour.shape[-2:], mode="bilinear",
                                align_corners=False)
            gain = torch.ones(colour.shape[0], 3, device=colour.device)
            for _ in range(COLOUR_REF_ROUNDS):  # a few rounds: brightened colours clip at white
                gain = (gain * colour_gain(colour, weight, ref)).clamp(0.5, 2.0)  # the total within bounds too
                colour, weight = self._splat(img, logits, box, mt, gain, no_background=no_background)[:2]
            out = None
        if out is None:
            pbox = pbox.cpu()
            params = frame_params(pbox, self.prior_net.image_res) if self.prior_net is not None else None
            fn = partial(self._stage_complete, params=params)
            if self.completion == "fill":  # the ablation's fill loops on the host: never a graph
                out = fn(img, pm, pbox.to(self.device), colour, weight)
            else:
                out = self.graphs(("complete", params), fn, img, pm, pbox, colour, weight)
        if no_background:  # the reading handed on says what was splatted: garment inside the mask, each pixel at
            logits = logits.clone()  # its most likely panel; outside it, what the network read
            inside = F.grid_sample(mt.float()[:, None], crop_grid(box.float().to(self.device), hw, logits.shape[-1]),
                                   mode="nearest", padding_mode="zeros", align_corners=False)[:, 0] > 0.5
            logits[:, 0] = torch.where(inside, torch.full_like(logits[:, 0], -30.0), logits[:, 0])
        return dict(atlas=out[0], prior_atlas=out[1] if len(out) > 1 else None, colour=colour, weight=weight,
                    logits=logits, framed=framed, box=box, image_size=hw, mask_from=mask_from)

    def read(self, image, mask=None, pose=None, camera=None, pose_maps=None) -> DenseReading:
        """Every intermediate of one prediction (see :class:`DenseReading`); the arguments as :meth:`predict`'s."""
        r = self._run(image, mask, pose, camera, pose_maps)
        d = decode(r["logits"], self.lo, self.hi)
        corr = Correspondence2D(d["coverage"], d["panel"], d["uv"], d["shading"], d["confidence"],
                                r["box"].to(self.device), r["image_size"], r["logits"].clone())
        corr.framed = r["framed"].clone()  # kept for pictures (a copy: the graphs' buffers are reused)
        to_np = lambda t: t[0].permute(1, 2, 0).cpu().numpy()  # noqa: E731
        return DenseReading(to_uint8(to_np(r["atlas"])), to_uint8(to_np(r["colour"])), r["weight"][0, 0].cpu().numpy(),
                            corr, to_uint8(to_np(r["framed"])), r["mask_from"],
                            None if r["prior_atlas"] is None else self._prior_picture(r["prior_atlas"]))

    def _prior_picture(self, prior_atlas: torch.Tensor) -> np.ndarray:
        """(R, R, 3) uint8: the prior atlas as the completion takes it (its panels; the textures' grey off them)."""
        p = F.interpolate(prior_atlas.float(), size=(self.atlas_res,) * 2, mode="bilinear", align_corners=False)
        p = torch.where(self.atlas_mask, p, torch.full_like(p, ATLAS_BACKGROUND))
        return to_uint8(p[0].permute(1, 2, 0).cpu().numpy())

    def predict(self, image, mask=None, pose=None, camera=None, pose_maps=None) -> np.ndarray:
        """(R, R, 3) uint8 atlas of the garment in ``image``.

        Args:
            image: (H, W, 3) uint8 (or float in [0, 1]). mask: Optional (H, W) garment mask (read from the image
                otherwise). pose, camera: Optional known pose and camera (:class:`PosePrior`: this method's own drape
                of the pose). pose_maps: Optional known-pose maps of the caller's own instead (``{"uv": (H, W, 2)
                atlas UV, -1 off the garment, "coverage": (H, W), "normal": (H, W, 3) camera-frame unit normal}``,
                :func:`unwarp.posemaps.render_pose_maps` of a drape): no drape is made.
        """
        atlas = self._run(image, mask, pose, camera, pose_maps)["atlas"]
        return to_uint8(atlas[0].permute(1, 2, 0).cpu().numpy())

