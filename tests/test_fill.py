"""The filled sewing pattern: panel PNGs cut to their outlines, the sheet, the true-size SVG, the JSON."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image

import patterns
from patterns.errors import PatternError
from patterns.fill import panel_image, write_filled_pattern


@pytest.fixture(scope="module")
def atlas():
    return patterns.Atlas(patterns.load("tshirt"))


def _panel_colors(atlas, res):
    """An atlas whose every panel has its own flat color."""
    ids = atlas.panel_id_image(res)
    rng = np.random.default_rng(0)
    cols = rng.integers(30, 226, (len(atlas.pattern.panel_order), 3)).astype(np.uint8)
    tex = np.full((res, res, 3), 128, np.uint8)
    tex[ids >= 0] = cols[ids[ids >= 0]]
    return tex, cols


def test_panels_carry_their_own_texture_and_outline(atlas, tmp_path):
    tex, cols = _panel_colors(atlas, 128)
    out = write_filled_pattern(atlas, tex, tmp_path)
    for i, name in enumerate(atlas.pattern.panel_order):
        img = np.asarray(Image.open(out.panels[name]))
        assert img.shape[2] == 4
        a = img[..., 3]
        opaque = img[a == 255][:, :3].astype(int)
        # inside the outline: the panel's own color only (no background grey bled in, no other panel)
        assert len(opaque) > 100
        assert np.abs(opaque - cols[i]).max() <= 2, name
        # the opaque area is the panel's area at the atlas's scale (within the anti-aliased rim)
        area_px = a.sum() / 255 / out.pixels_per_meter ** 2
        true = patterns.geometry.polygon_area(atlas.pattern.panels[name].outline(0.002))
        assert area_px == pytest.approx(true, rel=0.025), name
        assert (a == 0).mean() > 0.02  # transparent outside the outline


def test_print_scale_svg_and_json(atlas, tmp_path):
    tex, _ = _panel_colors(atlas, 64)
    out = write_filled_pattern(atlas, tex, tmp_path, dpi=50)
    assert out.pixels_per_meter == pytest.approx(50 / 0.0254)
    img = Image.open(out.panels["front"])
    w_m = img.size[0] / out.pixels_per_meter
    outline = atlas.pattern.panels["front"].outline(0.002)
    assert w_m == pytest.approx(np.ptp(outline[:, 0]) + 0.01, abs=0.002)  # true width + 2 x 5 mm margin
    assert img.info["dpi"][0] == pytest.approx(50, abs=0.5)
    root = ET.parse(out.svg).getroot()
    assert root.get("width") == f"{atlas.side * 1000:.1f}mm"
    ns = "{http://www.w3.org/2000/svg}"
    paths = root.findall(f".//{ns}path")
    assert len(paths) == sum(len(p.edges) for p in atlas.pattern.ordered_panels)
    assert root.find(f".//{ns}image").get("href").startswith("data:image/png;base64,")
    spec = json.loads(out.spec.read_text())
    assert (tmp_path / spec["texture"]["file"]).is_file()
    assert patterns.Pattern.from_spec(spec).content_hash() == atlas.pattern.content_hash()


def test_refuses_overwrite_and_bad_input(atlas, tmp_path):
    tex, _ = _panel_colors(atlas, 32)
    write_filled_pattern(atlas, tex, tmp_path)
    with pytest.raises(Exception, match="exists"):
        write_filled_pattern(atlas, tex, tmp_path)
    write_filled_pattern(atlas, tex, tmp_path, force=True)
    with pytest.raises(PatternError, match="square"):
        write_filled_pattern(atlas, tex[:, :20], tmp_path / "b")
    with pytest.raises(PatternError, match="panel 'hood'"):
        panel_image(atlas, tex, "hood")
    with pytest.raises(PatternError, match="lower dpi"):
        panel_image(atlas, tex, "front", dpi=100000)
