#!/usr/bin/env bash
# The GPU-speed measurements (docs/benchmarks.md, "GPU speed"), each step writing into $OUT as it comes, so a
# machine taken back mid-run loses one step only. Run the steps in separate calls of about 3 minutes each:
#
#   STEPS=datagen bash benchmarks/gpu_speed.sh      dataset generation samples/s: shared dress vs per pose, batches
#   STEPS=lfl bash benchmarks/gpu_speed.sh          the drape issue's like-for-like Newton comparison (2 cm, 1 cm)
#   STEPS=profile,drape bash benchmarks/gpu_speed.sh  per-kernel profile (both Jacobi sweeps); bench_drape sample,
#                                                   with OLD=dir (an earlier commit's garmentsim/ patterns/
#                                                   benchmarks/, e.g. `git archive <c> garmentsim patterns benchmarks
#                                                   | tar -x -C dir`) as the peer in the same run
#   STEPS=tests,batch bash benchmarks/gpu_speed.sh  the _cuda_0 tests; batched-solver samples/s against N
#   STEPS=ab TREES=".oldtree6 . . .oldtree6" RUNS=256:64:shared bash benchmarks/gpu_speed.sh
#                                                   dataset generation of each tree in turn (. is this one), in the
#                                                   order given, so a run-order effect shows as itself
#   STEPS=collider bash benchmarks/gpu_speed.sh     a batch's collider built against reset (bench_collider.py)
#
# Needs the staged wheels in $HOME/site and the cached anny body in .gpu-cache/ (carry it).
set -uo pipefail
export PYTHONPATH=$HOME/site:$PWD:$PWD/benchmarks:${PYTHONPATH:-}
export DEEPIRON_CACHE=$PWD/.gpu-cache PYTHONUNBUFFERED=1
STEPS=${STEPS:-datagen,lfl,profile,drape,tests,batch}
has() { [[ ",$STEPS," == *",$1,"* ]]; }
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/gpu.txt
if has datagen; then  # with OLD=dir: the same runs with that tree first, on the same machine
  if [ -n "${OLD:-}" ]; then
    PYTHONPATH=$HOME/site:$PWD/$OLD:$PWD/$OLD/benchmarks python3 benchmarks/bench_datagen.py --device cuda:0 \
      --label old --runs 128:64:shared 2>&1 | grep "^{" | tee $OUT/datagen.txt
  fi
  python3 benchmarks/bench_datagen.py --device cuda:0 --label new \
    --runs ${RUNS:-128:64:shared,128:64:per_pose,256:128:shared} 2>&1 | grep "^{" \
    | tee -a $OUT/datagen.txt
fi
if has ab; then
  for t in ${TREES:-. .}; do
    PYTHONPATH=$HOME/site:$PWD/$t:$PWD/$t/benchmarks python3 benchmarks/bench_datagen.py --device cuda:0 --label "$t" \
      --runs ${RUNS:-256:64:shared} 2>&1 | grep "^{" | tee -a $OUT/datagen_ab.txt
  done
fi
if has collider; then
  python3 benchmarks/bench_collider.py --device cuda:0 --samples 128 --frames 20 2>&1 | grep "^{" \
    | tee $OUT/collider.txt
fi
if has lfl; then
  python3 benchmarks/like_for_like.py --device cuda:0 --resolution 0.02 --all --ours 2,4,6,8 --vbd 1,2,5 \
    --style3d 1,2,5 --out $OUT/like_for_like_gpu_2cm.jsonl 2>&1 | grep -v Warn | tee $OUT/lfl_2cm.txt
  python3 benchmarks/like_for_like.py --device cuda:0 --resolution 0.01 --all --ours 4,8,16 --vbd 5,10,20 \
    --style3d 5,10,20 --out $OUT/like_for_like_gpu_1cm.jsonl 2>&1 | grep -v Warn | tee $OUT/lfl_1cm.txt
fi
if has profile; then
  python3 benchmarks/profile_solver.py --device cuda:0 --resolution 0.01 2>&1 | grep -v Warn | tee $OUT/profile.txt
fi
if has drape; then
  python3 benchmarks/bench_drape.py --device cuda:0 --sizes default --repeat 2 2>&1 | grep -v Warn | tail -4 \
    | tee $OUT/drape_new.txt
  if [ -n "${OLD:-}" ]; then
    PYTHONPATH=$HOME/site:$PWD/$OLD:$PWD/$OLD/benchmarks python3 $OLD/benchmarks/bench_drape.py --device cuda:0 \
      --sizes default --repeat 2 2>&1 | grep -v Warn | tail -4 | tee $OUT/drape_old.txt
  fi
fi
if has tests; then
  python3 -m pytest -q -p no:cacheprovider tests -k "cuda_0 and not matches_anny" 2>&1 | tail -n 4 | tee $OUT/tests.txt
fi
if has batch; then
  python3 benchmarks/bench_batch.py --device cuda:0 --resolution 0.01 --sizes 1,128 --out /tmp/batch_1cm.json 2>&1 \
    | grep -v Warn | tee $OUT/batch.txt
  python3 benchmarks/bench_batch.py --device cuda:0 --resolution 0.02 --sizes 1,32,96 --out /tmp/batch_2cm.json 2>&1 \
    | grep -v Warn | tee -a $OUT/batch.txt
fi
