"""A sewing pattern filled with its texture: each panel cut to its outline, and the whole pattern as one sheet.

The texture is an atlas image (:mod:`patterns.atlas`: the panels laid out at one scale), e.g. what the unwarper
predicts. Outputs are what a user needs to print fabric or to texture a garment elsewhere:

- one RGBA PNG per panel, transparent outside its outline, at the atlas's own scale or at a print scale (``dpi``);
- one RGBA PNG of the whole pattern (the atlas layout, outlines and seams drawn, transparent between panels);
- one SVG of true size (millimeters) with that picture embedded and every panel outline and seam drawn as vectors,
  each seam in its own color and numbered on both of its edges;
- the pattern's GarmentCode JSON with the texture file beside it.

    import patterns
    from patterns.fill import write_filled_pattern
    write_filled_pattern(patterns.Atlas(patterns.load("tshirt")), atlas_png, "out/", dpi=300)
"""

from __future__ import annotations

import base64
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atlas import Atlas
from .errors import PatternError
from .io_utils import atomic_write, atomic_write_text, check_output

INCH = 0.0254  # m
# seam colors (tab10 without grey), cycled
SEAM_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")
MAX_PIXELS = 40_000 ** 2  # the largest sheet written (about 3.4 m square at 300 dpi)


@dataclass
class FilledPattern:
    """What :func:`write_filled_pattern` wrote.

    Attributes:
        panels: Panel name -> its RGBA PNG. sheet: The whole pattern as one RGBA PNG. svg: The true-size SVG.
        spec: GarmentCode JSON of the pattern (``texture`` names the sheet's texture file beside it).
        texture: The texture atlas as given (RGB PNG). pixels_per_meter: Scale of the panel PNGs and the sheet.
    """

    panels: dict[str, Path]
    sheet: Path
    svg: Path
    spec: Path
    texture: Path
    pixels_per_meter: float


def check_texture(atlas: Atlas, texture) -> np.ndarray:
    """An atlas image as (R, R, 3) uint8, or one clear :class:`PatternError`."""
    if isinstance(texture, (str, os.PathLike)):
        from PIL import Image

        try:
            texture = np.asarray(Image.open(texture).convert("RGB"))
        except (OSError, ValueError) as e:
            raise PatternError(f"texture {texture}: not a readable image ({e})") from None
    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] not in (3, 4) or t.shape[0] != t.shape[1] or t.shape[0] < 8:
        raise PatternError(f"texture of shape {t.shape}: expected a square (R, R, 3) atlas image, R >= 8")
    if t.dtype != np.uint8:
        t = (np.clip(t.astype(np.float64), 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(t[..., :3])


def bleed(atlas: Atlas, texture: np.ndarray, panel: str | None = None) -> np.ndarray:
    """The texture with every texel outside the panels (or outside ``panel``) set to its nearest texel inside, so
    resampling near an outline never mixes in the background or a neighbouring panel."""
    from scipy.ndimage import distance_transform_edt

    ids = atlas.panel_id_image(texture.shape[0])
    inside = ids >= 0 if panel is None else ids == atlas.pattern.panel_order.index(panel)
    if not inside.any():
        return texture
    _, (r, c) = distance_transform_edt(~inside, return_indices=True)
    return texture[r, c]


def _scale(atlas: Atlas, res: int, dpi: float | None) -> float:
    """Pixels per meter of the output: the atlas's own scale, or ``dpi``."""
    if dpi is None:
        return atlas.texels_per_meter(res)
    if not dpi > 0:
        raise PatternError(f"dpi {dpi}: must be positive")
    return float(dpi) / INCH


def _polygon_mask(poly_px: np.ndarray, w: int, h: int, ss: int = 4):
    """Anti-aliased (h, w) uint8 alpha of a polygon in pixel coordinates (x right, y down)."""
    from PIL import Image, ImageDraw

    big = Image.new("L", (w * ss, h * ss), 0)
    ImageDraw.Draw(big).polygon([(float(x) * ss - 0.5, float(y) * ss - 0.5) for x, y in poly_px], fill=255)
    return big.resize((w, h), Image.Resampling.BOX)


def panel_image(atlas: Atlas, texture: np.ndarray, panel: str, *, dpi: float | None = None, margin: float = 0.005):
    """One panel of the texture cut to its outline.

    Args:
        atlas: The layout the texture follows. texture: (R, R, 3) uint8 atlas image.
        panel: Panel name. dpi: Print scale (None: the atlas's own scale). margin: Border around the outline [m].

    Returns:
        ``(rgba PIL.Image, origin (2,) [m])``: the panel picture and the panel-local coordinate of its bottom-left
        corner (the picture's x is the panel's x, its up is the panel's y).
    """
    from PIL import Image

    if panel not in atlas.offsets:
        raise PatternError(f"panel '{panel}' is not in pattern '{atlas.pattern.name}'")
    texture = bleed(atlas, check_texture(atlas, texture), panel)
    res = texture.shape[0]
    ppm = _scale(atlas, res, dpi)
    outline = atlas.pattern.panels[panel].outline(0.002)
    lo, hi = outline.min(0) - margin, outline.max(0) + margin
    w, h = (int(np.ceil((hi - lo)[k] * ppm)) for k in (0, 1))
    if w * h > MAX_PIXELS:
        raise PatternError(f"panel '{panel}' at {ppm * INCH:.0f} dpi would be {w} x {h} pixels; ask for a lower dpi")
    # the panel's box in atlas pixels (float), then resampled to w x h
    a_lo, a_hi = (lo + atlas.offsets[panel]) / atlas.side * res, (hi + atlas.offsets[panel]) / atlas.side * res
    box = (a_lo[0], res - a_hi[1], a_hi[0], res - a_lo[1])  # left, upper, right, lower
    rgb = Image.fromarray(texture).transform((w, h), Image.Transform.EXTENT, data=box,
                                             resample=Image.Resampling.BICUBIC)
    px = np.stack([(outline[:, 0] - lo[0]) * ppm, (hi[1] - outline[:, 1]) * ppm], 1)
    rgba = rgb.convert("RGBA")
    rgba.putalpha(_polygon_mask(px, w, h))
    return rgba, lo


def sheet_image(atlas: Atlas, texture: np.ndarray, *, dpi: float | None = None, seams: bool = True,
                panels: dict | None = None):
    """The whole pattern filled with its texture on one transparent sheet (the atlas layout), outlines and seams
    drawn. ``panels``: the :func:`panel_image` results of every panel at this ``dpi``, if already made.
    Returns ``(rgba PIL.Image, pixels_per_meter)``."""
    from PIL import Image, ImageDraw

    texture = check_texture(atlas, texture)
    res = texture.shape[0]
    ppm = _scale(atlas, res, dpi)
    n = int(np.ceil(atlas.side * ppm))
    if n * n > MAX_PIXELS:
        raise PatternError(f"pattern sheet at {ppm * INCH:.0f} dpi would be {n} x {n} pixels; ask for a lower dpi")
    out = Image.new("RGBA", (n, n), (0, 0, 0, 0))
    for p in atlas.pattern.panel_order:  # each panel resampled from its own texels only
        img, lo = panels[p] if panels else panel_image(atlas, texture, p, dpi=dpi)
        corner = lo + atlas.offsets[p] + np.array([0.0, img.size[1] / ppm])  # the picture's top-left [m]
        out.alpha_composite(img, (int(round(corner[0] * ppm)), int(round((atlas.side - corner[1]) * ppm))))
    if seams:
        draw = ImageDraw.Draw(out)
        lw = max(1, int(round(0.002 * ppm)))  # 2 mm lines
        for (pname, k), color, _ in _edges(atlas):
            c = _edge_px(atlas, pname, k, ppm)
            draw.line([tuple(q) for q in c], fill=color, width=lw if color != "#000000" else max(1, lw // 2))
    return out, ppm


def _edges(atlas: Atlas):
    """((panel, edge), color, seam number or None) for every edge: seams in their color, free edges black."""
    seam_of = {}
    for s_id, s in enumerate(atlas.pattern.stitches):
        seam_of[(s.a.panel, s.a.edge)] = seam_of[(s.b.panel, s.b.edge)] = s_id
    for p in atlas.pattern.ordered_panels:
        for k in range(len(p.edges)):
            s_id = seam_of.get((p.name, k))
            yield (p.name, k), ("#000000" if s_id is None else SEAM_COLORS[s_id % len(SEAM_COLORS)]), s_id


def _edge_px(atlas: Atlas, panel: str, k: int, ppm: float) -> np.ndarray:
    c = atlas.pattern.panels[panel].sample_edge(k, 32) + atlas.offsets[panel]
    return np.stack([c[:, 0] * ppm, (atlas.side - c[:, 1]) * ppm], 1)


def sheet_svg(atlas: Atlas, sheet_png: bytes, ppm: float) -> str:
    """A true-size SVG (mm) of the pattern: the filled sheet embedded, outlines and numbered seams as vectors."""
    side_mm = atlas.side * 1000
    n = int(np.ceil(atlas.side * ppm))
    k = 1000 / ppm  # mm per sheet pixel
    b64 = base64.b64encode(sheet_png).decode("ascii")
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{side_mm:.1f}mm" height="{side_mm:.1f}mm" '
             f'viewBox="0 0 {side_mm:.2f} {side_mm:.2f}">',
             f"<title>{atlas.pattern.name}: sewing pattern filled with its texture (units: mm)</title>",
             f'<image x="0" y="0" width="{n * k:.2f}" height="{n * k:.2f}" '
             f'href="data:image/png;base64,{b64}"/>', '<g fill="none" stroke-linecap="round">']
    for (pname, e), color, s_id in _edges(atlas):
        c = _edge_px(atlas, pname, e, ppm) * k
        d = "M " + " L ".join(f"{x:.2f} {y:.2f}" for x, y in c)
        parts.append(f'<path d="{d}" stroke="{color}" stroke-width="{1.0 if s_id is None else 2.0}">'
                     f"<title>{pname} edge {e}" + ("" if s_id is None else f", seam {s_id}") + "</title></path>")
    parts.append("</g>")
    parts.append('<g font-family="sans-serif" text-anchor="middle" dominant-baseline="central">')
    for (pname, e), color, s_id in _edges(atlas):
        if s_id is None:
            continue
        c = _edge_px(atlas, pname, e, ppm) * k
        m, d = c[len(c) // 2], c[min(len(c) // 2 + 1, len(c) - 1)] - c[max(len(c) // 2 - 1, 0)]
        nrm = np.array([d[1], -d[0]]) / (np.linalg.norm(d) + 1e-12)  # inside (y is down in the SVG)
        q = m + 12 * nrm
        parts.append(f'<circle cx="{q[0]:.1f}" cy="{q[1]:.1f}" r="9" fill="{color}"/>'
                     f'<text x="{q[0]:.1f}" y="{q[1]:.1f}" font-size="11" fill="white">{s_id}</text>')
    for p in atlas.pattern.ordered_panels:
        o = (p.outline(0.01) + atlas.offsets[p.name]) * 1000
        parts.append(f'<text x="{o[:, 0].mean():.1f}" y="{side_mm - o[:, 1].mean():.1f}" font-size="24" '
                     f'fill="black" fill-opacity="0.6">{p.name}</text>')
    parts.append("</g></svg>")
    return "\n".join(parts) + "\n"


def write_filled_pattern(atlas: Atlas, texture, out, *, dpi: float | None = None, force: bool = False,
                         prefix: str | None = None) -> FilledPattern:
    """Write the pattern filled with ``texture`` into folder ``out`` (see the module docstring).

    Args:
        atlas: The garment's atlas layout. texture: (R, R, 3) atlas image (uint8 or float in [0, 1]) or a path.
        out: Output folder (created). dpi: Print scale of the panel PNGs and the sheet (None: the atlas's scale;
            e.g. 300 to print). force: Overwrite existing files. prefix: File name prefix (default: the pattern's).

    Returns:
        A :class:`FilledPattern` with every path written.
    """
    from PIL import Image

    texture = check_texture(atlas, texture)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pre = prefix or atlas.pattern.name
    names = {"texture": out / f"{pre}_texture.png", "sheet": out / f"{pre}_pattern.png",
             "svg": out / f"{pre}_pattern.svg", "spec": out / f"{pre}_pattern.json"}
    names.update({f"panel:{p}": out / f"{pre}_panel_{p}.png" for p in atlas.pattern.panel_order})
    paths = {k: check_output(v, force) for k, v in names.items()}  # refuse before writing anything

    def save_png(img, path, **kw):
        atomic_write(path, lambda tmp: img.save(tmp, format="PNG", **kw))

    ppm = _scale(atlas, texture.shape[0], dpi)
    dpi_tag = {"dpi": (round(ppm * INCH),) * 2}
    save_png(Image.fromarray(texture), paths["texture"])
    panels, pictures = {}, {}
    for p in atlas.pattern.panel_order:
        pictures[p] = panel_image(atlas, texture, p, dpi=dpi)
        save_png(pictures[p][0], paths[f"panel:{p}"], **dpi_tag)
        panels[p] = paths[f"panel:{p}"]
    sheet, ppm = sheet_image(atlas, texture, dpi=dpi, panels=pictures)
    buf = io.BytesIO()
    sheet.save(buf, format="PNG", **dpi_tag)
    atomic_write(paths["sheet"], lambda tmp: Path(tmp).write_bytes(buf.getvalue()))
    atomic_write_text(paths["svg"], sheet_svg(atlas, buf.getvalue(), ppm))
    spec = atlas.pattern.to_spec()
    spec["texture"] = {"file": paths["texture"].name, "uv": "atlas", "atlas_side_m": atlas.side,
                       "gutter_m": atlas.gutter, "offsets_m": {k: [float(x) for x in v]
                                                               for k, v in atlas.offsets.items()}}
    atomic_write_text(paths["spec"], json.dumps(spec, indent=1))
    return FilledPattern(panels, paths["sheet"], paths["svg"], paths["spec"], paths["texture"], ppm)
