"""Warp kernels of the ray caster: primary rays against the body and the garments, shading with ambient occlusion."""

from __future__ import annotations

import warp as wp

# nothing differentiates through these kernels: no backward passes (it halves the cold compile on the CPU)
wp.set_module_options({"enable_backward": False})


@wp.func
def hash_float(a: int, b: int, c: int) -> float:
    """Deterministic pseudo-random number in [0, 1) from three integers (PCG-style integer hash)."""
    h = wp.uint32(a) * wp.uint32(747796405) + wp.uint32(b) * wp.uint32(1597334677) + wp.uint32(c) * wp.uint32(
        277803737) + wp.uint32(1)
    h = ((h >> ((h >> wp.uint32(28)) + wp.uint32(4))) ^ h) * wp.uint32(277803737)
    h = (h >> wp.uint32(22)) ^ h
    return float(h % wp.uint32(16777216)) / 16777216.0


@wp.kernel
def cast_primary(
    eye: wp.vec3,
    right: wp.vec3,
    up: wp.vec3,
    forward: wp.vec3,
    tan_half: float,
    aspect: float,
    width: int,
    height: int,
    meshes: wp.array(dtype=wp.uint64),
    vnormals: wp.array(dtype=wp.vec3),
    voffset: wp.array(dtype=wp.int32),
    max_t: float,
    only_over: wp.array(dtype=wp.int32),
    obj: wp.array(dtype=wp.int32),
    face: wp.array(dtype=wp.int32),
    bary: wp.array(dtype=wp.vec2),
    depth: wp.array(dtype=wp.float32),
    normal: wp.array(dtype=wp.vec3),
    pos: wp.array(dtype=wp.vec3),
):
    """One thread per (sub)pixel of a ``width x height`` grid (row 0 at the top): the nearest hit over all
    meshes.

    Args:
        eye, right, up, forward: camera frame [m]. tan_half: tan(fov_y / 2). aspect: width / height.
        meshes: (M,) mesh ids, index 0 the body, 1.. the garments.
        vnormals: per-vertex unit normals of all meshes, concatenated; voffset: (M,) each mesh's first entry.
        max_t: far distance [m]. only_over: empty, or (N,) mesh index of a previous cast: only the sub-pixels where
            it was a garment (>= 1) are cast, the others keep what the output arrays hold.
        obj: (N,) out, hit mesh index or -1. face: (N,) out, triangle. bary: (N,) out, barycentrics (u, v) of the
            triangle's first two vertices. depth: (N,) out, distance along the camera axis [m].
        normal: (N,) out, interpolated unit vertex normal facing the camera. pos: (N,) out, hit point [m].
    """
    tid = wp.tid()
    if only_over.shape[0] > 0:
        if only_over[tid] < 1:
            return
    row = tid // width
    col = tid - row * width
    x = (2.0 * (float(col) + 0.5) / float(width) - 1.0) * tan_half * aspect
    y = (1.0 - 2.0 * (float(row) + 0.5) / float(height)) * tan_half
    d = wp.normalize(forward + x * right + y * up)
    best = max_t
    hit = int(-1)
    hf = int(-1)
    hu = float(0.0)
    hv = float(0.0)
    hn = wp.vec3(0.0, 0.0, 0.0)
    for m in range(meshes.shape[0]):
        q = wp.mesh_query_ray(meshes[m], eye, d, best)
        if q.result:
            if q.t < best:
                best = q.t
                hit = m
                hf = q.face
                hu = q.u
                hv = q.v
                hn = q.normal
    obj[tid] = hit
    face[tid] = hf
    bary[tid] = wp.vec2(hu, hv)
    if hit >= 0:
        fn = wp.normalize(hn)
        mesh = meshes[hit]
        o = voffset[hit]
        sn = (hu * vnormals[o + wp.mesh_get_index(mesh, hf * 3 + 0)]
              + hv * vnormals[o + wp.mesh_get_index(mesh, hf * 3 + 1)]
              + (1.0 - hu - hv) * vnormals[o + wp.mesh_get_index(mesh, hf * 3 + 2)])
        n = fn
        if wp.length(sn) > 1.0e-6:
            n = wp.normalize(sn)
            if wp.dot(n, fn) < 0.0:
                n = -n
        if wp.dot(fn, d) > 0.0:
            n = -n
        normal[tid] = n
        pos[tid] = eye + best * d
        depth[tid] = best * wp.dot(d, forward)
    else:
        normal[tid] = wp.vec3(0.0, 0.0, 0.0)
        pos[tid] = eye
        depth[tid] = 0.0


@wp.kernel
def shade_samples(
    obj: wp.array(dtype=wp.int32),
    normal: wp.array(dtype=wp.vec3),
    pos: wp.array(dtype=wp.vec3),
    meshes: wp.array(dtype=wp.uint64),
    light_dir: wp.array(dtype=wp.vec3),
    light_color: wp.array(dtype=wp.vec3),
    ambient: wp.vec3,
    ao_rays: int,
    ao_radius: float,
    seed: int,
    only_over: wp.array(dtype=wp.int32),
    shade: wp.array(dtype=wp.vec3),
):
    """Lambert lighting from directional lights plus ambient light scaled by ambient occlusion.

    Args:
        obj, normal, pos: primary hits. meshes: the scene. light_dir: (L,) unit directions towards the lights.
        light_color: (L,) RGB intensities. ambient: RGB ambient intensity. ao_rays: occlusion rays per sample
        (0 disables). ao_radius: occlusion ray length [m]. seed: random seed. only_over: empty, or (N,) mesh index of
        a previous cast: only where it was a garment (>= 1) is shaded, elsewhere ``shade`` keeps its value.
        shade: (N,) out, RGB shading factor.
    """
    tid = wp.tid()
    if only_over.shape[0] > 0:
        if only_over[tid] < 1:
            return
    if obj[tid] < 0:
        shade[tid] = wp.vec3(0.0, 0.0, 0.0)
        return
    n = normal[tid]
    p = pos[tid] + n * 1.0e-4
    c = wp.vec3(0.0, 0.0, 0.0)
    for k in range(light_dir.shape[0]):
        c = c + light_color[k] * wp.max(0.0, wp.dot(n, light_dir[k]))
    vis = float(1.0)
    if ao_rays > 0:
        # frame around n
        t = wp.vec3(1.0, 0.0, 0.0)
        if wp.abs(n[0]) > 0.9:
            t = wp.vec3(0.0, 1.0, 0.0)
        b1 = wp.normalize(wp.cross(n, t))
        b2 = wp.cross(n, b1)
        free = float(0.0)
        for r in range(ao_rays):
            u1 = hash_float(tid, r, seed)
            u2 = hash_float(tid, r + 7919, seed)
            rr = wp.sqrt(u1)
            phi = 6.2831853 * u2
            d = wp.normalize(b1 * (rr * wp.cos(phi)) + b2 * (rr * wp.sin(phi)) + n * wp.sqrt(wp.max(0.0, 1.0 - u1)))
            blocked = float(0.0)
            for m in range(meshes.shape[0]):
                q = wp.mesh_query_ray(meshes[m], p, d, ao_radius)
                if q.result:
                    blocked = 1.0
            free = free + 1.0 - blocked
        vis = free / float(ao_rays)
    shade[tid] = c + ambient * vis


@wp.func
def subpixel_index(row: int, col: int, k: int, ss: int, width: int) -> int:
    """Row-major index in the ``ss``-times finer grid of sub-sample ``k`` (``k = sy * ss + sx``) of pixel (row, col)
    of a ``width``-pixel-wide image."""
    return (row * ss + k // ss) * (width * ss) + col * ss + k % ss


@wp.func
def subpixel_panel(obj: wp.array(dtype=wp.int32), face: wp.array(dtype=wp.int32),
                   face_offset: wp.array(dtype=wp.int32), tri: wp.array2d(dtype=wp.int32),
                   panel: wp.array(dtype=wp.int32), i: int) -> int:
    """Garment panel seen by sub-sample i as ``panel + 1000 * garment`` (-1: no garment)."""
    o = obj[i]
    if o < 1:
        return -1
    g = o - 1
    return panel[tri[face_offset[g] + face[i], 0]] + 1000 * g


@wp.kernel
def resolve_pixels(
    width: int,
    ss: int,
    obj: wp.array(dtype=wp.int32),
    face: wp.array(dtype=wp.int32),
    bary: wp.array(dtype=wp.vec2),
    normal: wp.array(dtype=wp.vec3),
    depth: wp.array(dtype=wp.float32),
    shade: wp.array(dtype=wp.vec3),
    body_obj: wp.array(dtype=wp.int32),
    body_shade: wp.array(dtype=wp.vec3),
    face_offset: wp.array(dtype=wp.int32),
    tri: wp.array2d(dtype=wp.int32),
    uv: wp.array(dtype=wp.vec2d),
    panel: wp.array(dtype=wp.int32),
    out_uv: wp.array(dtype=wp.vec2),
    out_garment: wp.array(dtype=wp.int32),
    out_coverage: wp.array(dtype=wp.float32),
    out_body_coverage: wp.array(dtype=wp.float32),
    out_face: wp.array(dtype=wp.int32),
    out_bary: wp.array(dtype=wp.vec2),
    out_normal: wp.array(dtype=wp.vec3),
    out_depth: wp.array(dtype=wp.float32),
    out_shading: wp.array(dtype=wp.vec3),
    out_body_shading: wp.array(dtype=wp.vec3),
    out_body_only_coverage: wp.array(dtype=wp.float32),
):
    """One thread per pixel: resolve its ``ss x ss`` sub-samples into a correspondence. The UV comes from the
    garment panel seen by most sub-samples (ties: the lowest sub-sample index), averaged over those sub-samples only,
    so a pixel on a seam never blends two panels' UVs; face and barycentrics are those of its first such sub-sample;
    normal, depth and shading are means over the sub-samples that hit something (a garment, for the garment shading).

    Args:
        width: Image width [px]. ss: Sub-samples per pixel side.
        obj, face, bary, normal, depth, shade: (N,) the primary sub-sample hits (see :func:`cast_primary`) and
            their shading. body_obj, body_shade: (N,) the body-only cast behind the garment and its shading.
        face_offset: (G,) each garment's first row in ``tri``. tri: (sum F, 3) garment triangles, indices into
            ``uv`` and ``panel`` (all garments concatenated). uv: (sum V,) float64 atlas UVs. panel: (sum V,) panel
            index per vertex.
        out_uv: (P,) UV (NaN: no garment). out_garment: (P,) garment index or -1. out_coverage, out_body_coverage,
            out_body_only_coverage: (P,) fractions of sub-samples on a garment / the body / the body without the
            garment. out_face: (P,) triangle or -1. out_bary: (P,). out_normal: (P,) unit. out_depth: (P,) [m].
            out_shading, out_body_shading: (P,) RGB.
    """
    p = wp.tid()
    row = p // width
    col = p - row * width
    n = ss * ss
    best = int(-1)
    best_count = int(0)
    for k in range(n):
        cand = subpixel_panel(obj, face, face_offset, tri, panel, subpixel_index(row, col, k, ss, width))
        if cand >= 0:
            cnt = int(0)
            for j in range(n):
                if subpixel_panel(obj, face, face_offset, tri, panel, subpixel_index(row, col, j, ss, width)) == cand:
                    cnt += 1
            if cnt > best_count:
                best = cand
                best_count = cnt
    su = float(0.0)
    sv = float(0.0)
    first = int(-1)
    n_same = int(0)
    n_garment = int(0)
    n_body = int(0)
    n_hit = int(0)
    n_behind = int(0)
    nrm = wp.vec3(0.0, 0.0, 0.0)
    dep = float(0.0)
    gsh = wp.vec3(0.0, 0.0, 0.0)
    bsh = wp.vec3(0.0, 0.0, 0.0)
    for k in range(n):
        i = subpixel_index(row, col, k, ss, width)
        o = obj[i]
        if best >= 0:
            if subpixel_panel(obj, face, face_offset, tri, panel, i) == best:
                g = o - 1
                f = face_offset[g] + face[i]
                b = bary[i]
                w2 = 1.0 - b[0] - b[1]
                t = (wp.float64(b[0]) * uv[tri[f, 0]] + wp.float64(b[1]) * uv[tri[f, 1]]
                     + wp.float64(w2) * uv[tri[f, 2]])
                su += float(t[0])
                sv += float(t[1])
                n_same += 1
                if first < 0:
                    first = i
        if o >= 1:
            n_garment += 1
            gsh += shade[i]
        if o == 0:
            n_body += 1
        if o >= 0:
            n_hit += 1
            nrm += normal[i]
            dep += depth[i]
        if body_obj[i] == 0:
            n_behind += 1
            bsh += body_shade[i]
    if best >= 0:
        m = wp.float64(wp.max(n_same, 1))
        out_uv[p] = wp.vec2(float(wp.float64(su) / m), float(wp.float64(sv) / m))
        out_garment[p] = best // 1000
        out_face[p] = face[first]
        out_bary[p] = bary[first]
    else:
        out_uv[p] = wp.vec2(wp.nan, wp.nan)
        out_garment[p] = -1
        out_face[p] = -1
        out_bary[p] = bary[subpixel_index(row, col, 0, ss, width)]
    nn = wp.float64(n)
    out_coverage[p] = float(wp.float64(n_garment) / nn)
    out_body_coverage[p] = float(wp.float64(n_body) / nn)
    out_body_only_coverage[p] = float(wp.float64(n_behind) / nn)
    ln = wp.max(wp.length(nrm), 1.0e-9)
    out_normal[p] = wp.vec3(nrm[0] / ln, nrm[1] / ln, nrm[2] / ln)
    out_depth[p] = float(wp.float64(dep) / wp.float64(wp.max(n_hit, 1)))
    gd = wp.float64(wp.max(n_garment, 1))
    out_shading[p] = wp.vec3(float(wp.float64(gsh[0]) / gd), float(wp.float64(gsh[1]) / gd),
                             float(wp.float64(gsh[2]) / gd))
    bd = wp.float64(wp.max(n_behind, 1))
    out_body_shading[p] = wp.vec3(float(wp.float64(bsh[0]) / bd), float(wp.float64(bsh[1]) / bd),
                                  float(wp.float64(bsh[2]) / bd))
