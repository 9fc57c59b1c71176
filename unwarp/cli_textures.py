"""``deepiron textures``: look at the procedural fabric textures.

``deepiron textures show`` draws n samples cycling through every family (the held-out one and, given a photo folder,
the photo families included), each labelled with its family, as one grid PNG.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import patterns
from patterns.io_utils import atomic_write, check_output


def show(garment: str = "tshirt", n: int = 32, res: int = 256, seed: int = 0, split: str = "train",
         textures: str | Path | None = None, out: str | Path = "grid.png", force: bool = False,
         p_panel_variation: float = 0.3) -> Path:
    """Write a labelled grid of ``n`` textures (texture indices ``seed .. seed + n - 1`` of ``split``) to ``out``.

    Returns:
        The written path.

    Raises:
        OutputExistsError: ``out`` exists and ``force`` is false.
        TextureError: a bad photo folder, split or count.
        PatternError: an unknown garment.
    """
    from PIL import Image, ImageDraw

    from .textures import FAMILIES, PHOTO_FAMILIES, PhotoBank, TextureError, TextureSampler, texture_seed

    if n < 1:
        raise TextureError(f"texture count {n}: must be at least 1")
    atlas = patterns.Atlas(patterns.load(garment))  # before out's folder is made
    out = check_output(out, force)
    photos = PhotoBank(textures) if textures is not None else None
    families = FAMILIES + (PHOTO_FAMILIES if photos is not None else ())
    sampler = TextureSampler(atlas, res, families=families, photos=photos, photo_split=split,
                             p_panel_variation=p_panel_variation)
    seeds = [texture_seed(split, seed + i) for i in range(n)]
    fams = [families[i % len(families)] for i in range(n)]
    cols = len(families) if n >= len(families) and len(families) <= 16 else min(n, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    label_h = 16
    sheet = Image.new("RGB", (cols * res, rows * (res + label_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (fam, s) in enumerate(zip(fams, seeds, strict=True)):
        img = sampler.render(fam, [s])[0].permute(1, 2, 0).cpu().numpy()
        tile = Image.fromarray((np.clip(img, 0, 1) * 255).round().astype(np.uint8))
        x, y = (i % cols) * res, (i // cols) * (res + label_h)
        sheet.paste(tile, (x, y + label_h))
        draw.text((x + 3, y + 2), f"{fam}  #{s - texture_seed(split, 0)}", fill=(0, 0, 0))
    return atomic_write(out, lambda tmp: sheet.save(tmp))


def _cmd_show(args) -> None:
    path = show(args.garment, n=args.n, res=args.res, seed=args.seed, split=args.split, textures=args.textures,
                out=args.out, force=args.force)
    print(f"wrote {path}")


def add_subcommands(sub) -> None:
    """Add ``textures show`` to the ``deepiron`` subparsers ``sub``."""
    p = sub.add_parser("textures", help="procedural fabric textures in atlas space")
    tsub = p.add_subparsers(dest="textures_cmd", required=True)
    s = tsub.add_parser("show", help="draw samples of every texture family as one labelled grid PNG")
    s.add_argument("--garment", default="tshirt", help="built-in garment name or GarmentCode JSON (default tshirt)")
    s.add_argument("--n", type=int, default=32, help="number of textures (default 32)")
    s.add_argument("--res", type=int, default=256, help="atlas resolution in pixels (default 256)")
    s.add_argument("--seed", type=int, default=0, help="first texture index within the split (default 0)")
    s.add_argument("--split", default="train", choices=["train", "val", "test"],
                   help="seed range and photo split (default train)")
    s.add_argument("--textures", default=None, metavar="DIR",
                   help="folder of photos (.jpg/.png, searched recursively; a DTD tree works): adds photo textures")
    s.add_argument("--out", default="grid.png", help="output PNG (default grid.png)")
    s.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    s.set_defaults(func=_cmd_show)
    ph = tsub.add_parser("photos", help="write the photos that ship with installed packages (matplotlib, and "
                         "scikit-image if installed) into a folder, for --textures")
    ph.add_argument("--out", required=True, help="folder to fill")
    ph.set_defaults(func=_cmd_photos)


def _cmd_photos(args) -> None:
    from .textures import PhotoBank

    bank = PhotoBank.builtin(args.out)
    counts = ", ".join(f"{len(bank.files(s))} {s}" for s in ("train", "val", "test"))
    print(f"{args.out}: {len(bank)} photos ({counts}; split by file)")
