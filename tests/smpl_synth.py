"""A small synthetic SMPL-format model (same keys and layout as SMPL, a stick figure of spheres and cylinders)."""

from __future__ import annotations

import numpy as np
import trimesh

# SMPL's 24 joints, y-up, facing +z, meters (roughly a 1.6 m person in a T-pose)
JOINTS = np.array([
    [0.0, 0.90, 0.0], [0.09, 0.82, 0.0], [-0.09, 0.82, 0.0], [0.0, 1.00, 0.0], [0.10, 0.48, 0.0], [-0.10, 0.48, 0.0],
    [0.0, 1.12, 0.0], [0.10, 0.08, 0.0], [-0.10, 0.08, 0.0], [0.0, 1.24, 0.0], [0.10, 0.02, 0.10],
    [-0.10, 0.02, 0.10], [0.0, 1.40, 0.0], [0.07, 1.34, 0.0], [-0.07, 1.34, 0.0], [0.0, 1.52, 0.0],
    [0.18, 1.36, 0.0], [-0.18, 1.36, 0.0], [0.45, 1.36, 0.0], [-0.45, 1.36, 0.0], [0.70, 1.36, 0.0],
    [-0.70, 1.36, 0.0], [0.78, 1.36, 0.0], [-0.78, 1.36, 0.0]])
PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21])


def make_smpl_dict(n_betas: int = 10, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    children = {j: [c for c in range(24) if PARENTS[c] == j] for j in range(24)}
    verts, faces, owner, sphere_of = [], [], [], []
    off = 0
    for j in range(24):
        s = trimesh.creation.icosphere(subdivisions=1, radius=0.02)
        verts.append(s.vertices + JOINTS[j])
        faces.append(s.faces + off)
        owner += [j] * len(s.vertices)
        sphere_of += [j] * len(s.vertices)
        off += len(s.vertices)
        for c in children[j]:
            seg = np.stack([JOINTS[j], JOINTS[c]])
            if np.linalg.norm(seg[1] - seg[0]) < 1e-6:
                continue
            cyl = trimesh.creation.cylinder(radius=0.015, segment=seg, sections=8)
            verts.append(cyl.vertices)
            faces.append(cyl.faces + off)
            owner += [j] * len(cyl.vertices)
            sphere_of += [-1] * len(cyl.vertices)
            off += len(cyl.vertices)
    v = np.concatenate(verts)
    nv = len(v)
    owner = np.array(owner)
    sphere_of = np.array(sphere_of)
    weights = np.zeros((nv, 24))
    weights[np.arange(nv), owner] = 1.0
    jreg = np.zeros((24, nv))
    for j in range(24):
        m = sphere_of == j
        jreg[j, m] = 1.0 / m.sum()
    return {
        "v_template": v,
        "f": np.concatenate(faces).astype(np.uint32),
        "shapedirs": rng.normal(scale=1e-3, size=(nv, 3, n_betas)),
        "posedirs": np.zeros((nv, 3, 207)),
        "J_regressor": jreg,
        "weights": weights,
        "kintree_table": np.stack([np.where(PARENTS < 0, 4294967295, PARENTS), np.arange(24)]).astype(np.int64),
    }
