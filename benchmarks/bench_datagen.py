"""Dataset generation throughput: samples per second of ``generate`` (T-shirt, 2 cm, 2 views at 256², simulation
included), after a warm-up job that compiles the kernels. One JSON line per configuration.

    python benchmarks/bench_datagen.py --device cuda:0 --runs 128:64:shared,128:64:per_pose

Each run is ``poses:batch:dress`` (dress ``shared`` or ``per_pose``; an older tree without the setting takes
``default``). Run it with another commit's tree first on PYTHONPATH for a same-machine peer.
"""

from __future__ import annotations

import argparse
import json
import tempfile


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--runs", default="128:64:shared,128:64:per_pose")
    ap.add_argument("--label", default="")
    a = ap.parse_args()
    import warp as wp

    wp.config.quiet = True
    from garmentsim import Body
    from garmentsim.render.dataset import generate

    body = Body.default()
    generate("tshirt", tempfile.mkdtemp(), poses=2, views=2, res=256, device=a.device, body=body, batch_size=2)
    for run in a.runs.split(","):
        n, bs, dress = run.split(":")
        kw = {} if dress == "default" else {"dress": dress}
        try:  # every run makes its own dress (the warm-up's is not reused)
            from garmentsim.cloth.drape import _DRESSED

            _DRESSED.clear()
        except ImportError:  # an older tree without the shared dress
            pass
        s = generate("tshirt", tempfile.mkdtemp(), poses=int(n), views=2, res=256, device=a.device, body=body,
                     batch_size=int(bs), **kw)
        print(json.dumps(dict(label=a.label, poses=int(n), batch=int(bs), dress=dress, samples=s.samples,
                              failed=s.failed, seconds=round(s.seconds, 2),
                              samples_per_s=round(s.samples / s.seconds, 2))), flush=True)


if __name__ == "__main__":
    main()
