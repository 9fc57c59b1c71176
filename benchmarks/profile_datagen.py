"""Where a dataset generation's time goes: cProfile of ``generate`` (T-shirt, 2 views at 256², batched poses).

    python benchmarks/profile_datagen.py --device cuda:0 --poses 128 --batch 64

Prints the wall time, the summary, and the functions by cumulative and by own time, then who calls the solver's and
collider's constructors (the batch setup).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--poses", type=int, default=128)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--dress", default="shared")
    ap.add_argument("--top", type=int, default=40)
    a = ap.parse_args()
    from garmentsim import Body
    from garmentsim.render.dataset import generate

    body = Body.default()
    generate("tshirt", tempfile.mkdtemp(), poses=2, views=2, res=256, device=a.device, body=body, batch_size=2)
    pr = cProfile.Profile()
    t = time.perf_counter()
    pr.enable()
    s = generate("tshirt", tempfile.mkdtemp(), poses=a.poses, views=2, res=256, device=a.device, body=body,
                 batch_size=a.batch, dress=a.dress)
    pr.disable()
    print(f"wall {time.perf_counter() - t:.2f} s: {s}; {s.samples / s.seconds:.2f} samples/s", flush=True)
    st = pstats.Stats(pr)
    st.sort_stats("cumulative").print_stats(a.top)
    st.sort_stats("tottime").print_stats(a.top // 2)
    st.sort_stats("cumulative").print_callees(r"solver.py:\d+\(__init__\)")
    st.print_callees(r"drape.py:\d+\(run\)")


if __name__ == "__main__":
    main()
