"""Pictures of patterns: panels with numbered, colored seams beside the texture-atlas layout."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .atlas import Atlas  # noqa: E402
from .io_utils import atomic_write, check_output  # noqa: E402
from .spec import Pattern  # noqa: E402


def _edge_curve(panel, k, off):
    return panel.sample_edge(k, 48) + off


def draw_pattern(pattern: Pattern, path: str | os.PathLike, *, atlas_resolution: int = 512, mesh=None,
                 force: bool = True, dpi: int = 110):
    """Save a PNG: left, the panels laid out as in the atlas (cm) with every stitch drawn in its own color and numbered
    on both of its edges, attachment edges dashed; right, the rasterized atlas (panel id per texel).

    Args:
        pattern: The pattern to draw.
        path: Output PNG.
        atlas_resolution: Resolution of the rasterized atlas shown.
        mesh: Optional :class:`PatternMesh`; its triangles are drawn thinly inside the panels.
        force: Overwrite an existing file.
    """
    path = check_output(path, force)
    atlas = Atlas(pattern)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 7.5), gridspec_kw={"width_ratios": [1.15, 1]})
    cmap = plt.get_cmap("tab20")
    stitched = {}
    for s_id, s in enumerate(pattern.stitches):
        stitched[(s.a.panel, s.a.edge)] = s_id
        stitched[(s.b.panel, s.b.edge)] = s_id
    if mesh is not None:
        lay = atlas.layout_positions(mesh) * 100
        ax.triplot(lay[:, 0], lay[:, 1], mesh.faces, color="0.82", lw=0.35, zorder=1)
    attach = set(pattern.attachment_edges())
    for p in pattern.ordered_panels:
        off = atlas.offsets[p.name]
        outline = (p.outline(0.003) + off) * 100
        ax.fill(outline[:, 0], outline[:, 1], color="0.95", zorder=0)
        for k in range(len(p.edges)):
            c = _edge_curve(p, k, off) * 100
            s_id = stitched.get((p.name, k))
            if s_id is None:
                style = dict(color="k", lw=1.6, ls="--" if (p.name, k) in attach else "-")
            else:
                style = dict(color=cmap(s_id % 20), lw=3.2)
            ax.plot(c[:, 0], c[:, 1], zorder=3, solid_capstyle="round", **style)
            mid = c[len(c) // 2]
            if s_id is not None:
                d = c[min(len(c) // 2 + 1, len(c) - 1)] - c[max(len(c) // 2 - 1, 0)]
                nrm = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-12)
                q = mid + 2.2 * nrm  # inside (outlines are counter-clockwise)
                ax.text(q[0], q[1], str(s_id), ha="center", va="center", fontsize=8, color="white", zorder=4,
                        bbox=dict(boxstyle="circle,pad=0.18", fc=cmap(s_id % 20), ec="none"))
            elif (p.name, k) in attach:
                ax.text(mid[0], mid[1] - 2.0, pattern.panels[p.name].edges[k].label, ha="center", va="top",
                        fontsize=7, color="k", zorder=4)
        ctr = outline.mean(0)
        ax.text(ctr[0], ctr[1], f"{p.name}\n({p.label})" if p.label else p.name, ha="center", va="center",
                fontsize=9, color="0.25", zorder=2)
        ax.plot(*((np.array([0.0, 0.0]) + off) * 100), "k+", ms=6, zorder=4)
    side = atlas.side * 100
    ax.set_xlim(0, side)
    ax.set_ylim(0, side)
    ax.set_aspect("equal")
    ax.set_xlabel("cm")
    ax.set_ylabel("cm")
    ax.grid(alpha=0.25)
    n_seams = len(pattern.stitches)
    ax.set_title(f"{pattern.name}: {len(pattern.panels)} panels, {n_seams} seams (same number = stitched together)"
                 + ("" if mesh is None else f", mesh {mesh.n_vertices} verts"), fontsize=10)
    ids = atlas.panel_id_image(atlas_resolution).astype(float)
    ids[ids < 0] = np.nan
    ax2.imshow(ids, cmap="tab10", vmin=0, vmax=9, interpolation="nearest")
    for pid, name in enumerate(pattern.panel_order):
        rows, cols = np.nonzero(atlas.panel_id_image(atlas_resolution) == pid)
        if len(rows):
            ax2.text(cols.mean(), rows.mean(), name, ha="center", va="center", fontsize=8)
    tpc = atlas.texels_per_meter(atlas_resolution) / 100
    ax2.set_title(f"texture atlas {atlas_resolution}x{atlas_resolution}: {tpc:.2f} texels/cm on every panel",
                  fontsize=10)
    ax2.set_xticks([])
    ax2.set_yticks([])
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    plt.close(fig)
    return path
