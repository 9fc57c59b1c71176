"""The NumPy per-pixel resolve the renderer had before it moved onto the device (commit 6c14bb3), kept as the test
reference: the device resolve must give the same correspondences. Its body-behind-the-garment pass casts every
sub-pixel against the body and keeps the garment ones on the host, independently of the device's masked pass."""

from __future__ import annotations

import numpy as np

from garmentsim.camera import Camera
from garmentsim.render.raycast import Correspondence, Lights, Scene, _cast, _shade


def _blocks(a: np.ndarray, h: int, w: int, ss: int) -> np.ndarray:
    """(h*ss*w*ss, ...) sub-sample array -> (h, w, ss*ss, ...)."""
    a = a.reshape(h, ss, w, ss, *a.shape[1:])
    a = np.moveaxis(a, 2, 1)
    return a.reshape(h, w, ss * ss, *a.shape[4:])


def render_correspondence_numpy(scene: Scene, camera: Camera, *, lights: Lights | None = None, supersample: int = 2,
                                ao_rays: int = 4, ao_radius: float = 0.05, seed: int = 0) -> Correspondence:
    """Ray cast one view: ``supersample x supersample`` rays per pixel, then resolve per pixel.

    The UV of a pixel comes from the garment panel seen by most of its sub-samples (averaged over those sub-samples
    only), so pixels straddling a seam never blend UVs of different panels.
    """
    lights = Lights.default() if lights is None else lights
    ss = max(int(supersample), 1)
    h, w = camera.height, camera.width
    hits = _cast(scene, camera, scene.ids, ss)
    shade_all = _shade(scene, hits, scene.ids, lights, ao_rays, ao_radius, seed).numpy()
    shade = shade_all
    obj = _blocks(hits["obj"].numpy(), h, w, ss)
    face = _blocks(hits["face"].numpy(), h, w, ss)
    bary = _blocks(hits["bary"].numpy(), h, w, ss)
    normal = _blocks(hits["normal"].numpy(), h, w, ss)
    depth = _blocks(hits["depth"].numpy(), h, w, ss)
    shade = _blocks(shade, h, w, ss)
    garment = obj >= 1
    cov = garment.mean(-1).astype(np.float32)
    body_cov = (obj == 0).mean(-1).astype(np.float32)
    # per sub-sample garment, panel and uv
    uv_s = np.full(obj.shape + (2,), np.nan, np.float32)
    panel_s = np.full(obj.shape, -1, np.int64)
    for g, (faces, uv, panel) in enumerate(scene.garments):
        sel = obj == g + 1
        if not sel.any():
            continue
        tri = faces[face[sel]]
        b = bary[sel]
        wts = np.stack([b[:, 0], b[:, 1], 1.0 - b[:, 0] - b[:, 1]], axis=1)  # Warp: p = u*v0 + v*v1 + w*v2
        uv_s[sel] = np.einsum("nk,nkc->nc", wts, uv[tri]).astype(np.float32)
        panel_s[sel] = panel[tri[:, 0]] + 1000 * g
    # majority panel per pixel (ties: the lowest sub-sample index)
    best = np.full((h, w), -1, np.int64)
    best_count = np.zeros((h, w), np.int64)
    for k in range(ss * ss):
        cand = panel_s[..., k]
        cnt = (panel_s == cand[..., None]).sum(-1)
        take = (cand >= 0) & (cnt > best_count)
        best[take], best_count[take] = cand[take], cnt[take]
    same = (panel_s == best[..., None]) & (best[..., None] >= 0)
    n_same = np.maximum(same.sum(-1), 1)
    uv_px = np.where(same[..., None], np.nan_to_num(uv_s), 0.0).sum(2) / n_same[..., None]
    uv_px[best < 0] = np.nan
    first = np.argmax(same, axis=-1)
    pick = np.take_along_axis
    face_px = np.where(best >= 0, pick(face, first[..., None], -1)[..., 0], -1).astype(np.int32)
    bary_px = pick(bary, first[..., None, None], 2)[:, :, 0].astype(np.float32)
    gid = np.where(best >= 0, best // 1000, -1).astype(np.int8)
    hit = obj >= 0
    n_hit = np.maximum(hit.sum(-1), 1)
    nrm = (normal * hit[..., None]).sum(2)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-9)
    dep = (depth * hit).sum(-1) / n_hit
    g_shade = (shade * garment[..., None]).sum(2) / np.maximum(garment.sum(-1), 1)[..., None]
    # body with the garment removed (what the garment covers), for compositing any texture
    # only the sub-samples that hit a garment need a second ray; elsewhere the first cast already saw the body
    obj_flat = hits["obj"].numpy()
    redo = np.flatnonzero(obj_flat >= 1)
    body_all = _cast(scene, camera, scene.body_ids, ss)  # every sub-pixel against the body alone; keep the redone
    bobj_flat = obj_flat.copy()
    bobj_flat[redo] = body_all["obj"].numpy()[redo]
    bshade = shade_all.copy()
    bshade[redo] = _shade(scene, body_all, scene.body_ids, lights, ao_rays, ao_radius, seed).numpy()[redo]
    bshade = _blocks(bshade, h, w, ss)
    bobj = _blocks(bobj_flat, h, w, ss) == 0
    b_cov = bobj.mean(-1).astype(np.float32)
    b_shade = (bshade * bobj[..., None]).sum(2) / np.maximum(bobj.sum(-1), 1)[..., None]
    return Correspondence(uv=uv_px.astype(np.float32), garment_id=gid, coverage=cov, body_coverage=body_cov,
                          face=face_px, bary=bary_px, normal=nrm.astype(np.float32), depth=dep.astype(np.float32),
                          shading=g_shade.astype(np.float32), body_shading=b_shade.astype(np.float32),
                          body_only_coverage=b_cov, camera=camera, lights=lights)


