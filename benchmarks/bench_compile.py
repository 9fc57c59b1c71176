"""Cold compile time of each of our Warp kernel modules on this machine, in a fresh kernel cache, with and without
backward passes (the modules set ``enable_backward`` off; ``--backward`` turns it back on to compare).

    python benchmarks/bench_compile.py [--device cpu] [--backward]

Each module is compiled in its own process (a fresh cache folder, nothing loaded before); one JSON line each.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

MODULES = ["garmentsim.body.kernels", "garmentsim.cloth.kernels", "garmentsim.render.kernels"]

CHILD = """
import importlib, sys, time, warp as wp
wp.config.log_level = wp.LOG_ERROR
wp.config.kernel_cache_dir = sys.argv[1]
wp.init()
m = importlib.import_module(sys.argv[2])
if sys.argv[4] == "1":
    wp.set_module_options({"enable_backward": True}, module=m)
t = time.perf_counter()
wp.load_module(m, device=sys.argv[3])
print(time.perf_counter() - t)
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--backward", action="store_true", help="compile the backward passes too (the code before)")
    a = p.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    total = 0.0
    for name in MODULES:
        with tempfile.TemporaryDirectory() as cache:
            out = subprocess.run([sys.executable, "-c", CHILD, cache, name, a.device, "1" if a.backward else "0"],
                                 capture_output=True, text=True, check=True).stdout.split()
        sec = float(out[-1])
        total += sec
        print(json.dumps(dict(module=name, device=a.device, backward=a.backward, cold_compile_s=round(sec, 2),
                              commit=commit, date=time.strftime("%Y-%m-%d"))), flush=True)
    print(json.dumps(dict(module="all", device=a.device, backward=a.backward, cold_compile_s=round(total, 2))))


if __name__ == "__main__":
    main()
