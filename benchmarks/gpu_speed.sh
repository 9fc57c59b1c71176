#!/usr/bin/env bash
# The GPU-speed measurements (docs/benchmarks.md, "GPU speed"), most wanted first, each into $OUT as it comes:
# batched-solver samples/s against N, dataset generation samples/s, and (with OLD=dir holding an earlier commit's
# garmentsim/ patterns/ benchmarks/, e.g. `git archive <commit> garmentsim patterns benchmarks | tar -x -C dir`)
# the same bench_drape sample with that code in the same run, for a like-for-like ratio.
# Order: dataset generation, the per-kernel profile (both Jacobi sweeps' frames), the drape sample against the peer
# code, the _cuda_0 tests, then the batch sweep. Needs the staged wheels in $HOME/site and the cached anny body in .gpu-cache/.
set -uo pipefail
export PYTHONPATH=$HOME/site:$PWD:$PWD/benchmarks:${PYTHONPATH:-}
export DEEPIRON_CACHE=$PWD/.gpu-cache PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/gpu.txt
python3 - <<'PY' 2>&1 | grep -v "Warn\|Module" | tee $OUT/datagen.txt
import json, tempfile
from garmentsim import Body
from garmentsim.render.dataset import generate
b = Body.default()
generate("tshirt", tempfile.mkdtemp(), poses=1, views=2, res=256, device="cuda:0", body=b, batch_size=1)
for n, bs in ((4, 1), (128, 64)):
    s = generate("tshirt", tempfile.mkdtemp(), poses=n, views=2, res=256, device="cuda:0", body=b, batch_size=bs)
    print(json.dumps(dict(poses=n, batch=bs, samples=s.samples, failed=s.failed, seconds=round(s.seconds, 2),
                          samples_per_s=round(s.samples / s.seconds, 2))), flush=True)
PY
python3 benchmarks/profile_solver.py --device cuda:0 --resolution 0.01 2>&1 | grep -v Warn | tee $OUT/profile.txt
python3 benchmarks/bench_drape.py --device cuda:0 --sizes default --repeat 2 2>&1 | grep -v Warn | tail -4 \
  | tee $OUT/drape_new.txt
if [ -n "${OLD:-}" ]; then
  PYTHONPATH=$HOME/site:$PWD/$OLD:$PWD/$OLD/benchmarks python3 $OLD/benchmarks/bench_drape.py --device cuda:0 \
    --sizes default --repeat 2 2>&1 | grep -v Warn | tail -4 | tee $OUT/drape_old.txt
fi
python3 -m pytest -q -p no:cacheprovider tests -k "cuda_0 and not matches_anny" 2>&1 | tail -n 4 | tee $OUT/tests.txt
python3 benchmarks/bench_batch.py --device cuda:0 --resolution 0.01 --sizes 1,128 --out /tmp/batch_1cm.json 2>&1 \
  | grep -v Warn | tee $OUT/batch.txt
python3 benchmarks/bench_batch.py --device cuda:0 --resolution 0.02 --sizes 1,32,96 --out /tmp/batch_2cm.json 2>&1 \
  | grep -v Warn | tee -a $OUT/batch.txt
