#!/usr/bin/env bash
# One GPU session: device tests, then the body and drape benchmarks (ours and the Newton peer), results into $OUT.
# Expects warp-lang, newton, libigl and trimesh installed into ~/site (../shared/gpu/stage.sh) and the cached anny
# body in .gpu-cache/ (the GPU image has no anny).
set -uo pipefail
export PYTHONPATH=$HOME/site:$PWD:$PWD/benchmarks:${PYTHONPATH:-}
export DEEPIRON_CACHE=$PWD/.gpu-cache PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/gpu.txt
python3 -m pytest -q -p no:cacheprovider tests/test_cloth.py tests/test_body.py -k "cuda_0 and not matches_anny" 2>&1 | tail -n 15 | tee $OUT/tests.txt
python3 benchmarks/bench_body.py --device cuda:0 --frames 300 2>&1 | tee $OUT/bench_body.txt
python3 benchmarks/bench_drape.py --device cuda:0 --sizes ${SIZES:-coarse,default,fine} --repeat 2 ${PEER:+--peer $PEER} --out $OUT/drape.json 2>&1 | grep -v Warning | tee $OUT/bench_drape.txt
