"""Warp kernels of the ray caster: primary rays against the body and the garments, shading with ambient occlusion."""

from __future__ import annotations

import warp as wp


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
    samples: wp.array(dtype=wp.int32),
    obj: wp.array(dtype=wp.int32),
    face: wp.array(dtype=wp.int32),
    bary: wp.array(dtype=wp.vec2),
    depth: wp.array(dtype=wp.float32),
    normal: wp.array(dtype=wp.vec3),
    pos: wp.array(dtype=wp.vec3),
):
    """One thread per listed (sub)pixel of a ``width x height`` grid (row 0 at the top): the nearest hit over all
    meshes.

    Args:
        eye, right, up, forward: camera frame [m]. tan_half: tan(fov_y / 2). aspect: width / height.
        meshes: (M,) mesh ids, index 0 the body, 1.. the garments.
        vnormals: per-vertex unit normals of all meshes, concatenated; voffset: (M,) each mesh's first entry.
        max_t: far distance [m]. samples: (S,) sub-pixel indices to cast (row-major); outputs are written there.
        obj: (N,) out, hit mesh index or -1. face: (N,) out, triangle. bary: (N,) out, barycentrics (u, v) of the
            triangle's first two vertices. depth: (N,) out, distance along the camera axis [m].
        normal: (N,) out, interpolated unit vertex normal facing the camera. pos: (N,) out, hit point [m].
    """
    tid = samples[wp.tid()]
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
    shade: wp.array(dtype=wp.vec3),
):
    """Lambert lighting from directional lights plus ambient light scaled by ambient occlusion.

    Args:
        obj, normal, pos: primary hits. meshes: the scene. light_dir: (L,) unit directions towards the lights.
        light_color: (L,) RGB intensities. ambient: RGB ambient intensity. ao_rays: occlusion rays per sample
        (0 disables). ao_radius: occlusion ray length [m]. seed: random seed. shade: (N,) out, RGB shading factor.
    """
    tid = wp.tid()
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
