#!/usr/bin/env bash
# One GPU session, results into $OUT. Expects warp-lang, newton, libigl and trimesh installed into ~/site
# (../shared/gpu/stage.sh) and the cached anny body in .gpu-cache/ (the GPU image has no anny).
#
#   bash benchmarks/gpu_run.sh               everything below, in this order (results are written as they come)
#   STEP=ours bash benchmarks/gpu_run.sh     device tests, solver profile, drape / render / body benchmarks
#   STEP=peer bash benchmarks/gpu_run.sh     the Newton peer on the same scenario (default size)
set -uo pipefail
export PYTHONPATH=$HOME/site:$PWD:$PWD/benchmarks:${PYTHONPATH:-}
export DEEPIRON_CACHE=$PWD/.gpu-cache PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/gpu.txt
if [ "${STEP:-all}" != peer ]; then
  python3 -m pytest -q -p no:cacheprovider tests/test_cloth.py tests/test_body.py tests/test_render.py \
    -k "cuda_0 and not matches_anny" 2>&1 | tail -n 15 | tee $OUT/tests.txt
  python3 benchmarks/profile_solver.py --device cuda:0 --resolution 0.01 2>&1 | tee $OUT/profile.txt
  python3 benchmarks/bench_drape.py --device cuda:0 --sizes ${SIZES:-coarse,default,fine} --repeat 2 \
    --out $OUT/drape.json 2>&1 | grep -v Warning | tee $OUT/bench_drape.txt
  python3 benchmarks/bench_render.py --device cuda:0 --samples 4 2>&1 | grep -v Warning | tee $OUT/bench_render.txt
  python3 benchmarks/bench_body.py --device cuda:0 --frames 300 2>&1 | tee $OUT/bench_body.txt
fi
if [ "${STEP:-all}" != ours ]; then
  python3 benchmarks/bench_drape.py --device cuda:0 --sizes ${PEER_SIZES:-default} --peer newton \
    --out $OUT/peer.json 2>&1 | grep -v Warning | tee $OUT/bench_peer.txt
fi
