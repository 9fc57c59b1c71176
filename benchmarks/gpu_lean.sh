#!/usr/bin/env bash
# The short GPU session (when little device time is left): the targets first, then the rest, results into $OUT as
# they come. Same setup as gpu_run.sh.
set -uo pipefail
export PYTHONPATH=$HOME/site:$PWD:$PWD/benchmarks:${PYTHONPATH:-}
export DEEPIRON_CACHE=$PWD/.gpu-cache PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/gpu.txt
python3 benchmarks/bench_drape.py --device cuda:0 --sizes default --repeat 2 --out $OUT/drape.json 2>&1 \
  | grep -v Warning | tee $OUT/bench_drape.txt
python3 benchmarks/bench_render.py --device cuda:0 --samples 2 2>&1 | grep -v Warning | tee $OUT/bench_render.txt
python3 benchmarks/bench_drape.py --device cuda:0 --sizes default --peer newton --out $OUT/peer.json 2>&1 \
  | grep -v Warning | tee $OUT/bench_peer.txt
python3 benchmarks/profile_solver.py --device cuda:0 --resolution 0.01 2>&1 | tee $OUT/profile.txt
python3 -m pytest -q -p no:cacheprovider tests/test_cloth.py tests/test_body.py -k "cuda_0 and not matches_anny" \
  2>&1 | tail -n 5 | tee $OUT/tests.txt
