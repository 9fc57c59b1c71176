"""Photos and print graphics for textures: the photo bank (split by source file) and the placed-print graphics
(shapes, stars, text, badges, cropped photos), drawn with PIL.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from patterns.io_utils import atomic_write

from .seeds import SEED_RANGES, TextureError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
_SKIMAGE_IMAGES = {"astronaut": "astronaut.png", "coffee": "coffee.png", "chelsea": "chelsea.png",
                   "rocket": "rocket.jpg", "immunohistochemistry": "ihc.png",
                   "hubble_deep_field": "hubble_deep_field.jpg",
                   "retina": "retina.jpg", "camera": "camera.png", "coins": "coins.png", "moon": "moon.png",
                   "page": "page.png", "text": "text.png", "horse": "horse.png", "brick": "brick.png",
                   "grass": "grass.png", "gravel": "gravel.png", "logo": "logo.png", "color": "color.png",
                   "motorcycle": "motorcycle_left.png"}
_WORDS = ("SPORT", "NEW YORK", "1987", "ATHLETIC", "OCEAN", "SUMMER", "WILD", "CLUB", "TEAM", "CALIFORNIA", "TOKYO",
          "SURF", "VINTAGE", "NO. 7", "AUTHENTIC", "EST. 1994", "BROOKLYN", "GOOD VIBES", "PARIS", "MOUNTAIN",
          "UNIVERSITY", "LEGEND", "RETRO", "SUNSET", "DREAM", "ORIGINAL", "BERLIN", "84")


# ------------------------------------------------------------------------------------------------------ graphics (PIL)
def _font(size):
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # Pillow without FreeType: the small bitmap font
        return ImageFont.load_default()


def _graphic(rng, cols, photo=None, kind=None):
    """A print graphic as a PIL RGBA image about 600 px wide: concentric shapes, a star, text, a striped badge or
    (``photo`` given) a cropped photo; ``kind`` forces one."""
    S = 600
    if kind is None:
        kinds = ["concentric", "star", "text", "badge"] + (["photo"] * 2 if photo is not None else [])
        kind = kinds[int(rng.integers(len(kinds)))]
    c255 = [tuple(int(v) for v in np.round(c * 255)) + (255,) for c in cols]
    if kind == "photo":
        h, w = photo.shape[:2]
        aspect = rng.uniform(0.6, 1.6)
        cw = min(w, int(h * aspect)) if rng.random() < 0.7 else w
        ch = min(h, int(cw / aspect)) if cw < w else h
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        im = Image.fromarray(np.ascontiguousarray(photo[y0:y0 + ch, x0:x0 + cw])).convert("RGBA")
        im = im.resize((S, max(2, int(round(S * ch / cw)))), Image.LANCZOS)
        shape = rng.choice(["rect", "ellipse", "round"], p=[0.55, 0.3, 0.15])
        mask = Image.new("L", im.size, 0)
        md = ImageDraw.Draw(mask)
        box = (0, 0, im.size[0] - 1, im.size[1] - 1)
        if shape == "ellipse":
            md.ellipse(box, fill=255)
        elif shape == "round":
            md.rounded_rectangle(box, radius=int(0.12 * S), fill=255)
        else:
            md.rectangle(box, fill=255)
        if rng.random() < 0.35:  # a border
            bw = int(S * rng.uniform(0.02, 0.05))
            frame = Image.new("RGBA", im.size, c255[0])
            inner = Image.new("L", im.size, 0)
            ImageDraw.Draw(inner).rectangle((bw, bw, im.size[0] - 1 - bw, im.size[1] - 1 - bw), fill=255)
            if shape == "ellipse":
                inner = Image.new("L", im.size, 0)
                ImageDraw.Draw(inner).ellipse((bw, bw, im.size[0] - 1 - bw, im.size[1] - 1 - bw), fill=255)
            im = Image.composite(im, frame, inner)
        im.putalpha(mask)
    elif kind == "text":
        lines = [str(rng.choice(_WORDS))] + ([str(rng.choice(_WORDS))] if rng.random() < 0.5 else [])
        size = 140
        im = Image.new("RGBA", (S * 3, int(size * 2.8)), (0, 0, 0, 0))
        d = ImageDraw.Draw(im)
        stroke = int(size * rng.uniform(0.03, 0.08))
        outline = c255[1] if rng.random() < 0.4 else c255[0]
        d.text((20, 10), lines[0], font=_font(size), fill=c255[0], stroke_width=stroke, stroke_fill=outline)
        yb = 10 + int(size * 1.15)
        if len(lines) > 1:
            d.text((24, yb), lines[1], font=_font(int(size * 0.55)), fill=c255[2], stroke_width=stroke // 2,
                   stroke_fill=c255[2])
        elif rng.random() < 0.5:
            d.rectangle((20, yb + 8, 20 + int(d.textlength(lines[0], font=_font(size))), yb + 8 + size // 8),
                        fill=c255[2])
        bbox = im.getbbox() or (0, 0, 2, 2)
        im = im.crop(bbox)
    else:
        im = Image.new("RGBA", (S, S), (0, 0, 0, 0))
        d = ImageDraw.Draw(im)
        c = S / 2
        if kind == "concentric":
            n = int(rng.integers(2, 7))
            sides = int(rng.choice([0, 0, 3, 4, 5, 6, 8]))
            rot = float(rng.uniform(0, 360))
            gaps = rng.random() < 0.3
            for i in range(n):
                rr = c * (1 - i / n) - 1
                col = (0, 0, 0, 0) if gaps and i % 2 else c255[i % 3]
                if sides == 0:
                    d.ellipse((c - rr, c - rr, c + rr, c + rr), fill=col)
                else:
                    d.regular_polygon((c, c, rr), sides, rotation=rot, fill=col)
        elif kind == "star":
            pts = int(rng.integers(5, 9))
            ratio = rng.uniform(0.38, 0.6)
            if rng.random() < 0.5:
                d.ellipse((0, 0, S - 1, S - 1), fill=c255[1])
                outer = c * 0.8
            else:
                outer = c - 1
            a0 = -math.pi / 2
            poly = [(c + (outer if j % 2 == 0 else outer * ratio) * math.cos(a0 + j * math.pi / pts),
                     c + (outer if j % 2 == 0 else outer * ratio) * math.sin(a0 + j * math.pi / pts))
                    for j in range(2 * pts)]
            d.polygon(poly, fill=c255[0])
        else:  # badge: a sunset disc of horizontal stripes
            n = int(rng.integers(3, 6))
            disc = Image.new("RGBA", (S, S), (0, 0, 0, 0))
            dd = ImageDraw.Draw(disc)
            edges = np.sort(rng.uniform(0.15, 0.95, n - 1)) * S
            edges = np.concatenate([[0], edges, [S]])
            for i in range(n):
                dd.rectangle((0, edges[i], S, edges[i + 1]), fill=c255[i % len(c255)])
            mask = Image.new("L", (S, S), 0)
            ImageDraw.Draw(mask).ellipse((0, 0, S - 1, S - 1), fill=255)
            im.paste(disc, (0, 0), mask)
    im.info["kind"] = kind
    return im


def _premultiplied(im, w_px, h_px):
    """(h, w, 4) float32: premultiplied RGB and alpha of a PIL RGBA image resized (area-filtered) to w x h px."""
    pm = im.convert("RGBA").convert("RGBa").resize((w_px, h_px), Image.LANCZOS)
    return np.asarray(pm, np.float32) / 255.0


# -------------------------------------------------------------------------------------------------------------- photos
class PhotoBank:
    """Images from a folder (recursively, .jpg/.jpeg/.png, case-insensitive), split by SOURCE FILE.

    A file's split comes from the sha256 of its path relative to the folder (about 80% train, 10% val, 10% test); with
    two or more files at least one is test and one is train. A test photo is therefore never a training photo.
    """

    def __init__(self, root, *, max_side: int = 512):
        self.root = Path(root)
        self.max_side = int(max_side)
        if not self.root.is_dir():
            raise TextureError(f"folder {self.root}: photo folder does not exist")
        files = sorted(p for p in self.root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not files:
            raise TextureError(f"folder {self.root}: no .jpg/.jpeg/.png images in it")
        rel = [p.relative_to(self.root).as_posix() for p in files]
        h = [int(hashlib.sha256(r.encode()).hexdigest()[:16], 16) / 2.0 ** 64 for r in rel]
        split = ["train" if x < 0.8 else "val" if x < 0.9 else "test" for x in h]
        if len(files) >= 2:
            order = np.argsort(h, kind="stable")
            if "test" not in split:
                split[order[-1]] = "test"
            if "train" not in split:
                split[order[0]] = "train"
        self._split = dict(zip(files, split, strict=True))
        self._cache: dict[Path, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._split)

    def __repr__(self) -> str:
        n = {s: len(self.files(s)) for s in SEED_RANGES}
        return f"PhotoBank({str(self.root)!r}, train={n['train']}, val={n['val']}, test={n['test']})"

    @classmethod
    def from_dtd(cls, root, **kw) -> PhotoBank:
        """The Describable Textures Dataset: ``root/dtd/images/<class>/*.jpg`` or ``root/images/<class>/*.jpg``."""
        root = Path(root)
        for images in (root / "dtd" / "images", root / "images"):
            if images.is_dir() and any(d.is_dir() for d in images.iterdir()):
                return cls(images, **kw)
        raise TextureError(f"folder {root}: not a Describable Textures Dataset (expected {root}/dtd/images/<class>/"
                           f"*.jpg or {root}/images/<class>/*.jpg)")

    @classmethod
    def builtin(cls, cache_dir=None, **kw) -> PhotoBank:
        """Images that ship with installed packages (matplotlib's sample data; scikit-image's bundled images if it is
        installed), written once as PNGs into ``cache_dir`` (default ``~/.cache/deepiron/photos``)."""

        cache = Path(cache_dir) if cache_dir is not None else Path.home() / ".cache" / "deepiron" / "photos"
        cache.mkdir(parents=True, exist_ok=True)

        def save(name, open_image):
            out = cache / f"{name}.png"
            if out.exists():
                return
            try:
                with open_image() as im:
                    im = im.convert("RGBA")
                    flat = Image.alpha_composite(Image.new("RGBA", im.size, (255, 255, 255, 255)), im).convert("RGB")
            except (OSError, ValueError, SyntaxError):  # a damaged or missing sample file: skip it
                return
            atomic_write(out, lambda tmp: flat.save(tmp))

        import matplotlib.cbook

        for fname in ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png"):
            save(Path(fname).stem, lambda f=fname: Image.open(matplotlib.cbook.get_sample_data(f, asfileobj=False)))
        spec = importlib.util.find_spec("skimage")
        if spec is not None and spec.origin:  # scikit-image's bundled images, read from its package (no download)
            data = Path(spec.origin).parent / "data"
            for name, fname in _SKIMAGE_IMAGES.items():
                if (data / fname).is_file():
                    save(f"skimage_{name}", lambda f=data / fname: Image.open(f))
        return cls(cache, **kw)

    def files(self, split: str) -> list[Path]:
        """Sorted absolute paths of the files of ``split`` ("train", "val", "test")."""
        if split not in SEED_RANGES:
            raise TextureError(f"split '{split}': unknown (expected one of {', '.join(SEED_RANGES)})")
        return [p for p, s in self._split.items() if s == split]

    def split_of(self, path) -> str:
        return self._split[self._resolve(path)]

    def _resolve(self, path) -> Path:
        path = Path(path)
        if path in self._split:
            return path
        cand = self.root / path
        if cand in self._split:
            return cand
        raise TextureError(f"file {path}: not in photo folder {self.root}")

    def load(self, path) -> np.ndarray:
        """(H, W, 3) uint8 image (read-only, cached), downscaled so that its longest side is at most ``max_side``."""
        path = self._resolve(path)
        hit = self._cache.get(path)
        if hit is not None:
            return hit
        try:
            with Image.open(path) as im:
                im = im.convert("RGBA") if im.mode in ("RGBA", "LA", "P") else im.convert("RGB")
                if im.mode == "RGBA":
                    bg = Image.new("RGBA", im.size, (255, 255, 255, 255))
                    im = Image.alpha_composite(bg, im)
                im = im.convert("RGB")
                if max(im.size) > self.max_side:
                    s = self.max_side / max(im.size)
                    im = im.resize((max(1, round(im.size[0] * s)), max(1, round(im.size[1] * s))), Image.LANCZOS)
                arr = np.asarray(im, np.uint8).copy()
        except (OSError, SyntaxError, ValueError) as e:  # PIL.UnidentifiedImageError is an OSError
            raise TextureError(f"file {path}: cannot read image ({type(e).__name__}: {e})") from None
        arr.setflags(write=False)
        self._cache[path] = arr
        return arr
