#!/usr/bin/env bash
# The batched-solver GPU run (issue: GPU speed), most wanted number first, each result into $OUT as it comes.
# Needs the wheels staged (../shared/gpu/stage.sh ... into $HOME/site) and the cached anny body in .gpu-cache/.
#   bash benchmarks/gpu_batch.sh [sizes]     (default sizes 1,8,32,128)
set -uo pipefail
export PYTHONPATH=$HOME/site:$PWD:$PWD/benchmarks:${PYTHONPATH:-}
export DEEPIRON_CACHE=$PWD/.gpu-cache PYTHONUNBUFFERED=1
sizes=${1:-1,8,32,128}
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/gpu.txt
python3 benchmarks/bench_batch.py --device cuda:0 --resolution 0.01 --sizes "$sizes" --out $OUT/batch.json 2>&1 \
  | grep -v Warning | tee $OUT/bench_batch.txt
python3 -m pytest -q -p no:cacheprovider tests/test_batch.py tests/test_cloth.py -k "cuda_0" 2>&1 | tail -n 5 \
  | tee $OUT/tests.txt
python3 benchmarks/bench_batch.py --device cuda:0 --resolution 0.02 --sizes 1,32 --out $OUT/batch_2cm.json 2>&1 \
  | grep -v Warning | tee $OUT/bench_batch_2cm.txt
