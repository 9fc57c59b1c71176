"""Benchmark: correspondence render (512x512, 2x2 supersampling) of a draped T-shirt, and dataset throughput.

    python benchmarks/bench_render.py --device cpu [--res 512] [--samples 2]
"""

from __future__ import annotations

import argparse
import platform
import shutil
import tempfile
import time

import warp as wp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--samples", type=int, default=2, help="dataset poses for the throughput run (0 skips it)")
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    from garmentsim import Body, simulate
    from garmentsim.camera import frame_torso
    from garmentsim.render import Scene, render_correspondence
    from garmentsim.render.raycast import _cast

    dev = args.device
    d = wp.get_device(dev)
    name = d.name if d.is_cuda else f"CPU ({platform.machine()}, Warp CPU backend, 1 thread)"
    body = Body.default()
    drape = simulate("tshirt", body, "walk", resolution=0.02, device=dev)
    scene = Scene.from_drapes([drape], dev)
    cam = frame_torso(body, drape.body_vertices, width=args.res, height=args.res)
    _cast(scene, cam, scene.ids, 2)
    wp.synchronize_device(dev)
    t = time.perf_counter()
    for _ in range(5):
        _cast(scene, cam, scene.ids, 2)
    wp.synchronize_device(dev)
    cast_ms = (time.perf_counter() - t) / 5 * 1e3
    day = time.strftime("%Y-%m-%d")
    print(f"| primary rays {args.res}² x 2x2 SSAA (kernel only) | {name} | {cast_ms:.1f} ms | {day} |")
    for ao in (0, 4):
        render_correspondence(scene, cam, supersample=2, ao_rays=ao)
        t = time.perf_counter()
        for _ in range(3):
            render_correspondence(scene, cam, supersample=2, ao_rays=ao)
        full_ms = (time.perf_counter() - t) / 3 * 1e3
        print(f"| full correspondence {args.res}² x 2x2, {ao} AO rays (body-only pass, resolve) | {name} | "
              f"{full_ms:.0f} ms | {day} |")
    if args.samples:
        from garmentsim.render.dataset import generate

        tmp = tempfile.mkdtemp()
        try:
            s = generate("tshirt", tmp, poses=args.samples, views=2, res=256, device=dev, body=body)
            print(f"| dataset generation, 2 cm T-shirt, 2 views at 256² | {name} | "
                  f"{s.samples / s.seconds:.3f} samples/s ({s.seconds / max(s.samples, 1):.1f} s per sample) | "
                  f"{day} |")
        finally:
            shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
