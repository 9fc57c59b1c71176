"""Warp kernels of the body: linear blend skinning."""

from __future__ import annotations

import warp as wp

# nothing differentiates through these kernels: no backward passes (it halves the cold compile on the CPU)
wp.set_module_options({"enable_backward": False})


@wp.kernel
def skin_vertices(
    rest: wp.array(dtype=wp.vec3),
    bone_index: wp.array2d(dtype=wp.int32),
    bone_weight: wp.array2d(dtype=wp.float32),
    transforms: wp.array(dtype=wp.mat44),
    out: wp.array(dtype=wp.vec3),
):
    """Linear blend skinning, one thread per vertex: ``out[v] = sum_k w[v,k] * T[b[v,k]] @ rest[v]``.

    Args:
        rest: (V,) skinning rest positions [m].
        bone_index: (V, K) influencing bone indices.
        bone_weight: (V, K) weights summing to 1 per vertex.
        transforms: (J,) bone transforms, rest space -> posed world [m].
        out: (V,) posed positions [m].
    """
    v = wp.tid()
    p = rest[v]
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(bone_index.shape[1]):
        w = bone_weight[v, k]
        if w > 0.0:
            acc = acc + w * wp.transform_point(transforms[bone_index[v, k]], p)
    out[v] = acc


@wp.kernel
def skin_vertices_batched(
    rest: wp.array(dtype=wp.vec3),
    bone_index: wp.array2d(dtype=wp.int32),
    bone_weight: wp.array2d(dtype=wp.float32),
    transforms: wp.array3d(dtype=wp.mat44),
    frame: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    out: wp.array(dtype=wp.vec3),
):
    """:func:`skin_vertices` for many bodies at once (the same body in several poses), one thread per sample and
    vertex, each sample at its own frame of a pre-uploaded sequence of transforms; the same arithmetic, so the same
    bits as skinning each alone.

    Args:
        rest: (V,) skinning rest positions [m].
        bone_index: (V, K) influencing bone indices.
        bone_weight: (V, K) weights summing to 1 per vertex.
        transforms: (S, F, J) bone transforms of every sample's frames, rest space -> posed world [m].
        frame: (S,) the frame of each sample to skin (-1: leave that sample's output as it is).
        offsets: (S,) where each sample's vertices start in ``out``.
        out: (sum V,) posed positions of every sample [m].
    """
    s, v = wp.tid()
    f = frame[s]
    if f < 0:
        return
    p = rest[v]
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(bone_index.shape[1]):
        w = bone_weight[v, k]
        if w > 0.0:
            acc = acc + w * wp.transform_point(transforms[s, f, bone_index[v, k]], p)
    out[offsets[s] + v] = acc
