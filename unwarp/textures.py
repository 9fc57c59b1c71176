"""Procedural fabric textures in atlas space (torch, batched, deterministic per seed), plus photo textures.

An atlas image is a float32 tensor ``(N, 3, R, R)`` in ``[0, 1]``; row 0 is the top. Pixel ``(row, col)`` has its
center at atlas UV ``u = (col + 0.5) / R``, ``v = 1 - (row + 0.5) / R`` and at atlas meters ``uv * atlas.side``, so a
pattern has the same physical size (cm of fabric) on every panel. Pixels outside the atlas mask are 0.5 grey.

Every texture is a pure function of ``(family, seed)`` and the sampler's configuration: its parameters and its
per-pixel noise come from ``numpy.random.default_rng([seed, stream])``, never from a shared generator, so a seed gives
the same texels whatever batch it sits in and on whichever device (up to float rounding). Edges are anti-aliased
analytically (box-filtered stripes, coverage ramps one texel wide), so fine patterns fade to their mean colour instead
of aliasing.

Families (:data:`FAMILIES`): solid, stripes, checks (gingham / buffalo / checkerboard / windowpane), plaid (tartan,
held out of training: :data:`HELD_OUT_FAMILY`), dots, twill (twill / herringbone / denim), heather, camo, gradient
(dip-dye), floral and placed_print (a graphic on the front or back panel over another fabric). With a
:class:`PhotoBank`, ``photo_tile`` (an all-over photo print) and ``photo_print`` (a placed photo) as well.

Example:
    >>> import patterns
    >>> from unwarp.textures import TextureSampler, texture_seed
    >>> s = TextureSampler(patterns.Atlas(patterns.load("tshirt")), 128)
    >>> s.sample([texture_seed("train", i) for i in range(4)]).shape
    torch.Size([4, 3, 128, 128])
"""

from __future__ import annotations

import math

import numpy as np
import torch
from PIL import Image

from .photos import IMAGE_SUFFIXES, PhotoBank, _graphic, _premultiplied  # noqa: F401 (re-exported)
from .seeds import SEED_RANGES, TextureError, seed_split, texture_seed  # noqa: F401 (re-exported)

ATLAS_BACKGROUND = 0.5  # the value of every atlas pixel off the panels (grey), in textures and predictions

FAMILIES: tuple[str, ...] = ("solid", "stripes", "checks", "plaid", "dots", "twill", "heather", "camo", "gradient",
                             "floral", "placed_print")
HELD_OUT_FAMILY = "plaid"  # never used for training; its own evaluation row
TRAIN_FAMILIES = tuple(f for f in FAMILIES if f != HELD_OUT_FAMILY)
PHOTO_FAMILIES: tuple[str, ...] = ("photo_tile", "photo_print")

_ALL = FAMILIES + PHOTO_FAMILIES
_BASE_FAMILIES = ("solid", "heather", "stripes", "twill", "checks", "dots", "camo", "gradient", "floral", "plaid")
_BASE_WEIGHTS = (8.0, 3.0, 1.5, 1.5, 0.8, 0.8, 0.6, 0.6, 0.5, 0.5)  # base fabric under a placed print
_STREAM_FAMILY, _STREAM_VARIATION, _STREAM_GRAIN = 0, 900, 901  # rng streams besides 1 + family index




# ------------------------------------------------------------------------------------------------------------- colours
def _rgb(*cs):
    return np.array(cs, float) / 255.0


_PALETTES = {
    "navy_white_red": _rgb((22, 34, 64), (240, 240, 234), (178, 34, 52), (150, 178, 210), (236, 228, 208),
                           (40, 62, 110)),
    "earth": _rgb((106, 110, 58), (118, 80, 50), (196, 164, 120), (158, 82, 46), (188, 180, 110), (52, 70, 46),
                  (200, 158, 62), (232, 220, 196)),
    "pastel": _rgb((244, 196, 196), (190, 228, 202), (204, 192, 230), (182, 210, 236), (250, 236, 172),
                   (250, 212, 184), (250, 248, 242)),
    "denim": _rgb((34, 50, 88), (70, 100, 148), (138, 164, 200), (24, 34, 58), (160, 180, 204), (236, 236, 232)),
    "mono": _rgb((22, 22, 24), (56, 56, 60), (124, 124, 128), (196, 196, 198), (244, 244, 242)),
    "bright": _rgb((216, 32, 42), (248, 128, 24), (246, 206, 34), (40, 166, 72), (32, 110, 214), (216, 40, 138),
                   (118, 52, 168), (0, 148, 148), (246, 246, 244), (24, 24, 28)),
}
_PALETTE_NAMES = tuple(_PALETTES)
_CAMO = {
    "woodland": _rgb((84, 94, 54), (118, 92, 58), (36, 36, 30), (160, 150, 108)),
    "desert": _rgb((204, 184, 144), (166, 136, 96), (120, 96, 66), (226, 212, 178)),
    "urban": _rgb((62, 62, 66), (122, 122, 126), (182, 182, 182), (32, 32, 34)),
    "forest": _rgb((44, 64, 40), (86, 108, 62), (138, 132, 86), (26, 32, 24)),
    "pink": _rgb((240, 172, 192), (202, 92, 132), (122, 42, 82), (250, 222, 230)),
    "navy": _rgb((40, 58, 98), (80, 110, 158), (150, 178, 210), (22, 30, 50)),
}


def _jitter(rng, c, amount=0.03):
    c = np.asarray(c, float) * (1.0 + rng.normal(0.0, amount, 3)) + rng.normal(0.0, amount / 2)
    return np.clip(c, 0.0, 1.0)


def _palette(rng):
    return _PALETTES[_PALETTE_NAMES[int(rng.integers(len(_PALETTE_NAMES)))]]


def _pick(rng, k, palette=None):
    """(k, 3) distinct colours of one palette (random if None), slightly jittered."""
    pal = _palette(rng) if palette is None else palette
    idx = rng.choice(len(pal), size=k, replace=k > len(pal))
    return np.stack([_jitter(rng, pal[i]) for i in idx])


def _contrast(rng, key):
    """A palette colour far from ``key`` (the farthest of 8 random candidates)."""
    cands = np.stack([_jitter(rng, _palette(rng)[int(rng.integers(5))]) for _ in range(8)])
    return cands[int(np.argmax(((cands - np.asarray(key)) ** 2).sum(1)))]


def _far(rng, a, min_d=0.3):
    """A jittered colour at least ``min_d`` (RGB distance) from ``a``: from a random palette if it has one."""
    pal = _palette(rng)
    ok = [c for c in pal if np.linalg.norm(c - a) >= min_d]
    return _jitter(rng, ok[int(rng.integers(len(ok)))]) if ok else _contrast(rng, a)


def _loguniform(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


# --------------------------------------------------------------------------------------------------------------- grids
class _Grid:
    """Per-(atlas, resolution, device) pixel coordinates [m], panel ids and per-pixel panel boxes."""

    def __init__(self, atlas, res: int, device: torch.device):
        ids = atlas.panel_id_image(res).astype(np.int64)
        side = float(atlas.side)
        self.res, self.side, self.pix, self.device = res, side, side / res, device
        c = (np.arange(res) + 0.5) / res
        f32 = dict(dtype=torch.float32, device=device)
        self.x = torch.as_tensor(np.broadcast_to(c[None, :] * side, (res, res)).copy(), **f32)
        self.y = torch.as_tensor(np.broadcast_to((1.0 - c)[:, None] * side, (res, res)).copy(), **f32)
        r = torch.arange(res, device=device)
        self.rows, self.cols = r[:, None].expand(res, res), r[None, :].expand(res, res)
        self.ids_np = ids
        self.ids = torch.as_tensor(ids, device=device)
        self.mask = self.ids >= 0
        self.names = [str(n) for n in atlas.pattern.panel_order]
        n = len(self.names)
        self.pixbox = np.full((n, 4), -1, np.int64)  # rmin, rmax, cmin, cmax
        self.area = np.zeros(n, np.int64)
        boxes = np.zeros((n + 1, 4))  # x0, y0, w, h [m]; last row for pixels outside every panel
        for i in range(n):
            rr, cc = np.nonzero(ids == i)
            if len(rr):
                self.pixbox[i] = rr.min(), rr.max(), cc.min(), cc.max()
                self.area[i] = len(rr)
                boxes[i] = (cc.min() * self.pix, side - (rr.max() + 1) * self.pix, (cc.max() + 1 - cc.min()) * self.pix,
                            (rr.max() + 1 - rr.min()) * self.pix)
        per_px = torch.as_tensor(boxes, **f32)[torch.where(self.mask, self.ids, n)]  # (R, R, 4)
        self.lx, self.ly = self.x - per_px[..., 0], self.y - per_px[..., 1]  # panel-local coordinates [m]
        self.pw, self.ph = per_px[..., 2].clamp_min(self.pix), per_px[..., 3].clamp_min(self.pix)
        low = [s.lower() for s in self.names]
        present = [i for i in range(n) if self.area[i] > 0]
        self.sleeves = [i for i in present if "sleeve" in low[i]]
        self.front = self._find(present, low, "front")
        self.back = self._find(present, low, "back") or self.front

    def integral(self, pid: int) -> np.ndarray:
        """(R+1, R+1) summed-area table of panel ``pid``'s texels (cached)."""
        cache = self.__dict__.setdefault("_integrals", {})
        if pid not in cache:
            sat = np.zeros((self.res + 1, self.res + 1), np.int64)
            sat[1:, 1:] = (self.ids_np == pid).cumsum(0).cumsum(1)
            cache[pid] = sat
        return cache[pid]

    def row_extent(self, pid: int) -> np.ndarray:
        """(R, 2) first and last column of panel ``pid`` in each row (-1, -1 where the row misses it; cached)."""
        cache = self.__dict__.setdefault("_extents", {})
        if pid not in cache:
            on = self.ids_np == pid
            any_ = on.any(1)
            ext = np.full((self.res, 2), -1, np.int64)
            ext[any_, 0] = on[any_].argmax(1)
            ext[any_, 1] = self.res - 1 - on[any_, ::-1].argmax(1)
            cache[pid] = ext
        return cache[pid]

    def _find(self, present, low, word):
        body = [i for i in present if word in low[i] and "sleeve" not in low[i]]
        anywhere = [i for i in present if word in low[i]]
        if body or anywhere:
            return body or anywhere
        return [max(present, key=lambda i: self.area[i])] if present else []


_GRIDS: dict = {}


def _grid(atlas, res: int, device: torch.device) -> _Grid:
    key = (id(atlas), int(res), str(device))
    hit = _GRIDS.get(key)
    if hit is not None and hit[0] is atlas:
        return hit[1]
    if len(_GRIDS) >= 16:
        _GRIDS.pop(next(iter(_GRIDS)))
    g = _Grid(atlas, int(res), device)
    _GRIDS[key] = (atlas, g)
    return g


# ------------------------------------------------------------------------------------------------------- torch helpers
def _band_cov(t, lo, hi, period, f):
    """Coverage of the periodic band ``[lo, hi) mod period`` at ``t``, box-filtered over a width ``f``."""
    w = hi - lo

    def integral(s):
        n = torch.floor(s / period)
        return n * w + (s - n * period - lo).clamp(0.0, w)

    return (integral(t + 0.5 * f) - integral(t - 0.5 * f)) / f


def _ramp(d, pix):
    """Anti-aliased coverage of a shape whose signed inside-distance is ``d`` [m]."""
    return (d / pix + 0.5).clamp(0.0, 1.0)


def _smoothstep(t):
    t = t.clamp(0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class _Painter:
    """Renders one texture: the grid plus helpers that draw per-texture random numbers from ``rng``."""

    def __init__(self, g: _Grid):
        self.g = g

    def col(self, c):
        return torch.as_tensor(np.asarray(c, np.float32), device=self.g.device).view(3, 1, 1)

    def fill(self, c):
        return self.col(c).expand(3, self.g.res, self.g.res).clone()

    def rot(self, deg):
        a = math.radians(deg)
        ca, sa = math.cos(a), math.sin(a)
        g = self.g
        return g.x * ca + g.y * sa, -g.x * sa + g.y * ca, g.pix * (abs(ca) + abs(sa))

    def lattice(self, rng, u, v):
        """Integer cell indices of (u, v) into a table of ``n`` cells drawn for exactly this range: (flat index, n)."""
        iu, iv = torch.floor(u), torch.floor(v)
        u0, v0 = int(iu.min().item()), int(iv.min().item())
        nu, nv = int(iu.max().item()) - u0 + 2, int(iv.max().item()) - v0 + 2
        return ((iv.long() - v0) * nu + (iu.long() - u0)), nu, nv, iu, iv

    def noise(self, rng, u, v):
        """Smooth value noise in [0, 1] on the integer lattice of (u, v)."""
        iu, iv = torch.floor(u), torch.floor(v)
        fu, fv = _smoothstep(u - iu), _smoothstep(v - iv)
        u0, v0 = int(iu.min().item()), int(iv.min().item())
        nu, nv = int(iu.max().item()) - u0 + 2, int(iv.max().item()) - v0 + 2
        table = torch.as_tensor(rng.random(nu * nv, dtype=np.float32), device=self.g.device)
        i = (iv.long() - v0) * nu + (iu.long() - u0)
        a, b, c, d = table[i], table[i + 1], table[i + nu], table[i + nu + 1]
        return torch.lerp(torch.lerp(a, b, fu), torch.lerp(c, d, fu), fv)

    def fbm(self, rng, cell, *, octaves=3, gain=0.5, stretch=1.0, angle=0.0):
        """Normalized (zero mean, unit std) multi-octave value noise; octaves finer than a texel are skipped."""
        u, v, _ = self.rot(angle)
        total, amp, c = 0.0, 1.0, cell
        for _ in range(octaves):
            if c < self.g.pix and not isinstance(total, float):
                break
            total = total + amp * self.noise(rng, u / (c * stretch) + rng.uniform(0, 100), v / c + rng.uniform(0, 100))
            amp, c = amp * gain, c * 0.5
        return (total - total.mean()) / total.std().clamp_min(1e-6)


# ------------------------------------------------------------------------------------------------------------ families
def _stripes(p: _Painter, rng, base=None):
    k = int(rng.integers(2, 5))
    cols = _pick(rng, k)
    r = rng.random()
    ang = 0.0 if r < 0.45 else 90.0 if r < 0.75 else float(rng.uniform(0.0, 180.0))
    w = _loguniform(rng, 0.005, 0.08)
    seq = [int(i) for i in rng.permutation(k)]
    for _ in range(int(rng.integers(0, k + 1))):
        seq.append(int((seq[-1] + rng.integers(1, k)) % k))
    while len(seq) > 2 and seq[-1] == seq[0]:
        seq.pop()
    uneven = rng.random() < 0.5
    widths = w * (rng.uniform(0.3, 2.5, len(seq)) if uneven else np.ones(len(seq)))
    widths = np.maximum(widths, 0.003)
    bounds = np.concatenate([[0.0], np.cumsum(widths)])
    period = float(bounds[-1])
    _, t, f = p.rot(ang)
    t = t + rng.uniform(0.0, period)
    out = 0.0
    for i, ci in enumerate(seq):
        out = out + _band_cov(t, float(bounds[i]), float(bounds[i + 1]), period, f) * p.col(cols[ci])
    return out, cols[seq[int(np.argmax(widths))]]


def _checks(p: _Painter, rng, base=None):
    s = _loguniform(rng, 0.005, 0.06)
    r = rng.random()
    ang = 0.0 if r < 0.8 else 45.0 if r < 0.9 else float(rng.uniform(0.0, 90.0))
    a, b = _pick(rng, 2)
    style = rng.choice(["gingham", "buffalo", "checker", "windowpane"], p=[0.45, 0.15, 0.25, 0.15])
    if style == "gingham" and rng.random() < 0.7:
        b = _jitter(rng, (0.95, 0.95, 0.93), 0.015)  # gingham: a colour on white
    if style == "buffalo":
        b = _jitter(rng, (0.1, 0.1, 0.11), 0.05)
    u, v, f = p.rot(ang)
    u, v = u + rng.uniform(0, 2 * s), v + rng.uniform(0, 2 * s)
    A, B = p.col(a), p.col(b)
    if style == "windowpane":
        period, lw = s * rng.uniform(3.0, 6.0), rng.uniform(0.0015, 0.004)
        h, w = _band_cov(u, 0.0, lw, period, f), _band_cov(v, 0.0, lw, period, f)
        return B + (A - B) * (h + w - h * w), b
    h, w = _band_cov(u, 0.0, s, 2 * s, f), _band_cov(v, 0.0, s, 2 * s, f)
    if style == "checker":
        return B + (A - B) * (h + w - 2 * h * w), b
    return B + (A - B) * (0.5 * (h + w)), b  # gingham / buffalo: overlaps of the two stripe sets mix


def _plaid(p: _Painter, rng, base=None):
    base_c = _pick(rng, 1)[0]
    n = int(rng.integers(2, 4))
    cols = _pick(rng, n + 1)
    cols = cols[[int(np.argmax(((cols - base_c) ** 2).sum(1)))] + [i for i in range(n + 1)]][:n]
    sett = _loguniform(rng, 0.05, 0.2)
    sets = []
    for j in range(n):
        period = sett / int(rng.choice([1, 1, 2, 3]))
        width = period * rng.uniform(0.04, 0.35) if j else period * rng.uniform(0.25, 0.5)
        sets.append((period, width, rng.uniform(0, period), cols[j], rng.uniform(0.55, 1.0)))
    ang = 0.0 if rng.random() < 0.85 else 45.0
    u, v, f = p.rot(ang)

    def weave(t):
        out = p.fill(base_c)
        for period, width, off, c, alpha in sets:
            cov = _band_cov(t + off, 0.0, width, period, f) * alpha
            out = out + (p.col(c) - out) * cov
        return out

    warp, weft = weave(u), weave(v)
    tw = _band_cov(u + v, 0.0, 0.0015, 0.003, f * 1.4)  # 2/2 twill: warp and weft show in fine diagonals
    return weft + (warp - weft) * tw, base_c


def _dots(p: _Painter, rng, base=None):
    bg, dot, dot2 = _pick(rng, 3)
    if rng.random() < 0.4:
        bg = _jitter(rng, (0.95, 0.95, 0.93) if rng.random() < 0.5 else (0.1, 0.1, 0.12), 0.02)
    r = _loguniform(rng, 0.003, 0.03)
    sp = r * rng.uniform(2.4, 5.0)
    layout = rng.choice(["regular", "halfdrop", "jitter"], p=[0.35, 0.35, 0.3])
    two = rng.random() < 0.2
    g = p.g
    ang = 0.0 if rng.random() < 0.8 else float(rng.uniform(0, 90))
    u, v, _ = p.rot(ang)
    u, v = u / sp + rng.uniform(0, 1), v / sp + rng.uniform(0, 1)
    if layout == "halfdrop":
        u = u + 0.5 * torch.remainder(torch.floor(v), 2.0)
    idx, nu, nv, iu, iv = p.lattice(rng, u, v)
    fu, fv = u - iu - 0.5, v - iv - 0.5
    if layout == "jitter":
        amp = max(0.5 - r / sp - 0.02, 0.0)
        jit = torch.as_tensor(rng.uniform(-amp, amp, (nu * nv, 2)).astype(np.float32), device=g.device)[idx]
        fu, fv = fu - jit[..., 0], fv - jit[..., 1]
    cov = _ramp(r - torch.sqrt(fu * fu + fv * fv) * sp, g.pix)
    B = p.col(bg)
    if two:  # two dot colours: confetti for big dots, alternating for small ones
        if r > 0.012:
            which = torch.as_tensor(rng.random(nu * nv) < 0.5, device=g.device)[idx]
        else:
            which = torch.remainder(iu + iv, 2.0) < 0.5
        D = torch.where(which, p.col(dot), p.col(dot2))
    else:
        D = p.col(dot)
    return B + (D - B) * cov, bg


def _twill(p: _Painter, rng, base=None):
    kind = rng.choice(["twill", "herringbone", "denim"], p=[0.35, 0.4, 0.25])
    if kind == "denim":
        dark = _jitter(rng, _PALETTES["denim"][int(rng.choice([0, 1, 3]))])
        light = np.clip(0.55 * dark + 0.45 * _jitter(rng, (0.92, 0.92, 0.9)), 0, 1)
    else:
        pal = _PALETTES[str(rng.choice(["earth", "mono", "navy_white_red", "denim"]))]
        dark = _pick(rng, 1, pal)[0]
        light = np.clip(dark * rng.uniform(1.25, 1.7) + 0.04, 0, 1)
    period = _loguniform(rng, 0.002, 0.01)
    slope = math.tan(math.radians(float(rng.choice([45.0, 63.0])))) * (1 if rng.random() < 0.5 else -1)
    g = p.g
    if kind == "herringbone":
        band = rng.uniform(0.008, 0.03)
        q_off = rng.uniform(0, 1)
        q = torch.remainder(g.x / (2 * band) + q_off, 1.0)
        tri = band * (1.0 - 2.0 * (q - 0.5).abs()) * 2.0  # zig-zag, slope +-1
        t = g.y + slope * tri + (q >= 0.5).float() * (0.5 * period)  # broken twill: half a rib at each band edge
    else:
        t = g.y + slope * g.x
    spread = g.pix * (1.0 + abs(slope))
    x = math.pi * spread / period
    atten = max(math.sin(x) / x, 0.0) if x > 1e-6 else 1.0  # box filter of a cosine over a texel
    rib = 0.5 + 0.5 * atten * torch.cos(2 * math.pi * t / period)
    out = p.col(dark) + (p.col(light) - p.col(dark)) * rib
    if kind == "herringbone":  # the two rib directions catch the light differently
        shade = 2.0 * _band_cov(g.x / (2 * band) + float(q_off), 0.0, 0.5, 1.0, g.pix / (2 * band)) - 1.0
        out = out * (1.0 + rng.uniform(0.03, 0.07) * shade)
    if kind == "denim" or rng.random() < 0.4:  # slubs: streaks along the warp (vertical)
        slub = p.fbm(rng, rng.uniform(0.003, 0.008), octaves=2, stretch=1 / rng.uniform(4, 10), angle=0.0)
        out = out * (1.0 + rng.uniform(0.03, 0.08) * slub.clamp(-2.5, 2.5))
    return out, 0.5 * (dark + light)


def _heather(p: _Painter, rng, base=None):
    if rng.random() < 0.35:
        greys = _PALETTES["mono"]
        i = int(rng.integers(1, 4))
        a, b = _jitter(rng, greys[i], 0.02), _jitter(rng, greys[i + 1] if rng.random() < 0.5 else greys[i - 1], 0.02)
        b = 0.5 * (a + b)
    else:
        a = _pick(rng, 1)[0]
        b = np.clip(a * rng.uniform(0.65, 0.85), 0, 1) if rng.random() < 0.5 else np.clip(
            a + (1 - a) * rng.uniform(0.2, 0.4), 0, 1)
    ang = 0.0 if rng.random() < 0.85 else 90.0  # knit courses run across the panel
    fine = p.fbm(rng, rng.uniform(0.003, 0.008), octaves=3, gain=0.6, stretch=rng.uniform(1.5, 4.0), angle=ang)
    cloud = p.fbm(rng, rng.uniform(0.03, 0.08), octaves=2, angle=ang)
    n = fine + rng.uniform(0.2, 0.5) * cloud
    m = torch.sigmoid(rng.uniform(1.0, 2.0) * n)
    return p.col(a) + (p.col(b) - p.col(a)) * m, 0.5 * (a + b)


def _camo(p: _Painter, rng, base=None):
    if rng.random() < 0.8:
        pal = _CAMO[list(_CAMO)[int(rng.integers(len(_CAMO)))]]
    else:
        pal = _palette(rng)
    k = int(rng.integers(3, 5))
    cols = _pick(rng, k, pal)
    scale = rng.uniform(0.05, 0.2)
    stretch = rng.uniform(1.0, 2.0)
    ang = float(rng.uniform(0, 180))
    out = p.fill(cols[0])
    for j in range(1, k):
        n = p.fbm(rng, scale, octaves=3, gain=0.5, stretch=stretch, angle=ang)
        thr = rng.uniform(0.1, 0.6)
        soft = 1.5 * p.g.pix / scale  # one texel of the noise's typical slope
        cov = (((n - thr) / soft) + 0.5).clamp(0, 1)
        out = out + (p.col(cols[j]) - out) * cov
    return out, cols[0]


def _gradient(p: _Painter, rng, base=None):
    a = _pick(rng, 1)[0]
    if rng.random() < 0.4:  # dip-dye from white
        a = _jitter(rng, (0.95, 0.95, 0.93), 0.015)
    b = _far(rng, a)
    g = p.g
    ang = 0.0 if rng.random() < 0.6 else float(rng.uniform(-40, 40))
    ca, sa = math.cos(math.radians(ang)), math.sin(math.radians(ang))
    t = (g.ly * ca + (g.lx - 0.5 * g.pw) * sa) / g.ph  # height in the panel, 0 at the bottom of its box
    if rng.random() < 0.5:  # wavy dye line
        lam = rng.uniform(0.05, 0.2)
        t = t + rng.uniform(0.005, 0.03) * torch.sin(2 * math.pi * g.lx / lam + rng.uniform(0, 6.3)) / g.ph
    t = t + 0.006 * p.fbm(rng, 0.04, octaves=2) / g.ph * rng.uniform(0.3, 1.0)  # dye bleeding
    center, width = rng.uniform(0.2, 0.8), rng.uniform(0.05, 0.6)
    m = _smoothstep((t - center) / width + 0.5)
    return p.col(b) + (p.col(a) - p.col(b)) * m, 0.5 * (a + b)


def _flower_layer(p: _Painter, rng, out, size, petal_cols, center_col, leaf_col, density):
    g = p.g
    leaves = leaf_col is not None
    cell = size * (rng.uniform(1.5, 2.2) if leaves else rng.uniform(1.15, 2.0))
    ang = float(rng.uniform(0, 180))
    u, v, _ = p.rot(ang)
    u, v = u / cell + rng.uniform(0, 1), v / cell + rng.uniform(0, 1)
    u = u + 0.5 * torch.remainder(torch.floor(v), 2.0)
    idx, nu, nv, iu, iv = p.lattice(rng, u, v)
    m = nu * nv
    rad = size / 2 * rng.uniform(0.6, 1.0, m)
    reach = rad * (1.35 if leaves else 1.0) / cell
    amp = np.maximum(0.5 - reach - 0.01, 0.0)
    prm = np.stack([rad, rng.uniform(-1, 1, m) * amp, rng.uniform(-1, 1, m) * amp, rng.uniform(0, 2 * np.pi, m),
                    rng.integers(0, len(petal_cols), m), rng.random(m) < density, rng.uniform(0, 2 * np.pi, m),
                    rng.uniform(2.0, 2.8, m)], 1)
    prm = torch.as_tensor(prm.astype(np.float32), device=g.device)[idx]  # (R, R, 8)
    R = prm[..., 0]
    dx, dy = (u - iu - 0.5 - prm[..., 1]) * cell, (v - iv - 0.5 - prm[..., 2]) * cell
    on = prm[..., 5]
    if leaves:
        L = p.col(leaf_col)
        for k in (6, 7):
            psi = prm[..., 6] + (prm[..., 7] if k == 7 else 0.0)
            c, s = torch.cos(psi), torch.sin(psi)
            qx, qy = dx - 0.85 * R * c, dy - 0.85 * R * s
            a, b = 0.5 * R, 0.2 * R
            d = torch.sqrt(((qx * c + qy * s) / a) ** 2 + ((-qx * s + qy * c) / b) ** 2)
            out = out + (L - out) * (_ramp((1.0 - d) * b, g.pix) * on)
    r = torch.sqrt(dx * dx + dy * dy)
    th = torch.atan2(dy, dx)
    k = float(rng.choice([5, 5, 6, 8, 4]))
    c0, pw = rng.uniform(0.2, 0.5), rng.uniform(0.5, 1.5)
    edge = R * (c0 + (1 - c0) * torch.cos(0.5 * k * (th - prm[..., 3])).abs() ** pw)
    pc = torch.as_tensor(np.asarray(petal_cols, np.float32), device=g.device)[prm[..., 4].long()].permute(2, 0, 1)
    pc = pc * (0.78 + 0.22 * (r / R.clamp_min(1e-6)).clamp(0, 1))  # petals darker toward the heart
    out = out + (pc - out) * (_ramp(edge - r, g.pix) * on)
    out = out + (p.col(center_col) - out) * (_ramp(0.22 * R - r, g.pix) * on)
    return out


def _floral(p: _Painter, rng, base=None):
    pal = _palette(rng)
    cols = _pick(rng, 5, pal)
    bg = cols[0]
    if rng.random() < 0.4:
        bg = _jitter(rng, [(0.95, 0.94, 0.9), (0.1, 0.1, 0.14), (0.12, 0.16, 0.3)][int(rng.integers(3))], 0.02)
    leaf = _jitter(rng, [(0.24, 0.42, 0.2), (0.36, 0.52, 0.3), (0.18, 0.3, 0.2)][int(rng.integers(3))]) \
        if rng.random() < 0.6 else None
    out = p.fill(bg)
    size = rng.uniform(0.01, 0.06)
    if rng.random() < 0.5:  # small filler flowers under the main ones
        out = _flower_layer(p, rng, out, max(size * 0.45, 0.008), cols[3:5], cols[1], None, rng.uniform(0.4, 0.9))
    out = _flower_layer(p, rng, out, size, cols[1:4], cols[4], leaf, rng.uniform(0.55, 1.0))
    return out, bg


def _solid(p: _Painter, rng, base=None):
    c = _pick(rng, 1)[0]
    return p.fill(c), c


_RENDER = {"solid": _solid, "stripes": _stripes, "checks": _checks, "plaid": _plaid, "dots": _dots, "twill": _twill,
           "heather": _heather, "camo": _camo, "gradient": _gradient, "floral": _floral}




# ------------------------------------------------------------------------------------------------------------- sampler
class TextureSampler:
    """Random fabric textures in an atlas's space.

    Args:
        atlas: The :class:`patterns.Atlas` whose layout the textures follow.
        res: Atlas image side in pixels.
        device: Torch device of the textures.
        families: Families :meth:`sample` chooses from (uniformly); the base fabric under a placed print and the
            fabric of contrasting sleeves also come from these (so a held-out family never leaks into training).
        photos: A :class:`PhotoBank` for photo textures (and photos as placed prints).
        photo_split: The bank split photos come from ("train", "val", "test").
        p_photo: Probability that :meth:`sample` gives a photo texture ("photo_tile" or "photo_print").
        p_panel_variation: Probability of contrasting sleeves or a contrasting hem/cuff band.
    """

    def __init__(self, atlas, res: int = 256, *, device="cpu", families=TRAIN_FAMILIES, photos: PhotoBank | None = None,
                 photo_split: str = "train", p_photo: float = 0.0, p_panel_variation: float = 0.3):
        self.atlas = atlas
        self.res = int(res)
        if self.res < 8:
            raise TextureError(f"texture resolution {res}: too small (at least 8)")
        self.device = torch.device(device)
        self.families = tuple(str(f) for f in families)
        if not self.families:
            raise TextureError("texture families: none given")
        for f in self.families:
            if f not in _ALL:
                raise TextureError(f"texture family '{f}': unknown (expected one of {', '.join(_ALL)})")
        if photo_split not in SEED_RANGES:
            raise TextureError(f"split '{photo_split}': unknown (expected one of {', '.join(SEED_RANGES)})")
        if not 0.0 <= p_photo <= 1.0 or not 0.0 <= p_panel_variation <= 1.0:
            raise TextureError(f"texture probabilities p_photo={p_photo}, p_panel_variation={p_panel_variation}: "
                               "must lie in [0, 1]")
        self.photos, self.photo_split = photos, photo_split
        self.p_photo, self.p_panel_variation = float(p_photo), float(p_panel_variation)
        self._photo_files = photos.files(photo_split) if photos is not None else []
        needs_photos = p_photo > 0 or any(f in PHOTO_FAMILIES for f in self.families)
        if needs_photos and not self._photo_files:
            where = f"folder {photos.root}: no '{photo_split}' photos" if photos is not None else "no PhotoBank given"
            raise TextureError(f"photo textures requested but {where}")
        bases = [(f, w) for f, w in zip(_BASE_FAMILIES, _BASE_WEIGHTS, strict=True) if f in self.families]
        if not bases:
            bases = [("solid", 1.0)]
        self._bases = [f for f, _ in bases]
        self._base_p = np.array([w for _, w in bases]) / sum(w for _, w in bases)
        self._g = _grid(atlas, self.res, self.device)

    @property
    def mask(self) -> torch.Tensor:
        """(R, R) bool on the sampler's device: texels covered by fabric."""
        return self._g.mask

    # ------------------------------------------------------------------ plans
    def family_of(self, seed: int) -> str:
        """The family :meth:`sample` renders for ``seed``."""
        rng = np.random.default_rng([int(seed), _STREAM_FAMILY])
        u, i, k = rng.random(), int(rng.integers(len(self.families))), rng.random()
        if self._photo_files and u < self.p_photo:
            return "photo_tile" if k < 0.6 else "photo_print"
        return self.families[i]

    def variation_of(self, seed: int, family: str | None = None) -> str | None:
        """The panel variation of ``seed``'s texture of ``family`` (default :meth:`family_of`): "sleeves", "band" or
        None."""
        family = self.family_of(seed) if family is None else family
        rng = np.random.default_rng([int(seed), _STREAM_VARIATION, _ALL.index(family)])
        u, k = rng.random(), rng.random()
        if u >= self.p_panel_variation:
            return None
        return "sleeves" if self._g.sleeves and k < 0.5 else "band"

    # ------------------------------------------------------------------ public rendering
    def sample(self, seeds) -> torch.Tensor:
        """(N, 3, R, R) textures; seed s gets family :meth:`family_of` (s)."""
        seeds = _seed_list(seeds)
        return self._stack([self._one(self.family_of(s), s) for s in seeds])

    def render(self, family: str, seeds) -> torch.Tensor:
        """(N, 3, R, R) textures of one family (any of :data:`FAMILIES`; the photo families need photos)."""
        if family not in _ALL:
            raise TextureError(f"texture family '{family}': unknown (expected one of {', '.join(_ALL)})")
        if family in PHOTO_FAMILIES and not self._photo_files:
            raise TextureError(f"texture family '{family}': needs a PhotoBank with '{self.photo_split}' photos")
        return self._stack([self._one(family, s) for s in _seed_list(seeds)])

    def _stack(self, imgs):
        if not imgs:
            return torch.zeros((0, 3, self.res, self.res), device=self.device)
        return torch.stack(imgs)

    # ------------------------------------------------------------------ internals
    def _one(self, family: str, seed: int) -> torch.Tensor:
        p = _Painter(self._g)
        rng = np.random.default_rng([seed, 1 + _ALL.index(family)])
        img, key = self._family(p, family, rng, seed)
        var = self.variation_of(seed, family)
        if var is not None:
            img = self._variation(p, img, key, var, np.random.default_rng([seed, _STREAM_VARIATION + 1,
                                                                            _ALL.index(family)]))
        grng = np.random.default_rng([seed, _STREAM_GRAIN])
        amp = grng.uniform(0.0, 0.035) * (0.4 if family.startswith("photo") else 1.0)
        if amp > 0.004:  # weave grain: faint texel-scale noise
            n = p.noise(grng, p.g.x / (p.g.pix * 0.9), p.g.y / (p.g.pix * 0.9)) - 0.5
            img = img * (1.0 + 2.0 * amp * n)
        img = img.clamp(0.0, 1.0)
        return torch.where(self._g.mask, img, torch.full_like(img, ATLAS_BACKGROUND)).float()

    def _family(self, p, family, rng, seed):
        if family in _RENDER:
            return _RENDER[family](p, rng)
        if family == "photo_tile":
            return self._photo_tile(p, rng)
        # placed prints: a graphic (or photo) over a base fabric
        base_f = str(rng.choice(self._bases, p=self._base_p))
        img, key = _RENDER[base_f](p, np.random.default_rng([seed, 500 + _ALL.index(base_f)]))
        photo = None
        if family == "photo_print" or (self._photo_files and rng.random() < 0.3):
            photo = self.photos.load(self._photo_files[int(rng.integers(len(self._photo_files)))])
        cols = np.concatenate([_contrast(rng, key)[None], _pick(rng, 2)])
        im = _graphic(rng, cols, photo, "photo" if family == "photo_print" else None)
        return self._place(p, img, rng, im), key

    def _photo_tile(self, p, rng):
        g = p.g
        arr = self.photos.load(self._photo_files[int(rng.integers(len(self._photo_files)))])
        tile = rng.uniform(0.08, 0.4)
        tw = max(2, int(round(tile / g.pix)))
        th = max(2, int(round(tw * arr.shape[0] / arr.shape[1])))
        im = Image.fromarray(arr).resize((tw, th), Image.LANCZOS)
        if rng.random() < 0.5:
            im = im.transpose(Image.FLIP_LEFT_RIGHT)
        t = torch.as_tensor(np.asarray(im, np.float32) / 255.0, device=g.device).permute(2, 0, 1)
        mirror = rng.random() < 0.3
        rr, cc = g.rows + int(rng.integers(th)), g.cols + int(rng.integers(tw))
        if mirror:  # reflect every other tile: seamless
            rr, cc = torch.remainder(rr, 2 * th), torch.remainder(cc, 2 * tw)
            rr, cc = torch.where(rr < th, rr, 2 * th - 1 - rr), torch.where(cc < tw, cc, 2 * tw - 1 - cc)
        else:
            rr, cc = torch.remainder(rr, th), torch.remainder(cc, tw)
        return t[:, rr, cc], t.mean((1, 2)).cpu().numpy()

    def _place(self, p, img, rng, im):
        """Composite PIL graphic ``im`` onto the front (70%) or back panel at 10-35 cm wide."""
        g = p.g
        panels = g.front if rng.random() < 0.7 else g.back
        if not panels:
            return img
        pid = panels[int(rng.integers(len(panels)))]
        r0, r1, c0, c1 = (int(v) for v in g.pixbox[pid])
        ph, pw = r1 - r0 + 1, c1 - c0 + 1
        aspect = im.size[1] / im.size[0]
        w = rng.uniform(0.18 if im.info.get("kind") == "text" else 0.10, 0.35) / g.pix  # text: legible sizes
        w = min(w, 0.7 * pw, 0.6 * ph / aspect)
        integral = g.integral(pid)
        margin = int(round(0.012 / g.pix))
        best = None
        extent = g.row_extent(pid)
        for attempt in range(36):  # random positions (shrinking every 12 tries) until the print lies on the panel
            if attempt and attempt % 12 == 0:
                w *= 0.8
            w_px, h_px = max(2, int(round(w))), max(2, int(round(w * aspect)))
            top_lo, top_hi = r0 + int(0.2 * ph), r1 + 1 - int(0.05 * ph) - h_px  # below the neckline, above the hem
            lo = min(top_lo, max(top_hi, r0))
            top = lo + int(round((max(top_lo, top_hi) - lo) * rng.random() ** 1.5))  # chest / hip rather than hem
            free = pw - w_px
            lo_c, hi_c = extent[min(top + h_px // 2, r1)]  # the panel's width at the print's height
            if rng.random() < 0.65 and lo_c >= 0:  # centered across the panel
                left = (lo_c + hi_c + 1 - w_px) // 2 + int(round(rng.normal(0, 0.08) * max(hi_c + 1 - lo_c - w_px, 0)))
            else:
                left = c0 + int(rng.integers(0, max(free, 0) + 1))
            top = int(np.clip(top, r0, max(r0, r1 + 1 - h_px)))
            left = int(np.clip(left, c0, max(c0, c1 + 1 - w_px)))
            t0, l0 = max(top - margin, 0), max(left - margin, 0)  # the print and a margin around it on the panel
            b, r = min(top + h_px + margin, g.res), min(left + w_px + margin, g.res)
            cover = (integral[b, r] - integral[t0, r] - integral[b, l0] + integral[t0, l0]) / (
                (h_px + 2 * margin) * (w_px + 2 * margin))
            if best is None or cover > best[0] + 1e-9:
                best = (cover, w_px, h_px, top, left)
            if cover >= 0.99:
                break
        _, w_px, h_px, top, left = best
        pm = torch.as_tensor(_premultiplied(im, w_px, h_px), device=g.device)
        R = g.res
        rs, cs = slice(max(top, 0), min(top + h_px, R)), slice(max(left, 0), min(left + w_px, R))
        pm = pm[rs.start - top:rs.stop - top, cs.start - left:cs.stop - left]
        inside = (g.ids[rs, cs] == pid).float()
        a = pm[..., 3] * inside
        region = img[:, rs, cs]
        img = img.clone()
        img[:, rs, cs] = region * (1 - a) + pm[..., :3].permute(2, 0, 1) * inside
        return img

    def _variation(self, p, img, key, kind, rng):
        g = p.g
        col = _contrast(rng, key)
        if kind == "sleeves":
            region = torch.zeros_like(g.mask)
            for i in g.sleeves:
                region |= g.ids == i
            if rng.random() < 0.35:
                f = str(rng.choice(self._bases))
                other, _ = _RENDER[f](p, np.random.default_rng([int(rng.integers(2 ** 62)), 700]))
                if f == "solid":
                    other = p.fill(col)
            else:
                other = p.fill(col)
        else:
            h = rng.uniform(0.015, 0.04)
            region = g.mask & (g.ly < h)
            other = p.fill(col)
            if rng.random() < 0.6:  # knit rib: fine vertical ribs
                period = rng.uniform(0.003, 0.006)
                x = math.pi * g.pix / period
                atten = max(math.sin(x) / x, 0.0)
                other = other * (0.93 + 0.07 * atten * torch.cos(2 * math.pi * g.x / period))
        return torch.where(region, other, img)


def _seed_list(seeds) -> list[int]:
    if torch.is_tensor(seeds):
        seeds = seeds.reshape(-1).tolist()
    elif isinstance(seeds, int | np.integer):
        seeds = [seeds]
    return [int(s) for s in seeds]
